"""``semantic`` for followers that hold their setpoint, the keep-alive and the reference policy, decision by decision
(groundstation/policies/semantic_hold.py; issue 17's mutation pass found no fast test calling them).

The oracle is the expected cost J of the module docstring evaluated directly, not through the policy's stacked
least-squares form: the free response simulated slot by slot with the dense ring matrix A, the effect of a new
setpoint on the follower's own error simulated with A_mm alone, ``numpy.linalg.pinv`` for the radiated vector.  J is
quadratic in the free fields d of the setpoint, so its minimiser is found from J evaluated at a few points (the
quadratic's coefficients recovered exactly), independently of the policy's solve.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from conftest import scenario
from groundstation.lab.engine import prepare
from groundstation.policies import Observation
from groundstation.policies.semantic_hold import HoldSemanticPolicy, KeepAlive, ReferencePolicy

H_SLOTS = 3
RHO = 2.0
TARGET_DT = 0.05  # the target's positions move by 0.05 x its velocity per slot


def hold_context(setpoint="position", power=None, p_on=0.0, gamma=0.3, followers=3):
    """A paper-family swarm whose followers hold their setpoint (the quadrotor's zero-order hold), pilot CSI
    (kappa = 0.8, CSI error 0.2), Bernoulli losses (p_d = 0.8), reception noise."""
    sc = scenario({"swarm": {"followers": followers},
                   "channel": {"loss": {"kind": "bernoulli", "p": 0.2}, "noise_var": 0.01, "pilot_power_dbw": 6.0},
                   "leader": {"p_on": p_on, "gamma": gamma,
                              "power": power or {"scope": "per_follower", "average_dbw": None},
                              "semantic": {"hold_horizon": H_SLOTS, "reference_weight": RHO,
                                           "hold_setpoint": setpoint}}})
    setup = prepare(sc)
    model = dataclasses.replace(setup.model, hold_input=True, target_dt=TARGET_DT)
    return dataclasses.replace(setup.ctx, model=model)


def observation(ctx, slot, seed):
    rng = np.random.default_rng(seed)
    m = ctx.followers
    return Observation(slot, rng.standard_normal((m, 9)) * 10.0, rng.standard_normal((m, 9)),
                       rng.standard_normal((m, 9, ctx.n_t)))


class Oracle:
    """J of the module docstring for follower m, evaluated directly."""

    def __init__(self, ctx, obs, held, price, setpoint):
        model = ctx.model
        self.ctx, self.obs, self.held, self.price = ctx, obs, held, price
        self.kappa, self.err_var, self.p_d = ctx.csi.kappa, ctx.csi.error_var, ctx.mean_delivery
        m = ctx.followers
        a = model.dense_a()
        g = model.g_matrix()
        x, r = obs.x.reshape(-1), obs.r.copy()
        hold_in = np.concatenate([model.b[k] @ held[k] for k in range(m)])
        f = []
        for _ in range(H_SLOTS):
            x = a @ x + hold_in
            r = np.stack([g @ r[k] for k in range(m)])
            f.append(x.reshape(m, 9) - r)
        self.s_ref = np.stack([g @ obs.r[k] for k in range(m)])  # the target's next state
        self.f = np.stack(f, axis=1).reshape(m, -1)  # (M, 9H): per follower, slots 1..H
        self.e = np.eye(9)[:, :3] if setpoint == "position" else np.eye(9)

    def own_effect(self, k, delta_in):
        """Change of follower k's own error over the horizon from a held-input change ``delta_in`` (9,)."""
        model, y, out = self.ctx.model, np.zeros(9), []
        for _ in range(H_SLOTS):
            y = model.a_self[k] @ y + model.b[k] @ delta_in
            out.append(y)
        return np.concatenate(out)

    def mu(self, k):
        return sum(np.sum(self.own_effect(k, col) ** 2) for col in np.eye(9))  # ||M||_F^2, column by column

    def j0(self, k):
        return float(np.sum(self.f[k] ** 2) + RHO * np.sum((self.held[k] - self.s_ref[k]) ** 2))

    def setpoint(self, k, d):
        return self.s_ref[k] + self.e @ d

    def cost(self, k, d):
        """J(u) for the setpoint with free fields d, u = Hhat^+ s (the receiver gets kappa Hhat u = kappa s)."""
        s = self.setpoint(k, d)
        u = np.linalg.pinv(self.obs.hhat[k]) @ s
        err = self.f[k] + self.own_effect(k, self.kappa * s - self.held[k])
        mu = self.mu(k)
        sent = (np.sum(err ** 2) + self.err_var * mu * (u @ u) + RHO * np.sum((self.kappa * s - self.s_ref[k]) ** 2))
        return float(self.p_d * sent + (1.0 - self.p_d) * self.j0(k) + self.price[k] * (u @ u)
                     + self.ctx.leader.p_on + self.p_d * self.ctx.noise_var * mu)

    def best(self, k):
        """The minimiser of the quadratic J(d): its gradient and Hessian from J at 0, e_i and e_i + e_j."""
        n = self.e.shape[1]
        eye = np.eye(n)
        j_0 = self.cost(k, np.zeros(n))
        j_i = np.array([self.cost(k, eye[i]) for i in range(n)])
        hess = np.empty((n, n))
        for i in range(n):
            for j in range(n):
                hess[i, j] = self.cost(k, eye[i] + eye[j]) - j_i[i] - j_i[j] + j_0
        grad = j_i - j_0 - 0.5 * np.diag(hess)
        return np.linalg.solve(hess, -grad)


@pytest.mark.parametrize("setpoint", ["position", "free"])
def test_the_new_setpoint_minimises_the_expected_cost_and_is_sent_iff_it_beats_silence(setpoint):
    ctx = hold_context(setpoint)
    pol = HoldSemanticPolicy(ctx)
    obs = observation(ctx, 0, 1)
    held = np.zeros((3, 9))
    held[:, :3] = obs.x[:, :3]  # the start: a hover where each follower is
    oracle = Oracle(ctx, obs, held, np.full(3, 0.3), setpoint)
    dec = pol.decide(obs)
    assert dec.delta.all()  # P_on = 0 and errors of order 1: every new setpoint beats silence
    for k in range(3):
        d_best = oracle.best(k)
        s_best = oracle.setpoint(k, d_best)
        np.testing.assert_allclose(dec.u[k], np.linalg.pinv(obs.hhat[k]) @ s_best, rtol=1e-7, atol=1e-9)
        # what the leader believes the follower now holds: the setpoint as received without error
        np.testing.assert_allclose(pol.held[k], ctx.csi.kappa * s_best, rtol=1e-7, atol=1e-9)
    # the trigger: P_on between the followers' savings J0 - J(u*) (without P_on) serves exactly those above it
    saving = np.array([oracle.j0(k) - oracle.cost(k, oracle.best(k)) for k in range(3)])
    assert np.all(saving > 0)
    p_on = float(np.median(saving))
    ctx2 = hold_context(setpoint, p_on=p_on)
    dec2 = HoldSemanticPolicy(ctx2).decide(obs)
    assert dec2.delta.tolist() == (saving > p_on).tolist()
    assert np.all(dec2.u[~dec2.delta] == 0.0)


@pytest.mark.parametrize("scope", ["per_follower", "total"])
def test_the_virtual_queue_prices_the_next_slot_and_what_is_held_carries_over(scope):
    """Slot 0 at price gamma; the queue then holds max(Q + spent - P_avg, 0) (per follower, or one for the total)
    and slot 1 is priced gamma + Q / V and starts from what slot 0 left held."""
    avg_dbw = -3.0
    ctx = hold_context(power={"scope": scope, "average_dbw": avg_dbw, "queue_v": 4.0})
    pol = HoldSemanticPolicy(ctx)
    obs0, obs1 = observation(ctx, 0, 2), observation(ctx, 1, 3)
    dec0 = pol.decide(obs0)
    assert dec0.delta.all()
    spent = np.sum(dec0.u ** 2, axis=1)
    avg_w = 10.0 ** (avg_dbw / 10.0)
    queue = np.maximum(spent - avg_w, 0.0) if scope == "per_follower" else np.array([max(spent.sum() - avg_w, 0.0)])
    assert queue.max() > 0  # the budget binds: the queue has something to price
    np.testing.assert_allclose(pol.queue, queue, rtol=1e-12)
    price = np.broadcast_to(0.3 + queue / 4.0, (3,))
    np.testing.assert_allclose(pol.price(), price, rtol=1e-12)
    held = pol.held.copy()
    oracle = Oracle(ctx, obs1, held, price, "position")
    dec1 = pol.decide(obs1)
    for k in np.nonzero(dec1.delta)[0]:
        np.testing.assert_allclose(dec1.u[k], np.linalg.pinv(obs1.hhat[k]) @ oracle.setpoint(k, oracle.best(k)),
                                   rtol=1e-7, atol=1e-9)
    assert dec1.delta.any()


class Silent:
    """An inner policy that never transmits, and records what the keep-alive tells it was sent."""

    name = "silent"

    def __init__(self, m, n_t):
        self.m, self.n_t, self.sent_log = m, n_t, []
        self.held = np.zeros((m, 9))
        self.queue = np.array([1.5])

    def decide(self, obs):
        from groundstation.policies import Decision

        return Decision(np.zeros(self.m, dtype=bool), np.zeros((self.m, self.n_t)))

    def sent(self, k, s):
        self.sent_log.append((k.tolist(), s.copy()))


def test_a_keep_alive_resends_the_held_setpoint_after_n_minus_1_silent_slots():
    """n = 3: keep-alives at slots 2, 5, 8 (the first counts from slot -1); u = Hhat^+ s_held with s_held first the
    start's hover, then what the previous keep-alive put on the wire (Hhat u); the inner policy is told."""
    ctx = hold_context()
    inner = Silent(3, ctx.n_t)
    ka = KeepAlive(inner, 3, True, 3)
    x0 = observation(ctx, 0, 4).x
    wire = np.zeros((3, 9))
    wire[:, :3] = x0[:, :3]
    sent_slots = []
    for t in range(9):
        obs = dataclasses.replace(observation(ctx, t, 10 + t), x=x0 if t == 0 else observation(ctx, t, 10 + t).x)
        dec = ka.decide(obs)
        if dec.delta.any():
            assert dec.delta.all()
            sent_slots.append(t)
            for k in range(3):
                np.testing.assert_allclose(dec.u[k], np.linalg.pinv(obs.hhat[k]) @ wire[k], rtol=1e-9, atol=1e-12)
            wire = np.einsum("mij,mj->mi", obs.hhat, dec.u)
        else:
            assert np.all(dec.u == 0.0)
    assert sent_slots == [2, 5, 8]
    assert ka.keepalives == 9
    assert [k for k, _ in inner.sent_log] == [[0, 1, 2]] * 3
    assert ka.queue.tolist() == [1.5]  # the inner policy's state shows through


def test_a_keep_alive_without_hold_sends_zero_and_a_restart_resets_the_clock():
    ctx = hold_context()
    inner = Silent(3, ctx.n_t)
    ka = KeepAlive(inner, 2, False, 3)
    ka.restart(1, np.full(9, 0.5), 0)  # before any decision: no wire yet, the clock and the inner policy are told
    assert inner.sent_log[0][0] == [1] and np.all(inner.sent_log[0][1] == 0.5)
    dec = ka.decide(observation(ctx, 1, 5))  # followers 0 and 2 silent since slot -1: due; follower 1 since 0: not
    assert dec.delta.tolist() == [True, False, True]
    assert np.all(dec.u == 0.0)
    dec = ka.decide(observation(ctx, 2, 6))
    assert dec.delta.tolist() == [False, True, False]
    ka.restart(0, np.full(9, 2.0), 3)
    assert np.all(ka.wire[0] == 2.0)
    assert ka.decide(observation(ctx, 4, 7)).delta.tolist() == [False, True, True]
    with pytest.raises(AttributeError):
        ka.no_such_state  # noqa: B018


def test_the_reference_policy_sends_the_targets_next_state_every_period():
    """s = [G r]_m with zero accelerations, radiated as Hhat^+ s, in slots 0, 2, 4 for period 2."""
    ctx = hold_context()
    ctx = dataclasses.replace(ctx, leader=dataclasses.replace(
        ctx.leader, baselines=dataclasses.replace(ctx.leader.baselines, period=2)))
    pol = ReferencePolicy(ctx)
    g = ctx.model.g_matrix()
    for t in range(5):
        obs = observation(ctx, t, 20 + t)
        dec = pol.decide(obs)
        assert dec.delta.all() == (t % 2 == 0) and dec.delta.any() == (t % 2 == 0)
        if t % 2:
            assert np.all(dec.u == 0.0) and dec.u.shape == (3, ctx.n_t)
            continue
        for k in range(3):
            s = g @ obs.r[k]
            s[6:] = 0.0
            assert s[0] == pytest.approx(ctx.model.target_gain * obs.r[k, 0] + TARGET_DT * obs.r[k, 3])
            np.testing.assert_allclose(dec.u[k], np.linalg.pinv(obs.hhat[k]) @ s, rtol=1e-9, atol=1e-12)
