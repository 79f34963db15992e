r"""``semantic`` for followers that hold their last setpoint (PX4, the quadrotor model): our extension.

PX4 keeps flying to the last setpoint it received until a new one comes, so silence is not "zero
input" as in the paper's eq. (2): it is "the held setpoint again".  And a setpoint, once sent, acts
for every slot it is held, not for one.  Both change what a transmission is worth:

- **Silence.** Every follower keeps its held (received) setpoint ``h_m``.  The free response over the
  next H slots is ``X_k = A X_{k-1} + B h``, ``X_0 = x`` (the whole swarm, with its coupling), and its
  error ``f_k = X_k - G^k r``; stacked over k = 1..H, ``f`` (9H).
- **A new setpoint** ``u`` (radiated; the wire carries ``Hhat u``, the vehicle receives
  ``H u + v = kappa Hhat u + E u + v``) changes follower m's own error by ``M (s_rx - h_m)`` with
  ``M`` the stacked ``M_k = sum_{j<k} A_mm^j B_m`` (9H x 9; the effect on the neighbours through the
  coupling blocks is left out).

With ``c = f_m - M h_m``, ``F = kappa M Hhat``, ``mu = ||M||_F^2``, delivery probability ``p_d``, the
target's next state as the reference setpoint ``s_ref = [G r]_m`` and its weight ``rho``
(``leader.semantic.reference_weight``), the expected cost of transmitting u is

.. math::

    J(u) = p_d\left(\|c + F u\|^2 + \sigma_e^2\mu\|u\|^2 + \rho\|\kappa\hat H u - s_{ref}\|^2\right)
           + (1 - p_d)\,J_0 + \text{price}\,\|u\|^2 + P_{on} + p_d\sigma_v^2\mu

against :math:`J_0 = \|f_m\|^2 + \rho\|h_m - s_{ref}\|^2` for silence.  The best u is one ridge solve
of the stacked system ``[F; sqrt(rho) kappa Hhat] u ~ -[c; -sqrt(rho) s_ref]`` with
``lambda = sigma_e^2 mu + price / p_d``; ``delta_m = 1`` iff :math:`J_0 - J(u^*) > 0`.  The horizon H
is how long a setpoint is expected to be held (``leader.semantic.hold_horizon``, default 2 s): a
keep-alive sends the held setpoint again, so it does not end the hold.  Too short a horizon is unsafe:
a setpoint that is good for the next 0.5 s can be bad for the second after, and the closed loop can
diverge (docs/policies.md has the measured table).

Why the reference term: the hover linearisation holds for setpoints near the vehicle; without it the
least-squares setpoint of a short horizon can lie tens of metres away (weakly controllable
directions), which PX4 would clip.  ``rho`` pulls the setpoint toward the target's next state, the
setpoint a plain tracking controller would send.

Power: the price is ``gamma + Q/V`` with the virtual queue of an average budget (as ``semantic``);
peak caps are not supported here (the validator says so).  The held setpoint the policy assumes is
what it last sent, as received without error (``kappa Hhat u``): the leader cannot see a loss.
"""
from __future__ import annotations

import numpy as np

from swarm_scenario.batched import bmv, rowdot
from swarm_scenario.schema import dbw_to_w

from .base import Decision, Observation, PolicyContext
from .semantic import ridge_solve


def initial_hold(x0: np.ndarray) -> np.ndarray:
    """What a follower holds when the run starts: a hover where it is (its position, zero elsewhere)."""
    h = np.zeros_like(x0, dtype=float)
    h[:, :3] = x0[:, :3]
    return h


def horizon_slots(ctx: PolicyContext) -> int:
    """H: ``leader.semantic.hold_horizon``, default 2 s of slots (about a PX4 position loop's settling time)."""
    if ctx.leader.semantic.hold_horizon is not None:
        return ctx.leader.semantic.hold_horizon
    return int(min(1000, max(1, np.ceil(2.0 / ctx.slot_s - 1e-9)))) if ctx.slot_s > 0 else 40


def max_silence(leader, hold: bool) -> float:
    """``leader.flight.max_silence_s``, default 0.5 s for followers that hold (PX4: COM_OF_LOSS_T = 1 s), else 0."""
    value = leader.flight.max_silence_s
    return value if value is not None else (0.5 if hold else 0.0)


def keepalive_slots(ctx: PolicyContext) -> int:
    """Slots of silence after which a keep-alive goes out (0: never)."""
    silence = max_silence(ctx.leader, ctx.model.hold_input)
    if not silence or ctx.slot_s <= 0:
        return 0
    return max(1, int(np.floor(silence / ctx.slot_s + 1e-9)))


