"""Batched small-matrix linear algebra shared by the model, the link and the policies.

Stacks of matrices have shape (K, n, p); stacks of vectors (K, n).  ``matmul`` on stacks is
several times faster than the equivalent ``einsum`` for these sizes, so everything goes through here.
"""
from __future__ import annotations

import numpy as np


def bmv(mat: np.ndarray, vec: np.ndarray) -> np.ndarray:
    """``mat[k] @ vec[k]``: (K, n, p) x (K, p) -> (K, n)."""
    return (mat @ vec[..., None])[..., 0]


def bmtv(mat: np.ndarray, vec: np.ndarray) -> np.ndarray:
    """``mat[k].T @ vec[k]``: (K, n, p) x (K, n) -> (K, p)."""
    return (vec[:, None, :] @ mat)[:, 0, :]


def rowdot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a[k] . b[k]`` for stacks of vectors (K, n) -> (K,)."""
    return np.sum(a * b, axis=-1)


def pinv_apply(mat: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """``mat[k]^+ @ rhs[k]`` for a stack ``mat`` (K, n, p) and ``rhs`` (K, n) or (K, n, r).

    Uses the normal equations of the smaller Gram matrix (exact for full-rank ``mat``, far
    cheaper than an SVD per matrix); stacks containing a rank-deficient matrix fall back to
    ``numpy.linalg.pinv``.  Returns (K, p) or (K, p, r).
    """
    vector = rhs.ndim == 2
    b = rhs[..., None] if vector else rhs
    k, n, p = mat.shape
    try:
        if n == p:
            out = np.linalg.solve(mat, b)
        elif p < n:  # tall: (M^T M)^-1 M^T y
            mt = np.swapaxes(mat, 1, 2)
            out = np.linalg.solve(mt @ mat, mt @ b)
        else:  # wide: M^T (M M^T)^-1 y
            mt = np.swapaxes(mat, 1, 2)
            out = mt @ np.linalg.solve(mat @ mt, b)
    except np.linalg.LinAlgError:
        out = np.linalg.pinv(mat) @ b
    return out[..., 0] if vector else out
