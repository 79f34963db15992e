"""Batched small-matrix linear algebra shared by the model, the link and the policies.

Stacks of matrices have shape (K, n, p); stacks of vectors (K, n).  ``matmul`` on stacks is
several times faster than the equivalent ``einsum`` for these sizes, so everything goes through here.

Accurate solves (:func:`ridge_solve`, :func:`pinv_apply`).  The per-slot problems are tiny (9 x N_t)
and many, so a QR or SVD per matrix costs several times a batched solve of the Gram matrix.  The Gram
matrix squares the condition number, though: solved directly its error grows as cond(F)^2 eps.  So:

1. rows whose Gram matrix is provably well conditioned, ``kappa_2(G) <= 1 + ||F||_F^2 / lam <=``
   :data:`KAPPA_DIRECT` (ridge with a price), are solved directly (error about ``kappa eps``, below 1e-12);
2. the others get ``G^-1`` (one batched ``inv``), a condition bound (``tr G tr G^-1``), and iterative
   refinement of the *augmented* system (Bjorck): for a wide F, ``[I F^T; F -lam I][u; y] = [0; -c]``;
   for a tall or square F, ``[I -F; F^T lam I][rho; u] = [c; 0]``, ``rho = c + F u``.  Residuals are
   computed in long double (80-bit on x86-64, eps 1.1e-19), corrections with ``G^-1``.  Each step shrinks
   the error by about ``kappa eps``; the limiting accuracy is about ``eps + cond(F) eps_long``,
   i.e. 1e-12 at cond(F) = 1e7.  Bounds up to 1e8 take one step; above, steps go on until the predicted
   remaining error ``kappa eps ||du||`` is below double precision, or they stop shrinking.
3. Where ``kappa eps >= 1/2`` (cond(F) above about 1e8) or ``G`` is singular, refinement cannot
   converge: those rows fall back to the SVD (``numpy.linalg.pinv`` for lam = 0: the minimum-norm
   least-squares solution of a rank-deficient F).

A square F without price is solved on F itself (:class:`SquareSolver`: its condition number, not its square).

Where ``long double`` is just double (MSVC, macOS on arm64) the refinement still removes the
squaring (error about cond(F) eps, as QR), but not more.  ``docs/performance.md`` has the accuracy
measured against exact rational results and the cost.
"""
from __future__ import annotations

import numpy as np

#: Rows whose Gram matrix has ``kappa_2 <=`` this (proved by ``1 + ||F||_F^2 / lam``) are solved directly.
KAPPA_DIRECT = 1e4
#: Rows with a condition bound up to this take exactly one refinement step (it shrinks the error by kappa eps).
KAPPA_ONE_STEP = 1e8
#: At most this many refinement steps (at cond(F) = 1e7 it takes 3-4).
MAX_REFINEMENT_STEPS = 12
_EPS = np.finfo(float).eps
_LD = np.longdouble


def run_rows(runs, m: int) -> np.ndarray:
    """The rows of the runs ``runs`` (indices, in order) in a stack of runs of ``m`` rows each, where row
    ``r m + i`` is row ``i`` of run ``r``."""
    return (np.asarray(runs)[:, None] * m + np.arange(m)).reshape(-1)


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
    """``mat[k]^+ @ rhs[k]`` for a stack ``mat`` (K, n, p) and ``rhs`` (K, n) or (K, n, r) -> (K, p) or (K, p, r).

    Minimum-norm least squares; accurate to about 1e-12 relative up to cond = 1e7 (module docstring).
    """
    if len(mat) and mat.shape[1] < mat.shape[2]:
        out = _wide_well_conditioned(mat, rhs)
        if out is not None:
            return out
    return ridge_solve(mat, -rhs, 0.0)


