"""PX4 behaviour on the wire, pumping bytes between a client codec and the vehicle core (no sockets).

Each test names the PX4 behaviour it checks; docs/px4-reference.md gives the PX4 / MAVSDK source.
"""
from __future__ import annotations

import math
import os

import numpy as np
import pytest
from pymavlink import mavutil

from mavwire import px4
from mavwire.codec import Msg, mav
from sim_helpers import NAN, Client, host_for, run_for, set_mode_params

ACK = mav


def armed_in_offboard(client):
    client.setpoint()
    assert client.result(mav.MAV_CMD_DO_SET_MODE, *set_mode_params(px4.FlightMode.OFFBOARD)) == mav.MAV_RESULT_ACCEPTED
    assert client.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == mav.MAV_RESULT_ACCEPTED


def test_heartbeat_is_px4_quadrotor_at_one_hertz():
    host, _ = host_for()
    c = Client(host)
    run_for(host, 5.0)
    c.pump()
    hb = c.of("HEARTBEAT")
    assert len(hb) == 5
    for m in hb:
        assert m.get_srcSystem() == 1 and m.get_srcComponent() == 1
        assert m.type == mav.MAV_TYPE_QUADROTOR and m.autopilot == mav.MAV_AUTOPILOT_PX4
        assert m.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and not m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
        assert m.custom_mode == (4 << 16) | (3 << 24)  # AUTO / LOITER = Hold
        assert m.system_status == mav.MAV_STATE_STANDBY
    armed_in_offboard(c)
    run_for(host, 1.0, every=lambda now: c.setpoint())
    c.pump()
    last = c.of("HEARTBEAT")[-1]
    assert last.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED and last.system_status == mav.MAV_STATE_ACTIVE
    assert last.custom_mode == 6 << 16


@pytest.mark.parametrize("mode,name", [(px4.FlightMode.HOLD, "LOITER"), (px4.FlightMode.OFFBOARD, "OFFBOARD"),
                                       (px4.FlightMode.TAKEOFF, "TAKEOFF"), (px4.FlightMode.LAND, "LAND"),
                                       (px4.FlightMode.RTL, "RTL")])
def test_pymavlink_decodes_our_modes(mode, name):
    from swarm_sim.telemetry import heartbeat
    from swarm_sim.vehicle_rules import Status

    fields = heartbeat(Status(armed=True, mode=mode)).fields
    assert mavutil.interpret_px4_mode(fields["base_mode"], fields["custom_mode"]) == name
    hb = mav.MAVLink_heartbeat_message(**fields)
    assert mavutil.mode_string_v10(hb) == name
    base, main, sub = mavutil.px4_map[name]  # what pymavlink's set_mode sends: we accept it
    assert px4.mode_from_main_sub(main, sub) is mode


def test_ack_goes_to_the_sender_and_repeats_are_idempotent():
    host, _ = host_for()
    c = Client(host, sysid=42, compid=77)
    for _ in range(3):
        acks = c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        assert len(acks) == 1 and acks[0].result == mav.MAV_RESULT_ACCEPTED
        assert acks[0].target_system == 42 and acks[0].target_component == 77
        assert acks[0].get_srcSystem() == 1 and acks[0].get_srcComponent() == 1
    assert [e.kind for e in host.cores[0].events].count("armed") == 1


def test_targets_other_systems_ignored_component_zero_accepted():
    host, _ = host_for(followers=(1, 2))
    c = Client(host, index=0)
    assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, target_system=2) == []  # for follower 2: no answer
    assert not host.cores[0].status.armed
    assert c.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, target_component=0) == mav.MAV_RESULT_ACCEPTED
    assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, target_system=0) == []  # broadcast: not for commands
    acks = c.command(mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1.0, target_system=0)  # ... except this one
    assert acks and acks[0].result == mav.MAV_RESULT_ACCEPTED
    assert c.of("AUTOPILOT_VERSION")[-1].capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2