def silence_saving(f, m_stack, held, s_ref, hinv, kappa, rho, lam, ad) -> np.ndarray:
    r"""``J_0 - J(u*)`` of :class:`HoldSemanticPolicy` without the price of a transmission, in a form that does not
    cancel; all per follower, (M, ...).

    ``J_0 = ||f||^2 + rho ||h - s_ref||^2`` and ``J(u*) = ||b + A d*||^2`` (the stacked least-squares problem
    of :meth:`HoldSemanticPolicy.decide`, ``b = [c + kappa M s_ref; sqrt(rho)(kappa - 1) s_ref;
    sqrt(lam) Hhat^+ s_ref]``, ``c = f - M h``) are both of the size of ``||f||^2``; their difference, taken as
    it is, loses everything once ``||f||^2`` is about 1e16 times the cost of a transmission.  Expanded, with
    ``w = M (h - kappa s_ref)``:

    .. math::

        J_0 - \|b\|^2 = 2 f^T w - \|w\|^2 + \rho\,(h - \kappa s_{ref})^T(h + (\kappa - 2) s_{ref})
                         - \lambda \|\hat H^+ s_{ref}\|^2,
        \qquad \|b\|^2 - \|b + A d^*\|^2 = \|A d^*\|^2

    (the second because ``A^T (b + A d*) = 0``).  ``f`` (M, 9H), ``m_stack`` (M, 9H, 9), ``held``, ``s_ref``
    (M, 9), ``hinv`` (M, N_t, 9), ``lam`` (M,), ``ad`` = A d* (M, rows).
    """
    w = bmv(m_stack, held - kappa * s_ref)
    ref = bmv(hinv, s_ref)
    return (2.0 * rowdot(f, w) - rowdot(w, w) + rho * rowdot(held - kappa * s_ref, held + (kappa - 2.0) * s_ref)
            - lam * rowdot(ref, ref) + rowdot(ad, ad))


