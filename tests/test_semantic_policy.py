"""The semantic policy: exact ridge and trust-region solves, decisions, budgets, CSI and loss terms."""
from __future__ import annotations

import numpy as np
import pytest

from conftest import scenario
from groundstation.engine import prepare, run
from groundstation.policies import Observation
from groundstation.policies.base import predicted_error
from groundstation.policies.semantic import EigenRidge, SemanticPolicy, ridge_solve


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
    import dataclasses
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


def test_per_follower_peak_cap_holds_every_slot():
    sc = scenario({"leader": {"power": {"scope": "per_follower", "peak_dbw": -10.0, "average_dbw": None}},
                   "run": {"slots": 150}})
    res = run(sc)
    assert res.log.power.max() <= 0.1 * (1 + 1e-6)  # float32 wire rounding
    assert res.log.power.max() > 0.09  # it binds
    assert res.summary["power"]["within_peak_budget"] is True


def test_total_peak_cap_holds_every_slot():
    sc = scenario({"leader": {"power": {"scope": "total", "peak_dbw": -5.0, "average_dbw": None}},
                   "run": {"slots": 150}})
    res = run(sc)
    totals = res.log.power.sum(axis=1)
    assert totals.max() <= 10 ** -0.5 * (1 + 1e-6) and totals.max() > 0.9 * 10 ** -0.5


@pytest.mark.parametrize("scope", ["total", "per_follower"])
def test_virtual_queue_meets_the_average_budget(scope):
    sc = scenario({"leader": {"power": {"scope": scope, "average_dbw": -3.0}}, "run": {"slots": 3000}})
    res = run(sc)
    s = res.summary["power"]
    budget = 10 ** -0.3
    if scope == "total":
        assert s["average_w"] <= budget * 1.03
        assert s["average_w"] >= budget * 0.8  # and it uses it
    else:
        assert max(s["per_follower_average_w"]) <= budget * 1.05
