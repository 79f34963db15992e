"""Exact rational linear algebra (``fractions.Fraction``) for the accuracy tests: every float64 input is an exact
rational, so these results are the exact answers for the very numbers the solvers are given."""
from __future__ import annotations

from fractions import Fraction

import numpy as np


def rational(a) -> list:
    """A float array (any shape up to 2-D) as nested lists of Fractions."""
    a = np.asarray(a, dtype=float)
    if a.ndim == 0:
        return Fraction(float(a))
    if a.ndim == 1:
        return [Fraction(float(v)) for v in a]
    return [[Fraction(float(v)) for v in row] for row in a]


def to_float(x) -> np.ndarray:
    if isinstance(x, Fraction):
        return np.array(float(x))
    if isinstance(x[0], list):
        return np.array([[float(v) for v in row] for row in x])
    return np.array([float(v) for v in x])


def transpose(a: list) -> list:
    return [list(col) for col in zip(*a)]


def matmul(a: list, b: list) -> list:
    bt = transpose(b)
    return [[sum(x * y for x, y in zip(row, col)) for col in bt] for row in a]


def matvec(a: list, x: list) -> list:
    return [sum(v * w for v, w in zip(row, x)) for row in a]


def dot(x: list, y: list) -> Fraction:
    return sum((v * w for v, w in zip(x, y)), Fraction(0))


def solve(a: list, b: list) -> list:
    """``a^-1 b`` for a nonsingular square ``a`` (n x n) and a vector ``b`` (n), by Gauss-Jordan elimination."""
    n = len(a)
    m = [list(a[i]) + [b[i]] for i in range(n)]
    for col in range(n):
        piv = next(i for i in range(col, n) if m[i][col] != 0)
        m[col], m[piv] = m[piv], m[col]
        p = m[col][col]
        m[col] = [v / p for v in m[col]]
        for i in range(n):
            if i != col and m[i][col] != 0:
                factor = m[i][col]
                m[i] = [vi - factor * vc for vi, vc in zip(m[i], m[col])]
    return [row[n] for row in m]


def ridge(f, c, lam) -> list:
    """``argmin_u ||c + F u||^2 + lam ||u||^2`` exactly, for full-rank F or lam > 0 (float inputs, or nested lists
    of Fractions for F and c)."""
    fr = f if isinstance(f, list) else rational(f)
    cr = c if isinstance(c, list) else rational(c)
    lr = rational(lam)
    n, p = len(fr), len(fr[0])
    ft = transpose(fr)
    if p > n:  # u = -F^T (F F^T + lam I)^-1 c (the minimum-norm solution for lam = 0)
        g = matmul(fr, ft)
        for i in range(n):
            g[i][i] += lr
        return [-v for v in matvec(ft, solve(g, cr))]
    g = matmul(ft, fr)
    for i in range(p):
        g[i][i] += lr
    return [-v for v in solve(g, matvec(ft, cr))]


def ridge_gain(f, c, lam, u) -> Fraction:
    """``||c||^2 - ||c + F u||^2 - lam ||u||^2`` exactly, for a rational ``u``."""
    fr, cr, lr = rational(f), rational(c), rational(lam)
    resid = [ci + ri for ci, ri in zip(cr, matvec(fr, u))]
    return dot(cr, cr) - dot(resid, resid) - lr * dot(u, u)


def conditioned(shape, cond, rng, scale=1.0):
    """A matrix with singular values log-spaced from ``scale`` to ``scale / cond`` and random singular vectors."""
    n, p = shape
    u, _ = np.linalg.qr(rng.standard_normal((n, n)))
    v, _ = np.linalg.qr(rng.standard_normal((p, p)))
    k = min(n, p)
    s = np.zeros((n, p))
    s[:k, :k] = np.diag(scale * np.logspace(0, -np.log10(cond), k))
    return u @ s @ v.T
