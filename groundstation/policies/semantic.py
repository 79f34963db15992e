r"""The ``semantic`` policy: the exact per-follower drift-plus-penalty minimiser the paper intends.

Block m of the next error depends on follower m's input only (Bhat_m acts on block m), so the
one-slot drift-plus-penalty objective splits per follower.  With :math:`c_m = [A x - G r]_m`, the
CSI posterior :math:`H = \kappa\hat H + E` (E i.i.d. with variance :math:`\sigma_e^2`, see
:mod:`link.csi`), delivery probability :math:`p_d`, :math:`F_m = \kappa B_m \hat H_m` and a price
per watt, transmitting z costs in expectation

.. math::

    J_m(z) = p_d\left(\|c_m + F_m z\|^2 + \sigma_e^2 \|B_m\|_F^2 \|z\|^2\right)
             + (1 - p_d)\|c_m\|^2 + \text{price}\,\|z\|^2
             + P_{on} + [\text{noise only when received}]\; p_d \sigma_v^2 \|B_m\|_F^2

against :math:`\|c_m\|^2` for silence.  The best z is the ridge solution
:math:`z^* = -(F^T F + \lambda I)^{-1} F^T c` with
:math:`\lambda = \sigma_e^2\|B_m\|_F^2 + \text{price}/p_d`, and :math:`\delta_m = 1` iff the gain
:math:`p_d(\|c\|^2 - \|c + F z^*\|^2 - \lambda\|z^*\|^2) = p_d(\|F z^*\|^2 + \lambda\|z^*\|^2)` exceeds
:math:`P_{on} + [\ldots]\, p_d\sigma_v^2\|B_m\|_F^2` (the difference on the left cancels for large
:math:`\|c\|`; the sum on the right does not: :func:`ridge_gain`).

Power: the price is :math:`\gamma + Q/V`, Q a virtual queue of the long-run average budget (per
follower or one for the total), warm-started at the backlog whose price meets the budget in the first
slot.  The per-slot cap in force (the peak budget, or ``bucket_slots`` slots of the average budget) is
solved exactly per follower (trust region: :math:`z = z(\lambda+\mu)`, the secular equation solved
by Newton's method on :math:`1/\|z\|`); a total cap uses one multiplier for all followers found by
bisection (exact for the continuous problem; with the binary delta it is feasible and optimal up to
the duality gap).  Details and tests: ``docs/policies.md``.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from swarm_scenario.batched import bmtv, bmv, ridge_solve, rowdot, run_rows

from .base import Budget, Decision, Observation, PolicyContext, predicted_error

#: Eigenvalues of F F^T below this (relative to the largest) count as zero.
_EIG_RTOL = 1e-13
_EPS = np.finfo(float).eps
#: Closed forms in the eigenbasis are trusted where their error bound ``eps s_max / (s_min + nu)`` is below this;
#: elsewhere :meth:`EigenRidge.nu_for_cap` polishes ``nu`` with the accurate solve.
_CLOSED_FORM_TOL = 1e-13


def ridge_gain(fu: np.ndarray, power: np.ndarray, lam: np.ndarray, nu: np.ndarray) -> np.ndarray:
    r"""What transmitting saves, :math:`\|c\|^2 - \|c + F u\|^2 - \lambda\|u\|^2`, at the ridge solution u of price nu.

    Written as it is, the difference cancels: once :math:`\|c\|^2` is above about 1e35 it evaluates to
    exactly :math:`-\lambda\|u\|^2` although the gain is many orders of magnitude above that.  Expanded,
    :math:`\|c\|^2` drops out exactly: :math:`-(2 c^T F u + \|F u\|^2 + \lambda\|u\|^2)`, and at the
    solution of price :math:`\nu \ge \lambda` (:math:`F^T(c + F u) + \nu u = 0`, so
    :math:`c^T F u = -\|F u\|^2 - \nu\|u\|^2`) it is the sum of two non-negative terms,

    .. math::  \|F u\|^2 + (2\nu - \lambda)\|u\|^2

    accurate to the accuracy of u.  ``fu`` = F u (K, 9), ``power`` = ||u||^2, ``lam`` and ``nu`` (K,).
    """
    return rowdot(fu, fu) + (2.0 * nu - lam) * power


class EigenRidge:
    """Ridge solutions for any extra price, in the eigenbasis of ``F F^T`` (one ``eigh`` per row).

    For ``nu`` (K,): ``u(nu) = -F^T (F F^T + nu I)^+ c``.  The closed forms of ``||u||^2`` and
    ``||c + F u||^2`` (sums of non-negative terms: no cancellation) serve the searches for a price;
    :meth:`u` itself is the accurate solve.  The eigenvalues of the Gram matrix have absolute errors of
    about ``eps s_max``, so the closed forms lose accuracy where ``nu`` and ``s_min`` are both far below
    ``s_max``: :meth:`nu_for_cap` polishes its root there with the accurate solve.
    """

    def __init__(self, f: np.ndarray, c: np.ndarray):
        self.f, self.c = f, c
        s, q = np.linalg.eigh(f @ np.swapaxes(f, 1, 2))
        self.s_max = np.max(s, axis=1)
        kept = s > _EIG_RTOL * self.s_max[:, None]
        #: Rows with an eigenvalue set to zero (rank-deficient F, or cond(F) above about 3e6): the closed forms
        #: leave out those directions, which can hold most of ||u||^2 at a small price where F is not singular.
        self.cut = np.any(~kept, axis=1)
        s = np.where(kept, s, 0.0)
        self.s, self.q = s, q
        self.s_min = np.min(np.where(s > 0, s, np.inf), axis=1)
        self.chat = bmtv(q, c)  # Q^T c
        self.chat2 = self.chat ** 2

    def _ratio(self, nu: np.ndarray) -> np.ndarray:
        """``1 / (s_i + nu)`` for the kept eigenvalues, 0 for the others (no division by them: no warning)."""
        return np.divide(1.0, self.s + nu[:, None], out=np.zeros_like(self.s), where=self.s > 0)

    def power(self, nu: np.ndarray) -> np.ndarray:
        return self._power_at(self._ratio(nu))

    def _power_at(self, w: np.ndarray) -> np.ndarray:
        """The closed-form power from ``w`` = :meth:`_ratio` at the price."""
        return np.sum(self.s * self.chat2 * w * w, axis=1)

    def _closed_form_error(self, nu: np.ndarray) -> np.ndarray:
        """The closed forms' relative error bound at price nu: ``eps s_max / (s_min + nu)`` (class docstring)."""
        return _EPS * self.s_max / (self.s_min + nu)

    def _closed_u(self, nu: np.ndarray, k=slice(None)) -> np.ndarray:
        """``-F^T Q diag(1 / (s + nu)) Q^T c`` for rows ``k``."""
        return -bmtv(self.f[k], bmv(self.q[k], self._ratio(nu)[k] * self.chat[k]))

    def residual(self, nu: np.ndarray) -> np.ndarray:
        w = self._ratio(nu)
        keep = np.where(self.s > 0, nu[:, None] * w, 1.0)
        return np.sum(keep * keep * self.chat2, axis=1)

    def lagrangian_gain(self, nu: np.ndarray) -> np.ndarray:
        """``||c||^2 - ||c + F u(nu)||^2 - nu ||u(nu)||^2 = sum_i s_i chat_i^2 / (s_i + nu)`` (no cancellation)."""
        return np.sum(self.s * self.chat2 * self._ratio(nu), axis=1)

    def u(self, nu: np.ndarray) -> np.ndarray:
        """``u(nu)``: the closed form ``-F^T Q diag(1 / (s + nu)) Q^T c`` where it is accurate (no direction cut,
        error bound ``eps s_max / (s_min + nu)`` below :data:`_CLOSED_FORM_TOL`, tighter than the direct solve's
        ``kappa eps``), the accurate solve (:func:`ridge_solve`) in the other rows."""
        trusted = ~self.cut & (self._closed_form_error(nu) <= _CLOSED_FORM_TOL)
        if trusted.all():
            return self._closed_u(nu)
        out = np.empty((len(nu), self.f.shape[2]))
        i, j = np.nonzero(~trusted)[0], np.nonzero(trusted)[0]
        out[i] = ridge_solve(self.f[i], self.c[i], nu[i])
        if j.size:
            out[j] = self._closed_u(nu, j)
        return out

    def nu_for_cap(self, nu0: np.ndarray, cap: np.ndarray, max_iter: int = 100,
                   over: np.ndarray | None = None) -> np.ndarray:
        """Smallest ``nu >= nu0`` with ``||u(nu)||^2 <= cap`` (Newton on ``1/||u||``, monotone from below).

        ``over`` (K,) bool: the rows whose accurate power at ``nu0`` is above the cap, where the caller has it
        (otherwise it is computed for the rows where the closed form can miss it, :attr:`cut`).  Where the
        closed form leaves out directions, the price is checked, and where needed found, on the accurate power
        (:meth:`_bracket`), so that the returned price meets the cap."""
        nu0 = np.asarray(nu0, dtype=float)
        nu = nu0.copy()
        cap = np.broadcast_to(cap, nu.shape)
        active = self.power(nu) > cap
        if over is None:
            over = active.copy()
            i = np.nonzero(self.cut & ~active & (cap > 0))[0]
            if i.size:
                u = ridge_solve(self.f[i], self.c[i], nu0[i])
                over[i] = rowdot(u, u) > cap[i]
        blind = over & ~active & (cap > 0) & self.cut  # above the cap, which the closed form does not see
        bound = active.copy()
        target = 1.0 / np.sqrt(np.where(cap > 0, cap, 1.0))
        for _ in range(max_iter):
            if not np.any(active):
                break
            w = self._ratio(nu)
            step = np.where(active, self._newton_step(w, self._power_at(w), target), 0.0)
            nu = nu + step
            active = active & (np.abs(step) > 1e-15 * np.maximum(nu, 1e-300))
        loose = bound & (cap > 0) & (self._closed_form_error(nu) > _CLOSED_FORM_TOL)
        for _ in range(3):  # where the closed form is not accurate enough: Newton on the accurate power
            if not np.any(loose):
                break
            i = np.nonzero(loose)[0]
            u = ridge_solve(self.f[i], self.c[i], nu[i])
            step = self._newton_step(self._ratio(nu)[i], rowdot(u, u), target, i)
            nu[i] = np.maximum(nu[i] + step, nu0[i])
            loose[i] = np.abs(step) > 1e-14 * nu[i]
        above, below = blind.copy(), np.zeros_like(blind)  # (a blind row is above the cap at nu = nu0)
        check = np.nonzero(bound & self.cut & (cap > 0))[0]
        if check.size:  # the closed form's derivative misses the cut directions too: is the cap met, tightly?
            u = ridge_solve(self.f[check], self.c[check], nu[check])
            p = rowdot(u, u)
            off = np.abs(p / cap[check] - 1.0) > 1e-12
            above[check], below[check] = off & (p > cap[check]), off & (p <= cap[check])
        j = np.nonzero(above | below)[0]
        if j.size:  # above the cap: the root is beyond this price; below it: between nu0 (above the cap) and here
            nu[j] = self._bracket(j, np.where(above[j], nu[j], nu0[j]), cap[j], np.where(above[j], np.nan, nu[j]))
        zero_cap = cap <= 0
        return np.where(zero_cap, np.inf, nu)

    def _bracket(self, i: np.ndarray, lo: np.ndarray, cap: np.ndarray, hi: np.ndarray, max_iter: int = 200
                 ) -> np.ndarray:
        """Rows ``i``, whose accurate power at ``lo`` is above ``cap``: the smallest price with accurate power
        at most ``cap``, to 1e-13 relative, by bisection (geometric once ``lo > 0``) on the accurate solve.
        ``hi``: a price known to meet the cap, or NaN (then found by steps of x16).

        Returns the upper end of the bracket, whose accurate power is at most the cap."""
        def power(nu):
            u = ridge_solve(self.f[i], self.c[i], nu)
            return rowdot(u, u)

        lo = lo.astype(float).copy()
        hi = np.where(np.isnan(hi), np.maximum(lo, _EPS * self.s_max[i]) * 16.0, hi)
        for _ in range(400):  # (the power falls like 1/nu^2 above s_max: a cap > 0 is reached)
            up = power(hi) > cap
            if not np.any(up):
                break
            lo = np.where(up, hi, lo)
            hi = np.where(up, hi * 16.0, hi)
        for _ in range(max_iter):
            open_ = hi - lo > 1e-13 * hi
            if not np.any(open_):
                break
            mid = np.where(lo > 0, np.sqrt(lo * hi), hi / 16.0)
            mid = np.where((mid > lo) & (mid < hi), mid, 0.5 * (lo + hi))
            above = power(mid) > cap
            lo = np.where(open_ & above, mid, lo)
            hi = np.where(open_ & ~above, mid, hi)
        return hi

    def _newton_step(self, w, p, target, i=slice(None)):
        """Newton's step on ``phi(nu) = 1/||u(nu)|| - 1/sqrt(cap)`` at power p (derivative from the closed form);
        ``w`` = :meth:`_ratio` at nu of rows ``i``."""
        dp = np.sum(self.s[i] * self.chat2[i] * w * w * w, axis=1)  # = -(1/2) d p / d nu
        norm = np.sqrt(p)
        return -(1.0 / norm - target[i]) / (dp / (norm ** 3))