def test_unused_params_arrive_as_nan_and_unknown_commands_are_unsupported():
    host, _ = host_for()
    c = Client(host)
    assert c.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, NAN, NAN) == mav.MAV_RESULT_ACCEPTED
    assert host.cores[0].status.armed
    # p1 NaN is 0 to PX4 (lroundf on x86-64, measured on PX4 SITL): a disarm, ACCEPTED on the ground
    assert c.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, NAN) == mav.MAV_RESULT_ACCEPTED
    assert not host.cores[0].status.armed
    assert c.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 2.0) == []  # neither 0 nor 1: PX4 sends no ACK at all
    assert c.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.6) == mav.MAV_RESULT_ACCEPTED  # lroundf(0.6) = 1: arm
    assert host.cores[0].status.armed
    assert c.result(mav.MAV_CMD_DO_SET_SERVO, 1.0, 1500.0) == mav.MAV_RESULT_UNSUPPORTED
    assert c.result(mav.MAV_CMD_DO_SET_MODE, NAN, 6.0, 0.0) == mav.MAV_RESULT_DENIED  # ours (PX4: undefined cast)


def test_offboard_needs_a_setpoint_stream_first():
    """As PX4 a70a5583 (measured): OFFBOARD without setpoints is accepted on the ground, disarmed, but then it
    cannot arm (HEARTBEAT UNINIT, base_mode without flags); armed, it is TEMPORARILY_REJECTED."""
    host, _ = host_for()
    c = Client(host)
    core = host.cores[0]
    off = set_mode_params(px4.FlightMode.OFFBOARD)
    assert c.result(mav.MAV_CMD_DO_SET_MODE, *off) == mav.MAV_RESULT_ACCEPTED
    assert c.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == mav.MAV_RESULT_TEMPORARILY_REJECTED
    run_for(host, 1.0)
    c.pump()
    hb = c.of("HEARTBEAT")[-1]
    assert hb.system_status == mav.MAV_STATE_UNINIT and hb.base_mode == mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert c.result(mav.MAV_CMD_DO_SET_MODE, *set_mode_params(px4.FlightMode.HOLD)) == mav.MAV_RESULT_ACCEPTED
    assert c.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == mav.MAV_RESULT_ACCEPTED  # armed in Hold
    assert c.result(mav.MAV_CMD_DO_SET_MODE, *off) == mav.MAV_RESULT_TEMPORARILY_REJECTED
    c.setpoint()
    assert c.result(mav.MAV_CMD_DO_SET_MODE, *off) == mav.MAV_RESULT_ACCEPTED
    assert core.status.mode is px4.FlightMode.OFFBOARD


def test_modes_we_cannot_run_and_unknown_modes():
    """PX4 a70a5583 (measured): a disarmed vehicle takes POSCTL and MISSION (no RC, no mission: it then cannot
    arm); unknown main modes and a base mode without the custom flag are ACCEPTED and change nothing; unknown
    AUTO sub modes are TEMPORARILY_REJECTED; armed, the modes that cannot fly are TEMPORARILY_REJECTED."""
    host, _ = host_for()
    c = Client(host)
    core = host.cores[0]
    flags = float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
    assert c.result(mav.MAV_CMD_DO_SET_MODE, flags, float(px4.POSCTL), 0.0) == mav.MAV_RESULT_ACCEPTED
    assert core.status.mode is px4.FlightMode.POSCTL and not core.can_arm
    assert c.result(mav.MAV_CMD_DO_SET_MODE, flags, 4.0, float(px4.AUTO_MISSION)) == mav.MAV_RESULT_ACCEPTED
    assert c.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == mav.MAV_RESULT_TEMPORARILY_REJECTED
    assert c.result(mav.MAV_CMD_DO_SET_MODE, *set_mode_params(px4.FlightMode.HOLD)) == mav.MAV_RESULT_ACCEPTED
    assert c.result(mav.MAV_CMD_DO_SET_MODE, flags, 42.0, 0.0) == mav.MAV_RESULT_ACCEPTED
    assert c.result(mav.MAV_CMD_DO_SET_MODE, 0.0, 6.0, 0.0) == mav.MAV_RESULT_ACCEPTED  # no custom-mode flag
    assert core.status.mode is px4.FlightMode.HOLD  # neither changed anything
    assert c.result(mav.MAV_CMD_DO_SET_MODE, flags, 4.0, 1.0) == mav.MAV_RESULT_TEMPORARILY_REJECTED  # AUTO.READY
    assert "Unsupported auto mode\t" in core.log.texts()
    assert c.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == mav.MAV_RESULT_ACCEPTED
    assert c.result(mav.MAV_CMD_DO_SET_MODE, flags, float(px4.POSCTL), 0.0) == mav.MAV_RESULT_TEMPORARILY_REJECTED
    assert c.result(mav.MAV_CMD_DO_SET_MODE, flags, 4.0, float(px4.AUTO_MISSION)) == \
        mav.MAV_RESULT_TEMPORARILY_REJECTED