def _wide_well_conditioned(f: np.ndarray, y: np.ndarray) -> np.ndarray | None:
    """``F^T (F F^T)^-1 y`` if every ``F F^T`` of the stack is provably well conditioned, else None.

    The common case of :func:`pinv_apply` (a random 9 x N_t CSI estimate: the bound below exceeds
    :data:`KAPPA_DIRECT` in about 4e-4 of rows), with the least work: one Gram product, one batched inverse,
    the bound ``kappa_2(G) <= tr(G) tr(G^-1)`` in one call and its check in two.  The result is the one
    :func:`ridge_solve` gives such a stack (the same operations in the same order); any other stack (a bound
    above :data:`KAPPA_DIRECT`, below 1 or NaN, a singular matrix) is left to it.
    """
    ft = np.swapaxes(f, 1, 2)
    gram = f @ ft
    try:
        ginv = np.linalg.inv(gram)
    except np.linalg.LinAlgError:
        return None
    if not _all_direct(np.einsum("kii,kjj->k", gram, ginv)):
        return None
    if y.ndim == 2:
        return (ft @ (ginv @ y[..., None]))[..., 0]
    return ft @ (ginv @ y)


def ridge_solve(f: np.ndarray, c: np.ndarray, lam) -> np.ndarray:
    """``argmin_u ||c + F u||^2 + lam ||u||^2`` per row: ``f`` (K, n, p), ``c`` (K, n) or (K, n, r), ``lam`` (K,) >= 0.

    Returns (K, p) (or (K, p, r)): ``-(F^T F + lam I)^-1 F^T c``; for lam = 0 and a rank-deficient F the
    minimum-norm least-squares solution.  Accuracy and method: module docstring.
    """
    vector = c.ndim == 2
    cc = c[..., None] if vector else c
    k, n, p = f.shape
    lam = np.asarray(lam, dtype=float)
    if lam.ndim == 0:
        lam = np.full(k, float(lam))
    if k == 0:
        out = np.zeros((0, p, cc.shape[2]))
    elif n == p and not lam.any():
        out = _square(f, cc)
    else:
        out = _gram(f, cc, lam, p > n)
    return out[..., 0] if vector else out


def _gram(f, c, lam, wide):
    """The regularised normal equations, ``G = F F^T + lam I`` (wide F) or ``F^T F + lam I``."""
    ft = np.swapaxes(f, 1, 2)
    gram = f @ ft if wide else ft @ f
    k, d = gram.shape[:2]
    diag = gram.reshape(k, -1)[:, ::d + 1]  # a view of the diagonals
    frob2 = diag.sum(axis=1)  # tr(F F^T) = ||F||_F^2
    i = slice(None)
    if lam.any():
        diag += lam[:, None]
        # kappa_2(G) <= (sigma_1^2 + lam) / lam <= 1 + ||F||_F^2 / lam (never for lam = 0)
        direct = lam + frob2 <= KAPPA_DIRECT * lam
        if direct.any():
            # every row of the stack, in one call (G >= lam I > 0: none is singular), so that a row's bits do not
            # depend on which other rows are in the stack (a batch of runs gives each run's rows what they get
            # alone); the rows that are not direct are then solved again below and replaced
            out = -(ft @ np.linalg.solve(gram, c)) if wide else -np.linalg.solve(gram, ft @ c)
            if direct.all():
                return out
            i = np.nonzero(~direct)[0]
            f, ft, gram, c, lam, frob2 = f[i], ft[i], gram[i], c[i], lam[i], frob2[i]
    try:
        ginv, ok = np.linalg.inv(gram), None
    except np.linalg.LinAlgError:  # a singular matrix in the stack: invert one by one
        ginv, ok = _inverse(gram)
    # kappa_2(G) <= tr(G) tr(G^-1) for symmetric positive definite G (at most d^2 times too large)
    kappa = (frob2 + d * lam) * ginv.reshape(len(ginv), -1)[:, ::d + 1].sum(axis=1)
    system = _GramSystem(f, ft, ginv, c, lam, wide)
    # the common case, every row well conditioned: solved with G^-1, nothing to refine or fall back on
    # (a NaN bound fails both comparisons; a finite trace of G^-1 bounds every entry of it)
    if ok is None and _all_direct(kappa):
        u = system.solve()[0]
    else:
        ok = np.isfinite(ginv).all(axis=(1, 2)) if ok is None else ok
        u = _refine(system, kappa, ok, lambda j: _svd_solve(f[j], c[j], lam[j]))
    if isinstance(i, slice):
        return u
    out[i] = u
    return out


