"""The quadrotor's estimator-error model (swarm_sim.estimator): its statistics against its law, determinism, what
the controller sees, the scenario keys, and that the code's constants are the calibration file's model."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.linalg import expm

from conftest import scenario
from net_helpers import ROOT
from swarm_sim.estimator_error import (CLOSED_LOOP_SCALE, PX4_SIH, PX4_SIH_FIT, AxisError, EstimatorError,
                                      EstimatorNoise)
from swarm_sim.quadrotor import Constants, QuadrotorBatch, Target, control, prepare, rotation
from swarm_sim.quadrotor_params import QuadrotorParams, airframe
from swarm_sim.quadrotor_plant import QuadrotorPlant, scenario_batch

H = 0.004
K = 4000  # independent followers: across them, the error at one time is an iid sample of the process
Z = 4.5  # tolerances: 4.5 standard errors of the estimate at K samples (a false alarm about once in 10^5 checks)


def _model_cov(model: EstimatorError) -> np.ndarray:
    """The stationary covariance (9 x 9, layout [p, v, rates]) from the law."""
    cov = np.zeros((9, 9))
    for i, ax in enumerate((model.north, model.east, model.down)):
        cov[np.ix_((i, 3 + i), (i, 3 + i))] = ax.covariance
    for j in range(3):
        cov[6 + j, 6 + j] = model.rate_std[j] ** 2
    return cov


def _model_lagged(model: EstimatorError, lag_s: float) -> np.ndarray:
    """E[e(t + lag) e(t)^T] from the law: expm(F lag) P per axis, exp(-lag / tau) sigma^2 per rate."""
    out = np.zeros((9, 9))
    for i, ax in enumerate((model.north, model.east, model.down)):
        out[np.ix_((i, 3 + i), (i, 3 + i))] = expm(ax.f_matrix * lag_s) @ ax.covariance
    for j in range(3):
        out[6 + j, 6 + j] = math.exp(-lag_s / model.rate_tau_s[j]) * model.rate_std[j] ** 2
    return out


@pytest.fixture(scope="module")
def samples():
    noise = EstimatorNoise(PX4_SIH, H, seed=3, followers=range(K))
    out = {0: noise.at(0).copy()}
    for steps in (5, 250, 500):  # 0.02 s (the rates' scale), 1 s and 2 s (the position and velocity errors')
        out[steps] = noise.at(steps).copy()
    return out


def test_stationary_spread_and_correlations_follow_the_law(samples):
    cov = _model_cov(PX4_SIH)
    e = samples[0]
    for i in range(9):  # std: standard error sigma / sqrt(2K) for a normal sample
        sigma = math.sqrt(cov[i, i])
        assert abs(np.std(e[i]) / sigma - 1.0) < Z / math.sqrt(2 * K), (i, np.std(e[i]), sigma)
    for i in range(3):  # position-velocity correlation: standard error (1 - rho^2) / sqrt(K)
        rho = cov[i, 3 + i] / math.sqrt(cov[i, i] * cov[3 + i, 3 + i])
        got = np.corrcoef(e[i], e[3 + i])[0, 1]
        assert abs(got - rho) < Z * (1 - rho ** 2) / math.sqrt(K), (i, got, rho)
    # and nothing correlates across axes (the law has no such term)
    assert abs(np.corrcoef(e[0], e[1])[0, 1]) < Z / math.sqrt(K)


@pytest.mark.parametrize("steps", [5, 250, 500])
def test_autocorrelation_at_a_lag_follows_the_law(samples, steps):
    cov, lagged = _model_cov(PX4_SIH), _model_lagged(PX4_SIH, steps * H)
    e0, e1 = samples[0], samples[steps]
    pairs = [(i, i) for i in range(9)] + [(i, 3 + i) for i in range(3)]  # e_i(t + lag) with e_j(t)
    for i, j in pairs:
        rho = lagged[i, j] / math.sqrt(cov[i, i] * cov[j, j])
        if i >= 6 and steps > 5:
            continue  # the rates' correlation time is 14 ms: nothing left to test at 1 s
        got = np.corrcoef(e1[i], e0[j])[0, 1]
        assert abs(got - rho) < Z * (1 - rho ** 2) / math.sqrt(K) + 1e-12, (steps, i, j, got, rho)


def test_the_discrete_steps_keep_the_stationary_covariance_for_any_grid():
    cov = _model_cov(PX4_SIH)
    for h in (0.001, 0.004, 0.05, 1.0):
        a, l_, s = PX4_SIH.transition(h)
        np.testing.assert_allclose(a @ cov @ a.T + l_ @ l_.T, cov, atol=1e-12)
        np.testing.assert_allclose(s @ s.T, cov, atol=1e-12)
    a1, _, _ = PX4_SIH.transition(0.004)
    a2, _, _ = PX4_SIH.transition(0.008)
    np.testing.assert_allclose(a1 @ a1, a2, atol=1e-12)


def test_a_follower_draws_the_same_error_wherever_it_is_hosted():
    together = EstimatorNoise(PX4_SIH, H, seed=11, followers=[0, 1, 2])
    alone = EstimatorNoise(PX4_SIH, H, seed=11, followers=[2])
    for index in (0, 1, 300, 1000):  # across chunk refills too (256 steps)
        np.testing.assert_array_equal(together.at(index)[:, 2], alone.at(index)[:, 0])
    other = EstimatorNoise(PX4_SIH, H, seed=12, followers=[2])
    assert not np.array_equal(other.at(1000), alone.at(1000))
    with pytest.raises(ValueError, match="asked after"):
        alone.at(10)


def _error(batch: QuadrotorBatch) -> np.ndarray:
    return batch.estimator_error()


def test_the_estimate_is_the_state_plus_the_error():
    batch = QuadrotorBatch(airframe("sih_quadx"), 3, estimator=PX4_SIH, seed=1)
    batch.advance(0.3, Target.from_fields(np.zeros((3, 9))), np.zeros(3, dtype=bool), np.zeros(3, dtype=bool))
    e, est = batch.estimator_error(), batch.estimate()
    np.testing.assert_array_equal(est.position, batch.position + e[:, 0:3])
    np.testing.assert_array_equal(est.velocity, batch.velocity + e[:, 3:6])
    np.testing.assert_array_equal(est.body_rates, batch.body_rates + e[:, 6:9])


def test_the_error_is_a_function_of_time_not_of_how_it_is_stepped():
    p = airframe("sih_quadx")
    a, b = (QuadrotorBatch(p, 2, estimator=PX4_SIH, seed=5) for _ in range(2))
    on = np.ones(2, dtype=bool)
    for batch in (a, b):
        batch.reset(on, position=(0.0, 0.0, -3.0), in_flight=True)
    target = Target.from_fields(np.array([[0.0, 0.0, -3.0] + [0.0] * 6] * 2), yaw=0.0)
    for _ in range(20):
        a.advance(0.05, target, on, on)  # 12 substeps of 4 ms and one of 2 ms
    for _ in range(250):
        b.advance(0.004, target, on, on)
    np.testing.assert_array_equal(_error(a), _error(b))
    assert np.all(np.abs(_error(a)[:, :6]) > 0)


def test_the_controller_acts_on_the_state_plus_the_error():
    p = airframe("sih_quadx")
    c = Constants(p, 3)
    rng = np.random.default_rng(0)
    batch = QuadrotorBatch(p, 3)
    batch.reset(np.ones(3, dtype=bool), position=(0.0, 0.0, -3.0), in_flight=True, velocity=(0.3, -0.2, 0.1),
                body_rates=(0.05, -0.02, 0.01))
    x = batch.full_state().T
    est = rng.normal(scale=0.3, size=(9, 3))
    fly, armed, landed = np.ones(3, dtype=bool), np.ones(3, dtype=bool), np.zeros(3, dtype=bool)
    sp = prepare(c, Target.from_fields(rng.normal(size=(3, 9)), yaw=0.0), fly, armed, landed)
    ang_acc = rng.normal(size=(3, 3))
    shifted = x.copy()
    shifted[0:3] += est[0:3]
    shifted[3:6] += est[3:6]
    shifted[10:13] += est[6:9]
    mine = control(c, x, sp, rotation(x[6:10]), ang_acc, est)
    theirs = control(c, shifted, sp, rotation(x[6:10]), ang_acc)
    for u, v in zip(mine, theirs):
        np.testing.assert_allclose(u, v, rtol=1e-12, atol=1e-12)


def test_an_ideal_estimator_reports_the_state():
    batch = QuadrotorBatch(airframe("sih_quadx"), 2)
    on = np.ones(2, dtype=bool)
    batch.reset(on, position=(1.0, 2.0, -3.0), in_flight=True, velocity=(0.5, 0.0, 0.0))
    batch.advance(0.5, Target.from_fields(np.array([[1.0, 2.0, -3.0] + [0.0] * 6] * 2), yaw=0.0), on, on)
    np.testing.assert_array_equal(_error(batch), 0.0)


def test_scenario_keys_choose_airframe_and_estimator_and_the_engine_and_swarm_sim_draw_alike():
    from swarm_sim.host import build_host
    from swarm_sim.physics import Control

    sc = scenario({"swarm": {"model": "quadrotor", "followers": 3}})
    assert (sc.swarm.airframe, sc.swarm.estimator) == ("sih_quadx", "px4")  # the defaults: PX4 SITL's realism
    x0 = np.zeros((3, 9))
    x0[:, 2] = -2.5
    plant = QuadrotorPlant.for_scenario(sc, x0)
    assert plant.batch.params == airframe("sih_quadx")
    host = build_host(sc, [2])  # follower 2 alone, as `swarm sim --followers 2` hosts it
    idle = [Control(False, False)]
    plant.step(np.tile(x0[:1], (3, 1)))  # one slot (20 ms) in the engine ...
    host.physics.step(idle, 0.02)  # ... and in swarm sim, on the ground
    np.testing.assert_array_equal(_error(plant.batch)[1], _error(host.physics.batch)[0])
    ideal = scenario_batch(scenario({"swarm": {"model": "quadrotor", "estimator": "ideal", "airframe": "x500"}}), [0])
    assert ideal.params == QuadrotorParams()
    np.testing.assert_array_equal(_error(ideal), 0.0)


def test_bad_models_and_airframes_are_refused():
    ok = PX4_SIH.north
    with pytest.raises(ValueError, match="north: F is not stable"):
        EstimatorError(AxisError((0.1, 0.0, 0.0, -1.0), ok.q), PX4_SIH.east, PX4_SIH.down, (0.1,) * 3, (0.01,) * 3)
    with pytest.raises(ValueError, match="east: Q is not positive semi-definite"):
        EstimatorError(ok, AxisError(ok.f, (0.001, 0.01, 0.001)), PX4_SIH.down, (0.1,) * 3, (0.01,) * 3)
    with pytest.raises(ValueError, match="rate_tau_s"):
        EstimatorError(ok, PX4_SIH.east, PX4_SIH.down, (0.1,) * 3, (0.01, 0.0, 0.01))
    with pytest.raises(ValueError, match="unknown airframe 'x5000'"):
        airframe("x5000")
    with pytest.raises(ValueError, match="follower numbers"):
        QuadrotorBatch(QuadrotorParams(), 2, estimator=PX4_SIH, followers=[0])


def test_px4_sih_is_the_model_of_the_calibration_file():
    """The constants in swarm_sim/estimator_error.py are docs/data/px4_calibration.json's model, to the digits written,
    and the default is that fit scaled by the file's closed-loop scale: PX4's hover wander (estimate - setpoint) over
    the fit's on the same flight, axis by axis, which the fit scaled by it reproduces (the closed loop is linear in
    the error's size)."""
    cal = json.loads((ROOT / "docs" / "data" / "px4_calibration.json").read_text())
    model = cal["model"]
    for j, ax in enumerate("ned"):
        key = f"hover_est_minus_sp_std_{ax}"
        ratio = cal["px4_summary"][key]["mean"] / cal["sim_summary"][key]["mean"]
        assert cal["closed_loop_scale"][ax] == pytest.approx(ratio, rel=1e-12)
        assert CLOSED_LOOP_SCALE[j] == pytest.approx(ratio, abs=1e-3)  # to the digits written
        assert cal["sim_summary_closed_loop"][key]["mean"] == pytest.approx(cal["px4_summary"][key]["mean"], rel=0.05)
    assert PX4_SIH == PX4_SIH_FIT.scaled(*CLOSED_LOOP_SCALE)
    assert PX4_SIH.east.std_p == pytest.approx(CLOSED_LOOP_SCALE[1] * PX4_SIH_FIT.east.std_p)
    assert PX4_SIH.east.corr == pytest.approx(PX4_SIH_FIT.east.corr)
    for name, ax in (("n", PX4_SIH_FIT.north), ("e", PX4_SIH_FIT.east), ("d", PX4_SIH_FIT.down)):
        np.testing.assert_allclose(ax.f, np.ravel(model[name]["F"]), rtol=5e-3, atol=5e-4)
        np.testing.assert_allclose(ax.q, model[name]["Q"], rtol=5e-3, atol=5e-6)
    for j, name in enumerate(("roll", "pitch", "yaw")):
        assert PX4_SIH_FIT.rate_std[j] == pytest.approx(model[f"rate_{name}"]["std"], rel=5e-3)
        assert PX4_SIH_FIT.rate_tau_s[j] == pytest.approx(model[f"rate_{name}"]["tau_s"], rel=5e-3)


