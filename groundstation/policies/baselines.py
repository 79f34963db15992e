r"""The paper's baselines 1-3, designed offline on a static channel H_s and blind to the real CSI.

All three compute u_m from the global error e = x - r, are designed for the nominal input matrix
:math:`B_s = \mathrm{blockdiag}(B_m H_s)` (9M x M N_t; ``static_channel`` picks
:math:`H_s = I_{9\times N_t}` or the all-ones matrix), and are held to the power budget by
:class:`~groundstation.policies.power.PowerLimiter`.

**PID gains (baselines 1, 2) by pole placement.**  Printed:
:math:`u_m = K_{m,p} e(t) + K_{m,i}\sum_{i\le t} e(i) + K_{m,d}(e(t) - e(t-1))` (the printed
``x(t-1) + r(t-1)`` read as e(t-1)).  We take

.. math::

    K_{m,p} = [B_s^+]_m (k_p I - A),\quad K_{m,i} = k_i [B_s^+]_m,\quad K_{m,d} = k_d [B_s^+]_m

With full-row-rank :math:`B_s` (N_t >= 9 and H_s of rank 9) the nominal loop becomes, per error
coordinate, :math:`e_{t+1} = k_p e_t + k_i S_t + k_d(e_t - e_{t-1})`, whose state
:math:`(e_t, S_{t-1}, e_{t-1})` has characteristic polynomial
:math:`z^3 - (1 + a) z^2 + (a - k_i + k_d) z - k_d`, :math:`a = k_p + k_i + k_d`.  Matching
:math:`(z - p_1)(z - p_2)(z - p_3)` places the poles exactly:
:math:`k_d = p_1p_2p_3`, :math:`k_p = s_2 - 2 s_3`, :math:`k_i = s_1 - 1 + s_3 - s_2` with
:math:`s_1, s_2, s_3` the elementary symmetric polynomials of the poles.  Otherwise the
placement is the least-squares one (not exact).

**Baseline 1**: transmit to every follower when t mod T = 0 (T = ceil(M/2) by default).
**Baseline 2**: follower m transmits iff :math:`\|e(t) - e^l_m\|^2 \le \sigma_m \|e(t)\|^2`
(printed; ``trigger_rule = 'conventional'`` uses >), :math:`e^l_m` the error at m's last
transmission (the first slot always transmits), sigma_m = m by default.
**Baseline 3**: :math:`u = -K_g e` with :math:`K_g = (R + B_s^T P B_s)^{-1} B_s^T P A` and P the
stabilising solution of the discrete algebraic Riccati equation of (A, B_s, Q = q I, R = r I):
the team-optimal (cooperative game) gain over all followers' inputs; baseline 2's trigger.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from swarm_scenario.batched import bmv, rowdot, run_rows
import scipy.linalg

from swarm_scenario.schema import N_R

from .base import Decision, Observation, PolicyContext, error, stacked_copy


class BaselineDesignError(ValueError):
    """A baseline cannot be designed for this scenario (e.g. no stabilising Riccati solution)."""


def static_channel(kind: str, n_t: int) -> np.ndarray:
    """H_s (9 x N_t): the rectangular identity or the all-ones matrix."""
    return np.eye(N_R, n_t) if kind == "identity" else np.ones((N_R, n_t))


def pid_coefficients(poles: tuple[float, float, float]) -> tuple[float, float, float]:
    """(k_p, k_i, k_d) placing the nominal per-coordinate PID loop's poles (module docstring)."""
    p1, p2, p3 = poles
    s1, s2, s3 = p1 + p2 + p3, p1 * p2 + p1 * p3 + p2 * p3, p1 * p2 * p3
    kd = s3
    kp = s2 - 2.0 * s3
    ki = s1 - 1.0 + s3 - s2
    return kp, ki, kd


def sigmas(ctx: PolicyContext) -> np.ndarray:
    """Trigger constants sigma_m (M,): the scenario's, or m = 1..M as printed."""
    s = ctx.leader.baselines.sigma
    m = ctx.followers
    if s is None:
        return np.arange(1, m + 1, dtype=float)
    return np.full(m, float(s)) if np.isscalar(s) else np.asarray(s, dtype=float)


