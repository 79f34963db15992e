"""What real PX4 SITL showed, in the simulated vehicle (no sockets): STATUSTEXT only to a listening GCS, the GCS
link and NAV_DLL_ACT, offboard loss by COM_OBL_RC_ACT, the estimator's origin and height error, home re-sets.

The PX4 numbers each test names were measured on PX4 SITL a70a5583 (docs/px4-reference.md); the live
comparison is tests/test_px4_differential.py.
"""
from __future__ import annotations

import numpy as np
import pytest

from mavwire import px4
from mavwire.codec import Msg, mav
from sim_helpers import NAN, Client, host_for, run_for, set_mode_params
from swarm_sim.params import int_to_wire

GCS_HB = Msg("HEARTBEAT", {"type": mav.MAV_TYPE_GCS, "autopilot": mav.MAV_AUTOPILOT_INVALID, "base_mode": 0,
                           "custom_mode": 0, "system_status": mav.MAV_STATE_ACTIVE, "mavlink_version": 3})
POS = 0x0C00 | 0b111111000  # position only


def quad(**sim):
    """One quadrotor with an ideal estimator and its local frame on the ground (the PX4-like defaults off: these
    tests hold centimetres, and each test of a PX4-like key sets it)."""
    sim = {"origin_below_ground_m": 0.0, "home_alt_noise_m": 0.0, **sim}
    host, sc = host_for({"swarm": {"model": "quadrotor", "estimator": "ideal"}, "sim": sim})
    return host, Client(host), host.cores[0]


def height(host) -> float:
    return -float(host.physics.batch.position[0, 2])


def texts(c) -> list[str]:
    return [m.text for m in c.of("STATUSTEXT")]


def flying_offboard(host, c, gcs: bool, seconds: float = 8.0):
    """Armed in OFFBOARD at 2.5 m, setpoints (and GCS HEARTBEATs, if ``gcs``) streaming."""
    def tick(now):
        c.setpoint(0.0, 0.0, -2.5, type_mask=POS)
        if gcs and int(now * 100) % 50 == 0:
            c.send(GCS_HB)

    tick(0.0)
    c.result(mav.MAV_CMD_DO_SET_MODE, *set_mode_params(px4.FlightMode.OFFBOARD))
    assert c.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == mav.MAV_RESULT_ACCEPTED
    run_for(host, seconds, every=tick)
    assert height(host) == pytest.approx(2.5, abs=0.2)


def test_statustext_goes_only_where_a_gcs_listens_and_waits_at_most_5_s():
    host, c, core = quad()
    gcs_link = Client(host, link="gcs")
    assert c.result(mav.MAV_CMD_MISSION_START) == mav.MAV_RESULT_DENIED
    run_for(host, 1.0)
    c.pump()
    assert texts(c) == []  # nobody listens: PX4 sends no STATUSTEXT
    c.send(GCS_HB)
    run_for(host, 0.1)
    c.pump()
    gcs_link.pump()
    assert texts(c) == ["Mission start denied! No valid mission\t"]  # queued, younger than 5 s: sent now
    assert texts(gcs_link) == []  # only the link that heard the GCS
    run_for(host, 3.0)  # 3 s after the HEARTBEAT: no longer listening (2.5 s)
    c.inbox.clear()
    c.result(mav.MAV_CMD_MISSION_START)
    run_for(host, 5.5)
    c.send(GCS_HB)
    run_for(host, 0.1)
    c.pump()
    assert texts(c) == []  # 5.5 s old: stale, dropped as PX4 does
    c.result(mav.MAV_CMD_DO_SET_MODE, 1.0, 4.0, 1.0)  # AUTO.READY: "Unsupported auto mode"
    run_for(host, 0.1)
    c.pump()
    assert texts(c) == ["Unsupported auto mode\t"]
    long = [m for m in c.of("STATUSTEXT")]
    assert all(m.severity == mav.MAV_SEVERITY_CRITICAL for m in long)


def test_long_texts_are_chunked_as_px4():
    from swarm_sim.statustext import chunks

    parts = chunks(mav.MAV_SEVERITY_CRITICAL, "Arming denied: Resolve system health failures first\t", 7)
    assert [p.fields["text"] for p in parts] == [b"Arming denied: Resolve system health failures firs", b"t\t"]
    assert [p.fields["chunk_seq"] for p in parts] == [0, 1] and {p.fields["id"] for p in parts} == {7}
    assert len(chunks(6, "x" * 50, 1)) == 1


