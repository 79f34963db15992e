"""Baselines 1-3: pole placement, Riccati gain, triggers, periods; the power limiter; Theorem 3."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from conftest import scenario
from groundstation.lab.engine import prepare, run
from groundstation.policies import Decision, Observation, make_policy
from groundstation.policies.base import Budget
from groundstation.policies.baselines import (LqrPolicy, PidPolicy, _StateTrigger, lqr_gain, pid_coefficients,
                                              static_channel)
from groundstation.policies.power import PowerLimiter
from groundstation.record.stability import theorem3_value


@pytest.mark.parametrize("poles", [(0.5, 0.4, 0.3), (0.0, 0.0, 0.0), (0.9, -0.2, 0.1)])
def test_pid_coefficients_place_the_poles(poles):
    kp, ki, kd = pid_coefficients(poles)
    a = kp + ki + kd
    loop = np.array([[a, ki, -kd], [1.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(loop)), np.sort_complex(np.array(poles, complex)),
                               atol=1e-6)


def test_pid_nominal_closed_loop_has_the_placed_poles():
    """With H_s = I and N_t >= 9 the augmented nominal loop [e, S, e_prev] has exactly the poles."""
    sc = scenario({"swarm": {"followers": 2}, "leader": {"policy": "periodic_pid", "power": {"average_dbw": None}}})
    setup = prepare(sc)
    pid = PidPolicy(setup.ctx, triggered=False)
    n = 18
    a = setup.model.dense_a()
    bs = scipy.linalg.block_diag(*[setup.model.b[i] @ static_channel("identity", 12) for i in range(2)])
    bp = scipy.linalg.block_diag(*pid.bs_pinv)
    kp_mat = bp @ (pid.kp * np.eye(n) - a)
    # u = Kp e + Ki S_t + Kd (e - e_prev), S_t = S_{t-1} + e: state (e, S_{t-1}, e_prev)
    g_e = kp_mat + bp * (pid.ki + pid.kd)
    top = np.hstack([a + bs @ g_e, bs @ (pid.ki * bp), -bs @ (pid.kd * bp)])
    loop = np.vstack([top, np.hstack([np.eye(n), np.eye(n), np.zeros((n, n))]),
                      np.hstack([np.eye(n), np.zeros((n, n)), np.zeros((n, n))])])
    eig = np.sort(np.abs(np.linalg.eigvals(loop)))
    expected = np.sort(np.repeat(np.abs(np.array(sc.leader.baselines.poles)), n))
    np.testing.assert_allclose(eig, expected, atol=1e-5)


def test_periodic_pid_transmits_every_ceil_m_over_2_slots():
    sc = scenario({"swarm": {"followers": 5}, "leader": {"policy": "periodic_pid"}, "run": {"slots": 30}})
    res = run(sc)
    slots_with_tx = np.nonzero(res.log.delta.any(axis=1))[0]
    np.testing.assert_array_equal(slots_with_tx, np.arange(0, 30, 3))
    assert res.log.delta[slots_with_tx].all()


def test_state_trigger_rules():
    class Ctx:  # the trigger needs sigma_m and the rule only
        pass

    sc = scenario({"swarm": {"followers": 2}, "leader": {"baselines": {"sigma": [0.5, 2.0]}}})
    setup = prepare(sc)
    trig = _StateTrigger(setup.ctx)
    e0 = np.ones((2, 9))
    assert trig(e0).all()  # first slot always transmits
    e1 = 2.0 * e0  # change^2 = ||e0||^2 = 18, level = sigma * 72: follower 1 (0.5): 18 <= 36 yes; 2: yes
    np.testing.assert_array_equal(trig(e1), [True, True])
    e2 = -1.0 * e0  # from e1: change^2 = 9 * 18 = 162, ||e2||^2 = 18: 162 <= 9 no, 162 <= 36 no
    np.testing.assert_array_equal(trig(e2), [False, False])
    sc = scenario({"swarm": {"followers": 2}, "leader": {"baselines": {"sigma": 1.0, "trigger_rule": "conventional"}}})
    trig = _StateTrigger(prepare(sc).ctx)
    trig(e0)
    np.testing.assert_array_equal(trig(e0 * 1.01), [False, False])
    np.testing.assert_array_equal(trig(-e0), [True, True])


def test_lqr_gain_solves_the_riccati_equation_and_stabilises():
    rng = np.random.default_rng(0)
    a = rng.standard_normal((6, 6))
    b = rng.standard_normal((6, 3))
    k = lqr_gain(a, b, 2.0, 0.5)
    p = scipy.linalg.solve_discrete_are(a, b, 2.0 * np.eye(6), 0.5 * np.eye(3))
    residual = a.T @ p @ a - p - a.T @ p @ b @ k + 2.0 * np.eye(6)
    assert np.max(np.abs(residual)) < 1e-8 * np.max(np.abs(p))
    assert np.max(np.abs(np.linalg.eigvals(a - b @ k))) < 1.0


def test_lqr_policy_on_the_nominal_channel_is_stabilising():
    sc = scenario({"swarm": {"followers": 3, "a_spectral_radius": 1.5},
                   "leader": {"policy": "triggered_lqr", "power": {"average_dbw": None}}})
    pol = LqrPolicy(prepare(sc).ctx)
    setup = prepare(sc)
    bs = scipy.linalg.block_diag(*[setup.model.b[i] @ static_channel("identity", 12) for i in range(3)])
    assert np.max(np.abs(np.linalg.eigvals(setup.model.dense_a() - bs @ pol.gain))) < 1.0


def test_limiter_peak_and_token_bucket():
    lim = PowerLimiter(Budget("per_follower", average_w=1.0, peak_w=4.0), followers=2, bucket_slots=3)
    u = np.array([[3.0, 0.0], [0.5, 0.0]])  # 9 W and 0.25 W demanded every slot
    spent = []
    for _ in range(200):
        d = lim.apply(Decision(np.array([True, True]), u))
        spent.append(np.sum(d.u ** 2, axis=1))
    spent = np.array(spent)
    assert spent.max() <= 4.0 + 1e-12  # peak
    assert spent[:, 0].mean() <= 1.0 + 3.0 / 200 + 1e-9  # average plus the initial full bucket
    np.testing.assert_allclose(spent[:, 1], 0.25)  # under budget: untouched
    total = PowerLimiter(Budget("total", average_w=None, peak_w=1.0), followers=2, bucket_slots=1)
    d = total.apply(Decision(np.array([True, True]), u))
    assert np.sum(d.u ** 2) == pytest.approx(1.0)
    np.testing.assert_allclose(d.u[1, 0] / d.u[0, 0], 0.5 / 3.0)  # one common factor keeps proportions


@pytest.mark.parametrize("policy", ["paper", "periodic_pid", "triggered_pid", "triggered_lqr"])
def test_budgeted_runs_respect_the_average(policy):
    sc = scenario({"leader": {"policy": policy, "power": {"average_dbw": 0.0}}, "run": {"slots": 400}})
    s = run(sc).summary
    # the token bucket holds every slot the run completed, diverged or not: P_avg plus the full bucket's 10 slots
    n = s["slots_completed"]
    assert n > 0 and s["transmission_rate_mean"] > 0 and s["power"]["average_w"] > 0
    assert s["power"]["average_w"] <= 1.0 + 10.0 / n + 1e-9
    assert s["power"]["within_average_budget"] is (s["power"]["average_w"] <= 1.0 * (1 + 1e-6))


def test_theorem3_value():
    ranks = np.array([9, 9, 9])
    assert theorem3_value(np.array([True, True, True]), ranks) == 1.0  # M >= 2: always 1
    assert theorem3_value(np.array([True]), np.array([9])) == 0.0
    assert theorem3_value(np.array([False]), np.array([9])) == 1.0
    assert theorem3_value(np.array([True]), np.array([4])) == 1.0


def test_idle_policy_never_transmits():
    res = run(scenario({"leader": {"policy": "idle"}, "run": {"slots": 50}}))
    assert not res.log.delta.any() and res.summary["power"]["average_w"] == 0.0


def test_every_policy_builds_from_the_registry():
    sc = scenario()
    for name in ["paper", "semantic", "periodic_pid", "triggered_pid", "triggered_lqr", "idle"]:
        pol = make_policy(prepare(sc).ctx, name)
        obs = Observation(0, np.zeros((4, 9)), np.ones((4, 9)), np.ones((4, 9, 12)))
        d = pol.decide(obs)
        assert d.delta.shape == (4,) and d.u.shape == (4, 12)


@pytest.mark.parametrize("feedforward", [False, True])
def test_lqr_decision_is_the_dare_gain_and_the_nominal_feedforward(feedforward):
    """Baseline 3's u = -K_g e (+ the nominal feed-forward -(B_s)^+ (A - G) r), K_g from scipy's DARE solution of
    (A, B_s, q I, r I), recomputed here; the first slot transmits to everyone (the trigger's first slot)."""
    sc = scenario({"swarm": {"followers": 3, "target_gain": 0.9},
                   "leader": {"policy": "triggered_lqr", "power": {"average_dbw": None},
                              "baselines": {"feedforward": feedforward, "lqr_q": 2.0, "lqr_r": 0.5,
                                            "trigger_rule": "conventional"}}})
    setup = prepare(sc)
    pol = LqrPolicy(setup.ctx)
    a = setup.model.dense_a()
    bs = scipy.linalg.block_diag(*[setup.model.b[i] @ np.eye(9, 12) for i in range(3)])
    p = scipy.linalg.solve_discrete_are(a, bs, 2.0 * np.eye(27), 0.5 * np.eye(36))
    k = np.linalg.solve(0.5 * np.eye(36) + bs.T @ p @ bs, bs.T @ p @ a)
    rng = np.random.default_rng(4)
    x, r = rng.standard_normal((3, 9)), rng.standard_normal((3, 9))
    u = -k @ (x - r).reshape(-1)
    if feedforward:
        u = u - np.linalg.pinv(bs) @ (a - 0.9 * np.eye(27)) @ r.reshape(-1)
    d = pol.decide(Observation(0, x, r, np.ones((3, 9, 12))))
    assert d.delta.all()
    np.testing.assert_allclose(d.u, u.reshape(3, 12), rtol=1e-7, atol=1e-9)
    # a slot where the (conventional) trigger keeps everyone silent, the error having barely changed: u is zero
    d2 = pol.decide(Observation(1, x + 1e-9, r, np.ones((3, 9, 12))))
    assert not d2.delta.any() and not d2.u.any()


def test_an_unstabilisable_baseline_design_says_so():
    from groundstation.policies.baselines import BaselineDesignError

    with pytest.raises(BaselineDesignError, match="baseline 3: the Riccati equation has no stabilising solution"):
        lqr_gain(2.0 * np.eye(3), np.zeros((3, 1)), 1.0, 1.0)
