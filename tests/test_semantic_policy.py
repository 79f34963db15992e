"""The semantic policy: exact ridge and trust-region solves, decisions, budgets, CSI and loss terms."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from conftest import free_power, scenario
from groundstation.lab.engine import prepare, run
from groundstation.policies import Observation
from groundstation.policies.base import predicted_error
from groundstation.policies.semantic import EigenRidge, SemanticPolicy, ridge_solve
from link.csi import estimate
from link.slot_radio import SlotRadio


def random_problem(k, n, seed):
    rng = np.random.default_rng(seed)
    return rng.standard_normal((k, 9, n)), rng.standard_normal((k, 9)), rng.random(k)


@pytest.mark.parametrize("n", [4, 9, 12])
def test_ridge_solution_is_stationary(n):
    f, c, lam = random_problem(6, n, n)
    u = ridge_solve(f, c, lam)
    grad = np.einsum("kij,ki->kj", f, c + np.einsum("kij,kj->ki", f, u)) + lam[:, None] * u
    assert np.max(np.abs(grad)) < 1e-10
    er = EigenRidge(f, c)
    np.testing.assert_allclose(er.u(lam), u, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(er.power(lam), np.sum(u * u, axis=1), rtol=1e-8)
    resid = c + np.einsum("kij,kj->ki", f, u)
    np.testing.assert_allclose(er.residual(lam), np.sum(resid ** 2, axis=1), rtol=1e-8)


def test_ridge_without_price_is_least_squares_min_norm():
    f, c, _ = random_problem(3, 5, 1)
    u = ridge_solve(f, c, np.zeros(3))
    np.testing.assert_allclose(u, -np.einsum("kij,kj->ki", np.linalg.pinv(f), c), rtol=1e-9)
    f, c, _ = random_problem(3, 14, 2)
    np.testing.assert_allclose(ridge_solve(f, c, np.zeros(3)), -np.einsum("kij,kj->ki", np.linalg.pinv(f), c),
                               rtol=1e-8)


@pytest.mark.parametrize("n", [5, 9, 12])
def test_trust_region_kkt_when_the_cap_binds(n):
    f, c, lam = random_problem(8, n, 10 + n)
    lam = lam * 0.01
    er = EigenRidge(f, c)
    free = er.power(lam)
    cap = 0.2 * free
    nu = er.nu_for_cap(lam, cap)
    u = er.u(nu)
    mu = nu - lam
    assert np.all(mu > 0)
    np.testing.assert_allclose(np.sum(u * u, axis=1), cap, rtol=1e-10)  # primal feasible, active
    grad = np.einsum("kij,ki->kj", f, c + np.einsum("kij,kj->ki", f, u)) + (lam + mu)[:, None] * u
    assert np.max(np.abs(grad)) < 1e-9 * max(1.0, np.max(np.abs(u)))  # stationarity of the Lagrangian
    # no feasible point does better: random points on and inside the sphere
    rng = np.random.default_rng(0)
    obj = lambda v, i: np.sum((c[i] + f[i] @ v) ** 2) + lam[i] * v @ v  # noqa: E731
    for i in range(8):
        best = obj(u[i], i)
        for _ in range(200):
            v = rng.standard_normal(n)
            v *= np.sqrt(cap[i]) * rng.random() ** (1 / n) / np.linalg.norm(v)
            assert obj(v, i) >= best - 1e-9 * abs(best)


def test_cap_above_free_power_changes_nothing():
    f, c, lam = random_problem(4, 12, 3)
    er = EigenRidge(f, c)
    nu = er.nu_for_cap(lam, er.power(lam) * 2)
    np.testing.assert_array_equal(nu, lam)


def semantic_case(extra=None, m=3, seed=0):
    base = {"swarm": {"followers": m}, "leader": {"policy": "semantic", "power": {"average_dbw": None}},
            "run": {"seed": seed}}
    from swarm_scenario.load import merge

    sc = scenario(merge(base, extra or {}))
    setup = prepare(sc)
    d = setup.draws.slot(0)
    rng = np.random.default_rng(seed)
    obs = Observation(0, rng.standard_normal((m, 9)), rng.standard_normal((m, 9)), d.fading)
    return setup, obs


def test_decision_compares_gain_with_activation_cost():
    setup, obs = semantic_case({"channel": {"csi": "perfect"}, "leader": {"p_on": 0.0, "gamma": 0.2}})
    pol = SemanticPolicy(setup.ctx)
    c = predicted_error(setup.model, obs)
    f = np.einsum("mij,mjk->mik", setup.model.b, obs.hhat)
    u = ridge_solve(f, c, np.full(3, 0.2))
    resid = c + np.einsum("mij,mj->mi", f, u)
    gain = np.sum(c * c, 1) - np.sum(resid ** 2, 1) - 0.2 * np.sum(u * u, 1)
    # the noise of a reception is part of the cost when noise only comes with reception
    noise = setup.ctx.noise_var * np.sum(setup.model.b ** 2, axis=(1, 2))
    threshold = noise  # + P_on = 0
    d = pol.decide(obs)
    np.testing.assert_array_equal(d.delta, gain > threshold)
    np.testing.assert_allclose(d.u[d.delta], u[d.delta], rtol=1e-12)
    assert not d.u[~d.delta].any()


def test_hand_made_single_follower():
    """B = I, H = [I 0], perfect CSI, gamma = 1: u = -c/2, gain = ||c||^2 / 2."""
    setup, obs = semantic_case({"channel": {"csi": "perfect", "noise_only_when_received": False},
                                "leader": {"p_on": 0.0, "gamma": 1.0}}, m=1)
    model = dataclasses.replace(setup.model, b=np.eye(9)[None], a_self=np.zeros((1, 9, 9)))
    ctx = dataclasses.replace(setup.ctx, model=model)
    h = np.zeros((1, 9, 12))
    h[0, :, :9] = np.eye(9)
    r = np.full((1, 9), 2.0)
    obs = Observation(0, np.zeros((1, 9)), r, h)  # c = -r, ||c||^2 = 36, gain 18
    for p_on, tx in [(17.9, True), (18.1, False)]:
        ctx2 = dataclasses.replace(ctx, leader=dataclasses.replace(ctx.leader, p_on=p_on))
        d = SemanticPolicy(ctx2).decide(obs)
        assert bool(d.delta[0]) is tx
        if tx:
            np.testing.assert_allclose(d.u[0, :9], r[0] / 2)
            np.testing.assert_allclose(d.u[0, 9:], 0.0, atol=1e-15)


def test_csi_error_term_vanishes_with_perfect_csi():
    setup, _ = semantic_case({"channel": {"csi": "perfect"}})
    pol = SemanticPolicy(setup.ctx)
    assert pol.kappa == 1.0 and pol.err_var == 0.0
    setup, _ = semantic_case({"channel": {"csi": "pilot", "pilot_power_dbw": 0.0}})
    pol = SemanticPolicy(setup.ctx)
    assert pol.kappa == pytest.approx(0.5) and pol.err_var == pytest.approx(0.5)
    setup, _ = semantic_case({"channel": {"csi": "pilot"}, "leader": {"semantic": {"csi_error": "ignore"}}})
    assert SemanticPolicy(setup.ctx).err_var == 0.0


def test_loss_awareness_raises_the_bar():
    setup, obs = semantic_case({"channel": {"loss": {"kind": "bernoulli", "p": 0.5}}, "leader": {"gamma": 0.1}})
    aware = SemanticPolicy(setup.ctx)
    assert aware.p_d == 0.5
    setup2, _ = semantic_case({"channel": {"loss": {"kind": "bernoulli", "p": 0.5}}, "leader": {"gamma": 0.1,
                              "semantic": {"loss_aware": False}}})
    blind = SemanticPolicy(setup2.ctx)
    assert blind.p_d == 1.0
    # aware: price per delivered watt doubles, so it never radiates more than the blind policy
    da, db = aware.decide(obs), blind.decide(obs)
    assert np.all(np.sum(da.u ** 2, 1) <= np.sum(db.u ** 2, 1) + 1e-12)


def capped_and_free(policy, scope, peak_dbw, slots=60):
    """A run under a peak cap, and whether the same scenario without it exceeds the cap in every slot."""
    cap = 10 ** (peak_dbw / 10)
    power = {"scope": scope, "average_dbw": None}
    capped = run(scenario({"leader": {"policy": policy, "power": {**power, "peak_dbw": peak_dbw}},
                           "run": {"slots": slots}}))
    free = run(scenario({"leader": {"policy": policy, "power": power}, "run": {"slots": slots}}))
    per = (lambda log: log.power) if scope == "per_follower" else (lambda log: log.power.sum(axis=1))
    return per(capped.log), per(free.log), cap, capped.summary


@pytest.mark.parametrize("policy", ["semantic", "semantic_riccati"])
@pytest.mark.parametrize("scope, peak_dbw", [("per_follower", -10.0), ("total", -5.0)])
def test_peak_cap_holds_every_slot_and_binds_where_it_must(policy, scope, peak_dbw):
    """Never above the cap; and on it (complementary slackness of the trust region / the total-cap price) in every
    slot, since without the cap every slot spends more here.  1e-5: the float32 wire moves the radiated power by
    about 1e-7 relative to the plan (run.wire_float32)."""
    capped, free, cap, summary = capped_and_free(policy, scope, peak_dbw)
    assert np.all(free > cap)  # the cap binds in every slot of the free run
    assert capped.max() <= cap * (1 + 1e-6)
    np.testing.assert_allclose(capped, cap, rtol=1e-5)
    assert summary["power"]["within_peak_budget"] is True


@pytest.mark.parametrize("scope", ["total", "per_follower"])
def test_virtual_queue_meets_the_average_budget(scope):
    """The queue holds the long-run average to the budget (3 % of slack after 3000 slots for the total, 5 % for the
    worst of four followers), and a binding budget is used: we require 90 % of it (the unbudgeted policy spends more
    than the budget, per follower, asserted here; a policy that never transmits fails)."""
    sc = scenario({"leader": {"power": {"scope": scope, "average_dbw": -3.0}}, "run": {"slots": 3000}})
    res = run(sc)
    s = res.summary["power"]
    budget = 10 ** -0.3
    assert min(free_power("semantic", 300)) > budget
    if scope == "total":
        assert 0.9 * budget <= s["average_w"] <= budget * 1.03
    else:
        assert 0.9 * budget <= min(s["per_follower_average_w"])
        assert max(s["per_follower_average_w"]) <= budget * 1.05


# -- hand-worked decisions under loss, the warm start and the queue's law (issue 17) -----------------------------
def hand_case(extra=None, p_loss=0.0, noise_var=1.0, gamma=1.0, p_on=0.0, n_t=12):
    """M = 1, A = 0, B = I, H = [I 0] (perfect CSI), x = 0, r = 2: c = -r, ||c||^2 = 36.

    With F = [I 0] the ridge problem ``min ||c + F z||^2 + lam ||z||^2`` has ``z = -c / (1 + lam)`` on the
    first nine antennas and the value ``lam ||c||^2 / (1 + lam)``, so the expected gain of a transmission
    delivered with probability p_d at price gamma (lam = gamma / p_d) is ``p_d ||c||^2 / (1 + lam)``, and a
    reception (noise only when received) brings ``p_d noise_var ||B||_F^2 = 9 p_d noise_var`` of noise.
    """
    from swarm_scenario.load import merge

    loss = {"kind": "bernoulli", "p": p_loss} if p_loss else {"kind": "none"}
    base = {"swarm": {"followers": 1}, "run": {"seed": 0},
            "channel": {"csi": "perfect", "noise_only_when_received": True, "noise_var": noise_var, "n_t": n_t,
                        "loss": loss},
            "leader": {"policy": "semantic", "p_on": p_on, "gamma": gamma, "power": {"average_dbw": None}}}
    setup = prepare(scenario(merge(base, extra or {})))
    model = dataclasses.replace(setup.model, b=np.eye(9)[None], a_self=np.zeros((1, 9, 9)),
                                a_next=np.zeros((1, 9, 9)))
    ctx = dataclasses.replace(setup.ctx, model=model)
    h = np.zeros((1, 9, n_t))
    h[0, :, :9] = np.eye(9)
    return ctx, Observation(0, np.zeros((1, 9)), np.full((1, 9), 2.0), h)


def test_the_trigger_under_loss_meets_its_hand_worked_threshold():
    """p_d = 0.5, gamma = 1, noise_var = 1: lam = 2, gain = 0.5 * 36 / 3 = 6, reception noise 0.5 * 9 = 4.5.

    So the follower is served iff P_on < 6 - 4.5 = 1.5.  (Without p_d on the noise term the bar would be
    P_on < -3: never; without loss awareness lam = 1, gain 18, noise 9: P_on < 9.)"""
    for p_on, served in [(1.4, True), (1.6, False)]:
        ctx, obs = hand_case(p_loss=0.5, p_on=p_on)
        d = SemanticPolicy(ctx).decide(obs)
        assert bool(d.delta[0]) is served, p_on
        if served:  # z = -c / (1 + lam) = r / 3, nothing on the three antennas H does not reach
            np.testing.assert_allclose(d.u[0, :9], np.full(9, 2.0 / 3.0), rtol=1e-12)
            np.testing.assert_allclose(d.u[0, 9:], 0.0, atol=1e-15)
    # without loss: lam = 1, gain 18, noise 9: served iff P_on < 9
    for p_on, served in [(8.9, True), (9.1, False)]:
        ctx, obs = hand_case(p_on=p_on)
        assert bool(SemanticPolicy(ctx).decide(obs).delta[0]) is served, p_on
    # noise in every slot (as printed): a reception brings no extra noise, the bar is the gain alone, 6
    for p_on, served in [(5.9, True), (6.1, False)]:
        ctx, obs = hand_case({"channel": {"noise_only_when_received": False}}, p_loss=0.5, p_on=p_on)
        assert bool(SemanticPolicy(ctx).decide(obs).delta[0]) is served, p_on


def test_pilot_csi_error_enters_price_and_gain_as_hand_worked():
    """Pilot CSI at P_pilot = 1 W (0 dBW): kappa = 1/2, sigma_e^2 = 1/2.  With Hhat = [2I 0], F = kappa B Hhat =
    [I 0], and lam = sigma_e^2 ||B||_F^2 + gamma = 4.5 + 1 = 5.5: z = r / 6.5, gain = 36 / 6.5 = 5.538..."""
    ctx, obs = hand_case({"channel": {"csi": "pilot", "pilot_power_dbw": 0.0}}, noise_var=0.0)
    obs = Observation(0, obs.x, obs.r, 2.0 * obs.hhat)
    gain = 36.0 / 6.5
    for p_on, served in [(0.99 * gain, True), (1.01 * gain, False)]:
        c2 = dataclasses.replace(ctx, leader=dataclasses.replace(ctx.leader, p_on=p_on))
        d = SemanticPolicy(c2).decide(obs)
        assert bool(d.delta[0]) is served
        if served:
            np.testing.assert_allclose(d.u[0, :9], np.full(9, 2.0 / 6.5), rtol=1e-12)


@pytest.mark.parametrize("scope", ["total", "per_follower"])
def test_the_warm_start_makes_the_first_slot_spend_exactly_the_budget(scope):
    """Neely's place-holder backlog (docs/policies.md): the queue starts where its price makes slot 0 spend the
    average budget: the total (scope total), or each follower whose free solution would spend more (per follower);
    a follower that would spend less starts with an empty queue.  P_on = 0 and noise with every slot: every
    follower with a positive gain is served."""
    budget = 10 ** -0.3
    quiet = {"leader": {"p_on": 0.0, "power": {"scope": scope, "average_dbw": -3.0}},
             "channel": {"noise_only_when_received": False}}
    setup = prepare(scenario(quiet))
    d0 = setup.draws.slot(0)
    obs = Observation(0, setup.x0, setup.r0, estimate(setup.scenario.channel, d0.fading, d0.pilot_noise))
    quiet["leader"]["power"] = {"average_dbw": None}
    free = SemanticPolicy(prepare(scenario(quiet)).ctx).decide(obs)
    free_power = np.sum(free.u ** 2, axis=1)
    spent = np.sum(SemanticPolicy(setup.ctx).decide(obs).u ** 2, axis=1)
    if scope == "total":
        assert free_power.sum() > 2 * budget  # the budget binds
        assert spent.sum() == pytest.approx(budget, rel=1e-6)
    else:
        binds = free_power > budget
        assert binds.any()
        np.testing.assert_allclose(spent[binds], budget, rtol=1e-6)
        np.testing.assert_allclose(spent[~binds], free_power[~binds], rtol=1e-9)


@pytest.mark.parametrize("scope", ["total", "per_follower"])
def test_the_virtual_queue_follows_its_law_slot_by_slot(scope):
    """Q(t+1) = max(Q(t) + p(t) - P_avg, 0) and price = gamma + Q/V (V = 2 here), checked slot by slot against the
    power each decision asks to radiate (one queue per follower, or one for the total)."""
    sc = scenario({"leader": {"gamma": 0.05, "power": {"scope": scope, "average_dbw": -3.0, "queue_v": 2.0}},
                   "run": {"slots": 120}})
    setup = prepare(sc)
    pol = SemanticPolicy(setup.ctx)
    budget = 10 ** -0.3
    spent = []
    x, r = setup.x0, setup.r0
    radio = SlotRadio(sc.channel, 4, setup.loss)
    for t in range(120):
        d = setup.draws.slot(t)
        hhat = radio.begin(d.fading, d.pilot_noise, d.channel_noise, d.loss_uniform)
        before = None if t == 0 else pol.queue.copy()
        if before is not None:
            np.testing.assert_allclose(pol.price(), 0.05 + np.broadcast_to(before, (4,)) / 2.0, rtol=1e-12)
        dec = pol.decide(Observation(t, x, r, hhat))
        p = np.sum(dec.u ** 2, axis=1)
        charged = p if scope == "per_follower" else np.array([p.sum()])
        if before is not None:
            np.testing.assert_allclose(pol.queue, np.maximum(before + charged - budget, 0.0), rtol=1e-12, atol=1e-15)
        spent.append(p)
        out = radio.deliver_u(dec.u, dec.delta)
        x = setup.model.step(x, out.uhat, d.plant_noise)
        r = setup.model.target_step(r)
    assert np.all(np.sum(spent, axis=0) > 0)  # every follower was served
