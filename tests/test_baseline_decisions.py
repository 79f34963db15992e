"""Baselines 1-3 and csi_lqr decision by decision, against their formulas in docs/policies.md (hand-made inputs)."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from conftest import scenario
from groundstation.lab.engine import prepare
from groundstation.policies import Observation
from groundstation.policies.baselines import PidPolicy, _StateTrigger, pid_coefficients
from groundstation.policies.csi_lqr import CsiLqrPolicy


def ctx_for(extra):
    return prepare(scenario(extra)).ctx


def test_pid_input_is_the_placed_pid_of_the_error_through_the_static_channel():
    """u_m = [B_s^+]_m ((k_p I - A) e + k_i S_t + k_d (e(t) - e(t-1))), S_t = sum_{i <= t} e(i), over three slots."""
    ctx = ctx_for({"swarm": {"followers": 2}, "leader": {"policy": "periodic_pid", "power": {"average_dbw": None},
                                                         "baselines": {"period": 1, "poles": [0.5, 0.4, 0.3]}}})
    pol = PidPolicy(ctx, triggered=False)
    kp, ki, kd = pid_coefficients((0.5, 0.4, 0.3))
    bs_pinv = np.linalg.pinv(ctx.model.b @ np.eye(9, 12))  # (M, N_t, 9)
    rng = np.random.default_rng(3)
    r = rng.standard_normal((2, 9))
    xs = [rng.standard_normal((2, 9)) for _ in range(3)]
    total, prev = np.zeros((2, 9)), None
    for t, x in enumerate(xs):
        e = x - r
        total = total + e
        prev = e if prev is None else prev
        v = kp * e - ctx.model.a_times(e) + ki * total + kd * (e - prev)
        d = pol.decide(Observation(t, x, r, np.ones((2, 9, 12))))
        assert d.delta.all()  # period 1: every slot
        np.testing.assert_allclose(d.u, np.einsum("mij,mj->mi", bs_pinv, v), rtol=1e-9, atol=1e-12)
        prev = e


def test_periodic_pid_is_silent_between_its_periods_and_triggered_pid_follows_its_trigger():
    """Baseline 1 with period 2: slots 0, 2 transmit to everyone, slot 1 to nobody, and a silent follower's u is
    exactly zero.  Baseline 2 (printed rule, sigma = 1): after slot 0, follower m transmits iff
    ||e - e_l||^2 <= sigma ||e||^2; an error that moved far (e -> -3 e) stays silent, whatever the period says."""
    ctx = ctx_for({"swarm": {"followers": 2}, "leader": {"power": {"average_dbw": None},
                                                         "baselines": {"period": 2, "sigma": 1.0}}})
    rng = np.random.default_rng(5)
    x, r = rng.standard_normal((2, 9)), rng.standard_normal((2, 9))
    periodic = PidPolicy(ctx, triggered=False)
    for t, on in [(0, True), (1, False), (2, True)]:
        d = periodic.decide(Observation(t, x, r, np.ones((2, 9, 12))))
        assert d.delta.tolist() == [on, on]
        assert (np.abs(d.u).sum(axis=1) > 0).tolist() == [on, on]
    triggered = PidPolicy(ctx, triggered=True)
    assert triggered.decide(Observation(0, x, r, np.ones((2, 9, 12)))).delta.all()
    far = r - 3.0 * (x - r)  # e -> -3 e: change 16 ||e||^2 > 9 ||e||^2
    d = triggered.decide(Observation(2, far, r, np.ones((2, 9, 12))))  # slot 2: the period would transmit
    assert not d.delta.any() and not d.u.any()


def test_the_scenarios_sigmas_are_the_trigger_constants():
    assert _StateTrigger(ctx_for({"swarm": {"followers": 3}})).sigma.tolist() == [1.0, 2.0, 3.0]  # printed: m
    assert _StateTrigger(ctx_for({"swarm": {"followers": 3}, "leader": {"baselines": {"sigma": 0.25}}})
                         ).sigma.tolist() == [0.25] * 3
    assert _StateTrigger(ctx_for({"swarm": {"followers": 2}, "leader": {"baselines": {"sigma": [0.5, 4.0]}}})
                         ).sigma.tolist() == [0.5, 4.0]


@pytest.mark.parametrize("rule", ["printed", "conventional"])
def test_the_trigger_at_its_boundary_and_its_memory(rule):
    """M = 2, sigma = 0.25 for both.  From e0 = 1 (18 entries) to e1 = 2: change ||e1 - e0||^2 = 18, level
    0.25 ||e1||^2 = 18: equal, so the printed rule (<=) transmits and the conventional one (>) does not."""
    trig = _StateTrigger(ctx_for({"swarm": {"followers": 2},
                                  "leader": {"baselines": {"sigma": 0.25, "trigger_rule": rule}}}))
    e0 = np.ones((2, 9))
    assert trig(e0).all()
    printed = rule == "printed"
    np.testing.assert_array_equal(trig(2 * e0), [printed, printed])
    # the memory is the error at each follower's own last transmission:
    # printed: both sent at e1 = 2; e = 2.1 changes by 0.18 <= 0.25 * 79.38: both again
    # conventional: memory still e0; e = 2.1 changes by 21.78 > 19.845: both (and the memory moves to 2.1)
    np.testing.assert_array_equal(trig(2.1 * e0), [True, True])
    np.testing.assert_array_equal(trig(2.1 * e0), [printed, printed])  # no change: 0 <= level; 0 > level is false


def test_csi_lqr_affine_law_against_the_dare_and_its_target_term():
    """s = -(R I + B^T P B)^{-1} B^T (P c + g S r), P from scipy's DARE of (A, B, I, R I), and
    S = (I - g A^T L)^{-1} A^T Pi (A - g I) with Pi = P - P B N^{-1} B^T P, L = I - P B N^{-1} B^T,
    N = R I + B^T P B (docs/policies.md, Riccati section 3, p_d = 1, no CSI error: the terms of the Bellman equation
    linear in e, worked out again here); perfect CSI, N_t = 12: the follower receives H Hhat^+ s = s."""
    g, r_w = 0.95, 0.5
    sc = scenario({"swarm": {"followers": 2, "target_gain": g}, "channel": {"csi": "perfect"},
                   "leader": {"policy": "csi_lqr", "csi_lqr": {"input_weight": r_w, "feedforward": True},
                              "power": {"average_dbw": None}}})
    setup = prepare(sc)
    pol = CsiLqrPolicy(setup.ctx)
    a = setup.model.dense_a()
    b = scipy.linalg.block_diag(*setup.model.b)
    eye = np.eye(18)
    p = scipy.linalg.solve_discrete_are(a, b, eye, r_w * eye)
    n = r_w * eye + b.T @ p @ b
    pi = p - p @ b @ np.linalg.solve(n, b.T @ p)
    ell = eye - p @ b @ np.linalg.solve(n, b.T)
    s_mat = np.linalg.solve(eye - g * a.T @ ell, a.T @ pi @ (a - g * eye))
    rng = np.random.default_rng(8)
    x, r = rng.standard_normal((2, 9)), rng.standard_normal((2, 9))
    c = (a @ x.reshape(-1) - g * r.reshape(-1))
    s = -np.linalg.solve(n, b.T @ (p @ c + g * s_mat @ r.reshape(-1)))
    h = setup.draws.slot(0).fading
    d = pol.decide(Observation(0, x, r, h))
    assert d.delta.all()
    np.testing.assert_allclose(np.einsum("mij,mj->mi", h, d.u).reshape(-1), s, rtol=1e-7, atol=1e-9)


def test_every_policy_is_named_for_what_it_is():
    from groundstation.policies import make_policy

    ctx = ctx_for({"leader": {"power": {"average_dbw": None}}})
    assert PidPolicy(ctx, triggered=True).name == "triggered_pid"
    assert PidPolicy(ctx, triggered=False).name == "periodic_pid"
    for name in ("semantic", "paper", "periodic_pid", "triggered_pid", "triggered_lqr", "idle", "semantic_riccati",
                 "csi_lqr"):
        assert make_policy(ctx, name).name == name
