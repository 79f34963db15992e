"""``semantic``'s total cap (one common price for every follower) and the warm start of a total budget, under loss:
single examples of the laws ``test_properties.py`` checks on many inputs (the mutation pass of issue 17 runs these,
not the hypothesis properties, for every mutant).

Oracles: stationarity ``F^T (c + F u) + nu u = 0`` (one nu for all served followers), the cap itself, the gain
written out, ``||c||^2 - ||c + F u||^2 - nu ||u||^2``, with ``numpy.linalg.solve``.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from conftest import scenario
from groundstation.lab.engine import prepare
from groundstation.policies import Observation
from groundstation.policies.semantic import EigenRidge, SemanticPolicy
from link.csi import estimate

LOSSY = {"channel": {"loss": {"kind": "bernoulli", "p": 0.2}, "noise_only_when_received": False}}


def case(power, p_on=0.0, m=4, seed=3):
    sc = scenario({**LOSSY, "swarm": {"followers": m}, "run": {"seed": seed},
                   "leader": {"p_on": p_on, "gamma": 0.05, "power": power}})
    setup = prepare(sc)
    rng = np.random.default_rng(seed)
    d = setup.draws.slot(0)
    obs = Observation(0, rng.standard_normal((m, 9)) * 3.0, rng.standard_normal((m, 9)),
                      estimate(sc.channel, d.fading, d.pilot_noise))
    return setup, obs


def prices(f, c, u):
    """nu of each row from stationarity: nu = -u . F^T (c + F u) / ||u||^2."""
    g = np.einsum("kij,ki->kj", f, c + np.einsum("kij,kj->ki", f, u))
    return -np.sum(g * u, 1) / np.sum(u * u, 1)


def direct_ridge(f, c, nu):
    return np.stack([-np.linalg.solve(f[k].T @ f[k] + nu[k] * np.eye(f.shape[2]), f[k].T @ c[k])
                     for k in range(len(f))])


@pytest.mark.parametrize("cap_dbw", [-3.0, 3.0])
def test_a_binding_total_cap_is_one_price_for_all_and_spends_the_cap(cap_dbw):
    """p_d = 0.8: the total is on the cap, every served follower's u is the ridge solution at its own price lam_m plus
    one common extra mu / p_d > 0, and mu is the smallest: 1e-6 lower, the same followers would spend more."""
    setup, obs = case({"scope": "total", "average_dbw": None, "peak_dbw": cap_dbw})
    pol = SemanticPolicy(setup.ctx)
    assert pol.p_d == pytest.approx(0.8)
    f, c = pol.problem(obs)
    lam = pol.err_var * pol.err_weight + pol.price() / pol.p_d
    cap = 10 ** (cap_dbw / 10)
    free = direct_ridge(f, c, lam)
    assert np.sum(free * free) > 2 * cap  # the cap binds
    d = pol.decide(obs)
    assert d.delta.all()  # P_on = 0, noise in every slot: every follower with a gain is served
    power = np.sum(d.u ** 2, 1)
    assert power.sum() == pytest.approx(cap, rel=1e-9)
    extra = prices(f, c, d.u) - lam  # mu / p_d, one for all
    assert np.all(extra > 0)
    np.testing.assert_allclose(extra, extra[0], rtol=1e-7)
    np.testing.assert_allclose(d.u, direct_ridge(f, c, lam + extra[0]), rtol=1e-8, atol=1e-12)
    below = direct_ridge(f, c, lam + extra[0] * (1 - 1e-6))
    assert np.sum(below * below) > cap


def test_followers_not_served_under_a_total_cap_spend_nothing_of_it():
    """P_on between the followers' gains: the unserved ones put nothing on the cap, the served ones spend it all."""
    setup, obs = case({"scope": "total", "average_dbw": None, "peak_dbw": 0.0})
    pol = SemanticPolicy(setup.ctx)
    f, c = pol.problem(obs)
    nu = prices(f, c, pol.decide(obs).u)
    gain = pol.p_d * EigenRidge(f, c).lagrangian_gain(nu)
    p_on = float(np.sort(gain)[0] + np.sort(gain)[1]) / 2  # above the smallest gain only (at the price with all)
    setup2, _ = case({"scope": "total", "average_dbw": None, "peak_dbw": 0.0}, p_on=p_on)
    d = SemanticPolicy(setup2.ctx).decide(obs)
    assert 0 < d.delta.sum() < len(d.delta)
    assert np.sum(d.u ** 2) == pytest.approx(1.0, rel=1e-9)
    assert np.all(d.u[~d.delta] == 0.0)


def test_the_warm_start_of_a_total_budget_under_loss_spends_it_in_the_first_slot():
    """The queue starts at V mu with mu the common extra price (per watt, before the division by p_d) at which slot 0
    spends the average budget: with p_d = 0.8 slot 0 spends exactly the budget."""
    setup, obs = case({"scope": "total", "average_dbw": -3.0})
    pol = SemanticPolicy(setup.ctx)
    d = pol.decide(obs)
    assert d.delta.all()
    assert np.sum(d.u ** 2) == pytest.approx(10 ** -0.3, rel=1e-6)
    assert pol.price()[0] > 0.05  # the queue prices the budget


def test_the_lagrangian_gain_is_the_written_out_difference():
    """sum_i s_i chat_i^2 / (s_i + nu) = ||c||^2 - ||c + F u||^2 - nu ||u||^2 per row (well conditioned: no
    cancellation to speak of), at different prices per row."""
    rng = np.random.default_rng(6)
    f, c = rng.standard_normal((3, 9, 12)), rng.standard_normal((3, 9))
    nu = np.array([0.1, 1.0, 7.0])
    u = direct_ridge(f, c, nu)
    r = c + np.einsum("kij,kj->ki", f, u)
    written = np.sum(c * c, 1) - np.sum(r * r, 1) - nu * np.sum(u * u, 1)
    np.testing.assert_allclose(EigenRidge(f, c).lagrangian_gain(nu), written, rtol=1e-10)


def test_the_always_trigger_serves_everyone_and_the_gain_trigger_no_one_on_target():
    """``trigger = 'always'``: every follower, even with P_on far above any gain; ``'gain'`` with the swarm on target
    (x = r = 0: c = 0, gain 0) and a zero activation cost (P_on = 0, noise in every slot): no one, since 0 is not
    above 0.  delta is boolean."""
    setup, obs = case({"scope": "per_follower", "average_dbw": None}, p_on=1e6)
    sc = dataclasses.replace(setup.scenario, leader=dataclasses.replace(
        setup.scenario.leader, semantic=dataclasses.replace(setup.scenario.leader.semantic, trigger="always")))
    ctx = dataclasses.replace(setup.ctx, leader=sc.leader)
    d = SemanticPolicy(ctx).decide(obs)
    assert d.delta.dtype == bool and d.delta.all() and np.all(np.sum(d.u ** 2, 1) > 0)
    assert not SemanticPolicy(setup.ctx).decide(obs).delta.any()  # the gain trigger at P_on = 1e6
    setup0, _ = case({"scope": "per_follower", "average_dbw": None})
    zero = Observation(0, np.zeros_like(obs.x), np.zeros_like(obs.r), obs.hhat)
    d0 = SemanticPolicy(setup0.ctx).decide(zero)
    assert d0.delta.dtype == bool and not d0.delta.any() and np.all(d0.u == 0.0)