def test_offboard_loss_falls_back_to_hold_after_com_of_loss_t():
    host, _ = host_for({"sim": {"offboard_loss_action": "hold"}})
    c = Client(host)
    armed_in_offboard(c)
    run_for(host, 0.9)
    assert host.cores[0].status.mode is px4.FlightMode.OFFBOARD
    run_for(host, 0.2)
    assert host.cores[0].status.mode is px4.FlightMode.HOLD and host.cores[0].status.failsafe
    assert any(e.kind == "failsafe" for e in host.cores[0].events)
    run_for(host, 1.0)
    c.pump()
    assert c.of("HEARTBEAT")[-1].system_status == mav.MAV_STATE_CRITICAL  # armed in failsafe
    # a fresh stream and a new mode request clear it
    c.setpoint()
    assert c.result(mav.MAV_CMD_DO_SET_MODE, *set_mode_params(px4.FlightMode.OFFBOARD)) == mav.MAV_RESULT_ACCEPTED
    assert not host.cores[0].status.failsafe


def test_offboard_loss_action_land_and_none():
    host, _ = host_for({"sim": {"offboard_loss_action": "land", "offboard_loss_timeout_s": 0.5}})
    c = Client(host)
    armed_in_offboard(c)
    run_for(host, 0.6)
    assert host.cores[0].status.mode is px4.FlightMode.LAND
    host, _ = host_for({"sim": {"offboard_loss_action": "none"}})
    c = Client(host)
    armed_in_offboard(c)
    run_for(host, 3.0)
    assert host.cores[0].status.mode is px4.FlightMode.OFFBOARD


def test_paper_followers_take_silence_as_zero_input_not_as_a_lost_link():
    host, _ = host_for()  # paper model, offboard_loss_action unset
    c = Client(host)
    armed_in_offboard(c)
    run_for(host, 3.0)
    assert host.cores[0].status.mode is px4.FlightMode.OFFBOARD and not host.cores[0].status.failsafe


def test_setpoints_keep_offboard_alive():
    host, _ = host_for({"sim": {"offboard_loss_action": "hold"}})
    c = Client(host)
    armed_in_offboard(c)
    run_for(host, 5.0, every=lambda now: c.setpoint() if int(now * 100) % 20 == 0 else None)
    assert host.cores[0].status.mode is px4.FlightMode.OFFBOARD


