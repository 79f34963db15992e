"""Differential tests: the same MAVLink probes sent to real PX4 SITL and to ``swarm sim``, replies compared.

Real PX4 is the judge.  One PX4 SITL instance (SIH quadrotor, from ../shared/px4-sitl) and one ``swarm sim``
quadrotor (configs/quadrotor.toml's, one follower, on free ports, with the PX4-like [sim] keys of
:data:`PX4_LIKE`) run for the whole module; each probe (tests/px4_probes.py) runs on both at once and the two
answers must be equal, except the differences listed in :data:`INTENDED` (each with the reason, also in
docs/px4-reference.md, "Differential tests").  Only :func:`test_offboard_loss_flight_as_px4` flies.  Where PX4
SITL is not built here every test is skipped, naming the folder (tests/px4_sitl.py).
"""
from __future__ import annotations

import concurrent.futures as cf
import math
import statistics

import pytest

import px4_probes as pp
import px4_sitl
from mav_probe import Probe
from mavwire.codec import mav
from net_helpers import Proc, sim_ports, swarm, toml_table

#: [sim] keys whose defaults are not PX4's yet (the leader on main does not handle them; the lead flips them)
PX4_LIKE = {"origin_below_ground_m": 0.35, "height_error_m": 0.1, "home_alt_noise_m": 0.6,
            "odometry_child_frame": "local_ned"}

#: Differences we keep, per probe and key: what PX4 answers, what we answer, why.
INTENDED = {
    "modes_disarmed": {
        **{f"custom 4/{sub}": ("PX4 accepts it on the ground", "TEMPORARILY_REJECTED: FOLLOW_TARGET, PRECLAND and the"
                               " external modes are not simulated") for sub in (8, 9, 11)},
    },
    "requests": {
        "REQUEST_MESSAGE 397 COMPONENT_METADATA": ("ACCEPTED (PX4 has component metadata)",
                                                   "DENIED: no component metadata; MAVSDK falls back"),
        "REQUEST_PROTOCOL_VERSION": ("ACCEPTED and PROTOCOL_VERSION", "UNSUPPORTED: pymavlink's common dialect has no"
                                     " PROTOCOL_VERSION to send"),
        "capabilities": ("59647", "59583: no SET_ATTITUDE_TARGET (attitude and thrust setpoints are not simulated)"),
        "flight_sw_version": ("255 (v0.0.0: a build without git tags)", "0x010F00FF (v1.15.0 release)"),
    },
    "params": {
        "set MIS_TAKEOFF_ALT 5000": ("sets it (PX4 sets any value of the right type, NaN too)",
                                     "refused: the current value comes back, and a STATUSTEXT"),
        "list": ("908-911 parameters", "the 11 the simulator uses (each also in PX4's list)"),
    },
    "ping_timesync_ftp": {
        "ftp ListDirectory /": ("ACK with PX4's files", "NAK EOF: an empty file system"),
    },
}


@pytest.fixture(scope="module")
def vehicles(tmp_path_factory):
    """{"px4": Probe, "sim": Probe}: one PX4 SITL instance and one swarm sim follower, both on the ground."""
    px4_sitl.require()
    root = tmp_path_factory.mktemp("px4diff")
    px4, locks = px4_sitl.start(1, root / "px4")
    ports = sim_ports(1)
    scen = root / "sim.toml"
    scen.write_text(toml_table({"run": {"name": "differential"}, "swarm": {"followers": 1, "model": "quadrotor"},
                                "sim": {**ports, "spacing_m": 3.0, "home_alt_m": px4.home[2], **PX4_LIKE}}))
    sim = Proc(swarm("sim", str(scen), "--duration", "1800"), root / "sim.log")
    probes = {}
    try:
        probes = {"px4": Probe(px4.api_port(0), px4.sysids[0]), "sim": Probe(ports["api_remote_base"], 1)}
        for p in probes.values():
            p.wait_peer(30.0)
            pp.ready(p)
        yield probes
    finally:
        for p in probes.values():
            p.close()
        code = sim.stop()
        px4.stop()
        locks.release()
        assert not any(px4.alive()), f"PX4 instances left running: {px4.pids}"
        assert code in (0, -15), sim.output()[-2000:]