class HoldSemanticPolicy:
    """Drift-plus-penalty over the hold horizon for followers that hold their setpoint (module docstring)."""

    name = "semantic"

    def __init__(self, ctx: PolicyContext):
        self.ctx = ctx
        cfg = ctx.leader
        model = ctx.model
        m = ctx.followers
        self.h_slots = horizon_slots(ctx)
        power = cfg.power
        self.average_w = None if power.average_dbw is None else dbw_to_w(power.average_dbw)
        self.queue_v = power.queue_v
        self.queue = np.zeros(m if power.scope == "per_follower" else 1)
        account = cfg.semantic.csi_error == "account"
        self.kappa = ctx.csi.kappa if account else 1.0
        self.err_var = ctx.csi.error_var if account else 0.0
        self.p_d = ctx.mean_delivery if cfg.semantic.loss_aware else 1.0
        self.rho = cfg.semantic.reference_weight
        #: the free part of a new setpoint s = s_ref + free @ d: the three positions, or all nine fields
        self.free = np.eye(9)[:, :3] if cfg.semantic.hold_setpoint == "position" else np.eye(9)
        # M_k = sum_{j<k} A_mm^j B_m, stacked over k = 1..H: (M, 9H, 9)
        blocks, acc = [], np.zeros_like(model.b)
        for _ in range(self.h_slots):
            acc = model.a_self @ acc + model.b
            blocks.append(acc)
        self.m_stack = np.concatenate(blocks, axis=1)
        self.mu = np.einsum("mij,mij->m", self.m_stack, self.m_stack)
        # a follower that holds gets receiver noise only with a frame (link.slot_radio): a cost of transmitting
        self.tx_cost = cfg.p_on + self.p_d * ctx.noise_var * self.mu
        self.held: np.ndarray | None = None  # (M, 9) what each follower holds, as the leader believes

    def price(self) -> np.ndarray:
        q = self.queue if self.average_w is not None else np.zeros_like(self.queue)
        return np.broadcast_to(self.ctx.leader.gamma + q / self.queue_v, (self.ctx.followers,)).copy()

    def free_response(self, obs: Observation, held: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Stacked error of silence over the horizon (M, 9H), and the reference setpoint [G r] (M, 9)."""
        model = self.ctx.model
        x, r = obs.x, obs.r
        hold_in = bmv(model.b, held)
        out, s_ref = [], None
        for k in range(self.h_slots):
            x = model.a_times(x) + hold_in
            r = model.target_step(r)
            if s_ref is None:
                s_ref = r
            out.append(x - r)
        return np.concatenate(out, axis=1), s_ref

    def decide(self, obs: Observation) -> Decision:
        if self.held is None:
            self.held = initial_hold(obs.x)
        held, kappa, e = self.held, self.kappa, self.free
        f, s_ref = self.free_response(obs, held)
        c = f - bmv(self.m_stack, held)
        hinv = np.linalg.pinv(obs.hhat)  # (M, N_t, 9): u = Hhat^+ s
        lam = self.err_var * self.mu + self.price() / self.p_d
        sq_rho, sq_lam = np.sqrt(self.rho), np.sqrt(lam)[:, None, None]
        me = self.m_stack @ e  # (M, 9H, k)
        he = hinv @ e  # (M, N_t, k)
        a_aug = np.concatenate([kappa * me, np.broadcast_to(sq_rho * kappa * e, (len(held),) + e.shape),
                                sq_lam * he], axis=1)
        b_aug = np.concatenate([c + kappa * bmv(self.m_stack, s_ref), sq_rho * (kappa - 1.0) * s_ref,
                                sq_lam[:, :, 0] * bmv(hinv, s_ref)], axis=1)
        d = ridge_solve(a_aug, b_aug, np.zeros(len(held)))
        gain = self.p_d * silence_saving(f, self.m_stack, held, s_ref, hinv, kappa, self.rho, lam, bmv(a_aug, d))
        delta = gain > self.tx_cost
        s_new = s_ref + d @ e.T
        u = np.where(delta[:, None], bmv(hinv, s_new), 0.0)
        self.held = np.where(delta[:, None], kappa * s_new, held)
        self._charge(rowdot(u, u))
        return Decision(delta, u)

    def sent(self, k: np.ndarray, s: np.ndarray) -> None:
        """A keep-alive went to followers ``k`` with wire setpoints ``s`` (K, 9): they hold it again."""
        self.held[k] = self.kappa * s

    def _charge(self, power: np.ndarray) -> None:
        if self.average_w is None:
            return
        spent = power if self.queue.shape[0] > 1 else np.array([power.sum()])
        self.queue = np.maximum(self.queue + spent - self.average_w, 0.0)


class KeepAlive:
    """PX4's offboard-loss rule as a policy constraint: no follower goes ``n`` slots without a setpoint.

    After ``n - 1`` silent slots the follower gets a keep-alive: the setpoint it holds, sent again
    (``u = Hhat^+ s_held``; zero for followers that do not hold, whose silence is zero input), counted as
    a transmission with its power.  It overrides power budgets: leaving OFFBOARD is not an option.
    """

    def __init__(self, inner, n: int, hold: bool, followers: int):
        self.inner = inner
        self.name = inner.name
        self.n = n
        self.hold = hold
        self.last_tx = np.full(followers, -1)
        self.wire: np.ndarray | None = None  # (M, 9): the last setpoint sent to each follower
        self.keepalives = 0

    def __getattr__(self, name):  # the inner policy's state (its virtual queue, ...)
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)

    def restart(self, k: int, s: np.ndarray, slot: int) -> None:
        """Follower ``k`` was taken back by the leader and holds ``s`` (9,) since ``slot``."""
        if self.wire is not None:
            self.wire[k] = s
        self.last_tx[k] = slot
        if hasattr(self.inner, "sent") and getattr(self.inner, "held", None) is not None:
            self.inner.sent(np.array([k]), s[None, :])

    def decide(self, obs: Observation) -> Decision:
        from link import radio

        d = self.inner.decide(obs)
        if self.wire is None:
            self.wire = np.zeros((d.delta.shape[0], 9))
            if self.hold:
                self.wire[:] = initial_hold(obs.x)
        due = ~d.delta & (obs.slot - self.last_tx >= self.n)
        delta, u = d.delta, d.u
        if np.any(due):
            delta = d.delta | due
            u = d.u.copy()
            idx = np.nonzero(due)[0]
            u[idx] = radio.precode(obs.hhat[idx], self.wire[idx]) if self.hold else 0.0
            self.keepalives += len(idx)
            if hasattr(self.inner, "sent"):
                self.inner.sent(idx, self.wire[idx])
        sent = np.nonzero(delta)[0]
        self.wire[sent] = radio.wire_setpoint(obs.hhat[sent], u[sent])
        self.last_tx[sent] = obs.slot
        return Decision(delta, u)


class ReferencePolicy:
    """What a plain ground station does: send every follower its target's next state, every ``period`` slots.

    ``s = [G r]_m`` (positions, the target's velocity as feed-forward, zero acceleration), radiated as
    ``u = Hhat^+ s``; the period is ``leader.baselines.period`` (default 1: every slot).  The comparison
    for ``semantic`` with followers that fly.
    """

    name = "reference"

    def __init__(self, ctx: PolicyContext):
        self.ctx = ctx
        self.period = ctx.leader.baselines.period or 1

    def decide(self, obs: Observation) -> Decision:
        from link import radio

        m = self.ctx.followers
        if obs.slot % self.period:
            return Decision(np.zeros(m, dtype=bool), np.zeros((m, self.ctx.n_t)))
        s_ref = self.ctx.model.target_step(obs.r)
        s_ref[:, 6:] = 0.0
        return Decision(np.ones(m, dtype=bool), radio.precode(obs.hhat, s_ref))