def test_nav_dll_act_refuses_arming_without_a_gcs_then_fails_safe_when_it_goes():
    """NAV_DLL_ACT = 2: no GCS HEARTBEAT, no arming ("Arming denied", "Preflight Fail: No connection to the GCS");
    with one it arms; in flight, COM_DL_LOSS_T (10 s) + 2.5 s after the last one the link is lost: Hold
    (CRITICAL), COM_FAIL_ACT_T (5 s) later Return (measured on PX4: Hold at +13.0 s, Return at +18.1 s)."""
    host, c, core = quad(px4={"NAV_DLL_ACT": 2})
    assert core.status.gcs_lost and not core.can_arm
    assert c.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == mav.MAV_RESULT_TEMPORARILY_REJECTED
    assert core.log.texts()[-2:] == ["Arming denied: Resolve system health failures first\t",
                                     "Preflight Fail: No connection to the GCS"]
    run_for(host, 0.5)
    c.pump()
    assert not c.of("SYS_STATUS")[-1].onboard_control_sensors_health & mav.MAV_SYS_STATUS_PREARM_CHECK
    c.send(GCS_HB)
    assert not core.status.gcs_lost and "GCS connection regained\t" not in core.log.texts()  # the first one
    c.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    assert c.result(mav.MAV_CMD_NAV_TAKEOFF) == mav.MAV_RESULT_ACCEPTED
    run_for(host, 8.0, every=lambda now: c.send(GCS_HB) if int(now * 100) % 100 == 0 else None)
    assert core.status.mode is px4.FlightMode.HOLD and not core.status.failsafe
    last = core.datalink.last["api"]
    run_for(host, 12.4 - (host.now - last))
    assert not core.status.failsafe
    run_for(host, 0.2)
    assert core.status.failsafe and core.status.mode is px4.FlightMode.HOLD and core.status.gcs_lost
    assert "Connection to ground station lost\t" in core.log.texts()
    held = [e.time for e in core.events if e.kind == "failsafe"][-1]
    run_for(host, held + 4.9 - host.now)
    assert core.status.mode is px4.FlightMode.HOLD
    run_for(host, 0.2)
    assert core.status.mode is px4.FlightMode.RTL and core.status.armed
    c.send(GCS_HB)
    assert "GCS connection regained\t" in core.log.texts() and core.status.mode is px4.FlightMode.RTL
    run_for(host, 20.0)
    assert not core.status.armed  # RTL landed it


def test_offboard_loss_with_a_gcs_is_position_mode_without_sticks_it_lands_and_shows_offboard_again():
    """COM_OBL_RC_ACT = 0 and a GCS: after COM_OF_LOSS_T, POSCTL (CRITICAL), descent at MPC_LAND_SPEED, landing,
    disarm after COM_DISARM_LAND, then OFFBOARD (the user's mode) disarmed, UNINIT (all measured on PX4)."""
    host, c, core = quad()
    c.send(GCS_HB)
    flying_offboard(host, c, gcs=True)
    run_for(host, 1.05, every=lambda now: c.send(GCS_HB) if int(now * 100) % 50 == 0 else None)
    assert core.status.mode is px4.FlightMode.POSCTL and core.status.failsafe
    assert "Failsafe activated\t" in core.log.texts()
    run_for(host, 1.0)
    assert host.physics.batch.velocity[0, 2] == pytest.approx(0.7, abs=0.1)  # MPC_LAND_SPEED down
    run_for(host, 12.0, every=lambda now: c.send(GCS_HB) if int(now * 100) % 50 == 0 else None)
    assert not core.status.armed and core.status.mode is px4.FlightMode.OFFBOARD and not core.status.failsafe
    assert height(host) == pytest.approx(0.0, abs=0.02)
    c.pump()
    hb = c.of("HEARTBEAT")[-1]
    assert hb.custom_mode == px4.FlightMode.OFFBOARD.custom_mode and hb.system_status == mav.MAV_STATE_UNINIT
    assert core.log.texts()[-2:] == ["Landing detected\t", "Disarmed by landing\t"]


def test_offboard_loss_without_a_gcs_too_and_setpoints_back_resume_offboard():
    """No GCS HEARTBEAT (as for a leader that sends none): the same Position-mode failsafe (measured on PX4 with
    gcs_connection_lost 1); a setpoint stream back brings OFFBOARD back by itself (measured on PX4)."""
    host, c, core = quad()
    flying_offboard(host, c, gcs=False)
    run_for(host, 1.1)
    assert core.status.mode is px4.FlightMode.POSCTL and core.status.failsafe and core.status.armed
    assert core.status.gcs_lost
    run_for(host, 1.0)
    assert height(host) < 2.2  # descending
    run_for(host, 0.2, every=lambda now: c.setpoint(0.0, 0.0, -2.5, type_mask=POS))
    assert core.status.mode is px4.FlightMode.OFFBOARD and not core.status.failsafe


