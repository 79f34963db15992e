"""Reading tlogs (pymavlink) into :class:`~.slots.VehicleLog`, one per vehicle, and identifying each."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from swarm_scenario.validate import ScenarioError

from .slots import FIELDS, MAV_FRAME_LOCAL_NED, VehicleLog, setpoint_rows, MAV_FRAME_BODY_FRD
from .fit import FollowerFit, identify_follower


def body_to_ned(q: np.ndarray, v_body: np.ndarray) -> np.ndarray:
    """``R(q) v`` for quaternions (N, 4) w-x-y-z (body -> NED, normalised here) and body vectors (N, 3)."""
    w, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])  # (3, 3, N)
    return np.einsum("ijn,nj->ni", r, v_body)


def clock_ratio(log_t: np.ndarray, vehicle_t: np.ndarray) -> float:
    """Elapsed vehicle time over elapsed log time of the same samples (1 for a real-time log)."""
    if len(log_t) < 2 or log_t[-1] <= log_t[0]:
        return 1.0
    return float((vehicle_t[-1] - vehicle_t[0]) / (log_t[-1] - log_t[0]))


# ============================================================================ shell: reading tlogs
def _messages(path: Path):
    """All well-formed messages of a tlog, in order, with ``msg._timestamp`` (pymavlink)."""
    from pymavlink import mavutil

    mavutil.set_dialect("common")  # pymavlink's global dialect; our own codec (mavwire) does not use it
    conn = mavutil.mavlogfile(str(path), robust_parsing=True)
    try:
        out = []
        while True:
            m = conn.recv_msg()
            if m is None:
                return out
            if m.get_type() != "BAD_DATA" and not m.get_type().startswith("UNKNOWN"):
                out.append(m)
    finally:
        conn.close()


def read_tlog(path: str | Path) -> list[VehicleLog]:
    """One :class:`VehicleLog` per vehicle (a system sending ODOMETRY or LOCAL_POSITION_NED from component 1).

    Raises :class:`ScenarioError` ``(file, "", reason)`` for unreadable files and logs without
    telemetry or setpoints.  A clock check rejects logs whose timestamps do not follow the vehicle's
    own clock by 2 % (e.g. a lockstep run: its tlog is stamped in wall-clock time).
    """
    p = Path(path)

    def bad(reason: str) -> ScenarioError:
        return ScenarioError([(str(p), "", reason)])

    from swarm_scenario.files import NotReadable, check_regular

    try:
        check_regular(p, "a tlog")
    except NotReadable as exc:
        raise bad(str(exc)) from None
    try:
        msgs = _messages(p)
    except Exception as exc:  # noqa: BLE001 - pymavlink raises many kinds on garbage; report, never a traceback
        raise bad(f"not a readable tlog ({type(exc).__name__}: {exc})") from None
    if not msgs:
        raise bad("no MAVLink messages: not a tlog (8-byte big-endian microseconds + MAVLink frame per record)")
    rows: dict[int, dict[str, list]] = {}
    for m in msgs:
        if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
            rows.setdefault(-1, {}).setdefault("setpoints", []).append(m)
        elif m.get_srcComponent() == 1 and m.get_type() in _TELEMETRY:
            rows.setdefault(m.get_srcSystem(), {}).setdefault(m.get_type(), []).append(m)
    setpoints = rows.pop(-1, {}).get("setpoints", [])
    vehicles = sorted(s for s, r in rows.items() if "ODOMETRY" in r or "LOCAL_POSITION_NED" in r)
    if not vehicles:
        raise bad("no vehicle telemetry (ODOMETRY, or LOCAL_POSITION_NED with ATTITUDE, from component 1)")
    return [_vehicle_log(str(p), sysid, rows[sysid], [m for m in setpoints if m.target_system in (0, sysid)], bad)
            for sysid in vehicles]


_TELEMETRY = ("ODOMETRY", "LOCAL_POSITION_NED", "ATTITUDE", "HEARTBEAT", "EXTENDED_SYS_STATE")


def _col(msgs: list, *names: str) -> np.ndarray:
    """Fields of messages as a float array (len(msgs), len(names))."""
    return np.array([[getattr(m, n) for n in names] for m in msgs], dtype=float).reshape(len(msgs), len(names))


def _vehicle_log(source: str, sysid: int, r: dict, setpoints: list, bad) -> VehicleLog:
    """One vehicle's streams (``r``: its messages by type) and the setpoints addressed to it."""
    from mavwire import px4

    name = f"system {sysid}"
    if "ODOMETRY" in r:
        od = [m for m in r["ODOMETRY"] if m.frame_id == MAV_FRAME_LOCAL_NED
              and m.child_frame_id in (MAV_FRAME_BODY_FRD, MAV_FRAME_LOCAL_NED)]
        if not od:
            raise bad(f"{name}: no ODOMETRY in frame LOCAL_NED with child frame BODY_FRD or LOCAL_NED")
        t = rt = _col(od, "_timestamp")[:, 0]
        vb, body = _col(od, "vx", "vy", "vz"), _col(od, "child_frame_id")[:, 0] == MAV_FRAME_BODY_FRD
        v = np.where(body[:, None], body_to_ned(np.array([m.q for m in od], dtype=float), vb), vb)
        pv = np.concatenate([_col(od, "x", "y", "z"), v], axis=1)
        rates = _col(od, "rollspeed", "pitchspeed", "yawspeed")
        src, vehicle_t = "ODOMETRY", _col(od, "time_usec")[:, 0] * 1e-6
    else:
        if "ATTITUDE" not in r:
            raise bad(f"{name}: LOCAL_POSITION_NED without ATTITUDE (no body rates) and no ODOMETRY")
        lp, at = r["LOCAL_POSITION_NED"], r["ATTITUDE"]
        t, pv = _col(lp, "_timestamp")[:, 0], _col(lp, "x", "y", "z", "vx", "vy", "vz")
        rt, rates = _col(at, "_timestamp")[:, 0], _col(at, "rollspeed", "pitchspeed", "yawspeed")
        src, vehicle_t = "LOCAL_POSITION_NED+ATTITUDE", _col(lp, "time_boot_ms")[:, 0] * 1e-3
    if not setpoints:
        raise bad(f"{name}: no SET_POSITION_TARGET_LOCAL_NED setpoints for it (identification needs the inputs)")
    if "HEARTBEAT" not in r:
        raise bad(f"{name}: no HEARTBEAT from it (cannot tell when it flew in OFFBOARD)")
    values, accepted, modelled = setpoint_rows(_col(setpoints, "type_mask")[:, 0].astype(int),
                                               _col(setpoints, "coordinate_frame")[:, 0], _col(setpoints, *FIELDS))
    hb = r["HEARTBEAT"]
    status = [(_col(hb, "_timestamp")[:, 0], np.array([px4.decode_custom_mode(m.custom_mode)[0] == px4.OFFBOARD
                                                       and bool(m.base_mode & 128) for m in hb]))]  # armed
    if "EXTENDED_SYS_STATE" in r:  # landed_state 2: MAV_LANDED_STATE_IN_AIR
        status.append((_col(r["EXTENDED_SYS_STATE"], "_timestamp")[:, 0],
                       _col(r["EXTENDED_SYS_STATE"], "landed_state")[:, 0] == 2))
    status = [(ts[o], ok[o]) for ts, ok in status for o in [np.argsort(ts, kind="stable")]]
    o, ro = np.argsort(t, kind="stable"), np.argsort(rt, kind="stable")  # two writer threads: nearly sorted
    ratio = clock_ratio(t[o], vehicle_t[o])
    if abs(ratio - 1.0) > 0.02:
        raise bad(f"{name}: the log's timestamps do not follow the vehicle's clock ({ratio:.3f} s of vehicle "
                  f"time per second of log; a lockstep run's wall-clock tlog?); identify needs a real-time log")
    sp_t = _col(setpoints, "_timestamp")[accepted, 0]
    so = np.argsort(sp_t, kind="stable")
    return VehicleLog(sysid, source, src, t[o], pv[o], rt[ro], rates[ro], sp_t[so], values[accepted][so],
                      modelled[accepted][so], tuple(status))


# ============================================================================ shell: outputs and CLI
def identify_tlogs(paths, slot_s: float, **kw) -> list[FollowerFit]:
    """Read every tlog, group the vehicles by sysid and fit each; followers ordered by sysid (1..M)."""
    by_sysid: dict[int, list[VehicleLog]] = {}
    for path in paths:
        for log in read_tlog(path):
            by_sysid.setdefault(log.sysid, []).append(log)
    ids = sorted(by_sysid)
    if ids != list(range(1, len(ids) + 1)):
        raise ScenarioError([(", ".join(map(str, paths)), "", f"vehicles with system ids {ids}: the leader "
                              f"addresses follower m as system m, so the logs must cover systems 1..M")])
    fits = []
    for sysid in ids:
        try:
            fits.append(identify_follower(by_sysid[sysid], slot_s, **kw))
        except ValueError as exc:
            raise ScenarioError([(", ".join(log.source for log in by_sysid[sysid]), "", f"system {sysid}: {exc}")]) \
                from None
    return fits