def test_set_message_interval_and_request_message():
    host, _ = host_for()
    c = Client(host)
    lpn = mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    assert c.result(mav.MAV_CMD_SET_MESSAGE_INTERVAL, float(lpn), 20_000.0) == mav.MAV_RESULT_ACCEPTED  # 50 Hz
    c.pump()
    c.inbox.clear()
    run_for(host, 1.0, tick=0.005)
    c.pump()
    assert 48 <= len(c.of("LOCAL_POSITION_NED")) <= 51
    assert c.result(mav.MAV_CMD_SET_MESSAGE_INTERVAL, float(lpn), -1.0) == mav.MAV_RESULT_ACCEPTED  # off
    c.inbox.clear()
    run_for(host, 1.0)
    c.pump()
    assert c.of("LOCAL_POSITION_NED") == []
    assert c.result(mav.MAV_CMD_SET_MESSAGE_INTERVAL, float(lpn), 0.0) == mav.MAV_RESULT_ACCEPTED  # default 30 Hz
    c.inbox.clear()
    run_for(host, 1.0)
    c.pump()
    assert 29 <= len(c.of("LOCAL_POSITION_NED")) <= 31
    assert c.result(mav.MAV_CMD_SET_MESSAGE_INTERVAL, float(mav.MAVLINK_MSG_ID_HEARTBEAT), 1e5) == mav.MAV_RESULT_FAILED
    assert c.result(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 60000.0, 1e5) == mav.MAV_RESULT_FAILED
    c.inbox.clear()
    assert c.result(mav.MAV_CMD_REQUEST_MESSAGE, float(mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)) == mav.MAV_RESULT_ACCEPTED
    assert c.result(mav.MAV_CMD_REQUEST_MESSAGE, float(mav.MAVLINK_MSG_ID_HOME_POSITION)) == mav.MAV_RESULT_ACCEPTED
    assert c.of("AUTOPILOT_VERSION") and c.of("HOME_POSITION")
    assert c.result(mav.MAV_CMD_REQUEST_MESSAGE, float(mav.MAVLINK_MSG_ID_CAMERA_INFORMATION)) == mav.MAV_RESULT_DENIED


def test_rates_are_per_link():
    host, _ = host_for()
    api, gcs = Client(host, link="api"), Client(host, link="gcs")
    api.result(mav.MAV_CMD_SET_MESSAGE_INTERVAL, float(mav.MAVLINK_MSG_ID_ODOMETRY), -1.0)
    run_for(host, 1.0)
    api.pump()
    gcs.pump()
    assert not api.of("ODOMETRY") and len(gcs.of("ODOMETRY")) >= 29


def test_default_telemetry_set_and_contents():
    host, sc = host_for({"swarm": {"x0": 0.5}}, followers=(1, 2, 3))
    c = Client(host, index=2)
    run_for(host, 2.0)
    c.pump()
    counts = {n: len(c.of(n)) for n in ("LOCAL_POSITION_NED", "ATTITUDE", "ODOMETRY", "GLOBAL_POSITION_INT",
                                         "SYS_STATUS", "EXTENDED_SYS_STATE", "HOME_POSITION", "BATTERY_STATUS",
                                         "GPS_RAW_INT", "HEARTBEAT")}
    assert counts["LOCAL_POSITION_NED"] >= 20 and counts["ODOMETRY"] >= 20 and counts["ATTITUDE"] >= 20
    assert all(v >= 1 for v in counts.values()), counts
    assert c.result(mav.MAV_CMD_REQUEST_MESSAGE, float(mav.MAVLINK_MSG_ID_ODOMETRY)) == mav.MAV_RESULT_ACCEPTED
    odo = c.of("ODOMETRY")[-1]  # built from the state now
    x = host.physics.x[2]
    np.testing.assert_allclose([odo.x, odo.y, odo.z, odo.vx, odo.vy, odo.vz, odo.rollspeed, odo.pitchspeed,
                                odo.yawspeed], x, rtol=1e-6, atol=1e-6)  # float32 on the wire
    assert odo.frame_id == mav.MAV_FRAME_LOCAL_NED and odo.time_usec == pytest.approx(2e6, abs=4e4)
    st = c.of("SYS_STATUS")[-1]
    gps = mav.MAV_SYS_STATUS_SENSOR_GPS
    assert st.onboard_control_sensors_present & gps and st.onboard_control_sensors_health & gps
    assert st.onboard_control_sensors_health & mav.MAV_SYS_STATUS_PREARM_CHECK
    assert c.of("EXTENDED_SYS_STATE")[-1].landed_state == mav.MAV_LANDED_STATE_ON_GROUND
    home = c.of("HOME_POSITION")[-1]
    from swarm_sim.geo import geodetic_to_ned

    n, e, d = geodetic_to_ned(home.latitude / 1e7, home.longitude / 1e7, home.altitude / 1e3,
                              sc.sim.home_lat_deg, sc.sim.home_lon_deg, sc.sim.home_alt_m)
    assert (n, e, d) == pytest.approx((0.0, 2 * sc.sim.spacing_m, 0.0), abs=0.02)  # follower 3's home
    c.result(mav.MAV_CMD_REQUEST_MESSAGE, float(mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT))
    gp = c.of("GLOBAL_POSITION_INT")[-1]
    assert gp.relative_alt == pytest.approx(-x[2] * 1000, abs=2)
    assert c.of("BATTERY_STATUS")[-1].battery_remaining == 100


