r"""Theorem 3's stability quantity, as the paper prints it (read with identity matrices).

For each slot, with :math:`\mathcal M_m(t)` the minimal mask of the singular values of
:math:`\delta_m B_m H_m H_m^T B_m^T` (9M x 9M: ones on the first rank_m diagonal entries), the
condition reads :math:`\|I_{9M} - \frac1M\sum_m \mathcal M_m(t)\| < 1/\alpha`.  The matrix is
diagonal: entry i < 9 is :math:`1 - \#\{m : \delta_m = 1, i < \mathrm{rank}_m\}/M` and every
entry i >= 9 is 1, so for M >= 2 the norm is exactly 1 while :math:`1/\alpha \le 1/2`: the
condition never certifies stability there (docs/paper-notes.md).  rank_m = rank(B_m H_m(t)),
which is min(9, N_t, rank B_m) with probability one for Gaussian H.
"""
from __future__ import annotations

import numpy as np

from swarm_scenario.schema import N_R


def generic_ranks(b: np.ndarray, n_t: int) -> np.ndarray:
    """rank(B_m H_m) for Gaussian H_m (with probability one): min(9, N_t, rank B_m), (M,)."""
    return np.minimum(np.linalg.matrix_rank(b), min(N_R, n_t))


def theorem3_value(delta: np.ndarray, ranks: np.ndarray) -> float:
    """``||I - (1/M) sum_m M_m||_2`` for one slot (module docstring)."""
    m = delta.shape[0]
    idx = np.arange(N_R)
    counts = np.sum(delta[:, None] & (idx[None, :] < ranks[:, None]), axis=0)
    inner = np.abs(1.0 - counts / m)
    return 1.0 if m >= 2 else float(np.max(inner))


def theorem3_values(delta: np.ndarray, ranks: np.ndarray) -> np.ndarray:
    """:func:`theorem3_value` of each run of a batch: ``delta`` and ``ranks`` (R, M) -> (R,)."""
    m = delta.shape[1]
    if m >= 2:
        return np.ones(delta.shape[0])
    idx = np.arange(N_R)
    counts = np.sum(delta[:, :, None] & (idx[None, None, :] < ranks[:, :, None]), axis=1)
    return np.max(np.abs(1.0 - counts / m), axis=1)
