"""The channel-averaged Riccati equation, its affine term and design price; semantic_riccati; the CSI-aware LQR."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import scipy.linalg

from conftest import free_power, scenario
from groundstation.lab.engine import prepare, run
from groundstation.policies import Observation, make_policy
from groundstation.policies.base import predicted_error
from groundstation.policies.csi_lqr import CsiLqrPolicy
from groundstation.policies.riccati import (Plant, RiccatiDesignError, affine_term, budget_price, diagonal_blocks,
                                            riccati_map, riccati_residual, solve_channel_averaged_riccati, stein,
                                            stationary_power, trace_weights)
from groundstation.policies.semantic import SemanticPolicy
from groundstation.policies.semantic_riccati import SemanticRiccatiPolicy


def random_system(m, seed, rho=0.9):
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((9 * m, 9 * m))
    a *= rho / np.max(np.abs(np.linalg.eigvals(a)))
    b = rng.standard_normal((m, 9, 9))
    return a, b


@pytest.mark.parametrize("m, err_var, price, p_d", [(1, 0.0, 0.5, 1.0), (2, 0.01, 1.0, 1.0), (3, 0.05, 0.2, 0.7),
                                                     (2, 0.0, 3.0, 0.5)])
def test_riccati_solution_satisfies_its_equation(m, err_var, price, p_d):
    a, b = random_system(m, 10 * m)
    b_avg = math.sqrt(12.0) * b
    sol = solve_channel_averaged_riccati(a, b_avg, b, err_var, price, p_d)
    assert riccati_residual(sol, a, b_avg, b, err_var, price, p_d) < 1e-10
    assert np.allclose(sol.p, sol.p.T) and np.min(np.linalg.eigvalsh(sol.p)) >= 1.0 - 1e-12  # P >= Q = I
    np.testing.assert_allclose(sol.lam, err_var * trace_weights(b, diagonal_blocks(sol.p)) + price / p_d)


def test_without_csi_error_or_loss_it_is_the_dare():
    a, b = random_system(2, 3, rho=1.4)  # unstable A, still stabilisable
    b_avg = 2.0 * b
    sol = solve_channel_averaged_riccati(a, b_avg, b, 0.0, 0.7)
    bb = scipy.linalg.block_diag(*b_avg)
    dare = scipy.linalg.solve_discrete_are(a, bb, np.eye(18), 0.7 * np.eye(18))
    np.testing.assert_allclose(sol.p, dare, rtol=1e-8, atol=1e-9)
    assert riccati_residual(sol, a, b_avg, b, 0.0, 0.7) < 1e-10  # p_d defaults to 1
    np.testing.assert_array_equal(sol.blocks()[1], sol.p[9:18, 9:18])
    # the residual is relative to max |P|: P' = 3 P is off by max |map(P') - P'| / max |P'|
    off = dataclasses.replace(sol, p=3.0 * sol.p)
    expect = np.max(np.abs(riccati_map(off.p, a, b_avg, b, 0.0, 0.7, 1.0) - off.p)) / np.max(np.abs(off.p))
    assert expect > 0.1 and riccati_residual(off, a, b_avg, b, 0.0, 0.7) == pytest.approx(expect, rel=1e-12)


def scalar_p(a, beta2, lam):
    """p of P = p I for A = a I, averaged input beta B with B = I: beta2 p^2 + (lam - beta2 - a^2 lam) p - lam = 0."""
    k = lam - beta2 - a * a * lam
    return (-k + math.sqrt(k * k + 4.0 * beta2 * lam)) / (2.0 * beta2)


def test_scalar_closed_form_with_csi_error():
    """A = a I, B = I: P = p I with lambda = sigma^2 * 9 p + price; the fixed point of the scalar equation."""
    a_s, beta2, err_var, price = 0.8, 12.0, 0.02, 0.5
    a = a_s * np.eye(9)
    b = np.eye(9)[None]
    sol = solve_channel_averaged_riccati(a, math.sqrt(beta2) * b, b, err_var, price)
    p = sol.p[0, 0]
    np.testing.assert_allclose(sol.p, p * np.eye(9), atol=1e-12)
    assert p == pytest.approx(scalar_p(a_s, beta2, err_var * 9 * p + price), rel=1e-10)


def test_affine_term_satisfies_its_equation_and_is_the_value_difference():
    """S = A^T Pi D + g A^T L S, and V(e1) - V(e2) is the summed stage-cost difference along the closed loop."""
    a, b = random_system(2, 5, rho=0.95)
    b_avg, price, g = 3.0 * b, 0.4, 1.0
    sol = solve_channel_averaged_riccati(a, b_avg, b, 0.0, price)
    s_mat = affine_term(sol, a, g)
    d = a - g * np.eye(18)
    np.testing.assert_allclose(s_mat, a.T @ sol.post @ d + g * a.T @ sol.closed @ s_mat, atol=1e-10)
    bb = scipy.linalg.block_diag(*b_avg)
    gain = np.linalg.solve(bb.T @ sol.p @ bb + price * np.eye(18), bb.T)  # u = -G (P y + g S r)
    rng = np.random.default_rng(0)
    r = rng.standard_normal(18)

    def cost(e):
        total = 0.0
        for _ in range(3000):
            y = a @ e + d @ r
            u = -gain @ (sol.p @ y + g * s_mat @ r)
            total += e @ e + price * u @ u
            e = y + bb @ u
        return total

    e1, e2 = rng.standard_normal(18), rng.standard_normal(18)
    value = lambda e: e @ sol.p @ e + 2 * e @ s_mat @ r  # noqa: E731
    assert cost(e1) - cost(e2) == pytest.approx(value(e1) - value(e2), rel=1e-8)


def test_stein_solver():
    a, _ = random_system(2, 8, rho=0.97)
    w = np.eye(18) + 0.1 * np.ones((18, 18))
    np.testing.assert_allclose(stein(a, w), scipy.linalg.solve_discrete_lyapunov(a, w), rtol=1e-8, atol=1e-10)
    with pytest.raises(RiccatiDesignError):
        stein(1.01 * np.eye(3), np.eye(3))


def small_plant(m=2, seed=4, **kw):
    a, b = random_system(m, seed)
    base = dict(a=a, b_avg=3.0 * b, b=b, r=np.ones(9 * m), target_gain=1.0, err_var=0.01, p_d=1.0, noise_var=0.01,
                noise_always=False, plant_noise_var=1e-5)
    base.update(kw)
    return Plant(**base)


def test_stationary_power_mean_part_is_the_simulated_steady_input():
    plant = small_plant(err_var=0.0, noise_var=0.0, plant_noise_var=0.0)
    sol = solve_channel_averaged_riccati(plant.a, plant.b_avg, plant.b, 0.0, 0.3)
    s_mat = affine_term(sol, plant.a, 1.0)
    mean, fluct = stationary_power(sol, s_mat, plant)
    assert fluct == pytest.approx(0.0, abs=1e-20)
    bb = scipy.linalg.block_diag(*plant.b_avg)
    gain = np.linalg.solve(bb.T @ sol.p @ bb + 0.3 * np.eye(18), bb.T)
    e, d = np.zeros(18), plant.a - np.eye(18)
    for _ in range(2000):
        y = plant.a @ e + d @ plant.r
        u = -gain @ (sol.p @ y + s_mat @ plant.r)
        e = y + bb @ u
    assert u @ u == pytest.approx(mean, rel=1e-9)


def test_budget_price_brackets_the_budget():
    plant = small_plant()
    free = solve_channel_averaged_riccati(plant.a, plant.b_avg, plant.b, plant.err_var, 0.0)
    budget = 0.3 * sum(stationary_power(free, affine_term(free, plant.a, 1.0), plant))
    sol, s_mat = budget_price(plant, budget, 0.0)
    assert sol.price > 0 and sum(stationary_power(sol, s_mat, plant)) <= budget
    below = solve_channel_averaged_riccati(plant.a, plant.b_avg, plant.b, plant.err_var, sol.price / 1.03)
    assert sum(stationary_power(below, affine_term(below, plant.a, 1.0), plant)) > budget
    generous, _ = budget_price(plant, 1e9, 0.25)
    assert generous.price == 0.25  # the budget does not bind: the floor (gamma)


def test_budget_price_with_losses_and_without_the_affine_term():
    """p_d = 0.7 and ``affine=False``: the design solves the lossy equation (its residual at p_d = 0.7), S is None,
    and the price brackets the budget with the power computed without the affine term (S = 0)."""
    plant = small_plant(p_d=0.7)
    zero = np.zeros((18, 18))
    free = solve_channel_averaged_riccati(plant.a, plant.b_avg, plant.b, plant.err_var, 0.0, 0.7)
    budget = 0.3 * sum(stationary_power(free, zero, plant))
    sol, s_mat = budget_price(plant, budget, 0.0, affine=False)
    assert s_mat is None
    assert riccati_residual(sol, plant.a, plant.b_avg, plant.b, plant.err_var, sol.price, 0.7) < 1e-9
    assert sum(stationary_power(sol, zero, plant)) <= budget
    below = solve_channel_averaged_riccati(plant.a, plant.b_avg, plant.b, plant.err_var, sol.price / 1.03, 0.7)
    assert sum(stationary_power(below, zero, plant)) > budget


def riccati_case(extra=None, m=3, seed=0):
    base = {"swarm": {"followers": m}, "leader": {"policy": "semantic_riccati", "power": {"average_dbw": None}},
            "run": {"seed": seed}}
    from swarm_scenario.load import merge

    sc = scenario(merge(base, extra or {}))
    setup = prepare(sc)
    d = setup.draws.slot(0)
    rng = np.random.default_rng(seed)
    obs = Observation(0, rng.standard_normal((m, 9)), rng.standard_normal((m, 9)), d.fading)
    return setup, obs


def test_with_identity_weight_it_is_exactly_semantic():
    sc = scenario({"leader": {"policy": "semantic_riccati", "riccati": {"weight": "identity"}}, "run": {"slots": 300}})
    a = run(sc)
    b = run(dataclasses.replace(sc, leader=dataclasses.replace(sc.leader, policy="semantic")))
    np.testing.assert_allclose(a.log.cost, b.log.cost, rtol=1e-10)
    np.testing.assert_array_equal(a.log.delta, b.log.delta)
    np.testing.assert_allclose(a.log.power, b.log.power, rtol=1e-9, atol=1e-15)


def test_decision_is_the_minimiser_of_the_weighted_objective():
    """u and delta from the unfactored objective: z = -(F^T P F + lam I)^{-1} F^T h, gain h^T F (...)^{-1} F^T h."""
    setup, obs = riccati_case({"leader": {"gamma": 0.3, "p_on": 0.5}})
    pol = SemanticRiccatiPolicy(setup.ctx)
    assert pol.design_price == pytest.approx(0.3)  # no average budget: designed at gamma
    c = predicted_error(setup.model, obs)
    h = np.einsum("mij,mj->mi", pol.blocks, c) + (pol.s @ obs.r.reshape(-1)).reshape(3, 9)
    f = pol.kappa * np.einsum("mij,mjk->mik", setup.model.b, obs.hhat)
    lam = pol.err_var * trace_weights(setup.model.b, pol.blocks) + 0.3
    d = pol.decide(obs)
    for i in range(3):
        gram = f[i].T @ pol.blocks[i] @ f[i] + lam[i] * np.eye(12)
        z = -np.linalg.solve(gram, f[i].T @ h[i])
        gain = h[i] @ f[i] @ np.linalg.solve(gram, f[i].T @ h[i])
        noise = setup.ctx.noise_var * np.trace(setup.model.b[i].T @ pol.blocks[i] @ setup.model.b[i])
        assert bool(d.delta[i]) is bool(gain > 0.5 + noise)
        if d.delta[i]:
            np.testing.assert_allclose(d.u[i], z, rtol=1e-9, atol=1e-12)


def test_hand_made_scalar_case():
    """M = 1, A = a I, B = I, H = [I 0], perfect CSI, price 1: P = p I, S = s I in closed form, u = -h / (p + 1)."""
    setup, _ = riccati_case({"channel": {"csi": "perfect", "noise_only_when_received": False},
                             "leader": {"gamma": 1.0, "p_on": 0.0}}, m=1)
    a_s = 0.5
    model = dataclasses.replace(setup.model, a_self=a_s * np.eye(9)[None], b=np.eye(9)[None])
    ctx = dataclasses.replace(setup.ctx, model=model)
    pol = SemanticRiccatiPolicy(ctx)
    lam, beta2 = 1.0, 12.0
    p = scalar_p(a_s, beta2, lam)
    post, keep = p * lam / (beta2 * p + lam), lam / (beta2 * p + lam)
    s = a_s * post * (a_s - 1.0) / (1.0 - a_s * keep)
    np.testing.assert_allclose(pol.blocks[0], p * np.eye(9), atol=1e-12)
    np.testing.assert_allclose(pol.s, s * np.eye(9), atol=1e-12)
    hh = np.zeros((1, 9, 12))
    hh[0, :, :9] = np.eye(9)
    x, r = np.full((1, 9), 0.2), np.full((1, 9), 1.0)
    d = pol.decide(Observation(0, x, r, hh))
    c = a_s * x - r
    h = p * c + s * r
    assert d.delta[0]
    np.testing.assert_allclose(d.u[0, :9], -h[0] / (p + lam), rtol=1e-10)
    np.testing.assert_allclose(d.u[0, 9:], 0.0, atol=1e-14)
    # the trigger: gain ||h||^2 / (p + lam) against P_on
    gain = float(h[0] @ h[0]) / (p + lam)
    for p_on, tx in [(0.99 * gain, True), (1.01 * gain, False)]:
        ctx2 = dataclasses.replace(ctx, leader=dataclasses.replace(ctx.leader, p_on=p_on))
        assert bool(SemanticRiccatiPolicy(ctx2).decide(Observation(0, x, r, hh)).delta[0]) is tx


def test_csi_error_term_vanishes_with_perfect_csi():
    setup, _ = riccati_case({"channel": {"csi": "perfect"}, "leader": {"gamma": 0.5}})
    pol = SemanticRiccatiPolicy(setup.ctx)
    assert pol.err_var == 0.0 and pol.kappa == 1.0
    np.testing.assert_allclose(pol.solution.lam, 0.5)  # only the price: no CSI-error weight
    bb = scipy.linalg.block_diag(*(math.sqrt(12.0) * setup.model.b))
    dare = scipy.linalg.solve_discrete_are(setup.model.dense_a(), bb, np.eye(27), 0.5 * np.eye(27))
    np.testing.assert_allclose(pol.solution.p, dare, rtol=1e-8, atol=1e-9)
    setup, _ = riccati_case({"channel": {"csi": "pilot", "pilot_power_dbw": 10.0}, "leader": {"gamma": 0.5}})
    pol = SemanticRiccatiPolicy(setup.ctx)
    w = trace_weights(setup.model.b, pol.blocks)
    np.testing.assert_allclose(pol.solution.lam, (1 / 11) * w + 0.5)
    np.testing.assert_allclose(pol.err_var * pol.err_weight, (1 / 11) * w)


def averaged_plant(setup, pol):
    """The channel-averaged model of docs/policies.md built from the scenario: beta^2 = kappa^2 N_t / kappa_csi."""
    ctx, model = setup.ctx, setup.model
    beta2 = pol.kappa ** 2 * ctx.n_t / ctx.csi.kappa
    return Plant(a=model.dense_a(), b_avg=math.sqrt(beta2) * model.b, b=model.b, r=setup.r0.reshape(-1),
                 target_gain=model.target_gain, err_var=pol.err_var, p_d=pol.p_d, noise_var=ctx.noise_var,
                 noise_always=not ctx.noise_only_when_received, plant_noise_var=model.plant_noise_std ** 2)


@pytest.mark.parametrize("scope", ["total", "per_follower"])
def test_design_price_meets_the_budget_in_the_averaged_model(scope):
    """The design price is the smallest (to the bisection's 2 %) at which the averaged closed loop's stationary power
    is within the leader's total budget: the budget itself, or M times it for a per-follower budget (their sum)."""
    setup, _ = riccati_case({"leader": {"power": {"scope": scope, "average_dbw": -6.0}}})
    pol = SemanticRiccatiPolicy(setup.ctx)
    budget = 10 ** -0.6 * (3 if scope == "per_follower" else 1)  # -6 dBW, M = 3
    plant = averaged_plant(setup, pol)

    def power(price):
        sol = solve_channel_averaged_riccati(plant.a, plant.b_avg, plant.b, plant.err_var, price, plant.p_d)
        return sum(stationary_power(sol, affine_term(sol, plant.a, plant.target_gain), plant))

    price = pol.design_price
    assert price > setup.scenario.leader.gamma  # the budget binds (gamma = 0 would spend more)
    assert power(price) <= budget < power(price / 1.03)
    np.testing.assert_allclose(pol.solution.p, solve_channel_averaged_riccati(
        plant.a, plant.b_avg, plant.b, plant.err_var, price, plant.p_d).p, rtol=1e-8, atol=1e-9)
    setup2, _ = riccati_case({"leader": {"power": {"average_dbw": 0.0}, "riccati": {"design_price": 2.5}}})
    assert SemanticRiccatiPolicy(setup2.ctx).design_price == 2.5


@pytest.mark.parametrize("scope", ["total", "per_follower"])
def test_riccati_policy_meets_the_average_budget(scope):
    """As test_semantic_policy.test_virtual_queue_meets_the_average_budget: within 5 % after 3000 slots, and at least
    90 % of a binding budget used (the unbudgeted policy spends more than it, asserted)."""
    sc = scenario({"leader": {"policy": "semantic_riccati", "power": {"scope": scope, "average_dbw": -3.0}},
                   "run": {"slots": 3000}})
    s = run(sc).summary["power"]
    budget = 10 ** -0.3
    assert min(free_power("semantic_riccati", 300)) > budget
    if scope == "total":
        assert 0.9 * budget <= s["average_w"] <= budget * 1.05
    else:
        assert 0.9 * budget <= min(s["per_follower_average_w"])
        assert max(s["per_follower_average_w"]) <= budget * 1.05


def test_no_design_for_the_printed_scenario():
    sc = scenario({"swarm": {"a_spectral_radius": None, "r0": 100.0, "x0": 1.0},
                   "channel": {"pilot_power_dbw": 8.0, "noise_var": 1.0}})
    with pytest.raises(RiccatiDesignError):
        make_policy(prepare(sc).ctx, "semantic_riccati")


def test_always_trigger_serves_everyone_every_slot():
    sc = scenario({"leader": {"semantic": {"trigger": "always"}, "p_on": 1e6}, "run": {"slots": 60}})
    assert run(sc).log.delta.all()
    sc = scenario({"leader": {"p_on": 1e6}, "run": {"slots": 60}})
    assert not run(sc).log.delta.any()  # the gain never beats that P_on
    sc = scenario({"leader": {"semantic": {"trigger": "always"}, "power": {"peak_dbw": -5.0, "average_dbw": None}},
                   "run": {"slots": 60}})
    res = run(sc)
    assert res.log.delta.all()
    # on the total cap in every slot (the free always-on input spends more), never above it; 1e-5: the float32 wire
    np.testing.assert_allclose(res.log.power.sum(axis=1), 10 ** -0.5, rtol=1e-5)
    assert res.log.power.sum(axis=1).max() <= 10 ** -0.5 * (1 + 1e-6)


def test_csi_lqr_gain_and_what_the_follower_receives():
    sc = scenario({"swarm": {"followers": 2}, "channel": {"csi": "perfect"},
                   "leader": {"policy": "csi_lqr", "csi_lqr": {"input_weight": 0.5, "feedforward": False},
                              "power": {"average_dbw": None}}})
    setup = prepare(sc)
    pol = CsiLqrPolicy(setup.ctx)
    a = setup.model.dense_a()
    bb = scipy.linalg.block_diag(*setup.model.b)
    p = scipy.linalg.solve_discrete_are(a, bb, np.eye(18), 0.5 * np.eye(18))
    np.testing.assert_allclose(pol.gain, np.linalg.solve(0.5 * np.eye(18) + bb.T @ p @ bb, bb.T @ p @ a), rtol=1e-7,
                               atol=1e-9)
    assert np.max(np.abs(np.linalg.eigvals(a - bb @ pol.gain))) < 1.0
    d = setup.draws.slot(0)
    rng = np.random.default_rng(1)
    obs = Observation(0, rng.standard_normal((2, 9)), rng.standard_normal((2, 9)), d.fading)
    dec = pol.decide(obs)
    assert dec.delta.all()
    received = np.einsum("mij,mj->mi", d.fading, dec.u)  # H Hhat^+ s = s with perfect CSI and N_t >= 9
    np.testing.assert_allclose(received.reshape(-1), -pol.gain @ (obs.x - obs.r).reshape(-1), rtol=1e-8, atol=1e-10)


def test_csi_lqr_feedforward_holds_the_nominal_target():
    """On the nominal system (received = s exactly) the affine law drives e to the average-cost optimum's mean."""
    sc = scenario({"swarm": {"followers": 2}, "leader": {"policy": "csi_lqr", "power": {"average_dbw": None}}})
    setup = prepare(sc)
    pol = CsiLqrPolicy(setup.ctx)
    model = setup.model
    x, r = setup.x0.copy(), setup.r0.copy()
    eye = np.broadcast_to(np.eye(9, 12), (2, 9, 12)).copy()
    for t in range(300):
        u = pol.decide(Observation(t, x, r, eye)).u
        x = model.a_times(x) + np.einsum("mij,mj->mi", model.b, u[:, :9])
    with_ff = float(np.sum((x - r) ** 2))
    pol2 = CsiLqrPolicy(dataclasses.replace(setup.ctx, leader=dataclasses.replace(
        setup.ctx.leader, csi_lqr=dataclasses.replace(setup.ctx.leader.csi_lqr, feedforward=False))))
    x = setup.x0.copy()
    for t in range(300):
        u = pol2.decide(Observation(t, x, r, eye)).u
        x = model.a_times(x) + np.einsum("mij,mj->mi", model.b, u[:, :9])
    assert with_ff < float(np.sum((x - r) ** 2))


def test_new_policies_build_from_the_registry_and_keep_their_budget():
    sc = scenario({"run": {"slots": 400}})
    for name in ("semantic_riccati", "csi_lqr"):
        pol = make_policy(prepare(sc).ctx, name)
        d = pol.decide(Observation(0, np.zeros((4, 9)), np.ones((4, 9)), np.ones((4, 9, 12))))
        assert d.delta.shape == (4,) and d.u.shape == (4, 12)
    s = run(scenario({"leader": {"policy": "csi_lqr", "power": {"average_dbw": 0.0}}, "run": {"slots": 400}})).summary
    assert s["power"]["average_w"] <= 1.0 + 10.0 / 400 + 1e-9


def test_semantic_decisions_unchanged_by_the_hooks():
    """semantic's problem() is the one-step drift: F = kappa B Hhat, c = A x - G r."""
    setup, obs = riccati_case({"leader": {"policy": "semantic"}})
    pol = SemanticPolicy(setup.ctx)
    f, c = pol.problem(obs)
    np.testing.assert_array_equal(c, predicted_error(setup.model, obs))
    np.testing.assert_array_equal(f, pol.kappa * (setup.model.b @ obs.hhat))
    np.testing.assert_array_equal(pol.err_weight, np.einsum("mij,mij->m", setup.model.b, setup.model.b))


def test_riccati_map_is_monotone():
    """The Bellman operator preserves order (P1 <= P2 => T(P1) <= T(P2)): why value iteration from I converges."""
    a, b = random_system(2, 11)
    p1 = np.eye(18)
    p2 = p1 + 0.5 * np.ones((18, 18)) + np.eye(18)
    t1 = riccati_map(p1, a, 3.0 * b, b, 0.01, 0.5, 0.8)
    t2 = riccati_map(p2, a, 3.0 * b, b, 0.01, 0.5, 0.8)
    assert np.min(np.linalg.eigvalsh(t2 - t1)) >= -1e-10


def test_full_coupling_weighs_the_next_error_with_the_whole_p():
    """``riccati.coupling = 'full'`` (the ablation): h = [P c]_m + g [S r]_m with the whole 9M x 9M P, not its
    diagonal blocks; the factored problem (L^T F, L^-1 h) gives F^T h and F^T P_mm F, which fix the ridge solution."""
    setup, obs = riccati_case({"leader": {"riccati": {"coupling": "full"}}})
    pol = SemanticRiccatiPolicy(setup.ctx)
    blocked = SemanticRiccatiPolicy(riccati_case()[0].ctx)
    f_fact, c_fact = pol.problem(obs)
    p, s = pol.solution.p, pol.s
    c = predicted_error(setup.model, obs)
    h = (p @ c.reshape(-1) + setup.model.target_gain * (s @ obs.r.reshape(-1))).reshape(3, 9)
    f = pol.kappa * (setup.model.b @ obs.hhat)
    for m in range(3):
        pmm = p[9 * m:9 * m + 9, 9 * m:9 * m + 9]
        np.testing.assert_allclose(f_fact[m].T @ c_fact[m], f[m].T @ h[m], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(f_fact[m].T @ f_fact[m], f[m].T @ pmm @ f[m], rtol=1e-9, atol=1e-9)
    # the coupling matters: the block-diagonal default gives another h
    _, c_block = blocked.problem(obs)
    assert not np.allclose(c_block, c_fact)
