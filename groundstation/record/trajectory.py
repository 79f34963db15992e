"""What a run's slots did, beyond the per-slot log: states, targets, transmit and received vectors, CSI error.

:class:`Trajectory` is opt-in (``groundstation.lab.engine.run(..., trajectory=True)``, the research API's
``swarm.run``): the default slot loop keeps only :class:`~groundstation.record.metrics.SlotLog`.  Shapes, for T
slots, M followers and N_t leader antennas:

- ``x``, ``r`` (T + 1, M, 9): the followers' states and the targets; row 0 is the start, row t + 1 after slot t
  (as the error cost of :class:`SlotLog`);
- ``u`` (T, M, N_t): the vector the policy chose to radiate (zero where it did not transmit);
- ``uhat`` (T, M, 9): what each follower's receiver output in slot t (``H u + v``, noise, or zero: the radio of
  eq. 3, after the float32 wire where ``run.wire_float32``), before any zero-order hold of flying followers;
- ``csi_error`` (T, M): ``||Hhat_m - H_m||_F^2``, the squared error of the CSI estimate the leader decided on.

A run that stops early (diverged, interrupted) keeps its first ``completed`` slots; the rest stays NaN.
"""
from __future__ import annotations

import numpy as np


class Trajectory:
    """Preallocated per-slot arrays of one run (module docstring)."""

    def __init__(self, slots: int, followers: int, n_t: int, x0: np.ndarray, r0: np.ndarray):
        self.x = np.full((slots + 1, followers, 9), np.nan)
        self.r = np.full((slots + 1, followers, 9), np.nan)
        self.x[0], self.r[0] = x0, r0
        self.u = np.full((slots, followers, n_t), np.nan)
        self.uhat = np.full((slots, followers, 9), np.nan)
        self.csi_error = np.full((slots, followers), np.nan)
        self.completed = 0

    def record(self, t: int, x: np.ndarray, r: np.ndarray, u: np.ndarray, uhat: np.ndarray,
               csi_error: np.ndarray) -> None:
        """Slot ``t``: the state and target after it, what was radiated and received, the CSI estimate's error
        (``Hhat - H``, (M, 9, N_t))."""
        self.x[t + 1], self.r[t + 1] = x, r
        self.u[t], self.uhat[t] = u, uhat
        self.csi_error[t] = np.einsum("mij,mij->m", csi_error, csi_error)
        self.completed = t + 1
