"""The PX4-style quadrotor batch and its hover linearisation: properties, not timings."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from swarm_sim import quadrotor_linear as ql
from swarm_sim.quadrotor import QuadrotorBatch, QuadrotorParams, Target

NAN = np.nan
PARAMS = QuadrotorParams()
SLOT = 0.02


def fields(*rows) -> Target:
    """Target from rows of the nine setpoint fields (NaN = not set), yaw 0."""
    return Target.from_fields(np.array(rows, dtype=float), yaw=0.0)


def fly(batch: QuadrotorBatch, target: Target, seconds: float, armed=None, controlling=None):
    """Advance in slots; returns the per-slot (state9, euler, thrust, landed) histories."""
    k = batch.count
    armed = np.ones(k, dtype=bool) if armed is None else np.asarray(armed)
    controlling = np.ones(k, dtype=bool) if controlling is None else np.asarray(controlling)
    s9, eul, thr, landed = [], [], [], []
    for _ in range(int(round(seconds / SLOT))):
        batch.advance(SLOT, target, armed, controlling)
        s9.append(batch.state9())
        eul.append(batch.euler())
        thr.append(batch.thrust_fraction)
        landed.append(batch.landed)
    return np.array(s9), np.array(eul), np.array(thr), np.array(landed)


def tilt_deg(euler: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.cos(euler[..., 0]) * np.cos(euler[..., 1])))


# ----------------------------------------------------------------------------- equilibria and the ground
def test_hover_is_a_fixed_point():
    b = QuadrotorBatch(PARAMS, 2)
    b.reset([0, 1], position=(3.0, -2.0, -10.0), in_flight=True)
    hold = fields([3, -2, -10, NAN, NAN, NAN, NAN, NAN, NAN], [3, -2, -10, 0, 0, 0, 0, 0, 0])
    s9, _, thr, landed = fly(b, hold, 10.0)
    np.testing.assert_allclose(thr, PARAMS.MPC_THR_HOVER, atol=1e-12)
    np.testing.assert_allclose(s9[-1], np.tile([3, -2, -10, 0, 0, 0, 0, 0, 0], (2, 1)), atol=1e-9)
    assert not landed.any()


def test_disarmed_and_armed_idle_vehicles_sit_on_the_ground():
    b = QuadrotorBatch(PARAMS, 3)
    b.reset([0, 1, 2], position=(1.0, 1.0, 0.0), yaw=0.5)
    hold = fields(*[[1, 1, 0, NAN, NAN, NAN, NAN, NAN, NAN]] * 3)  # a target at ground level asks no takeoff
    s9, eul, thr, landed = fly(b, hold, 5.0, armed=[False, True, True], controlling=[False, False, True])
    np.testing.assert_allclose(s9[:, :, :3], np.broadcast_to([1.0, 1.0, 0.0], s9[:, :, :3].shape), atol=1e-12)
    np.testing.assert_allclose(s9[:, :, 3:], 0.0, atol=1e-12)
    np.testing.assert_allclose(eul[-1], [[0, 0, 0.5]] * 3, atol=1e-12)
    np.testing.assert_allclose(thr[-1], [0.0, PARAMS.MPC_THR_MIN, PARAMS.MPC_THR_MIN], atol=1e-9)
    assert landed.all() and b.ground_contact.all()


def test_a_disarmed_vehicle_falls_and_stops_at_the_ground():
    b = QuadrotorBatch(PARAMS, 1)
    b.reset([0], position=(0.0, 0.0, -2.0), in_flight=True)
    s9, _, thr, landed = fly(b, Target.unset(1), 3.0, armed=[False], controlling=[False])
    assert s9[:, 0, 2].max() <= PARAMS.ground_d_m
    np.testing.assert_allclose(s9[-1, 0], [0, 0, 0, 0, 0, 0, 0, 0, 0], atol=1e-12)
    assert thr[-1, 0] < 1e-9 and landed[-1, 0]


# ----------------------------------------------------------------------------- tracking, PX4 semantics
def test_position_step_from_the_ground_within_the_limits():
    """5 m north, 3 m up from the ground: inside 0.2 m for good within 6 s."""
    b = QuadrotorBatch(PARAMS, 1)
    s9, eul, _, landed = fly(b, fields([5, 0, -3, NAN, NAN, NAN, NAN, NAN, NAN]), 12.0)
    err = np.linalg.norm(s9[:, 0, :3] - [5, 0, -3], axis=1)
    outside = np.nonzero(err >= 0.2)[0]
    assert (outside[-1] + 1) * SLOT <= 6.0
    assert tilt_deg(eul).max() <= PARAMS.MPC_TILTMAX_AIR
    assert np.hypot(s9[:, 0, 3], s9[:, 0, 4]).max() <= PARAMS.MPC_XY_VEL_MAX
    assert (-s9[:, 0, 5]).max() <= PARAMS.MPC_Z_VEL_MAX_UP and s9[:, 0, 5].max() <= PARAMS.MPC_Z_VEL_MAX_DN
    assert not landed[-1, 0]


def test_a_far_target_saturates_at_the_speed_and_tilt_limits():
    b = QuadrotorBatch(PARAMS, 1)
    b.reset([0], position=(0.0, 0.0, -20.0), in_flight=True)
    s9, eul, _, _ = fly(b, fields([200, 0, -20, NAN, NAN, NAN, NAN, NAN, NAN]), 25.0)
    speed = np.hypot(s9[:, 0, 3], s9[:, 0, 4])
    assert tilt_deg(eul).max() <= PARAMS.MPC_TILTMAX_AIR + 0.5  # the setpoint's limit; the vehicle lags it
    assert 0.98 * PARAMS.MPC_XY_VEL_MAX <= speed.max() <= 1.01 * PARAMS.MPC_XY_VEL_MAX
    assert abs(s9[-1, 0, 0] - 200) < 0.2


def test_velocity_only_target_is_tracked():
    b = QuadrotorBatch(PARAMS, 1)
    b.reset([0], position=(0.0, 0.0, -20.0), in_flight=True)
    s9, _, _, _ = fly(b, fields([NAN, NAN, NAN, 2.0, -1.0, 0.5, NAN, NAN, NAN]), 15.0)  # slowest mode ~4.6 s
    np.testing.assert_allclose(s9[-1, 0, 3:6], [2.0, -1.0, 0.5], atol=0.01)


def test_position_nan_on_z_with_velocity_up_climbs_at_that_rate():
    b = QuadrotorBatch(PARAMS, 1)
    b.reset([0], position=(4.0, 1.0, -5.0), in_flight=True)
    s9, _, _, _ = fly(b, fields([4, 1, NAN, NAN, NAN, -1.0, NAN, NAN, NAN]), 5.0)
    assert abs(s9[-1, 0, 5] + 1.0) < 0.01
    np.testing.assert_allclose(s9[-1, 0, :2], [4.0, 1.0], atol=0.01)
    assert s9[-1, 0, 2] < -5.0 - 3.5  # climbed


def test_acceleration_feed_forward_reduces_the_tracking_error():
    """p_sp(t) = a t^2 / 2 north with v_sp = a t: the acceleration field as feed-forward helps."""
    a = 1.0
    b = QuadrotorBatch(PARAMS, 2)
    b.reset([0, 1], position=(0.0, 0.0, -10.0), in_flight=True)
    on = np.ones(2, dtype=bool)
    err = np.zeros(2)
    for i in range(200):
        t = (i + 1) * SLOT
        row = [a * t * t / 2, 0, -10, a * t, 0, 0]
        b.advance(SLOT, fields(row + [a, 0, 0], row + [NAN, NAN, NAN]), on, on)
        err = np.maximum(err, np.abs(b.position[:, 0] - a * t * t / 2))
    assert err[0] < 0.4 * err[1]  # what remains is mostly the (unmodelled by the setpoint) drag


def test_acceleration_only_axes_are_open_loop_accelerations():
    b = QuadrotorBatch(PARAMS, 1)
    b.reset([0], position=(0.0, 0.0, -20.0), in_flight=True)
    fly(b, fields([NAN, NAN, -20, NAN, NAN, NAN, 1.0, -0.5, NAN]), 2.0)
    drag = PARAMS.drag_n_per_m_s / PARAMS.mass_kg
    np.testing.assert_allclose(b.acceleration[0, :2], np.array([1.0, -0.5]) - drag * b.velocity[0, :2], atol=0.02)
    assert abs(b.position[0, 2] + 20) < 0.05


def test_yaw_setpoint_nan_and_yaw_rate():
    b = QuadrotorBatch(PARAMS, 3)
    b.reset([0, 1, 2], position=(0.0, 0.0, -10.0), yaw=0.3, in_flight=True)
    pos = np.tile([0.0, 0.0, -10.0], (3, 1))
    target = Target(pos, np.full((3, 3), NAN), np.full((3, 3), NAN), np.array([1.5, NAN, NAN]),
                    np.array([NAN, NAN, 0.5]))
    fly(b, target, 4.0)
    yaw = b.euler()[:, 2]
    assert abs(yaw[0] - 1.5) < 0.01 and abs(yaw[1] - 0.3) < 1e-6
    assert abs(b.body_rates[2, 2] - 0.5) < 0.01


def test_invalid_setpoint_stops_the_vehicle():
    b = QuadrotorBatch(PARAMS, 1)
    b.reset([0], position=(0.0, 0.0, -10.0), in_flight=True, velocity=(2.0, 0.0, 0.0))
    fly(b, fields([5, NAN, -10, NAN, NAN, NAN, NAN, NAN, NAN]), 15.0)  # x without y: PX4 rejects it
    np.testing.assert_allclose(b.velocity[0], 0.0, atol=0.02)  # velocity hold: the slow PI mode decays


def test_commanded_landing_ends_landed_on_the_ground():
    b = QuadrotorBatch(PARAMS, 1)
    b.reset([0], position=(1.0, 2.0, -3.0), in_flight=True)
    s9, _, thr, landed = fly(b, fields([1, 2, NAN, NAN, NAN, PARAMS.MPC_LAND_SPEED, NAN, NAN, NAN]), 12.0)
    touchdown = np.argmax(s9[:, 0, 2] >= PARAMS.ground_d_m - 1e-9)
    assert 3.0 / PARAMS.MPC_LAND_SPEED / SLOT * 0.9 < touchdown < 3.0 / PARAMS.MPC_LAND_SPEED / SLOT * 1.1
    first = np.argmax(landed[:, 0])
    assert landed[first:, 0].all() and not landed[:touchdown, 0].any()
    assert (first - touchdown) * SLOT >= PARAMS.LNDMC_TRIG_TIME
    np.testing.assert_allclose(s9[-1, 0], [1, 2, 0, 0, 0, 0, 0, 0, 0], atol=1e-9)
    assert thr[-1, 0] == pytest.approx(PARAMS.MPC_THR_MIN)  # landed: idle, as PX4 after landing


# ----------------------------------------------------------------------------- batch and determinism
def _mixed(k_batch: QuadrotorBatch, rows, armed, controlling, starts):
    for k, (pos, in_flight) in enumerate(starts):
        k_batch.reset([k], position=pos, in_flight=in_flight)
    return fly(k_batch, fields(*rows), 3.0, armed, controlling)


def test_batch_results_equal_per_vehicle_results():
    rows = [[200, 0, -20, NAN, NAN, NAN, NAN, NAN, NAN], [5, 0, -3, NAN, NAN, NAN, NAN, NAN, NAN],
            [1, 1, 0, NAN, NAN, NAN, NAN, NAN, NAN], [NAN, NAN, NAN, 1, 1, 3, NAN, NAN, NAN],
            [NAN, 0, -5, 0, NAN, NAN, NAN, NAN, NAN]]
    armed, controlling = [True, True, True, True, False], [True, True, False, True, False]
    starts = [((0, 0, -20), True), ((0, 0, 0), False), ((1, 1, 0), False), ((0, 0, -30), True), ((0, 0, -5), True)]
    together = _mixed(QuadrotorBatch(PARAMS, 5), rows, armed, controlling, starts)
    for k in range(5):
        alone = _mixed(QuadrotorBatch(PARAMS, 1), [rows[k]], [armed[k]], [controlling[k]], [starts[k]])
        for a, b in zip(together, alone):
            np.testing.assert_allclose(a[:, k], b[:, 0], rtol=1e-9, atol=1e-9)


def test_same_inputs_same_run():
    runs = [fly(QuadrotorBatch(PARAMS, 2), fields(*[[3, 4, -5, NAN, NAN, NAN, NAN, NAN, NAN]] * 2), 2.0)
            for _ in range(2)]
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a, b)


def test_advance_splits_any_dt_into_substeps():
    a, b = QuadrotorBatch(PARAMS, 1), QuadrotorBatch(PARAMS, 1)
    for x in (a, b):
        x.reset([0], position=(0.0, 0.0, -3.0), in_flight=True)
    t, on = fields([1, 0, -2, NAN, NAN, NAN, NAN, NAN, NAN]), np.ones(1, dtype=bool)
    a.advance(0.0123, t, on, on)
    for h in (0.004, 0.004, 0.004, 0.0003):
        b.advance(h, t, on, on)
    np.testing.assert_allclose(a.full_state(), b.full_state(), atol=1e-6)


def test_bad_inputs_are_rejected():
    with pytest.raises(ValueError, match="expected"):
        Target(np.zeros((2, 3)), np.zeros((2, 3)), np.zeros((2, 2)), np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError, match="MPC_THR"):
        QuadrotorParams(MPC_THR_HOVER=0.05)
    with pytest.raises(ValueError, match="in_flight"):
        QuadrotorBatch(PARAMS, 1).reset([0], velocity=(1, 0, 0))


# ----------------------------------------------------------------------------- linearisation
@pytest.fixture(scope="module")
def lin():
    return ql.linearize_hover(PARAMS, SLOT)


def test_hover_trim_is_an_equilibrium_of_the_field():
    f = ql._field(PARAMS, np.zeros((1, ql.N_FULL)), np.zeros((1, ql.N_IN)))
    assert np.abs(f).max() == 0.0


def test_closed_loop_is_stable_and_zoh_is_consistent(lin):
    assert np.linalg.eigvals(lin.a_cont).real.max() < -0.1
    assert np.abs(np.linalg.eigvals(lin.a_full)).max() < 1.0
    a2, b2 = ql.discretize(lin.a_cont, lin.b_cont, SLOT / 2)  # two half slots = one slot
    np.testing.assert_allclose(a2 @ a2, lin.a_full, atol=1e-12)
    np.testing.assert_allclose(a2 @ b2 + b2, lin.b_full, atol=1e-12)


def _nonlinear_slot_columns(params: QuadrotorParams, eps: float = 1e-4) -> np.ndarray:
    """Finite-difference one-slot response of x9 to the 9 states and 9 inputs (9, 18), batched."""
    k = 18
    b = QuadrotorBatch(params, k)
    base = np.array([0.0, 0.0, -50.0])
    u = np.tile(np.r_[base, np.zeros(6)], (k, 1))
    for j in range(k):
        d = np.zeros(9)
        if j < 9:
            d[j] = eps
        else:
            u[j, j - 9] += eps
        b.reset([j], position=base + d[:3], in_flight=True, velocity=d[3:6], body_rates=d[6:9])
    on = np.ones(k, dtype=bool)
    b.advance(SLOT, Target.from_fields(u, yaw=0.0), on, on)
    return ((b.state9() - np.r_[base, np.zeros(6)]) / eps).T


@pytest.mark.parametrize("substep, tol", [(0.004, 0.01), (0.0005, 0.002)])
def test_discrete_linearisation_matches_the_nonlinear_model(lin, substep, tol):
    """C [A_d, B_d] restricted to x9 vs a finite-difference slot of QuadrotorBatch.

    Tolerance per output row, relative to the row's largest entry: 1 % at the default 250 Hz
    (the sampled-data controller vs its continuous-time limit), 0.2 % at 2 kHz.
    """
    fd = _nonlinear_slot_columns(dataclasses.replace(PARAMS, substep_s=substep))
    cols = np.r_[0:6, 9:12]
    model = np.concatenate([lin.c_out @ lin.a_full[:, cols], lin.c_out @ lin.b_full], axis=1)
    scale = np.maximum(np.abs(model).max(axis=1, keepdims=True), 1e-12)
    assert (np.abs(fd - model) / scale).max() < tol


def test_reduced_model_is_translation_invariant(lin):
    e = np.zeros((9, 3))
    e[:3] = np.eye(3)
    np.testing.assert_allclose(lin.a[:, :3] + lin.b[:, :3], e, atol=1e-9)


# the numbers reported in docs/models.md ("Linearisation"), rounded up
REPORTED_VS_LINEAR = {"one_step": [0.06, 0.75, 0.70], "horizon": [0.65, 0.65, 0.70]}
REPORTED_VS_NONLINEAR = {"one_step": [0.06, 0.75, 0.72], "horizon": [0.65, 0.65, 0.72]}


def test_reduced_model_meets_the_reported_errors(lin):
    e = lin.fit_error
    assert (e.one_step / e.one_step_scale <= REPORTED_VS_LINEAR["one_step"]).all()
    assert (e.horizon / e.horizon_scale <= REPORTED_VS_LINEAR["horizon"]).all()
    reduced, full = ql.compare_with_nonlinear(lin)
    assert (reduced.one_step / reduced.one_step_scale <= REPORTED_VS_NONLINEAR["one_step"]).all()
    assert (reduced.horizon / reduced.horizon_scale <= REPORTED_VS_NONLINEAR["horizon"]).all()
    assert (full.one_step < reduced.one_step).all() and (full.horizon < reduced.horizon).all()
    assert (full.horizon / full.horizon_scale < 0.15).all()


def test_reduced_model_beats_no_change_and_the_fit_is_deterministic(lin):
    again = ql.linearize_hover(PARAMS, SLOT)
    np.testing.assert_array_equal(again.a, lin.a)
    np.testing.assert_array_equal(again.b, lin.b)
    x = np.random.default_rng(3).standard_normal((5, 9))
    np.testing.assert_allclose(lin.predict(x, x), x @ lin.a.T + x @ lin.b.T)