class SemanticPolicy:
    """Per-follower drift-plus-penalty with power budget and CSI-error awareness (module docstring)."""

    name = "semantic"

    def __init__(self, ctx: PolicyContext):
        self.ctx = ctx
        cfg = ctx.leader
        self.budget = Budget.from_config(cfg.power)
        self.queue_v = cfg.power.queue_v
        #: Stacked runs (``ctx.model.runs``, :mod:`groundstation.lab.batch`): the rows are R runs of M followers each
        #: and a total budget has one queue per run.
        self.runs = ctx.model.runs
        self.queue = np.zeros(ctx.followers if self.budget.scope == "per_follower" else self.runs)
        self._warm_pending = self.budget.average_w is not None and cfg.power.queue_warm_start
        caps = [c for c in (self.budget.peak_w,
                            None if self.budget.average_w is None else self.budget.average_w * cfg.power.bucket_slots)
                if c is not None]
        #: The per-slot cap in force: the peak budget, or the burst allowance of the average budget.
        self.peak_cap = min(caps) if caps else None
        #: Per run (R,): the average budget and the cap in force, or None (stacked runs may differ in them).
        self.avg = None if self.budget.average_w is None else np.full(self.runs, self.budget.average_w)
        self.cap = None if self.peak_cap is None else np.full(self.runs, self.peak_cap)
        account = cfg.semantic.csi_error == "account"
        self.kappa = ctx.csi.kappa if account else 1.0
        self.err_var = ctx.csi.error_var if account else 0.0
        self.p_d = ctx.mean_delivery if cfg.semantic.loss_aware else 1.0
        self.b_frob2 = np.einsum("mij,mij->m", ctx.model.b, ctx.model.b)
        #: ``trigger = 'always'``: every follower is served every slot (the always-transmit reference).
        self.always = cfg.semantic.trigger == "always"
        self.set_error_weight(self.b_frob2)

    def set_error_weight(self, weight: np.ndarray) -> None:
        """What one unit of variance in every received entry costs, per follower (M,).

        Here ``||B_m||_F^2`` (the weight of ``||e||^2`` is I); :mod:`.riccati` passes ``Tr(B_m^T P_mm B_m)``.
        It scales the CSI-error term of the price and the receiver noise a reception brings.
        """
        self.err_weight = weight
        ctx = self.ctx
        self.tx_cost = ctx.leader.p_on + (self.p_d * ctx.noise_var * weight if ctx.noise_only_when_received else 0.0)

    def problem(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        """This slot's per-follower problem ``min ||c + F z||^2``: F (M, 9, N_t) and c (M, 9)."""
        return self.kappa * (self.ctx.model.b @ obs.hhat), predicted_error(self.ctx.model, obs)

    def price(self) -> np.ndarray:
        """Current price per watt per follower: gamma + Q / V."""
        q = self.queue if self.budget.average_w is not None else np.zeros_like(self.queue)
        return np.repeat(self.ctx.leader.gamma + q / self.queue_v, self.ctx.followers // len(q))

    def ridge_price(self) -> np.ndarray:
        """lambda per follower: the reception noise's weight plus the price per watt over p_d."""
        return self.err_var * self.err_weight + self.price() / self.p_d

    def decide(self, obs: Observation) -> Decision:
        f, c = self.problem(obs)
        if self._warm_pending:
            self._warm_pending = False
            self.queue = self.queue_v * self._budget_price(f, c, self.ridge_price())
        lam = self.ridge_price()  # (the price of the queue after the warm start)
        u = ridge_solve(f, c, lam)
        power = rowdot(u, u)
        nu = lam  # the price at which u is the ridge solution
        cap = self.cap
        if cap is not None and self.budget.scope == "per_follower":
            cap_rows = self._by_row(cap)
            over = power > cap_rows
            if np.any(over):
                er = EigenRidge(f[over], c[over])
                k = int(over.sum())
                nu_over = er.nu_for_cap(lam[over], cap_rows[over], over=np.ones(k, bool))  # (all of them are)
                finite = np.isfinite(nu_over)
                u[over] = np.where(finite[:, None], er.u(np.where(finite, nu_over, lam[over])), 0.0)
                nu = lam.copy()
                nu[over] = np.where(finite, nu_over, lam[over])
                power = rowdot(u, u)
        gain = self.p_d * ridge_gain(bmv(f, u), power, lam, nu)
        delta = self._serve(gain)
        if cap is not None and self.budget.scope == "total":
            served = self._per_run(np.where(delta, power, 0.0))
            for k in np.nonzero(served > cap)[0]:
                rows = self._rows(k)
                delta[rows], u[rows], _ = self._total_cap(f[rows], c[rows], lam[rows], float(cap[k]), rows)
        u = np.where(delta[:, None], u, 0.0)
        self._charge(rowdot(u, u))
        return Decision(delta, u)

    def _serve(self, gain: np.ndarray, rows=slice(None)) -> np.ndarray:
        """delta of the followers ``rows``: the gain beats the activation cost (or every follower, with
        ``trigger = 'always'``)."""
        if self.always:
            return np.ones(gain.shape, dtype=bool)
        return gain > (self.tx_cost[rows] if np.ndim(self.tx_cost) else self.tx_cost)

    def _budget_price(self, f, c, lam) -> np.ndarray:
        """Extra price per watt at which this slot alone would spend the average budget (warm start)."""
        avg = self.avg
        if self.budget.scope == "total":
            return np.array([self._total_cap(f[rows], c[rows], lam[rows], float(avg[k]), rows)[2]
                             for k, rows in enumerate(map(self._rows, range(self.runs)))])
        er = EigenRidge(f, c)
        nu = er.nu_for_cap(lam, self._by_row(avg))
        return np.where(np.isfinite(nu), (nu - lam) * self.p_d, 0.0)

    def _total_cap(self, f, c, lam, cap, rows=slice(None)):
        """One extra price mu for all followers (of one run: ``rows``): the smallest with total power <= cap
        (bisection).

        Returns (delta, u, mu)."""
        er = EigenRidge(f, c)

        def evaluate(mu: float):
            nu = lam + mu / self.p_d
            p = er.power(nu)
            gain = self.p_d * er.lagrangian_gain(nu)  # the gain at the price with the multiplier (no cancellation)
            d = self._serve(gain, rows)
            return d, float(np.sum(np.where(d, p, 0.0))), nu

        def accurate(mu: float):  # the same on the accurate solve: where the closed forms left directions out
            nu = lam + mu / self.p_d
            u = er.u(nu)
            p = rowdot(u, u)
            d = self._serve(self.p_d * ridge_gain(bmv(f, u), p, nu, nu), rows)  # (the gain at the price with mu)
            return d, float(np.sum(np.where(d, p, 0.0))), u

        _, hi = self._bisect(evaluate, cap, 0.0)
        d, _, nu = evaluate(hi)
        u = er.u(nu)
        if np.any(er.cut) and np.sum(np.where(d, rowdot(u, u), 0.0)) > cap * (1.0 + 1e-12):
            _, hi = self._bisect(accurate, cap, hi)  # (the closed forms' price is a lower bound here)
            d, _, u = accurate(hi)
        return d, u, hi

    @staticmethod
    def _bisect(evaluate, cap: float, lo: float) -> tuple[float, float]:
        """The smallest multiplier above ``lo`` whose served power (``evaluate(mu)[1]``) is at most ``cap``, by
        bracketing (x4) and bisection: returns the bracket (lo, hi), or (lo, lo) if ``lo`` meets the cap."""
        if evaluate(lo)[1] <= cap:
            return lo, lo
        hi = max(2.0 * lo, 1.0)
        while evaluate(hi)[1] > cap:
            lo, hi = hi, hi * 4.0
            if hi > 1e300:  # pragma: no cover - cap > 0 is always reachable
                break
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if mid <= lo or mid >= hi:
                break
            if evaluate(mid)[1] > cap:
                lo = mid
            else:
                hi = mid
        return lo, hi

    def _charge(self, power: np.ndarray) -> None:
        avg = self.avg
        if avg is None:
            return
        if self.budget.scope == "per_follower":
            power, avg = power, self._by_row(avg)
        else:
            power = self._per_run(power)
        self.queue = np.maximum(self.queue + power - avg, 0.0)

    # -- stacked runs -----------------------------------------------------------------------------
    @classmethod
    def stacked(cls, policies: list["SemanticPolicy"], model) -> "SemanticPolicy":
        """One policy for the stacked rows of several runs' policies, before their first slot (its design is
        per row: the same arrays).  Not for subclasses, whose designs are not."""
        if cls is not SemanticPolicy:
            raise TypeError(f"{cls.__name__} has no stacked form")
        out = cls(dataclasses.replace(policies[0].ctx, model=model))
        out.avg = None if out.avg is None else np.concatenate([p.avg for p in policies])
        out.cap = None if out.cap is None else np.concatenate([p.cap for p in policies])
        return out

    def _rows(self, k: int) -> slice:
        """The rows of run k of the stack."""
        m = self.ctx.followers // self.runs
        return slice(k * m, (k + 1) * m)

    def _by_row(self, v: np.ndarray) -> np.ndarray:
        """A per-run quantity (R,) on each run's rows (R M,)."""
        return np.repeat(v, self.ctx.followers // self.runs)

    def _per_run(self, v: np.ndarray) -> np.ndarray:
        """Each run's sum of a per-row quantity (R,)."""
        return v.reshape(self.runs, -1).sum(axis=1)

    def keep(self, runs: np.ndarray, model) -> None:
        """Go on with the runs ``runs`` of the stack only; ``model``: their stacked model."""
        m = self.ctx.followers // self.runs
        rows = run_rows(runs, m)
        self.queue = self.queue[rows if self.budget.scope == "per_follower" else runs]
        self.avg = None if self.avg is None else self.avg[runs]
        self.cap = None if self.cap is None else self.cap[runs]
        self.ctx = dataclasses.replace(self.ctx, model=model)
        self.runs = model.runs
        self.b_frob2 = self.b_frob2[rows]
        self.err_weight = self.err_weight[rows]
        self.tx_cost = self.tx_cost[rows] if np.ndim(self.tx_cost) else self.tx_cost

    def run_queue(self, k: int) -> np.ndarray:
        """Run k's virtual queue(s)."""
        return self.queue[self._rows(k)] if self.budget.scope == "per_follower" else self.queue[k:k + 1]
