"""Flying real vehicles safely, the pure parts: where a PX4 vehicle's ground is in its local frame
(mavwire.vehicle_frame), the safety envelope (mavwire.envelope), what the leader watches during the slots
(groundstation.flight_watch), PX4's STATUSTEXT, and the leader's frames (shared = local + offset)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from mavwire.codec import Codec, Msg, mav
from mavwire.envelope import IGNORE, ClampCounts, Limits, clamp
from mavwire.vehicle_frame import VehicleFrame

VEHICLE = Codec(2, 1)
POSITION_ONLY = 0x0C00 | 0b111111000
ALL_NINE = 0x0C00


def msg(name, **fields):
    return Codec(0, 0).decode(VEHICLE.encode(Msg(name, fields)))[0]


def heartbeat(armed: bool):
    return msg("HEARTBEAT", type=2, autopilot=12, base_mode=29 | (128 if armed else 0), custom_mode=0,
               system_status=3, mavlink_version=3)


def landed(state: int):
    return msg("EXTENDED_SYS_STATE", vtol_state=0, landed_state=state)


def lpn(z: float, t_ms: int = 0):
    return msg("LOCAL_POSITION_NED", time_boot_ms=t_ms, x=0.0, y=0.0, z=z, vx=0.0, vy=0.0, vz=0.0)


def range_down(d_m: float):
    return msg("DISTANCE_SENSOR", time_boot_ms=0, min_distance=10, max_distance=4000,
               current_distance=int(round(d_m * 100)), type=0, id=0, orientation=25, covariance=0)


# -- the ground in the local frame -------------------------------------------------------------------------
def test_ground_is_the_median_local_z_while_landed_and_disarmed_and_is_kept_from_arming_on():
    """PX4's local z of a vehicle at rest is not 0 (measured -0.54..-0.62 on SIH) and jumps now and then: the
    ground is the median of the last 3 s of samples on the ground, disarmed; once armed it no longer moves
    (PX4 still says ON_GROUND while the motors lift it)."""
    f = VehicleFrame(window_s=3.0)
    f.observe(heartbeat(False), 0.0)
    f.observe(landed(mav.MAV_LANDED_STATE_ON_GROUND), 0.0)
    zs = [-0.58, -0.55, -0.61, 3.0, -0.57, -0.60, -0.56]  # one wild sample
    for i, z in enumerate(zs):
        f.observe(lpn(z), 0.5 * i)
    assert f.ground_z == pytest.approx(-0.57, abs=1e-6)  # the median, not the mean (-0.067) nor the last (-0.56)
    assert f.ground_samples_s() == pytest.approx(3.0)
    assert f.height(-3.07) == pytest.approx(2.5, abs=1e-6)
    f.observe(heartbeat(True), 3.1)
    for i in range(5):  # armed, rising, still "on the ground" for PX4's land detector
        f.observe(lpn(-0.6 - 0.2 * i), 3.2 + 0.1 * i)
    assert f.ground_z == pytest.approx(-0.57, abs=1e-6) and f.source == "landed"


def home(z: float):
    return msg("HOME_POSITION", latitude=473977420, longitude=85455940, altitude=489400, x=0.0, y=0.0, z=z,
               q=[1.0, 0.0, 0.0, 0.0], approach_x=0.0, approach_y=0.0, approach_z=0.0)


def test_a_vehicle_first_heard_in_flight_takes_its_ground_from_home_and_a_landed_one_does_not():
    """A channel emulator restarted under flying vehicles never sees them on the ground: the ground is then
    HOME_POSITION's z (PX4 sets home on the ground at arming and keeps it in flight), and without it unknown (its
    setpoints are refused, not guessed).  On the ground, disarmed, home (which PX4 keeps re-setting) is not used."""
    f = VehicleFrame()
    f.observe(heartbeat(True), 0.0)
    f.observe(landed(mav.MAV_LANDED_STATE_IN_AIR), 0.0)
    f.observe(lpn(-2.9), 0.1)
    assert f.ground_z is None and f.height() is None
    f.observe(home(-0.41), 0.2)
    assert f.ground_z == pytest.approx(-0.41, abs=1e-6) and f.source == "home"
    assert f.height() == pytest.approx(2.49, abs=1e-6)
    f.observe(home(-0.9), 0.3)  # once known, a later home does not move it
    assert f.ground_z == pytest.approx(-0.41, abs=1e-6)
    g = VehicleFrame()
    g.observe(heartbeat(False), 0.0)
    g.observe(landed(mav.MAV_LANDED_STATE_ON_GROUND), 0.0)
    g.observe(home(-0.41), 0.1)
    assert g.ground_z is None  # the samples on the ground will say
    g.observe(lpn(-0.35), 0.2)
    assert g.ground_z == pytest.approx(-0.35, abs=1e-6) and g.source == "landed"


def test_the_window_forgets_old_samples_so_a_resting_vehicle_follows_a_jump_of_its_estimate():
    f = VehicleFrame(window_s=1.0)
    f.observe(heartbeat(False), 0.0)
    f.observe(landed(mav.MAV_LANDED_STATE_ON_GROUND), 0.0)
    for i in range(10):
        f.observe(lpn(0.2), 0.1 * i)
    for i in range(20):  # the estimator resets its height by -0.7 m
        f.observe(lpn(-0.5), 1.0 + 0.1 * i)
    assert f.ground_z == pytest.approx(-0.5)


def test_rangefinder_moves_the_ground_with_its_time_constant_and_only_when_level_and_in_range():
    f = VehicleFrame(rangefinder=True, tau_s=0.3)
    f.observe(heartbeat(False), 0.0)
    f.observe(landed(mav.MAV_LANDED_STATE_ON_GROUND), 0.0)
    for i in range(20):
        f.observe(lpn(-0.5), 0.1 * i)
    f.observe(heartbeat(True), 2.0)
    f.observe(landed(mav.MAV_LANDED_STATE_IN_AIR), 2.0)
    # in flight the estimate says 2.0 m above the ground, the rangefinder 2.4 m: the estimate drifted 0.4 m
    t, dt = 2.0, 0.02
    for _ in range(200):  # 4 s of 50 Hz
        t += dt
        f.observe(lpn(-2.5), t)
        f.observe(range_down(2.4), t)
    assert f.source == "rangefinder"
    assert f.ground_z == pytest.approx(-2.5 + 2.4, abs=1e-6)  # converged: exp(-4 / 0.3) ~ 1.6e-6 of 0.4 m
    assert f.height() == pytest.approx(2.4, abs=1e-6)
    # one step of the filter: ground moves by dt / tau of the difference
    before = f.ground_z
    f.observe(lpn(-2.5), t + dt)
    f.observe(range_down(3.4), t + dt)
    assert f.ground_z - before == pytest.approx((dt / 0.3) * (-2.5 + 3.4 - before), rel=1e-9)
    # tilted beyond 20 degrees, or out of range: not used
    before = f.ground_z
    tilt = math.radians(30)
    f.observe(msg("ATTITUDE", time_boot_ms=0, roll=tilt, pitch=0.0, yaw=0.0, rollspeed=0.0, pitchspeed=0.0,
                  yawspeed=0.0), t + 2 * dt)
    f.observe(range_down(5.0), t + 2 * dt)
    assert f.ground_z == before
    f.observe(msg("ATTITUDE", time_boot_ms=0, roll=0.0, pitch=0.0, yaw=0.0, rollspeed=0.0, pitchspeed=0.0,
                  yawspeed=0.0), t + 3 * dt)
    f.observe(range_down(0.05), t + 3 * dt)  # below min_distance (0.1 m)
    assert f.ground_z == before


def test_without_the_rangefinder_option_a_distance_sensor_changes_nothing():
    f = VehicleFrame(rangefinder=False)
    f.observe(heartbeat(False), 0.0)
    f.observe(landed(mav.MAV_LANDED_STATE_ON_GROUND), 0.0)
    f.observe(lpn(-0.3), 0.0)
    f.observe(landed(mav.MAV_LANDED_STATE_IN_AIR), 1.0)
    f.observe(lpn(-3.0), 1.1)
    f.observe(range_down(1.0), 1.1)
    assert f.ground_z == pytest.approx(-0.3) and f.source == "landed"


def test_frame_origin_from_gps_global_origin_else_from_home_less_its_local_position():
    f = VehicleFrame()
    f.observe(msg("HOME_POSITION", latitude=473977420, longitude=85455940, altitude=489400, x=10.0, y=-5.0, z=-0.5,
                  q=[1, 0, 0, 0], approach_x=0, approach_y=0, approach_z=0), 0.0)
    lat, lon = f.origin_geo()
    r = 6_371_008.8
    assert (lat - 47.397742) * math.pi / 180 * r == pytest.approx(-10.0, abs=1e-3)
    assert (lon - 8.545594) * math.pi / 180 * r * math.cos(math.radians(47.397742)) == pytest.approx(5.0, abs=1e-3)
    assert f.home_xy() == (10.0, -5.0)
    f.observe(msg("GPS_GLOBAL_ORIGIN", latitude=473970000, longitude=85450000, altitude=489050), 0.0)
    assert f.origin_geo() == pytest.approx((47.397, 8.545))


# -- the envelope ------------------------------------------------------------------------------------------
LIM = Limits(min_height_m=1.0, max_height_m=30.0, max_distance_m=100.0, max_speed_mps=5.0,
             max_vertical_speed_mps=1.5, max_accel_mps2=5.0)


def test_clamp_keeps_a_setpoint_inside_and_names_each_limit():
    ground, home = -0.5, (10.0, 0.0)
    inside = [20.0, 3.0, -3.0, 1.0, 0.0, 0.2, 0.1, 0.0, 0.0]
    assert clamp(inside, ALL_NINE, LIM, ground, home) == (inside, ())
    # 63 m below ground (as seen through an emulator with the paper's noise), 116 m/s, 60 m/s^2
    bad = [10.0, 0.0, 62.5, 100.0, 58.0, -30.0, 30.0, 40.0, 30.0]
    f, kinds = clamp(bad, ALL_NINE, LIM, ground, home)
    assert set(kinds) == {"min_height", "speed", "vertical_speed", "accel", "descent_near_floor"}
    assert ground - f[2] == pytest.approx(1.0)  # on the floor
    assert math.hypot(f[3], f[4]) == pytest.approx(5.0) and f[3] / f[4] == pytest.approx(100.0 / 58.0)
    assert f[5] == -1.5  # (up: allowed, at most 1.5 m/s)
    assert f[8] == 0.0 and math.hypot(f[6], f[7]) == pytest.approx(5.0)  # on the floor: no push down
    f, kinds = clamp([10.0 + 300.0, 400.0, -400.0] + [0.0] * 6, POSITION_ONLY, LIM, ground, home)
    assert kinds == ("max_height", "distance")
    assert ground - f[2] == pytest.approx(30.0) and math.hypot(f[0] - 10.0, f[1]) == pytest.approx(100.0)
    assert f[0] - 10.0 == pytest.approx(100.0 * 0.6) and f[1] == pytest.approx(100.0 * 0.8)


def test_near_the_floor_a_setpoint_may_not_push_down_faster_than_it_can_stop():
    ground = 0.0
    for height, vz, expect in [(1.0, 1.0, 0.0), (1.5, 1.0, 0.5), (2.2, 1.0, 1.0), (5.0, 1.4, 1.4)]:
        f, kinds = clamp([0.0, 0.0, -height, 0.0, 0.0, vz, 0.0, 0.0, 0.5], ALL_NINE, LIM, ground, (0, 0))
        assert f[5] == pytest.approx(expect), (height, f)
        assert f[8] == (0.0 if height - 1.0 < 0.5 else 0.5), (height, f)
        assert ("descent_near_floor" in kinds) == (expect < vz or height - 1.0 < 0.5)


def test_clamp_only_looks_at_the_fields_the_type_mask_uses():
    mask = ALL_NINE | IGNORE[3] | IGNORE[4] | IGNORE[5]  # velocities ignored
    f, kinds = clamp([0.0, 0.0, -2.0, 1e9, float("nan"), 0.0, 0.0, 0.0, 0.0], mask, LIM, 0.0, (0.0, 0.0))
    assert kinds == () and f[3] == 1e9
    velocity_only = 0x0C00 | 0b111000111
    f, kinds = clamp([float("nan")] * 3 + [9.0, 0.0, 3.0] + [float("nan")] * 3, velocity_only, LIM, None, (0, 0))
    assert kinds == ("speed", "vertical_speed") and f[3] == 5.0 and f[5] == 1.5  # no position: no ground needed


def test_clamp_refuses_what_it_cannot_check_or_fix():
    assert clamp([0.0, 0.0, float("nan")] + [0.0] * 6, POSITION_ONLY, LIM, 0.0, (0, 0)) == (None, ("not_finite",))
    assert clamp([0.0, 0.0, -2.0] + [0.0] * 6, POSITION_ONLY, LIM, None, (0, 0)) == (None, ("no_ground",))
    assert clamp([0.0, 0.0, -2.0, float("inf")] + [0.0] * 5, ALL_NINE, LIM, 0.0, (0, 0)) == (None, ("not_finite",))


def test_geofence_box_about_home():
    lim = Limits(1.0, 30.0, 100.0, 5.0, 1.5, 5.0, box_m=(-5.0, 20.0, -2.0, 2.0))
    f, kinds = clamp([30.0, -7.0, -3.0] + [0.0] * 6, POSITION_ONLY, lim, 0.0, (1.0, 1.0))
    assert kinds == ("box",) and f[:2] == [21.0, -1.0]


def test_clamp_counts():
    c = ClampCounts()
    for kinds in [(), ("min_height",), ("min_height", "speed"), ()]:
        c.add(kinds)
    assert c.as_dict() == {"setpoints": 4, "clamped": 2, "min_height": 2, "speed": 1}


# -- the watch ---------------------------------------------------------------------------------------------
def test_watch_faults_are_stretches_longer_than_the_hold_time():
    from groundstation.flight_watch import FlightWatch

    w = FlightWatch([1, 2], slot_s=0.05, floor_m=1.0, off_target_m=2.0, hold_s=1.0, slots=100)
    for t in range(100):
        on_ground = [20 <= t < 60, False]  # 40 slots = 2 s on the ground: a fault
        height = [0.0 if on_ground[0] else 2.5, 0.5 if 70 <= t < 85 else 2.5]  # 15 slots below the floor: 0.75 s
        error = [0.1, 3.0 if t >= 70 else 0.1]  # 30 slots off target (to the end): 1.5 s
        w.slot(t, [True, True], on_ground, height, [2.5, 2.5], error, commanded=[2.5, 2.5], px4_time=[t, t])
    w.finish()
    assert w.faults() == ["vehicle 1 on the ground for 2.0 s from slot 20",
                          "vehicle 1 below the envelope's floor for 2.0 s from slot 20",
                          "vehicle 2 off its target for 1.5 s from slot 70"]
    pv = w.per_vehicle()
    assert pv[1]["slots_below_floor"] == 15 and pv[1]["slots_off_target"] == 30 and pv[0]["slots_on_ground"] == 40
    assert pv[0]["height_error_m_mean"] == pytest.approx(40 * 2.5 / 100)
    assert pv[1]["height_min_m"] == 0.5
    rows = w.csv().splitlines()
    assert rows[0].startswith("slot,sysid,px4_time_usec,height_m,commanded_height_m") and len(rows) == 201


def test_watch_ignores_vehicles_out_of_the_run():
    from groundstation.flight_watch import FlightWatch

    w = FlightWatch([1], slot_s=0.05, floor_m=1.0, off_target_m=2.0, hold_s=0.5, slots=50)
    for t in range(50):
        w.slot(t, [False], [True], [0.0], [2.5], [10.0])
    w.finish()
    assert w.faults() == [] and w.per_vehicle()[0]["slots_watched"] == 0


# -- STATUSTEXT ------------------------------------------------------------------------------------------
def test_statustext_chunks_are_joined_and_kept():
    from groundstation.leader.core import FollowerView, _statustext

    v = FollowerView(2)
    _statustext(v, msg("STATUSTEXT", severity=2, text=b"Preflight Fail: No connection to the GCS", id=0,
                       chunk_seq=0), 1.0)
    long = "x" * 50 + "yz"
    _statustext(v, msg("STATUSTEXT", severity=3, text=long[:50].encode(), id=7, chunk_seq=0), 2.0)
    _statustext(v, msg("STATUSTEXT", severity=3, text=long[50:].encode(), id=7, chunk_seq=1), 2.1)
    assert [t for _, _, t in v.texts] == ["Preflight Fail: No connection to the GCS", long]
    assert v.text_count == 2


# -- the leader's frames ---------------------------------------------------------------------------------
def test_shared_frame_offsets_put_each_vehicle_on_its_own_ground_and_anchor_at_the_first_home():
    """Shared z = -(height above the vehicle's own ground), whatever the altitudes of its home, its estimator
    origin or sim.home_alt_m; north/east from follower 1's home (anchor first_vehicle) or sim.home_*."""
    import dataclasses

    from groundstation.leader import flight as leader_flight
    from groundstation.policies.context import policy_context
    from groundstation.leader.core import LeaderCore
    from net_helpers import ROOT
    from swarm_scenario.load import load_scenario
    from swarm_sim.geo import ned_to_geodetic
    from swarm_sim.paper_model import paper_setup

    sc = load_scenario(ROOT / "configs" / "px4" / "formation.toml")
    ps = paper_setup(sc)

    class Leader:
        pass

    def leader_for(scenario):
        lead = Leader()
        lead.sc, lead.m = scenario, 3
        lead.core = LeaderCore(scenario, ps.model, policy_context(scenario, ps.model), ps.r0)
        far = (47.5, 8.6, 12.0)  # 11 km from sim.home_*, at 12 m AMSL
        for k, v in enumerate(lead.core.views):
            lat, lon, alt = ned_to_geodetic(0.0, 3.0 * k, 0.0, *far)
            codec = Codec(k + 1, 1)
            for m in (Msg("HEARTBEAT", dict(type=2, autopilot=12, base_mode=29, custom_mode=0, system_status=3,
                                           mavlink_version=3)),
                      Msg("EXTENDED_SYS_STATE", dict(vtol_state=0, landed_state=1)),
                      Msg("HOME_POSITION", dict(latitude=int(lat * 1e7), longitude=int(lon * 1e7),
                                                altitude=int(alt * 1e3), x=0.0, y=0.0, z=0.0, q=[1, 0, 0, 0],
                                                approach_x=0, approach_y=0, approach_z=0))):
                lead.core.receive(Codec(0, 0).decode(codec.encode(m)), 0.0)
            for i in range(5):
                lead.core.receive(Codec(0, 0).decode(codec.encode(Msg("LOCAL_POSITION_NED", dict(
                    time_boot_ms=i, x=0.0, y=0.0, z=-0.4 - 0.1 * k, vx=0.0, vy=0.0, vz=0.0)))), 0.1 * i)
        return lead

    lead = leader_for(sc)
    off = leader_flight.frame_offsets(lead)
    np.testing.assert_allclose(off[:, 2], [0.4, 0.5, 0.6])  # -ground_z
    np.testing.assert_allclose(off[:, 1], [0.0, 3.0, 6.0], atol=0.012)  # (HOME_POSITION: 1e-7 deg, 1.1 cm)
    np.testing.assert_allclose(off[:, 0], 0.0, atol=1e-6)
    lead.core.offsets = off
    assert leader_flight.first_targets_outside(lead) == []
    far_anchor = dataclasses.replace(sc, leader=dataclasses.replace(
        sc.leader, flight=dataclasses.replace(sc.leader.flight, anchor="scenario")))
    lead = leader_for(far_anchor)
    lead.core.offsets = leader_flight.frame_offsets(lead)
    outside = leader_flight.first_targets_outside(lead)
    assert len(outside) == 3 and "km" not in outside[0] and "from its home" in outside[0], outside