def _all_direct(kappa: np.ndarray) -> bool:
    """Every condition bound in ``[1, KAPPA_DIRECT]``: nothing to refine, nothing to fall back on (a NaN bound fails
    both comparisons; one below 1 is an inverse that is rounding noise)."""
    return bool(np.maximum.reduce(kappa) <= KAPPA_DIRECT and np.minimum.reduce(kappa) >= 1.0)


def _square(f, c):
    """Square F without price: ``u = -F^-1 c`` with an inverse refined in long double (cond(F), not its square)."""
    return SquareSolver(f).solve(-c)


class SquareSolver:
    """``a[k]^-1 y[k]`` for a fixed stack of square matrices ``a`` (K, n, n), accurate to about 1e-12 relative up
    to cond = 1e7; the work is done once, here, for a matrix that stays the same over many right-hand sides
    (``B_m`` of the swarm model, once per run).

    The inverse (``numpy.linalg.inv``) has a relative error of about ``kappa eps``; where the bound
    ``kappa = ||a||_F ||a^-1||_F`` exceeds :data:`KAPPA_DIRECT` it is refined in long double by Newton's
    iteration ``X <- X + X (I - a X)`` (each step squares the error, down to about ``kappa eps_long``) and
    :meth:`solve` applies it in long double.  Matrices too ill-conditioned for that (``kappa eps >= 1/2``)
    or singular use the pseudo-inverse.
    """

    def __init__(self, a: np.ndarray):
        self.a = a
        self.inv, ok = _inverse(a)
        #: ``||a||_F ||a^-1||_F >= kappa_2(a)`` per matrix
        self.kappa = np.sqrt(np.einsum("kij,kij->k", a, a) * np.einsum("kij,kij->k", self.inv, self.inv))
        self.ok = ok & (self.kappa * _EPS < 0.5)
        self.refined = np.nonzero(self.ok & (self.kappa > KAPPA_DIRECT))[0]
        self.inv_ld = None
        if len(self.refined):
            al = a[self.refined].astype(_LD)
            x = self.inv[self.refined].astype(_LD)
            eye = np.eye(a.shape[1], dtype=_LD)
            last = np.inf
            for _ in range(4):  # the residual squares each step until rounding (kappa eps_long) stops it
                r = eye - al @ x
                size = float(np.max(np.abs(r)))
                if size > 0.1 * last:
                    break
                x = x + x @ r
                last = size
            self.inv_ld = x
        self.bad = np.nonzero(~self.ok)[0]

    @classmethod
    def stacked(cls, solvers: list["SquareSolver"]) -> "SquareSolver":
        """One solver for the stacked matrices of several (each matrix keeps what its own solver found: its
        inverse, refined or not, and its pseudo-inverse fallback), so a row's result does not depend on the stack."""
        out = cls.__new__(cls)
        offsets = np.cumsum([0] + [len(s.a) for s in solvers[:-1]])
        out.a = np.concatenate([s.a for s in solvers])
        out.inv = np.concatenate([s.inv for s in solvers])
        out.kappa = np.concatenate([s.kappa for s in solvers])
        out.ok = np.concatenate([s.ok for s in solvers])
        out.refined = np.concatenate([s.refined + o for s, o in zip(solvers, offsets)]).astype(int)
        lds = [s.inv_ld for s in solvers if s.inv_ld is not None]
        out.inv_ld = np.concatenate(lds) if lds else None
        out.bad = np.concatenate([s.bad + o for s, o in zip(solvers, offsets)]).astype(int)
        return out

    def solve(self, y: np.ndarray) -> np.ndarray:
        """``a^-1 y`` for ``y`` (K, n) or (K, n, r)."""
        vector = y.ndim == 2
        yy = y[..., None] if vector else y
        out = self.inv @ yy
        if self.inv_ld is not None:
            i = self.refined
            out[i] = (self.inv_ld @ yy[i].astype(_LD)).astype(float)
        for j in self.bad:
            out[j] = np.linalg.pinv(self.a[j]) @ yy[j]
        return out[..., 0] if vector else out


