"""Fly the calibration flight (bench/calibration_flight.py) on real PX4 SITL with pymavlink; keep the ULogs.

The shell half of ``bench/px4_calibrate.py``: instances from tests/px4_sitl.py's machine-wide pool, one pymavlink
connection per vehicle on its API link, a GCS heartbeat at 1 Hz, setpoints at 20 Hz (the formation's 50 ms slots),
ODOMETRY requested at 50 Hz and recorded as the telemetry a leader sees.  Every instance started is stopped by PID.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import calibration_flight as cf

SETPOINT_PERIOD_S = 0.05
ODOMETRY_ID = 331


@dataclass
class Recording:
    """What one vehicle's link carried, times in seconds of this process's monotonic clock since t0."""

    sysid: int
    ulog: Path | None = None
    ground: np.ndarray | None = None  # (3,) local NED position on the ground before arming
    hover: np.ndarray | None = None
    sent: list = field(default_factory=list)  # (t, fields(9), mask)
    odometry: list = field(default_factory=list)  # (t, time_usec, x, y, z, vx, vy, vz (NED), p, q, r)
    t0: float = 0.0


def _mav():
    from pymavlink import mavutil

    return mavutil


def _heartbeat(conn):
    m = _mav().mavlink
    conn.mav.heartbeat_send(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE)


def _command(conn, sysid, command, *params):
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(sysid, 1, command, 0, *p)


def _send_setpoint(conn, sysid, fields, mask, t_ms):
    m = _mav().mavlink
    x, y, z, vx, vy, vz, ax, ay, az = (float(v) for v in fields)
    conn.mav.set_position_target_local_ned_send(t_ms, sysid, 1, m.MAV_FRAME_LOCAL_NED, mask, x, y, z, vx, vy, vz,
                                                ax, ay, az, 0.0, 0.0)


def _odometry_row(msg, t):
    from scipy.spatial.transform import Rotation

    w, x, y, z = msg.q
    v_body = np.array([msg.vx, msg.vy, msg.vz])
    if msg.child_frame_id == 1:  # MAV_FRAME_LOCAL_NED
        v = v_body
    else:  # body FRD (PX4): rotate to NED with the quaternion (w, x, y, z), as the leader does
        v = Rotation.from_quat([x, y, z, w]).apply(v_body)
    return (t, int(msg.time_usec), msg.x, msg.y, msg.z, *v, msg.rollspeed, msg.pitchspeed, msg.yawspeed)


def fly(sw, log=print) -> list[Recording]:
    """Fly the calibration flight on every instance of ``sw`` (a tests/px4_sitl.Px4Swarm) at once."""
    mavutil = _mav()
    m = mavutil.mavlink
    conns = [mavutil.mavlink_connection(f"udpin:127.0.0.1:{sw.api_port(j)}", source_system=245,
                                        source_component=190) for j in range(sw.n)]
    recs = [Recording(sysid) for sysid in sw.sysids]
    state = [{"armed": False, "mode": None, "pos": None, "landed": None} for _ in conns]
    start = time.monotonic()

    def pump(now_rel=None, until=None):
        """Read what has arrived; with ``until`` (a monotonic time) stop then, even if more is queued (the
        setpoints must go out on time whatever the machine's load: PX4 leaves OFFBOARD after 1 s without them)."""
        for j, c in enumerate(conns):
            while until is None or time.monotonic() < until:
                msg = c.recv_match(blocking=False)
                if msg is None:
                    break
                if msg.get_srcSystem() != recs[j].sysid or msg.get_srcComponent() != 1:
                    continue
                kind = msg.get_type()
                if kind == "HEARTBEAT":
                    state[j]["armed"] = bool(msg.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED)
                    state[j]["mode"] = msg.custom_mode
                elif kind == "LOCAL_POSITION_NED":
                    state[j]["pos"] = np.array([msg.x, msg.y, msg.z])
                elif kind == "EXTENDED_SYS_STATE":
                    state[j]["landed"] = msg.landed_state
                elif kind == "ODOMETRY" and now_rel is not None and recs[j].t0:
                    recs[j].odometry.append(_odometry_row(msg, time.monotonic() - recs[j].t0))

    try:
        # discover, ask for telemetry at 50 Hz, and measure the ground position
        deadline = time.monotonic() + 60
        while any(s["pos"] is None for s in state):
            for c in conns:
                _heartbeat(c)
            pump()
            if time.monotonic() > deadline:
                raise RuntimeError(f"no LOCAL_POSITION_NED from {[r.sysid for r, s in zip(recs, state) if s['pos'] is None]}")
            time.sleep(0.2)
        for j, c in enumerate(conns):
            _command(c, recs[j].sysid, m.MAV_CMD_SET_MESSAGE_INTERVAL, ODOMETRY_ID, 20000)
        samples = [[] for _ in conns]
        t_end = time.monotonic() + 3.0
        while time.monotonic() < t_end:
            pump()
            for j, s in enumerate(state):
                samples[j].append(s["pos"].copy())
            time.sleep(0.05)
        for j, r in enumerate(recs):
            r.ground = np.median(np.array(samples[j]), axis=0)
            r.hover = r.ground + np.array([0.0, 0.0, -cf.HOVER_HEIGHT_M])
            log(f"vehicle {r.sysid}: ground at local {np.round(r.ground, 3).tolist()}")
        # setpoints stream, then OFFBOARD, then arm; each vehicle's flight starts when it is armed (its own t0), so
        # that none waits on the ground for the others (PX4 disarms after COM_DISARM_PRFLT without a takeoff)
        offboard = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        t0s: list[float | None] = [None] * len(conns)
        arm_deadline = time.monotonic() + 60
        k, tick0, last_cmd = 0, time.monotonic(), 0.0
        while True:
            tick = tick0 + k * SETPOINT_PERIOD_S
            delay = tick - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            now = time.monotonic()
            if all(t0 is not None and now - t0 >= cf.DURATION_S for t0 in t0s):
                break
            for j, c in enumerate(conns):
                if t0s[j] is None:
                    fields, mask = np.concatenate([recs[j].ground, np.zeros(6)]), cf.NINE_FIELDS
                else:
                    t = min(now - t0s[j], cf.DURATION_S - 1e-6)
                    fields, mask = cf.setpoint(t, recs[j].hover, state[j]["pos"])
                    recs[j].sent.append((t, fields, mask))
                _send_setpoint(c, recs[j].sysid, fields, mask, int((now - start) * 1e3))
            pump(True, until=tick + SETPOINT_PERIOD_S - 0.005)
            if now - last_cmd > 1.0:
                last_cmd = now
                for j, c in enumerate(conns):
                    _heartbeat(c)
                    mode_ok = state[j]["mode"] is not None and (state[j]["mode"] >> 16) & 0xFF == 6
                    if t0s[j] is None:
                        if now - start > 5.0 and not mode_ok:
                            _command(c, recs[j].sysid, m.MAV_CMD_DO_SET_MODE, offboard, 6)
                        elif mode_ok and not state[j]["armed"]:
                            _command(c, recs[j].sysid, m.MAV_CMD_COMPONENT_ARM_DISARM, 1)
                        elif mode_ok and state[j]["armed"]:
                            t0s[j] = recs[j].t0 = now
                            log(f"vehicle {recs[j].sysid}: armed in OFFBOARD; flying {cf.DURATION_S:g} s")
                    elif now - t0s[j] > 2.0 and (not state[j]["armed"] or not mode_ok):
                        raise RuntimeError(f"vehicle {recs[j].sysid} left OFFBOARD or disarmed at t = "
                                           f"{now - t0s[j]:.1f} s: {state[j]}")
                if now > arm_deadline and any(t0 is None for t0 in t0s):
                    raise RuntimeError(f"not all armed in OFFBOARD after 60 s: {state}")
            k += 1
        # land (AUTO.LAND) and wait for the disarm, which closes the ULog
        deadline = time.monotonic() + 60
        while any(s["armed"] for s in state):
            for j, c in enumerate(conns):
                _heartbeat(c)
                if state[j]["armed"]:
                    _command(c, recs[j].sysid, m.MAV_CMD_DO_SET_MODE, offboard, 4, 6)
            pump()
            if time.monotonic() > deadline:
                raise RuntimeError(f"not disarmed 60 s after the land command: {state}")
            time.sleep(0.5)
        time.sleep(2.0)  # the logger closes the file after the disarm
        log("landed and disarmed")
    finally:
        for c in conns:
            c.close()
    for j, r in enumerate(recs):
        logs = sw.ulogs(j)
        r.ulog = logs[-1] if logs else None
    return recs