#: Stacked triggers go one run at a time where a run's (M, 9M) array of last errors has more entries than this
#: (M above 21): the stacked (R, M, 9M) arrays then outgrow the cache, and a call per run costs little beside them.
LOOP_ABOVE = 4096


class _StateTrigger:
    """Baselines 2-3: per-follower trigger on the change of the global error since its last transmission.

    ``runs``: the rows are that many runs of M followers each (:meth:`stacked`), each run's trigger on its own
    global error."""

    def __init__(self, ctx: PolicyContext):
        self.sigma = sigmas(ctx)
        self.printed = ctx.leader.baselines.trigger_rule == "printed"
        self.last: np.ndarray | None = None  # (M, 9M) error at each follower's last transmission (R, M, 9M stacked)
        self.runs: int | None = None  # stacked: how many runs

    def __call__(self, e: np.ndarray) -> np.ndarray:
        if self.runs is not None:
            return self._stacked(e)
        flat = e.reshape(-1)
        m = self.sigma.shape[0]
        if self.last is None:
            self.last = np.tile(flat, (m, 1))
            return np.ones(m, dtype=bool)
        return self._step(self.last, flat)

    def _step(self, last: np.ndarray, flat: np.ndarray) -> np.ndarray:
        """One run's trigger on its global error ``flat`` (9M,); ``last`` (M, 9M) is updated in place."""
        diff = last - flat
        change = rowdot(diff, diff)
        level = self.sigma * float(flat @ flat)
        delta = change <= level if self.printed else change > level
        last[delta] = flat
        return delta

    def _stacked(self, e: np.ndarray) -> np.ndarray:
        """The same for stacked runs: ``e`` (R M, 9) -> delta (R M,)."""
        runs, m = self.runs, self.sigma.shape[0]
        flat = e.reshape(runs, -1)
        if self.last is None:
            self.last = np.repeat(flat[:, None, :], m, axis=1)
            return np.ones(runs * m, dtype=bool)
        if self.last[0].size > LOOP_ABOVE:  # one run at a time: its (M, 9M) array stays in the cache
            return np.concatenate([self._step(self.last[k], flat[k]) for k in range(runs)])
        diff = self.last - flat[:, None, :]
        change = np.sum(diff * diff, axis=-1)
        level = self.sigma * (flat[:, None, :] @ flat[:, :, None])[:, 0]  # (a stacked dot: each run's flat @ flat)
        delta = change <= level if self.printed else change > level
        self.last[delta] = np.broadcast_to(flat[:, None, :], self.last.shape)[delta]
        return delta.reshape(-1)

    @classmethod
    def stacked(cls, triggers: list["_StateTrigger"]) -> "_StateTrigger":
        out = cls.__new__(cls)
        out.sigma, out.printed, out.runs = triggers[0].sigma, triggers[0].printed, len(triggers)
        out.last = None if triggers[0].last is None else np.stack([t.last for t in triggers])
        return out

    def keep(self, runs: np.ndarray) -> None:
        if self.last is not None:
            self.last = self.last[runs]
        self.runs = len(runs)


class PidPolicy:
    """Baselines 1 (periodic) and 2 (state-triggered): PID gains by pole placement on H_s."""

    def __init__(self, ctx: PolicyContext, triggered: bool):
        self.ctx = ctx
        self.name = "triggered_pid" if triggered else "periodic_pid"
        cfg = ctx.leader.baselines
        hs = static_channel(cfg.static_channel, ctx.n_t)
        self.bs_pinv = np.linalg.pinv(ctx.model.b @ hs)  # (M, N_t, 9)
        self.kp, self.ki, self.kd = pid_coefficients(cfg.poles)
        self.period = cfg.period if cfg.period is not None else math.ceil(ctx.followers / 2)
        self.trigger = _StateTrigger(ctx) if triggered else None
        self.integral: np.ndarray | None = None
        self.e_prev: np.ndarray | None = None

    @classmethod
    def stacked(cls, policies: list["PidPolicy"], model) -> "PidPolicy":
        """One policy for the stacked rows of several runs' policies (before their first slot; ``model``: their
        stacked model); each run keeps its own gains."""
        first = policies[0]
        out = stacked_copy(policies, model)
        out.bs_pinv = np.concatenate([p.bs_pinv for p in policies])
        out.trigger = None if first.trigger is None else _StateTrigger.stacked([p.trigger for p in policies])
        return out

    def keep(self, runs: np.ndarray, model) -> None:
        m = self.bs_pinv.shape[0] // self.ctx.model.runs
        rows = run_rows(runs, m)
        self.ctx = dataclasses.replace(self.ctx, model=model)
        self.bs_pinv = self.bs_pinv[rows]
        if self.integral is not None:
            self.integral, self.e_prev = self.integral[rows], self.e_prev[rows]
        if self.trigger is not None:
            self.trigger.keep(runs)

    def decide(self, obs: Observation) -> Decision:
        e = error(obs)
        if self.integral is None:
            self.integral = np.zeros_like(e)
            self.e_prev = e.copy()
        self.integral = self.integral + e
        v = self.kp * e - self.ctx.model.a_times(e) + self.ki * self.integral + self.kd * (e - self.e_prev)
        self.e_prev = e
        u = bmv(self.bs_pinv, v)
        if self.trigger is None:
            delta = np.full(len(e), obs.slot % self.period == 0)
        else:
            delta = self.trigger(e)
        return Decision(delta, np.where(delta[:, None], u, 0.0))