def test_lockstep_step_produces_exactly_the_slot_telemetry():
    host, sc = host_for()
    c = Client(host)
    slot = sc.run.slot_ms / 1000
    for k in range(1, 11):
        host.step_slot()
        got = c.pump()
        odo = [m for m in got if m.get_type() == "ODOMETRY"]
        assert len(odo) == 1 and odo[0].time_usec == int(round(k * slot * 1e6))
        np.testing.assert_allclose(odo[0].x, host.physics.x[0, 0], rtol=1e-6, atol=1e-7)


def test_paper_follower_applies_a_setpoint_for_one_slot_exactly():
    from swarm_scenario.draws import SeededDraws
    from swarm_sim.paper_model import build_paper_model, initial_state

    host, sc = host_for(followers=(1, 2))
    c = Client(host)
    armed_in_offboard(c)
    c2 = Client(host, index=1)
    armed_in_offboard(c2)
    d = SeededDraws(sc.run.seed, 2, sc.channel.n_t)
    md = d.model()
    model = build_paper_model(sc.swarm, md.a_raw, md.b_raw)
    x, _ = initial_state(sc.swarm)
    fields = (0.25, -0.5, 1.0, 0.0, 0.125, -1.0, 2.0, 0.5, -0.25)
    c.setpoint(*fields)
    u = np.zeros((2, 9))
    u[0] = np.float32(fields)
    host.step_slot()
    x = model.step(x, u, d.slot(0).plant_noise)
    np.testing.assert_array_equal(host.physics.x, x)
    host.step_slot()  # no new setpoint: zero input (the paper's delta = 0)
    x = model.step(x, np.zeros((2, 9)), d.slot(1).plant_noise)
    np.testing.assert_array_equal(host.physics.x, x)


@pytest.mark.parametrize("mask,expect", [
    (0x0C00 | 0b111111000, "pos"),  # position only
    (0x0C00 | 0b111000111, "vel"),  # velocity only
    (0x0C00 | 0b000111111, "acc"),  # acceleration only
])
def test_type_mask_selects_fields(mask, expect):
    host, _ = host_for()
    c = Client(host)
    c.setpoint(1, 2, 3, 4, 5, 6, 7, 8, 9, type_mask=mask)
    sp = host.cores[0].setpoint
    got = {"pos": sp.position, "vel": sp.velocity, "acc": sp.acceleration}
    for key, vals in got.items():
        assert all(math.isnan(v) for v in vals) == (key != expect)