@pytest.mark.parametrize("action,mode,armed", [(3, px4.FlightMode.RTL, True), (4, px4.FlightMode.LAND, True),
                                               (5, px4.FlightMode.HOLD, True), (7, px4.FlightMode.OFFBOARD, False)])
def test_com_obl_rc_act_picks_the_failsafe(action, mode, armed):
    host, c, core = quad(px4={"COM_OBL_RC_ACT": action})
    flying_offboard(host, c, gcs=False)
    run_for(host, 1.1)
    assert core.status.mode is mode and core.status.armed is armed  # 7 (Disarm): motors off, falls


def test_com_obl_rc_act_is_a_parameter_too():
    host, c, core = quad()
    c.send(Msg("PARAM_SET", {"target_system": 1, "target_component": 1, "param_id": b"COM_OBL_RC_ACT",
                             "param_value": int_to_wire(4), "param_type": mav.MAV_PARAM_TYPE_INT32}))
    flying_offboard(host, c, gcs=True)
    run_for(host, 1.1)
    assert core.status.mode is px4.FlightMode.LAND


def test_the_estimator_origin_below_the_ground_shifts_the_local_frame_not_the_flight():
    """origin_below_ground_m = 0.35: the ground is at local z -0.35, GPS_GLOBAL_ORIGIN 0.35 m below it, home z -0.35;
    a setpoint z = -2.85 of that frame is 2.5 m above the ground; the AMSL altitudes stay true."""
    host, c, core = quad(origin_below_ground_m=0.35)
    ground = core.cfg.home[2]
    c.result(mav.MAV_CMD_REQUEST_MESSAGE, float(mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN))
    c.result(mav.MAV_CMD_GET_HOME_POSITION)
    run_for(host, 0.5)
    c.pump()
    assert c.of("GPS_GLOBAL_ORIGIN")[-1].altitude == round((ground - 0.35) * 1000)
    assert c.of("HOME_POSITION")[-1].z == pytest.approx(-0.35, abs=1e-6)
    assert c.of("LOCAL_POSITION_NED")[-1].z == pytest.approx(-0.35, abs=1e-6)
    assert c.of("GLOBAL_POSITION_INT")[-1].alt == round(ground * 1000)
    c.setpoint(0.0, 0.0, -2.85, type_mask=POS)
    c.result(mav.MAV_CMD_DO_SET_MODE, *set_mode_params(px4.FlightMode.OFFBOARD))
    c.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    run_for(host, 10.0, every=lambda now: c.setpoint(0.0, 0.0, -2.85, type_mask=POS))
    assert height(host) == pytest.approx(2.5, abs=0.1)
    c.pump()
    assert c.of("LOCAL_POSITION_NED")[-1].z == pytest.approx(-2.85, abs=0.1)
    assert c.of("GLOBAL_POSITION_INT")[-1].relative_alt == pytest.approx(2500, abs=100)


def test_the_vehicle_flies_its_height_estimate():
    """height_error_m: the reported height carries a slow error and the true height is off by it."""
    host, c, core = quad(height_error_m=0.3, height_error_tau_s=5.0)
    c.setpoint(0.0, 0.0, -3.0, type_mask=POS)
    c.result(mav.MAV_CMD_DO_SET_MODE, *set_mode_params(px4.FlightMode.OFFBOARD))
    c.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    run_for(host, 8.0, every=lambda now: c.setpoint(0.0, 0.0, -3.0, type_mask=POS))
    errors = []
    for _ in range(20):
        run_for(host, 1.0, every=lambda now: c.setpoint(0.0, 0.0, -3.0, type_mask=POS))
        errors.append(3.0 - height(host))
        c.pump()
        assert c.of("LOCAL_POSITION_NED")[-1].z == pytest.approx(-3.0, abs=0.25)  # its estimate is on target
    assert np.std(errors) > 0.05  # the true height wanders with the error (sd 0.3 m, 5 s)