def both(vehicles, probe, *args):
    """Run one probe on PX4 and on swarm sim at the same time: (px4 answer, sim answer)."""
    with cf.ThreadPoolExecutor(2) as ex:
        a = ex.submit(probe, vehicles["px4"], *args)
        b = ex.submit(probe, vehicles["sim"], *args)
        return a.result(), b.result()


def compare(name: str, px4: dict, sim: dict) -> None:
    """Every key equal, except the intended differences (which must still differ: a fixed one is news)."""
    intended = INTENDED.get(name, {})
    wrong = [f"{k}:\n    PX4:       {px4[k]!r}\n    swarm sim: {sim.get(k)!r}" for k in px4
             if k not in intended and px4[k] != sim.get(k)]
    same = [k for k in intended if k in px4 and px4[k] == sim.get(k)]
    assert not wrong, f"{name}: swarm sim differs from PX4 in\n" + "\n".join(wrong)
    assert not same, f"{name}: listed as intended differences but now equal (update INTENDED and the docs): {same}"


def test_gcs_link_arming_with_nav_dll_act_and_statustext_only_to_a_gcs(vehicles):
    """No GCS HEARTBEAT since boot: the GCS link is lost; with NAV_DLL_ACT = 2 arming is refused, and the reason
    reaches nobody until a GCS HEARTBEAT comes (then the queued texts, younger than 5 s, arrive); then it arms."""
    def probe(p):
        out = {"set": pp.param_set(p, "NAV_DLL_ACT", 2, pp.INT32)}
        t = p.now()
        out["arm without GCS"] = pp.command(p, 400, 1.0)["acks"]
        out["texts without GCS"] = pp.texts(p, t)
        pp.gcs(p, 2.5)
        said = pp.texts(p, t)
        # PX4's health report "Preflight Fail: No connection to the GCS" came before, after, or (in some runs) not
        # within the window; the sim sends it after the refusal
        out["texts once a GCS listens"] = [x for x in said if not x.startswith("Preflight Fail")]
        out["preflight fail"] = "Preflight Fail: No connection to the GCS" in said
        out["arm with GCS"] = pp.command(p, 400, 1.0)["acks"]
        pp.to_hold(p)
        out["restore"] = pp.param_set(p, "NAV_DLL_ACT", 0, pp.INT32)
        return out

    px4, sim = both(vehicles, probe)
    assert px4["arm without GCS"] == [1] and px4["texts without GCS"] == []  # what PX4 does, to read the rest by
    assert sim.pop("preflight fail")
    px4.pop("preflight fail")
    if px4["set"] == [] and sim["set"] == [("NAV_DLL_ACT", pp.INT32, 2)]:
        px4["set"] = sim["set"]  # PX4 applied but did not echo the first PARAM_SET after boot (2 boots of about 20)
    compare("gcs", px4, sim)