def _inverse(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The inverses of a stack (NaN for a singular matrix) and which are finite."""
    try:
        inv = np.linalg.inv(a)
    except np.linalg.LinAlgError:  # a singular matrix in the stack: invert one by one
        inv = np.full_like(a, np.nan)
        for j in range(len(a)):
            try:
                inv[j] = np.linalg.inv(a[j])
            except np.linalg.LinAlgError:
                pass
    return inv, np.isfinite(inv).all(axis=(1, 2))


def _svd_solve(f, c, lam):
    """One row by the SVD: ``-V diag(s / (s^2 + lam)) U^T c`` (the pseudo-inverse's cut-off for lam = 0)."""
    if lam <= 0:
        return -(np.linalg.pinv(f) @ c)
    u, s, vt = np.linalg.svd(f, full_matrices=False)
    return -(vt.T @ ((s / (s * s + lam))[:, None] * (u.T @ c)))


class _GramSystem:
    """The augmented system of the ridge problem, solved with ``G^-1`` (module docstring).

    Wide F: unknowns (u, y), ``u + F^T y = 0``, ``F u - lam y = -c``.  Tall or square F: unknowns
    (rho, u), ``rho - F u = c``, ``F^T rho + lam u = 0``.
    """

    def __init__(self, f, ft, ginv, c, lam, wide):
        self.f, self.ft, self.ginv, self.c, self.lam, self.wide = f, ft, ginv, c, lam, wide

    def solve(self):
        if self.wide:
            aux = self.ginv @ self.c
            return -(self.ft @ aux), aux
        u = -(self.ginv @ (self.ft @ self.c))
        return u, self.c + self.f @ u

    def take(self, j):
        return _GramSystem(self.f[j], self.ft[j], self.ginv[j], self.c[j], self.lam[j], self.wide)

    def step(self, u, aux):
        """One correction (du, d_aux) from long-double residuals."""
        f, ft = self.f, self.ft
        fl, ul, al, cl = f.astype(_LD), u.astype(_LD), aux.astype(_LD), self.c.astype(_LD)
        laml = self.lam.astype(_LD)[:, None, None]
        if self.wide:
            r1 = (-(ul + np.swapaxes(fl, 1, 2) @ al)).astype(float)
            r2 = (laml * al - cl - fl @ ul).astype(float)
            d_aux = self.ginv @ (f @ r1 - r2)
            return r1 - ft @ d_aux, d_aux
        r1 = (cl - al + fl @ ul).astype(float)
        r2 = (-(np.swapaxes(fl, 1, 2) @ al + laml * ul)).astype(float)
        du = self.ginv @ (r2 - ft @ r1)
        return du, r1 + f @ du


def _refine(system: _GramSystem, kappa: np.ndarray, ok: np.ndarray, fallback) -> np.ndarray:
    """Solve, then refine the rows whose condition bound ``kappa`` is above :data:`KAPPA_DIRECT`.

    Each step shrinks the error by about ``kappa eps``: rows with ``kappa <=`` :data:`KAPPA_ONE_STEP` take
    one step; worse ones go on while the predicted remaining error ``kappa eps ||du||`` is above double
    precision and the steps still shrink.  Rows that are singular or too ill-conditioned to converge
    (``kappa eps >= 1/2``, or a bound below 1: an inverse that is rounding noise) come from ``fallback(j)``.
    """
    ok = ok & (kappa >= 1.0) & (kappa * _EPS < 0.5)
    u, aux = system.solve()
    rows = np.nonzero(ok & (kappa > KAPPA_DIRECT))[0]
    if len(rows):
        sub = system.take(rows) if len(rows) < len(u) else system
        su, saux, kap = u[rows], aux[rows], kappa[rows]
        last = np.full(len(rows), np.inf)
        for _ in range(MAX_REFINEMENT_STEPS):
            du, d_aux = sub.step(su, saux)
            su, saux = su + du, saux + d_aux
            u[rows] = su
            step = np.max(np.abs(du), axis=(1, 2))
            more = (kap > KAPPA_ONE_STEP) & (kap * step > np.max(np.abs(su), axis=(1, 2))) & (step < 0.5 * last)
            if not more.any():
                break
            j = np.nonzero(more)[0]
            rows, last, kap, su, saux = rows[j], step[j], kap[j], su[j], saux[j]
            sub = sub.take(j)
    for j in np.nonzero(~ok)[0]:
        u[j] = fallback(j)
    return u