def test_home_altitude_is_re_set_on_the_ground_disarmed_and_at_arming_not_in_flight():
    host, c, core = quad(home_alt_noise_m=0.6, home_reset_s=0.5)
    c.result(mav.MAV_CMD_SET_MESSAGE_INTERVAL, float(mav.MAVLINK_MSG_ID_HOME_POSITION), 1e5)
    run_for(host, 10.0)
    c.pump()
    alts = [m.altitude / 1e3 for m in c.of("HOME_POSITION")]
    assert len(set(alts)) > 8 and 0.2 < np.std(alts) < 1.2  # PX4 after a flight: 47 values in 30 s, sd ~0.7 m
    assert all(abs(m.z - (core.est.origin_alt - m.altitude / 1e3)) < 2e-3 for m in c.of("HOME_POSITION"))
    c.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    assert core.est.home_alt == pytest.approx(core.cfg.home[2], abs=1e-9)  # at arming: here (true, no error)
    c.result(mav.MAV_CMD_NAV_TAKEOFF)
    c.inbox.clear()
    run_for(host, 8.0)
    c.pump()
    assert len({m.altitude for m in c.of("HOME_POSITION")}) == 1  # in flight: fixed
    assert height(host) == pytest.approx(2.5, abs=0.15)  # takeoff: MIS_TAKEOFF_ALT above home


