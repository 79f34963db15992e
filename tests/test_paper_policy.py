"""Theorem 2: the literal dense form against the exact reduced form, and the reductions themselves."""
from __future__ import annotations

import numpy as np
import pytest

from conftest import scenario
from groundstation.lab.engine import prepare
from groundstation.policies import Observation
from groundstation.policies.paper import PaperPolicy, theorem1_alpha, theorem1_pi


def case(m, n_t, seed, gamma=0.5, p_on=0.0, csi="perfect"):
    sc = scenario({"swarm": {"followers": m, "a_spectral_radius": 1.3}, "channel": {"n_t": n_t, "csi": csi},
                   "leader": {"policy": "paper", "p_on": p_on, "gamma": gamma}, "run": {"seed": seed}})
    setup = prepare(sc)
    rng = np.random.default_rng(seed)
    x, r = rng.standard_normal((m, 9)), rng.standard_normal((m, 9))
    d = setup.draws.slot(0)
    return PaperPolicy(setup.ctx), Observation(0, x, r, d.fading)


@pytest.mark.parametrize("m,n_t", [(2, 12), (3, 9), (3, 6), (5, 12), (8, 16)])
@pytest.mark.parametrize("seed", [0, 1])
def test_dense_and_reduced_agree(m, n_t, seed):
    pol, obs = case(m, n_t, seed)
    dense, reduced = pol.decide_dense(obs), pol.decide_reduced(obs)
    np.testing.assert_array_equal(dense.delta, reduced.delta)
    scale = np.max(np.abs(dense.u))
    np.testing.assert_allclose(reduced.u, dense.u, rtol=0, atol=1e-9 * scale)


@pytest.mark.parametrize("m", [2, 4])
def test_trigger_value_is_norm_pi_e_over_m(m):
    pol, obs = case(m, 12, 3)
    q, trigger, _ = pol.reduced_terms(obs)
    np.testing.assert_allclose(q, 1.0 / m, rtol=1e-14)
    pe = pol.pi_blocks * (obs.x - obs.r)
    np.testing.assert_allclose(trigger, np.sum(pe ** 2) / m, rtol=1e-12)
    # the dense trace, follower by follower
    e = (obs.x - obs.r).ravel()
    sigma, pi = np.outer(e, e), np.diag(pol.pi)
    for i in range(m):
        f = pol.ctx.model.dense_b_hat(i) @ obs.hhat[i]
        s_plus = np.linalg.pinv(m * sigma + pol.gamma * np.linalg.pinv(f @ f.T, rtol=1e-10), rtol=1e-10)
        assert np.trace(pi @ sigma @ s_plus @ sigma @ pi) == pytest.approx(trigger[i], rel=1e-8)


def test_gain_is_independent_of_gamma_for_m_at_least_two():
    a = case(3, 12, 4, gamma=0.01)
    b = case(3, 12, 4, gamma=100.0)
    np.testing.assert_allclose(a[0].decide_reduced(a[1]).u, b[0].decide_reduced(b[1]).u, rtol=1e-12)


@pytest.mark.parametrize("gamma", [0.0, 0.3, 5.0])
def test_single_follower_in_range_uses_sherman_morrison(gamma):
    """M = 1, N_t >= 9: e lies in range(B H), q = s / (1 + s) with s = ||F^T e||^2 / gamma."""
    pol, obs = case(1, 12, 5, gamma=gamma)
    dense, reduced = pol.decide_dense(obs), pol.decide_reduced(obs)
    np.testing.assert_array_equal(dense.delta, reduced.delta)
    np.testing.assert_allclose(reduced.u, dense.u, rtol=1e-7, atol=1e-9 * np.max(np.abs(dense.u)))
    q, _, _ = pol.reduced_terms(obs)
    if gamma == 0.0:
        assert q[0] == 1.0
    else:
        f = pol.ctx.model.b[0] @ obs.hhat[0]
        s = np.sum((f.T @ (obs.x - obs.r)[0]) ** 2) / gamma
        assert q[0] == pytest.approx(s / (1 + s), rel=1e-12)


def test_p_on_switches_transmission_exactly_at_the_trigger():
    pol, obs = case(3, 12, 6)
    _, trigger, _ = pol.reduced_terms(obs)
    pol.p_on = float(trigger[0]) * (1 - 1e-9)
    assert pol.decide_reduced(obs).delta.all()
    pol.p_on = float(trigger[0]) * (1 + 1e-9)
    d = pol.decide_reduced(obs)
    assert not d.delta.any() and not d.u.any()


def test_pi_is_the_smaller_singular_value_and_ties_give_zero():
    a = np.diag([3.0, 1.0, 0.5])
    np.testing.assert_array_equal(theorem1_pi(a, 1.0), [1.0, 0.0, 0.5])
    assert theorem1_alpha(a, 1.0) == pytest.approx(18.0)


def test_dense_form_for_some_followers_and_a_swarm_on_target():
    """``followers`` restricts the dense oracle to those followers (the others stay silent, as the benchmark
    assumes); a swarm exactly on target has trigger Tr(...) = 0, and P_on = 0 is not below 0: no one is served
    (eq. 23's strict inequality), in both forms; delta is boolean in both."""
    pol, obs = case(3, 12, 2)
    full = pol.decide_dense(obs)
    part = pol.decide_dense(obs, followers=[1])
    assert full.delta.dtype == bool and part.delta.dtype == bool and full.delta.all()
    assert part.delta.tolist() == [False, True, False]
    np.testing.assert_array_equal(part.u[1], full.u[1])
    assert np.all(part.u[[0, 2]] == 0.0)
    assert pol.p_on == 0.0
    on_target = Observation(0, obs.r.copy(), obs.r, obs.hhat)
    for dec in (pol.decide_dense(on_target), pol.decide_reduced(on_target)):
        assert dec.delta.dtype == bool and not dec.delta.any() and np.all(dec.u == 0.0)