def test_default_streams_kinds_and_rates(vehicles):
    px4, sim = both(vehicles, pp.streams)
    # PX4's onboard streams we do not simulate, and message ids outside pymavlink's common dialect
    not_simulated = {"ATTITUDE_QUATERNION", "ATTITUDE_TARGET", "HIGHRES_IMU", "POSITION_TARGET_LOCAL_NED",
                     "SERVO_OUTPUT_RAW", "ESTIMATOR_STATUS", "OPEN_DRONE_ID_LOCATION",
                     "OPEN_DRONE_ID_SYSTEM", "SCALED_PRESSURE", "VIBRATION"}
    lower_rate = {"ATTITUDE": 30.0, "GLOBAL_POSITION_INT": 10.0}  # PX4: 100, 50 Hz (CPU per simulated follower)
    pr, sr = px4["rates"], sim["rates"]
    assert set(sr) <= set(pr), f"swarm sim streams what PX4 does not: {set(sr) - set(pr)}"
    assert set(pr) - set(sr) <= not_simulated, f"PX4 streams what we do not: {set(pr) - set(sr) - not_simulated}"
    # the configured rates (GET_MESSAGE_INTERVAL) must be PX4's; what arrives only roughly (a real-time process on
    # a machine at load 12 on 2 cores sent LOCAL_POSITION_NED at 16 Hz of 30 once)
    names = sorted(set(sr) - {"HEARTBEAT"})
    cp, cs = both(vehicles, pp.configured_rates, names)
    for name in names:
        if name in lower_rate:
            expect, tol = lower_rate[name], 0.02
        elif cp[name] is None:  # PX4: "unlimited", sent on each update (GPS_RAW_INT 8 Hz, MISSION_CURRENT 1 Hz):
            # its arrival rate over the 5 s window, within 20 % or one message either way (1 Hz counts 4 to 6)
            expect, tol = pr[name], max(0.2, 1.0 / (pp.STREAM_WINDOW_S * pr[name]))
        else:
            expect, tol = cp[name], 0.02
        assert cs[name] == pytest.approx(expect, rel=tol), (name, cp[name], pr[name], cs[name])
        for who, got, want in (("PX4", pr, cp[name] or pr[name]), ("swarm sim", sr, cs[name])):
            assert 0.4 * want <= got[name] <= 1.5 * want + 0.3, (who, name, want, got[name])
    assert set(px4["unknown_ids"]) <= {8, 380, 410, 411, 436}, px4["unknown_ids"]  # LINK_NODE_STATUS ... CURRENT_MODE
    hb_p, hb_s = px4["last"]["HEARTBEAT"], sim["last"]["HEARTBEAT"]
    for f in ("type", "autopilot", "base_mode", "custom_mode", "system_status", "mavlink_version"):
        assert getattr(hb_p, f) == getattr(hb_s, f), f
    # PX4's LOGGING bit comes and goes with its logger (absent in one run) and PREARM_CHECK was clear in another
    # (a moment after a parameter change): the rest must match, and the sim is ready to arm
    varies = mav.MAV_SYS_STATUS_LOGGING | mav.MAV_SYS_STATUS_PREARM_CHECK
    for f in ("onboard_control_sensors_present", "onboard_control_sensors_enabled", "onboard_control_sensors_health"):
        assert getattr(px4["last"]["SYS_STATUS"], f) & ~varies == getattr(sim["last"]["SYS_STATUS"], f) & ~varies, f
    assert sim["last"]["SYS_STATUS"].onboard_control_sensors_health & mav.MAV_SYS_STATUS_PREARM_CHECK
    for msg, fields in (("EXTENDED_SYS_STATE", ("vtol_state", "landed_state")),
                        ("MISSION_CURRENT", ("seq", "total", "mission_state", "mission_mode")),
                        ("ODOMETRY", ("frame_id", "child_frame_id", "estimator_type")),
                        ("PING", ("target_system", "target_component"))):
        for f in fields:
            assert getattr(px4["last"][msg], f) == getattr(sim["last"][msg], f), (msg, f)
    assert math.isnan(px4["last"]["VFR_HUD"].airspeed) and math.isnan(sim["last"]["VFR_HUD"].airspeed)
    assert px4["last"]["TIMESYNC"].tc1 == 0 == sim["last"]["TIMESYNC"].tc1  # requests, as PX4's


def test_do_set_mode_to_every_mode_while_disarmed(vehicles):
    px4, sim = both(vehicles, pp.modes_disarmed)
    compare("modes_disarmed", px4, sim)


def test_arm_and_disarm_in_each_state_and_takeoff_below_home(vehicles):
    px4, sim = both(vehicles, pp.arming)
    compare("arming", px4, sim)


def test_statustext_on_rejections(vehicles):
    px4, sim = both(vehicles, pp.statustexts)
    if px4["AUTO.READY"] == [] and sim["AUTO.READY"] == ["Unsupported auto mode\t"]:
        px4["AUTO.READY"] = sim["AUTO.READY"]  # PX4 left this one out in 1 run of 7 (docs/px4-reference.md)
    compare("statustexts", px4, sim)


def test_request_message_intervals_and_other_commands(vehicles):
    # (PX4 denies a request of a stream with nothing new at that instant: the probe asks again, pp.request_message)
    px4, sim = both(vehicles, pp.requests)
    compare("requests", px4, sim)


def test_parameter_protocol(vehicles):
    px4, sim = both(vehicles, pp.params)
    assert sim["list"]["names"] <= px4["list"]["names"]
    assert sim["list"]["count_field"] == sim["list"]["received"] == len(sim["list"]["names"])
    compare("params", px4, sim)


def test_mission_protocol(vehicles):
    px4, sim = both(vehicles, pp.missions)
    compare("missions", px4, sim)


def test_ping_timesync_and_ftp(vehicles):
    px4, sim = both(vehicles, pp.ping_timesync_ftp)
    compare("ping_timesync_ftp", px4, sim)