def test_bad_setpoints_are_counted_not_applied():
    host, _ = host_for()
    c = Client(host)
    core = host.cores[0]
    c.setpoint(type_mask=0x0DFF)  # nothing set
    c.setpoint(type_mask=0x0C00 | 0x200)  # force bit with acceleration
    c.setpoint(frame=mav.MAV_FRAME_GLOBAL_INT)
    c.setpoint(x=float("inf"))
    c.setpoint(target_system=9)
    assert core.setpoint is None and core.stats["setpoints"] == 0
    assert sum(v for k, v in core.stats.items() if "setpoint" in k) == 5


def test_malformed_datagrams_are_counted_and_survived():
    host, _ = host_for()
    c = Client(host)
    rng = np.random.default_rng(0)
    good = c.codec.encode(Msg("HEARTBEAT", {"type": 6, "autopilot": 8, "base_mode": 0, "custom_mode": 0,
                                            "system_status": 4, "mavlink_version": 3}))
    bad = [os.urandom(n) for n in (1, 7, 100, 280)] + [good[:-3], good[:5] + bytes([good[5] ^ 0xFF]) + good[6:],
                                                      b"\xfd" * 40, b""]
    for _ in range(300):
        m = bytearray(good)
        m[int(rng.integers(len(m)))] ^= 1 << int(rng.integers(8))
        bad.append(bytes(m))
    for data in bad:
        host.receive(0, "api", data, host.now)
    core = host.cores[0]
    assert core.codec.stats.malformed >= 300
    run_for(host, 1.0)
    c.pump()
    assert c.of("HEARTBEAT")  # still alive
    assert c.of("SYS_STATUS")[-1].errors_comm == min(core.codec.stats.malformed, 65535)


def test_parameters_over_the_parameter_protocol():
    """PX4 a70a5583 (measured): a PARAM_SET of a known name with its own type is echoed in a PARAM_VALUE (and again,
    on every link, a moment later); an unknown name or another type gets no answer; INT32 values travel byte for
    byte.  Ours: a value the simulator cannot run is refused, answered with the current value and a STATUSTEXT."""
    from swarm_sim.params import int_to_wire, wire_to_int

    host, _ = host_for()
    c, gcs = Client(host), Client(host, link="gcs")
    core = host.cores[0]

    def param_set(name, value, ptype=mav.MAV_PARAM_TYPE_REAL32):
        c.send(Msg("PARAM_SET", {"target_system": 1, "target_component": 1, "param_id": name.encode(),
                                 "param_value": value, "param_type": ptype}))
        return [m for m in c.pump() if m.get_type() == "PARAM_VALUE"]

    c.send(Msg("PARAM_REQUEST_LIST", {"target_system": 1, "target_component": 1}))
    got = {m.param_id: m for m in c.pump() if m.get_type() == "PARAM_VALUE"}
    assert {"MIS_TAKEOFF_ALT", "COM_OF_LOSS_T", "NAV_DLL_ACT", "COM_OBL_RC_ACT", "COM_DL_LOSS_T"} <= set(got)
    assert got["NAV_DLL_ACT"].param_type == mav.MAV_PARAM_TYPE_INT32 and wire_to_int(got["COM_DL_LOSS_T"].param_value) == 10
    pv = param_set("MIS_TAKEOFF_ALT", 7.5)
    assert len(pv) == 1 and pv[0].param_value == 7.5 and core.params.values["MIS_TAKEOFF_ALT"] == 7.5
    run_for(host, 0.05)
    assert len([m for m in c.pump() if m.get_type() == "PARAM_VALUE"]) == 1  # PX4's second copy
    assert [m.param_value for m in gcs.pump() if m.get_type() == "PARAM_VALUE"] == [7.5]
    assert param_set("NO_SUCH_PARAM", 1.0) == [] and param_set("MIS_TAKEOFF_ALT", 3.0, mav.MAV_PARAM_TYPE_INT32) == []
    assert param_set("NAV_DLL_ACT", 2.0) == []  # REAL32 for an INT32 parameter: PX4 answers nothing
    pv = param_set("NAV_DLL_ACT", int_to_wire(2), mav.MAV_PARAM_TYPE_INT32)
    assert wire_to_int(pv[0].param_value) == 2 and core.status.gcs_required
    pv = param_set("COM_OF_LOSS_T", -3.0)  # outside what we run: refused, the current value comes back
    assert [m.param_value for m in pv] == [1.0] and core.params.values["COM_OF_LOSS_T"] == 1.0
    assert any("COM_OF_LOSS_T: -3 is outside" in t for t in core.log.texts())