def test_in_process_plant_reports_heights_as_the_leader_measures_them_with_the_rangefinder():
    """With `leader.flight.height_reference = "rangefinder"` the leader's ground moves towards each DISTANCE_SENSOR
    reading (10 Hz), so it sees the true height but for the estimator's fast height error, and it sends setpoints
    above that ground; with "ground" it keeps the ground the estimate read when the vehicle stood there (here: the
    error at the start).  The in-process plant does the same, reading by reading."""
    from mavwire.vehicle_frame import RANGE_TAU_S

    x0 = np.zeros((2, 9))
    x0[:, 2] = -2.5
    hold = np.tile(x0[:1], (2, 1))
    plants = {}
    for ref in ("ground", "rangefinder"):
        sc = scenario({"swarm": {"model": "quadrotor", "followers": 2}, "run": {"seed": 4, "slot_ms": 50},
                       "leader": {"flight": {"height_reference": ref}}})
        plants[ref] = QuadrotorPlant.for_scenario(sc, x0)
    rf, gr = plants["rangefinder"], plants["ground"]
    assert rf.range_period == pytest.approx(0.1) and gr.range_period is None
    g0 = rf.ground.copy()  # the estimate's height error at the start: the ground both begin with
    np.testing.assert_allclose(g0, _error(rf.batch)[:, 2], rtol=0, atol=1e-12)
    seen = {"ground": [], "rangefinder": []}
    for slot in range(400):
        for ref, p in plants.items():
            before = p.ground.copy()
            x = p.step(hold)
            truth_z = p.batch.position[:, 2]
            seen[ref].append(x[:, 2] - truth_z)  # what the leader's height is off by
            if ref == "rangefinder":
                if slot % 2 == 0:  # t = 0.05, 0.15, ...: no reading in this slot
                    np.testing.assert_array_equal(p.ground, before)
                else:  # one reading at the slot's end: a third of the way to z_est + true height (level flight)
                    z_est = p.batch.estimate().position[:, 2]
                    q = p.batch.quaternion
                    cos_tilt = 1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2)
                    d = np.round(-truth_z / cos_tilt * 100.0) / 100.0
                    np.testing.assert_allclose(p.ground, before + (0.1 / RANGE_TAU_S) * (z_est + d * cos_tilt - before),
                                               rtol=0, atol=1e-12)
    np.testing.assert_array_equal(gr.ground, g0)  # "ground": never moves
    off_g, off_r = np.array(seen["ground"][100:]), np.array(seen["rangefinder"][100:])
    # with the ground kept, the leader's height is off by the error's change since the start (std ~0.3 m); with
    # the rangefinder only by its fast part: the error moves at most ~0.2 m/s, so about 0.2 * 0.3 s
    assert np.sqrt(np.mean(off_g ** 2)) > 0.1
    assert np.sqrt(np.mean(off_r ** 2)) < 0.3 * np.sqrt(np.mean(off_g ** 2))
    assert np.max(np.abs(off_r)) < 0.15


def test_in_process_plant_flies_setpoints_above_the_ground_of_when_they_were_sent():
    """A setpoint goes out in the vehicle's frame, its height above the ground the leader measured then; a vehicle
    that hears nothing keeps flying the last one it got, in the frame it came in."""
    x0 = np.zeros((2, 9))
    x0[:, 2] = -2.5
    sc = scenario({"swarm": {"model": "quadrotor", "followers": 2}, "run": {"seed": 1, "slot_ms": 50}})
    p = QuadrotorPlant.for_scenario(sc, x0)
    sp = np.tile(x0[:1], (2, 1))
    p.step(sp)
    first = p._local.copy()
    np.testing.assert_allclose(first[:, 2], -2.5 + p.ground, rtol=0, atol=1e-15)
    for _ in range(20):  # the ground moves with the readings; follower 1 gets new setpoints, follower 2 does not
        p.step(sp, fresh=np.array([True, False]))
    np.testing.assert_allclose(p._local[0, 2], -2.5 + p.ground[0], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(p._local[1], first[1])
    assert p._local[0, 2] != first[0, 2]