def test_home_origin_and_local_frame_agree_with_each_other(vehicles):
    """HOME_POSITION.z = origin - home altitude; the local z of the ground = origin - its altitude; the ground is not
    at z = 0 but within a metre of it (PX4 sets its origin from a GNSS altitude: measured 0.35 m below the ground
    in one boot, 0.45 m above in another; the sim's PX4-like keys: 0.35 m below, plus its height error)."""
    px4, sim = both(vehicles, pp.frames)
    for name, f in (("PX4", px4), ("swarm sim", sim)):
        assert f["home_z"] == pytest.approx(f["origin_alt"] - f["home_alt"], abs=0.01), (name, f)
        assert f["ground_z"] == pytest.approx(f["origin_alt"] - f["ground_alt"], abs=0.02), (name, f)
        assert abs(f["ground_z"]) < 1.2, (name, f)
    # (the sim's origin is 0.35 m below its ground, sim.origin_below_ground_m, but what these messages show of the
    # ground is the estimate's, with the height error of the moment, std 0.34 m: its z is above 0 about one time
    # in five, so no sign is asserted here; tests/test_vehicle_failsafes.py checks the depth itself)


def test_offboard_loss_flight_as_px4(vehicles):
    """With a GCS connected: OFFBOARD, setpoints stop 2.5 s (COM_OF_LOSS_T 1 s: the failsafe, POSCTL, CRITICAL),
    resume (OFFBOARD again by itself), stop for good (POSCTL without sticks descends at about MPC_LAND_SPEED, lands,
    disarms after COM_DISARM_LAND, and shows OFFBOARD again, disarmed)."""
    px4, sim = both(vehicles, pp.offboard_loss_flight)
    seq = {}
    for name, f in (("px4", px4), ("sim", sim)):
        after = pp.transitions([(t, *v) for t, *v in f["heartbeats"]], f["t_stop"])
        while after and after[0][1] == (6, 0) and after[0][2]:  # OFFBOARD until the failsafe
            after.pop(0)
        seq[name] = [v for _, *v in after]
        fs = [t for t, mode, armed, status in after if status == 5]
        assert fs and 0.9 <= fs[0] <= 2.3, (name, after)  # 1 s, plus up to one heartbeat period
        back = [t for t, mode, armed, status in after if mode == (6, 0) and t > f["t_resume"] - f["t_stop"]]
        assert back and back[0] - (f["t_resume"] - f["t_stop"]) <= 1.6, (name, after)
        off = [t for t, mode, armed, status in after if not armed]
        assert off, (name, after, [(round(t - f["t_stop"], 1), round(z, 2)) for t, z, _ in f["lpn"][::30]], f["texts"])
        seq[name + " disarm"] = off[0] - (f["t_stop2"] - f["t_stop"])
        assert 1.8 <= f["ground_z"] - f["hold_z"] <= 3.2, (name, f["ground_z"], f["hold_z"])  # took off ~2.5 m
        landed = pp.transitions(f["landed"], f["t_stop2"])
        assert landed[-1][1] == 1 and 4 not in [v for _, v in landed], (name, landed)  # no LANDING state
        detected = f["t_stop2"] + min(t for t, v in landed if v == 1)
        moving = [(t, vz) for t, z, vz in f["lpn"] if f["t_stop2"] + 1.5 <= t <= detected and vz > 0.1]
        assert moving and 0.3 <= statistics.median(v for _, v in moving) <= 0.9, (name, landed, moving)
        seq[name + " descent"] = statistics.median(v for _, v in moving)  # about MPC_LAND_SPEED (0.7 m/s)
        seq[name + " touchdown to landed"] = detected - moving[-1][0]
        seq[name + " texts"] = [x for t, x in f["texts"]]
    assert seq["px4"] == seq["sim"], seq
    assert seq["px4 texts"] == seq["sim texts"], seq
    assert 3.0 <= seq["px4 disarm"] <= 14.0 and 3.0 <= seq["sim disarm"] <= 14.0, seq
    assert abs(seq["px4 disarm"] - seq["sim disarm"]) < 5.0, seq  # PX4 detects the landing sooner (docs)
    print({k: v for k, v in seq.items() if isinstance(v, float)})
    # (how far behind each probe's reader fell: its times are the kernel's arrival times, so this moves none of them)
    print({"probe read lag max s": {name: round(p.lag_max, 3) for name, p in vehicles.items()}})
