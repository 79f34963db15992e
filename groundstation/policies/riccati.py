r"""The Riccati equation of the channel-averaged swarm and the value function it gives (ours, not the paper's).

Error dynamics (``docs/paper-notes.md``), all followers stacked (9M), with the leader's CSI posterior
:math:`H_m = \kappa\hat H_m + E_m` and a transmission :math:`z_m` (N_t) delivered with probability
:math:`p_d`:

.. math::

    e(t+1) = A e + D r + \sum_m \delta_m \hat B_m (F_m z_m + B_m E_m z_m) + \text{noise},
    \qquad D = A - gI,\quad F_m = \kappa B_m \hat H_m,\quad r(t+1) = g\, r

**Channel average.**  What a transmission can do in a slot depends on :math:`F_m F_m^T` only (the
ridge solution's value is :math:`c^T (P^{-1} + F F^T/\lambda)^{-1} c`).  We replace it by its mean,
:math:`E[F_m F_m^T] = \kappa^2 E[\hat H\hat H^T] B_m B_m^T = \beta^2 B_m B_m^T` with
:math:`\beta^2 = \kappa_{pol}^2 N_t / \kappa_{csi}` (:math:`E[\hat H\hat H^T] = N_t(1 + 1/P_{pilot}) I`,
:math:`\kappa_{csi} = P_{pilot}/(P_{pilot}+1)`; perfect CSI: :math:`\beta^2 = N_t`).  The
channel-averaged system has the square input matrix :math:`\mathcal B = \beta\,\mathrm{blockdiag}(B_m)`
(9M x 9M) and a surrogate input u_m (9) of power :math:`\|u_m\|^2`.  By Jensen's inequality (the map
:math:`X \mapsto (C + X)^{-1}` is operator convex) this is optimistic: the real channel's spread of
singular values makes each watt worth less than on the averaged one.

**The CSI error** enters exactly: :math:`E\|\ldots B_m E_m z\|_P^2 = \sigma_e^2 w_m(P)\|z\|^2` with
:math:`w_m(P) = \mathrm{Tr}(B_m^T P_{mm} B_m)`; together with the price per watt it is the input weight
:math:`\lambda_m(P) = \sigma_e^2 w_m(P) + \text{price}/p_d`.

**Riccati equation** (stage cost :math:`\|e\|^2 + \text{price}\|z\|^2`, every follower served, each
delivery an independent Bernoulli(p_d)):

.. math::

    P = I + A^T \Pi(P) A,\qquad
    \Pi(P) = P - p_d^2\, P\mathcal B\, N(P)^{-1} \mathcal B^T P,

    N(P) = \mathcal B^T\left(p_d^2 P + p_d(1 - p_d)\,\mathrm{bd}(P)\right)\mathcal B
           + \mathrm{blockdiag}_m\left(p_d\lambda_m(P) I_9\right)

(bd: the block-diagonal part; the expectation over independent deliveries of
:math:`(c + \Delta\mathcal B u)^T P (c + \Delta\mathcal B u)`.)  For :math:`p_d = 1` it is the
discrete algebraic Riccati equation of :math:`(A, \mathcal B, I, \mathrm{blockdiag}(\lambda_m I))`
with P-dependent weights.  We solve it by value iteration from P = I (monotone for LQ problems);
with a stable A it always converges (silence is always allowed, so P is bounded by the Lyapunov sum
:math:`\sum_k (A^T)^k A^k`).  :func:`riccati_residual` is the test.

**Affine term.**  With a target :math:`r \ne 0` the value function is
:math:`V(e, r) = e^T P e + 2 e^T S r + (\text{terms in } r)`, and matching the linear terms of the
Bellman equation gives the linear equation

.. math::

    S = A^T \Pi D + g A^T L S,\qquad L = I - p_d^2 P\mathcal B N^{-1}\mathcal B^T

so :math:`S = (I - g A^T L)^{-1} A^T \Pi D` (:math:`A^T L` is the transposed closed loop; it needs
:math:`g\rho(A_{cl}) < 1`).  ``S r`` is what the value function adds to the one-step drift: the
error the constant disturbance D r will push in later slots.

**Design price.**  P depends on the price per watt, which the semantic policies' virtual queue only
finds online.  :func:`budget_price` picks it offline: the price at which the channel-averaged closed
loop (the law :math:`u = -p_d N^{-1}\mathcal B^T(P y + g S r)`, :math:`y = A e + D r`, every follower
every slot) spends exactly the average budget in steady state, counting the mean input that holds the
target and the fluctuations driven by plant noise, receiver noise, CSI error and losses
(:func:`stationary_power`; a discrete Lyapunov equation).  Following the queue's price online instead
is a feedback loop (a higher design price makes P larger, which makes the queue's price rise): we
measured it lock onto a high-price limit cycle with perfect CSI, so the design is done once.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from swarm_scenario.schema import STATE_DIM


class RiccatiDesignError(ValueError):
    """The channel-averaged Riccati equation has no solution we could find for this scenario."""


@dataclass(frozen=True)
class RiccatiSolution:
    """P (9M, 9M), the post-decision value Pi(P), L (both 9M x 9M), the input weights and iterations."""

    p: np.ndarray
    post: np.ndarray
    closed: np.ndarray
    lam: np.ndarray  # (M,) lambda_m(P)
    iterations: int
    price: float

    def blocks(self) -> np.ndarray:
        """The diagonal blocks P_mm (M, 9, 9)."""
        return diagonal_blocks(self.p)


def diagonal_blocks(mat: np.ndarray, size: int = STATE_DIM) -> np.ndarray:
    """The ``size`` x ``size`` diagonal blocks of a square matrix, (M, size, size)."""
    m = mat.shape[0] // size
    idx = np.arange(m)[:, None] * size + np.arange(size)
    return mat[idx[:, :, None], idx[:, None, :]]


def trace_weights(b: np.ndarray, blocks: np.ndarray) -> np.ndarray:
    """``w_m = Tr(B_m^T P_mm B_m)`` (M,) for ``b`` and ``blocks`` (M, 9, 9)."""
    return np.einsum("mji,mjk,mki->m", b, blocks, b)


def averaged_gain2(kappa_policy: float, kappa_csi: float, n_t: int) -> float:
    """``beta^2`` with ``E[F F^T] = beta^2 B B^T``: ``kappa_policy^2 N_t / kappa_csi`` (module docstring)."""
    return kappa_policy ** 2 * n_t / kappa_csi


def _operator(p, a, bb, b, err_var, price, p_d):
    """Pi(P), N(P), P B and lambda(P) of the module docstring."""
    blocks = diagonal_blocks(p)
    lam = err_var * trace_weights(b, blocks) + price / p_d
    weight = p_d ** 2 * p
    if p_d < 1.0:
        weight = weight + p_d * (1.0 - p_d) * scipy.linalg.block_diag(*blocks)
    nmat = bb.T @ weight @ bb + np.kron(np.diag(p_d * lam), np.eye(STATE_DIM))
    pb = p @ bb
    post = p - p_d ** 2 * pb @ np.linalg.solve(nmat, pb.T)
    return 0.5 * (post + post.T), nmat, pb, lam


def riccati_map(p: np.ndarray, a: np.ndarray, b_avg: np.ndarray, b: np.ndarray, err_var: float, price: float,
                p_d: float) -> np.ndarray:
    """One application of ``P -> I + A^T Pi(P) A``; ``b_avg`` (M, 9, 9) the blocks of the averaged input matrix."""
    bb = scipy.linalg.block_diag(*b_avg)
    post, *_ = _operator(p, a, bb, b, err_var, price, p_d)
    return np.eye(a.shape[0]) + a.T @ post @ a


def solve_channel_averaged_riccati(a: np.ndarray, b_avg: np.ndarray, b: np.ndarray, err_var: float, price: float,
                                   p_d: float = 1.0, *, start: np.ndarray | None = None, rtol: float = 1e-11,
                                   max_iter: int = 100_000) -> RiccatiSolution:
    """Solve ``P = I + A^T Pi(P) A`` (module docstring) by value iteration.

    Parameters
    ----------
    a : (9M, 9M) the ring-coupled A.
    b_avg : (M, 9, 9) blocks ``beta B_m`` of the channel-averaged input matrix.
    b : (M, 9, 9) the B_m (for the CSI-error weights ``Tr(B_m^T P_mm B_m)``).
    err_var, price, p_d : CSI error variance, price per watt, delivery probability (0, 1].
    start : initial P (default I); a nearby solution converges in a few iterations.

    Raises :class:`RiccatiDesignError` if the iteration does not converge (no mean-square
    stabilising solution: e.g. an unstable A with CSI error too large).
    """
    n = a.shape[0]
    if b_avg.shape[0] * STATE_DIM != n or b.shape != b_avg.shape:
        raise ValueError(f"shapes {a.shape}, {b_avg.shape}, {b.shape}: expected (9M, 9M), (M, 9, 9), (M, 9, 9)")
    if not 0.0 < p_d <= 1.0:
        raise ValueError(f"delivery probability {p_d} not in (0, 1]")
    bb = scipy.linalg.block_diag(*b_avg)
    p = np.eye(n) if start is None else np.array(start, dtype=float)
    eye = np.eye(n)
    for k in range(1, max_iter + 1):
        post, nmat, pb, lam = _operator(p, a, bb, b, err_var, price, p_d)
        new = eye + a.T @ post @ a
        new = 0.5 * (new + new.T)
        scale = float(np.max(np.abs(new)))
        if not np.isfinite(scale) or scale > 1e15:
            raise RiccatiDesignError(
                f"the channel-averaged Riccati equation diverges at price {price:g} per W (max |P| > 1e15): with an"
                " unstable A, the CSI error or the price leave no mean-square stabilising input")
        done = float(np.max(np.abs(new - p))) <= rtol * scale
        p = new
        if done:
            post, nmat, pb, lam = _operator(p, a, bb, b, err_var, price, p_d)
            closed = eye - p_d ** 2 * pb @ np.linalg.solve(nmat, bb.T)
            return RiccatiSolution(p, post, closed, lam, k, float(price))
    raise RiccatiDesignError(f"the channel-averaged Riccati iteration did not converge in {max_iter} steps")


def riccati_residual(sol: RiccatiSolution, a: np.ndarray, b_avg: np.ndarray, b: np.ndarray, err_var: float,
                     price: float, p_d: float = 1.0) -> float:
    """``max |I + A^T Pi(P) A - P|`` relative to ``max |P|``."""
    return float(np.max(np.abs(riccati_map(sol.p, a, b_avg, b, err_var, price, p_d) - sol.p))
                 / np.max(np.abs(sol.p)))


def affine_term(sol: RiccatiSolution, a: np.ndarray, target_gain: float, check: bool = True) -> np.ndarray:
    """``S = (I - g A^T L)^{-1} A^T Pi (A - g I)`` (9M, 9M): the value's cross term ``2 e^T S r``.

    ``check`` verifies ``g rho(A_cl) < 1`` (one eigenvalue computation) and raises otherwise.
    """
    n = a.shape[0]
    lhs = np.eye(n) - target_gain * a.T @ sol.closed
    rhs = a.T @ sol.post @ (a - target_gain * np.eye(n))
    if check:
        rho = float(np.max(np.abs(np.linalg.eigvals(target_gain * sol.closed.T @ a))))
        if rho >= 1.0:
            raise RiccatiDesignError(
                f"the target grows faster than the closed loop contracts (g rho(A_cl) = {rho:.3g})")
    return np.linalg.solve(lhs, rhs)


@dataclass(frozen=True)
class Plant:
    """What :func:`stationary_power` needs besides the design: A, the blocks, the target and the noises."""

    a: np.ndarray  # (9M, 9M)
    b_avg: np.ndarray  # (M, 9, 9) beta B_m
    b: np.ndarray  # (M, 9, 9) B_m
    r: np.ndarray  # (9M,) the target
    target_gain: float
    err_var: float
    p_d: float
    noise_var: float
    noise_always: bool
    plant_noise_var: float


def stationary_power(sol: RiccatiSolution, s_mat: np.ndarray, plant: Plant) -> tuple[float, float]:
    r"""Steady-state power of the channel-averaged closed loop: (mean input, fluctuations), both in W per slot.

    Mean: :math:`\bar e = (I - (I - \tilde B P) A)^{-1}((I - \tilde B P) D - g\tilde B S) r`,
    :math:`\tilde B = p_d\mathcal B G`, :math:`G = p_d N^{-1}\mathcal B^T`, and
    :math:`\bar u = -G(P(A\bar e + D r) + g S r)`.  Fluctuations: :math:`\Sigma = A_{cl}\Sigma A_{cl}^T + W`
    with :math:`A_{cl} = (I - \tilde B P) A` and W the plant noise, the receiver noise through B_m, the CSI
    error :math:`\sigma_e^2 p_d\|\bar u_m\|^2 B_m B_m^T` and the loss
    :math:`p_d(1 - p_d)\mathcal B_m\bar u_m\bar u_m^T\mathcal B_m^T`; their power is
    :math:`\mathrm{Tr}(K\Sigma K^T)`, :math:`K = G P A`.  (For g != 1 the target moves; this is the power at r.)
    """
    a, p_d, g = plant.a, plant.p_d, plant.target_gain
    n = a.shape[0]
    eye = np.eye(n)
    bb = scipy.linalg.block_diag(*plant.b_avg)
    _, nmat, _, _ = _operator(sol.p, a, bb, plant.b, plant.err_var, sol.price, p_d)
    gmat = p_d * np.linalg.solve(nmat, bb.T)
    bt = p_d * bb @ gmat
    keep = eye - bt @ sol.p
    d = a - g * eye
    e_bar = np.linalg.solve(eye - keep @ a, keep @ d @ plant.r - g * bt @ s_mat @ plant.r)
    u_bar = -gmat @ (sol.p @ (a @ e_bar + d @ plant.r) + g * s_mat @ plant.r)
    m = plant.b.shape[0]
    um = u_bar.reshape(m, STATE_DIM)
    bbt = plant.b @ np.swapaxes(plant.b, 1, 2)
    per = (plant.noise_var * (1.0 if plant.noise_always else p_d)
           + plant.err_var * p_d * np.sum(um * um, axis=1))[:, None, None] * bbt
    if p_d < 1.0:
        v = np.einsum("mij,mj->mi", plant.b_avg, um)
        per = per + p_d * (1.0 - p_d) * v[:, :, None] * v[:, None, :]
    w = plant.plant_noise_var * eye + scipy.linalg.block_diag(*per)
    sigma = stein(keep @ a, w)
    k = gmat @ sol.p @ a
    return float(u_bar @ u_bar), float(np.trace(k @ sigma @ k.T))


def stein(acl: np.ndarray, w: np.ndarray, rtol: float = 1e-12, max_doublings: int = 60) -> np.ndarray:
    """``Sigma = sum_k A^k W (A^T)^k``, the solution of ``Sigma = A Sigma A^T + W`` for a Schur-stable A.

    Smith's doubling: ``Sigma <- Sigma + A^(2^j) Sigma (A^T)^(2^j)``, a few dozen matrix products.
    """
    sigma = np.array(w, dtype=float)
    power = np.array(acl, dtype=float)
    for _ in range(max_doublings):
        step = power @ sigma @ power.T
        sigma = sigma + step
        size = float(np.max(np.abs(sigma)))
        if not math.isfinite(size) or size > 1e200:
            break
        if float(np.max(np.abs(step))) <= rtol * size:
            return 0.5 * (sigma + sigma.T)
        power = power @ power
    raise RiccatiDesignError("the channel-averaged closed loop is not stable (its Stein equation diverges)")


def budget_price(plant: Plant, budget_w: float, floor: float, affine: bool = True, rtol: float = 0.02,
                 max_steps: int = 200) -> tuple[RiccatiSolution, np.ndarray | None]:
    """The design at the smallest price >= ``floor`` whose stationary total power is <= ``budget_w``.

    Bisection on log(price) to a relative width ``rtol`` (the power falls with the price); every solve is
    warm-started from the previous one.  Returns the solution and S (None without the affine term).
    """
    cache: dict[float, tuple] = {}
    last = [None]

    def design(price: float):
        if price not in cache:
            sol = solve_channel_averaged_riccati(plant.a, plant.b_avg, plant.b, plant.err_var, price, plant.p_d,
                                                 start=last[0])
            last[0] = sol.p
            s_mat = affine_term(sol, plant.a, plant.target_gain, check=False) if affine else np.zeros_like(sol.p)
            cache[price] = (sol, s_mat, sum(stationary_power(sol, s_mat, plant)))
        return cache[price]

    def result(price: float):
        sol, s_mat, _ = design(price)
        if affine:
            s_mat = affine_term(sol, plant.a, plant.target_gain)  # with the stability check
        return sol, (s_mat if affine else None)

    if design(floor)[2] <= budget_w:
        return result(floor)
    lo, hi = floor, max(floor, 1.0)
    for _ in range(max_steps):
        try:
            if design(hi)[2] <= budget_w:
                break
        except RiccatiDesignError as exc:
            raise RiccatiDesignError(f"no design price meets the average budget of {budget_w:g} W: {exc}") from None
        lo, hi = hi, hi * 4.0
    else:  # pragma: no cover - the power tends to 0 as the price grows
        raise RiccatiDesignError("no design price meets the average budget")
    if lo <= 0.0:  # shrink towards 0 until the power is above the budget again
        lo = hi / 4.0
        while lo > 1e-12 * hi and design(lo)[2] <= budget_w:
            hi, lo = lo, lo / 4.0
    while hi > lo * (1.0 + rtol) and lo > 0.0:
        mid = math.sqrt(lo * hi)
        if design(mid)[2] <= budget_w:
            hi = mid
        else:
            lo = mid
    return result(hi)