def test_odometry_in_px4s_child_frame():
    host, c, core = quad(odometry_child_frame="local_ned")
    c.setpoint(vx=1.0, type_mask=0x0C00 | 0b111000111)
    c.result(mav.MAV_CMD_DO_SET_MODE, *set_mode_params(px4.FlightMode.OFFBOARD))
    c.result(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    run_for(host, 4.0, every=lambda now: c.setpoint(vx=1.0, vz=-0.5, type_mask=0x0C00 | 0b111000111))
    c.inbox.clear()
    c.result(mav.MAV_CMD_REQUEST_MESSAGE, float(mav.MAVLINK_MSG_ID_ODOMETRY))
    odo = c.of("ODOMETRY")[-1]
    assert odo.child_frame_id == mav.MAV_FRAME_LOCAL_NED
    np.testing.assert_allclose([odo.vx, odo.vy, odo.vz], host.physics.batch.velocity[0], atol=1e-5)


def test_ping_timesync_and_ftp_answers():
    host, c, core = quad()
    run_for(host, 0.1)
    c.pump()
    c.send(Msg("PING", {"time_usec": 42, "seq": 3, "target_system": 0, "target_component": 0}))
    c.send(Msg("TIMESYNC", {"tc1": 0, "ts1": 99}))
    got = c.pump()
    ping = [m for m in got if m.get_type() == "PING"]
    assert [(m.time_usec, m.seq, m.target_system, m.target_component) for m in ping] == [(42, 3, 245, 190)]
    assert [m.ts1 for m in got if m.get_type() == "TIMESYNC" and m.tc1 != 0] == [99]
    run_for(host, 1.05)
    got = c.pump()
    assert [m for m in got if m.get_type() == "PING" and m.target_system == 0]  # PX4 pings at 1 Hz
    assert len([m for m in got if m.get_type() == "TIMESYNC" and m.tc1 == 0]) >= 10  # and asks for time at 10 Hz
    import struct

    def ftp(op, data=b"", session=0):
        head = struct.pack("<HBBBBBBI", 5, session, op, len(data), 0, 0, 0, 0)
        c.send(Msg("FILE_TRANSFER_PROTOCOL", {"target_network": 0, "target_system": 1, "target_component": 1,
                                              "payload": list(head + data) + [0] * (239 - len(data))}))
        r = bytes([m for m in c.pump() if m.get_type() == "FILE_TRANSFER_PROTOCOL"][-1].payload)
        return struct.unpack("<H", r[:2])[0], r[3], r[5], r[12] if r[3] == 129 else None

    assert ftp(4, b"@PARAM/param.pck?withdefaults=1\0") == (6, 129, 4, 10)  # NAK FileNotFound: MAVProxy falls back
    assert ftp(2) == (6, 128, 2, None)  # ResetSessions ACK
    assert ftp(5, session=3) == (6, 129, 5, 4)  # InvalidSession
    assert ftp(3, b"/\0") == (6, 129, 3, 6)  # an empty root: EOF
    assert ftp(99) == (6, 129, 99, 7)  # UnknownCommand
    assert ftp(6, b"/x\0") == (6, 129, 6, 9)  # read-only: FileProtected


def test_mission_upload_download_busy_and_timeout():
    from swarm_sim.mission import Missions

    m = Missions()
    peer = (245, 190)

    class M:
        def __init__(self, kind, **f):
            self.__dict__.update(f)
            self._kind = kind

        def get_type(self):
            return self._kind

    def item(seq, command=16):
        return M("MISSION_ITEM_INT", seq=seq, frame=6, command=command, autocontinue=1, param1=0.0, param2=0.0,
                 param3=0.0, param4=NAN, x=1, y=2, z=3.0, mission_type=0)

    def kinds(msgs):
        return [(x.name, x.fields.get("seq", x.fields.get("type", x.fields.get("count")))) for x in msgs]

    assert kinds(m.on_count(M("MISSION_COUNT", count=2, mission_type=0), peer, 0.0)) == [("MISSION_REQUEST_INT", 0)]
    assert kinds(m.due(0.1)) == [] and kinds(m.due(0.26)) == [("MISSION_REQUEST_INT", 0)]  # again every 0.25 s
    assert kinds(m.on_item(item(1), peer, 0.3)) == [("MISSION_REQUEST_INT", 0)]  # out of sequence: ask again
    assert kinds(m.on_item(item(0, 22), peer, 0.4)) == [("MISSION_REQUEST_INT", 1)]
    assert kinds(m.on_item(item(1), peer, 0.5)) == [("MISSION_ACK", 0)] and m.has_mission
    assert m.current_msg().fields["total"] == 2
    assert kinds(m.on_request_list(M("MISSION_REQUEST_LIST", mission_type=0), peer, 1.0)) == [("MISSION_COUNT", 2)]
    got = m.on_request(M("MISSION_REQUEST_INT", seq=0, mission_type=0), peer, 1.1, True)
    assert got[0].fields["command"] == 22 and got[0].fields["current"] == 1
    assert kinds(m.on_count(M("MISSION_COUNT", count=1, mission_type=0), peer, 1.2)) == [("MISSION_ACK", 1)]  # busy
    assert m.on_clear_all(M("MISSION_CLEAR_ALL", mission_type=0), peer, 1.3) == []  # ignored while busy
    assert kinds(m.on_count(M("MISSION_COUNT", count=1, mission_type=0), peer, 6.2)) == [("MISSION_REQUEST_INT", 0)]
    assert m.due(11.3) == [] and m.transfer is None  # the upload timed out after 5 s
    assert kinds(m.on_clear_all(M("MISSION_CLEAR_ALL", mission_type=0), peer, 12.0)) == [("MISSION_ACK", 0)]
    assert m.current_msg().fields["total"] == 65535 and not m.has_mission


def test_service_messages_with_any_field_values_are_survived():
    """Missions, FTP, PING, TIMESYNC, parameters and commands with extreme fields (NaN, inf, out-of-range
    integers): nothing raises (found: GET_MESSAGE_INTERVAL of id 1e9 overflowed MESSAGE_INTERVAL's uint16)."""
    import random

    from mavwire.codec import message_class

    rng = random.Random(7)
    host, c, core = quad()
    floats = (NAN, float("inf"), -float("inf"), 0.0, 1e30, -1e30, 3.4e38, 1.5)
    bits = {"uint8_t": 8, "int8_t": 8, "uint16_t": 16, "int16_t": 16, "uint32_t": 32, "int32_t": 32, "uint64_t": 64,
            "int64_t": 64}
    names = ("MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_REQUEST", "MISSION_REQUEST_INT",
             "MISSION_REQUEST_LIST", "MISSION_ACK", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT", "FILE_TRANSFER_PROTOCOL",
             "PING", "TIMESYNC", "PARAM_SET", "PARAM_REQUEST_READ", "COMMAND_LONG", "COMMAND_INT", "HEARTBEAT")

    def value(ftype):
        if ftype in ("float", "double"):
            return rng.choice(floats)
        n = bits[ftype]
        lo, hi = (-(1 << (n - 1)), (1 << (n - 1)) - 1) if ftype.startswith("int") else (0, (1 << n) - 1)
        return rng.choice((lo, hi, 0, 1, rng.randint(lo, hi)))

    assert c.result(mav.MAV_CMD_GET_MESSAGE_INTERVAL, 1e9) == mav.MAV_RESULT_DENIED
    for i in range(3000):
        name = rng.choice(names)
        cls = message_class(name)
        fields = {}
        for f, ftype, length in zip(cls.fieldnames, cls.fieldtypes, cls.lengths):
            if ftype == "char":
                fields[f] = bytes(rng.randint(32, 126) for _ in range(rng.randint(0, min(length, 16))))
            else:
                fields[f] = [value(ftype) for _ in range(length)] if length > 1 else value(ftype)
        for f in ("target_system", "target_component"):
            if f in fields and rng.random() < 0.8:
                fields[f] = 1
        if "command" in fields and rng.random() < 0.8:
            fields["command"] = rng.choice((400, 176, 22, 21, 20, 300, 185, 511, 510, 512, 520, 519, 410, 528, 16))
        c.send(Msg(name, fields))
        if i % 100 == 0:
            run_for(host, 0.05)
            c.pump()
            c.inbox.clear()
    run_for(host, 0.5)
    assert c.pump()  # still answering and streaming