def lqr_gain(a: np.ndarray, b: np.ndarray, q: float, r: float) -> np.ndarray:
    """``K = (R + B^T P B)^{-1} B^T P A`` from the stabilising DARE solution; raises if none exists."""
    n, k = b.shape
    try:
        p = scipy.linalg.solve_discrete_are(a, b, q * np.eye(n), r * np.eye(k))
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise BaselineDesignError(f"baseline 3: the Riccati equation has no stabilising solution ({exc})") from None
    return np.linalg.solve(r * np.eye(k) + b.T @ p @ b, b.T @ p @ a)


class LqrPolicy:
    """Baseline 3: state-triggered transmission of the static-channel LQR (GARE) input."""

    name = "triggered_lqr"

    def __init__(self, ctx: PolicyContext):
        self.ctx = ctx
        cfg = ctx.leader.baselines
        m, n_t = ctx.followers, ctx.n_t
        hs = static_channel(cfg.static_channel, n_t)
        bs = scipy.linalg.block_diag(*[ctx.model.b[i] @ hs for i in range(m)])  # (9M, M N_t)
        a = ctx.model.dense_a()
        self.gain = lqr_gain(a, bs, cfg.lqr_q, cfg.lqr_r)  # (M N_t, 9M)
        self.ff = None
        if cfg.feedforward:
            self.ff = -np.linalg.pinv(bs) @ (a - np.kron(np.eye(m), ctx.model.g_matrix()))
        self.trigger = _StateTrigger(ctx)

    @classmethod
    def stacked(cls, policies: list["LqrPolicy"], model) -> "LqrPolicy":
        """One policy for the stacked rows of several runs' policies (before their first slot; ``model``: their
        stacked model); each run keeps its own gain, applied by a stacked matrix-vector product."""
        first = policies[0]
        out = stacked_copy(policies, model)
        out.gain = np.stack([p.gain for p in policies])
        out.ff = None if first.ff is None else np.stack([p.ff for p in policies])
        out.trigger = _StateTrigger.stacked([p.trigger for p in policies])
        return out

    def keep(self, runs: np.ndarray, model) -> None:
        self.ctx = dataclasses.replace(self.ctx, model=model)
        self.gain = self.gain[runs]
        if self.ff is not None:
            self.ff = self.ff[runs]
        self.trigger.keep(runs)

    def decide(self, obs: Observation) -> Decision:
        e = error(obs)
        if self.gain.ndim == 3:  # stacked runs: (R, M N_t, 9M) gains, a stacked product per run
            runs = len(self.gain)
            u = -(self.gain @ e.reshape(runs, -1, 1))
            if self.ff is not None:
                u = u + self.ff @ obs.r.reshape(runs, -1, 1)
            u = u.reshape(-1, self.ctx.n_t)
        else:
            u = -self.gain @ e.reshape(-1)
            if self.ff is not None:
                u = u + self.ff @ obs.r.reshape(-1)
            u = u.reshape(self.ctx.followers, self.ctx.n_t)
        delta = self.trigger(e)
        return Decision(delta, np.where(delta[:, None], u, 0.0))