def test_a_diverging_paper_state_still_encodes():
    host, _ = host_for({"swarm": {"a_spectral_radius": None, "a_scale": 6.0}})  # grows ~28 dB/slot
    c = Client(host)
    run_for(host, 6.0, tick=0.02)  # 300 slots: the state overflows float64 to inf and NaN
    assert not np.all(np.isfinite(host.physics.x))
    c.pump()
    assert c.of("GLOBAL_POSITION_INT") and c.of("HEARTBEAT")
    # and it says so: not landed, not healthy, not armable, an emergency, a STATUSTEXT (once a GCS listens)
    core = host.cores[0]
    assert core.status.diverged and not core.can_arm
    assert c.of("HEARTBEAT")[-1].system_status == mav.MAV_STATE_EMERGENCY
    assert c.of("EXTENDED_SYS_STATE")[-1].landed_state == mav.MAV_LANDED_STATE_UNDEFINED
    health = c.of("SYS_STATUS")[-1].onboard_control_sensors_health
    assert not health & mav.MAV_SYS_STATUS_SENSOR_GPS and not health & mav.MAV_SYS_STATUS_PREARM_CHECK
    assert c.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == mav.MAV_RESULT_TEMPORARILY_REJECTED
    assert [t for t in core.log.texts() if t.startswith("swarm sim: paper model diverged")]


def test_distance_sensor_is_sihs_rangefinder():
    """DISTANCE_SENSOR as PX4 SIH sends it (captured from PX4 SITL a70a5583 on the ground: min 0, max 10000 cm,
    orientation 25 = PITCH_270, type 0, covariance 0, current 0; sih.cpp: the true height over cos(tilt), in cm,
    UINT16_MAX beyond 100 m): hand-worked values."""
    from swarm_sim.physics import Snapshot
    from swarm_sim.telemetry import distance_sensor

    def at(z, tilt_rad=0.0):
        q = np.array([math.cos(tilt_rad / 2), math.sin(tilt_rad / 2), 0.0, 0.0])  # roll by tilt_rad
        return distance_sensor(1.5, Snapshot(np.array([3.0, -2.0, z]), np.zeros(3), q, np.zeros(3), np.zeros(3))).fields

    level = at(-2.5)
    assert (level["current_distance"], level["min_distance"], level["max_distance"]) == (250, 0, 10000)
    assert (level["orientation"], level["type"], level["covariance"], level["time_boot_ms"]) == (25, 0, 0, 1500)
    assert at(-2.5, math.radians(60))["current_distance"] == 500  # 2.5 m / cos 60 deg
    assert at(0.0)["current_distance"] == 0 and at(0.3)["current_distance"] == 0  # on (or below) the ground
    assert at(-100.5)["current_distance"] == 65535 and at(float("nan"))["current_distance"] == 65535
    assert at(-2.5, math.radians(120))["current_distance"] == 65535  # upside down: no ground below


def test_distance_sensor_streams_at_px4s_rate_with_the_true_height():
    host, _ = host_for({"swarm": {"x0": 0.5}}, followers=(1,))
    c = Client(host, index=0)
    run_for(host, 2.0)
    c.pump()
    got = c.of("DISTANCE_SENSOR")
    assert 18 <= len(got) <= 22, len(got)  # 10 Hz, as PX4 on its API link
    assert got[-1].current_distance == max(0, round(-host.physics.x[0][2] * 100))
