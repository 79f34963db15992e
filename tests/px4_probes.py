"""Probe sequences: the same scripted MAVLink exchanges for real PX4 SITL and for ``swarm sim``, each returning plain
data (results, message kinds, fields) that tests/test_px4_differential.py compares reply by reply.

Every sequence leaves the vehicle as it found it (disarmed, in Hold, parameters restored, no transfer open), so
they run in any order on one PX4 boot.  They need a vehicle on the ground, disarmed, in Hold; only
:func:`offboard_loss_flight` flies.
"""
from __future__ import annotations

import math
import statistics
import struct
import time

from mav_probe import NAN, Probe, custom_mode_of, rates
from mavwire.codec import Msg, mav, message_id

HOLD = (4, 3)
INT32, REAL32 = mav.MAV_PARAM_TYPE_INT32, mav.MAV_PARAM_TYPE_REAL32


def i2f(v: int) -> float:
    return struct.unpack("<f", struct.pack("<i", v))[0]


def f2i(f: float) -> int:
    return struct.unpack("<i", struct.pack("<f", f))[0]


# -- small steps ---------------------------------------------------------------------------------------------
def texts(p: Probe, t: float) -> list[str]:
    """STATUSTEXTs since ``t``, without PX4's logger's ("[logger] ./log/....ulg": we write no ULog)."""
    return [x for x in p.statustexts(t) if not x.startswith("[logger]")]


def acks(p: Probe, t: float, command: int) -> list[int]:
    return [m.result for m in p.since(t, "COMMAND_ACK", lambda m: m.command == command)]


def heartbeat_now(p: Probe):
    """The vehicle's HEARTBEAT right now (REQUEST_MESSAGE 0: PX4 answers it at once, as we do; asked again if it
    does not come in 1.5 s, which happened with the machine's load at 11)."""
    for _ in range(2):
        _, t = p.command(mav.MAV_CMD_REQUEST_MESSAGE, 0.0)
        hb = p.wait(t, "HEARTBEAT", timeout=1.5)
        if hb is not None:
            return hb
    return None


def acked(p: Probe, cmd: int, *params, settle: float = 0.1) -> float:
    """Send a command and wait for its ACK (up to ANSWER_S); returns the time it was sent."""
    _, t = p.command(cmd, *params, settle=settle, timeout=ANSWER_S)
    return t


def state(p: Probe) -> tuple:
    hb = heartbeat_now(p)
    return custom_mode_of(hb), hb.base_mode, hb.system_status


#: how long to wait for an answer: PX4 SITL (and the simulator) answered up to 2-3 s late with the machine at
#: load 13 on 2 cores; waits end at the answer, so only a request without one (an expected silence) pays it
ANSWER_S = 3.0
#: how long to listen when no answer is expected
SILENCE_S = 0.6


def command(p: Probe, cmd: int, *params, settle: float = 0.3, timeout: float = ANSWER_S) -> dict:
    """Every COMMAND_ACK of one command (PX4 answers DO_SET_MODE twice), then the state it left."""
    _, t = p.command(cmd, *params, timeout=timeout, settle=settle)
    mode, base, status = state(p)
    return {"acks": acks(p, t, cmd), "mode": mode, "base_mode": base, "system_status": status}


def to_hold(p: Probe) -> None:
    hb = heartbeat_now(p)
    if hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED:
        p.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0, settle=0.1)
    if custom_mode_of(hb) != HOLD or hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED:
        p.set_mode(*HOLD, settle=0.2)  # (both of its ACKs, before the next command counts its own)


def gcs(p: Probe, seconds: float, setpoints: bool = False) -> None:
    """Be a ground station for ``seconds``: a GCS HEARTBEAT every second (and setpoints at 20 Hz)."""
    end = time.monotonic() + seconds
    while True:
        if p.now() - getattr(p, "_last_hb", -9.0) >= 1.0:
            p.heartbeat()
            p._last_hb = p.now()
        if setpoints:
            p.setpoint()
        p.pump(0.05)
        if time.monotonic() >= end:
            return


def param_set(p: Probe, name: str, value, ptype: int, settle: float = 0.4, answer: bool = True) -> list:
    """The distinct PARAM_VALUEs of ``name`` after a PARAM_SET: waits for the first (up to ANSWER_S, if one is
    expected), then ``settle`` for more."""
    wire = i2f(value) if ptype == INT32 else value
    t = p.send(Msg("PARAM_SET", {"target_system": p.target, "target_component": 1, "param_id": name.encode(),
                                 "param_value": wire, "param_type": ptype}))
    if answer:
        p.wait(t, "PARAM_VALUE", lambda m: m.param_id == name, timeout=ANSWER_S)
    p.pump(settle if answer else SILENCE_S)
    # the distinct values: PX4 echoes a set at once and, through its parameter-change broadcast, usually again
    # 10-20 ms later (not after the first change since boot; more copies when other modules touch parameters)
    return list(dict.fromkeys((m.param_id, m.param_type, f2i(m.param_value) if m.param_type == INT32 else
                               m.param_value) for m in p.since(t, "PARAM_VALUE", lambda m: m.param_id == name)))


def ready(p: Probe, timeout: float = 30.0) -> None:
    """Wait until the vehicle answers a parameter read and a command (PX4 ignored a PARAM_SET sent right after
    its boot in one run of several)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        t = p.send(Msg("PARAM_REQUEST_READ", {"target_system": p.target, "target_component": 1,
                                              "param_id": b"MIS_TAKEOFF_ALT", "param_index": -1}))
        if p.wait(t, "PARAM_VALUE", timeout=0.5) is not None and heartbeat_now(p) is not None:
            return
    raise TimeoutError(f"system {p.target} does not answer parameter reads and commands")


# -- sequences ---------------------------------------------------------------------------------------------------
#: how long :func:`streams` counts arrivals [s]
STREAM_WINDOW_S = 5.0


def streams(p: Probe, seconds: float = STREAM_WINDOW_S) -> dict:
    """Default streams of the API link: message rates (Hz) and the last sample of some (PX4's pre-arm health bit
    came a moment after a parameter change: the last sample of the window is settled).  What queued in the socket
    before the window is read first, not counted."""
    p.pump(0.5)
    t = p.now()
    p.pump(seconds)
    r = rates(p.log, t, t + seconds)
    last = {n: p.since(t, n)[-1] for n in ("HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE", "VFR_HUD",
                                           "MISSION_CURRENT", "ODOMETRY", "PING", "TIMESYNC") if p.since(t, n)}
    return {"rates": r, "last": last, "unknown_ids": dict(p.unknown)}


def configured_rates(p: Probe, names) -> dict[str, float | None]:
    """GET_MESSAGE_INTERVAL of each message: the rate the vehicle is set to stream it at (Hz; None: off or not
    available), independent of how fast a loaded machine lets it send."""
    out = {}
    for name in names:
        t = acked(p, mav.MAV_CMD_GET_MESSAGE_INTERVAL, float(message_id(name)), settle=0.0)
        mi = p.wait(t, "MESSAGE_INTERVAL", lambda m, i=message_id(name): m.message_id == i, timeout=ANSWER_S)
        out[name] = None if mi is None or mi.interval_us <= 0 else round(1e6 / mi.interval_us, 2)
    return out


def modes_disarmed(p: Probe) -> dict:
    """DO_SET_MODE to every main / sub mode while disarmed on the ground: the ACKs and the state after each."""
    out = {}
    cases = [(6, 0), (4, 2), (4, 3), (4, 4), (4, 5), (4, 6), (4, 0), (4, 1), (4, 7), (4, 10), (4, 8), (4, 9),
             (4, 11), (1, 0), (2, 0), (3, 0), (5, 0), (7, 0), (8, 0), (10, 0), (42, 0)]
    for main, sub in cases:
        out[f"custom {main}/{sub}"] = command(p, mav.MAV_CMD_DO_SET_MODE, 1.0, float(main), float(sub))
        to_hold(p)
    out["no custom flag 4/3"] = command(p, mav.MAV_CMD_DO_SET_MODE, 0.0, 6.0, 0.0)
    out["base AUTO only"] = command(p, mav.MAV_CMD_DO_SET_MODE, float(mav.MAV_MODE_FLAG_AUTO_ENABLED))
    to_hold(p)
    for name, cmd in (("NAV_TAKEOFF", mav.MAV_CMD_NAV_TAKEOFF), ("NAV_LAND", mav.MAV_CMD_NAV_LAND),
                      ("NAV_RETURN_TO_LAUNCH", mav.MAV_CMD_NAV_RETURN_TO_LAUNCH)):
        out[f"{name} disarmed"] = command(p, cmd)
        to_hold(p)
    return out


def arming(p: Probe) -> dict:
    """COMPONENT_ARM_DISARM in each state on the ground (no takeoff)."""
    out = {}
    arm, disarm = (mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0), (mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)
    out["disarm disarmed"] = command(p, *disarm)
    out["arm in Hold"] = command(p, *arm)
    out["arm armed"] = command(p, *arm)
    out["p1 NaN armed"] = command(p, mav.MAV_CMD_COMPONENT_ARM_DISARM, NAN)
    out["p1 2"] = command(p, mav.MAV_CMD_COMPONENT_ARM_DISARM, 2.0, timeout=0.8)
    out["p1 0.6"] = command(p, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.6)
    to_hold(p)
    p.set_mode(4, 6, settle=0.1)
    out["arm in Land"] = command(p, *arm)
    p.set_mode(6, 0, settle=0.1)
    out["arm in Offboard without setpoints"] = command(p, *arm)
    to_hold(p)
    out["takeoff below home, armed"] = _takeoff_below_home(p)
    to_hold(p)
    return out


def _takeoff_below_home(p: Probe) -> dict:
    home = p.since(0, "HOME_POSITION")[-1] if p.since(0, "HOME_POSITION") else None
    if home is None:
        p.command(mav.MAV_CMD_GET_HOME_POSITION, settle=0.3)
        home = p.since(0, "HOME_POSITION")[-1]
    p.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, settle=0.1)
    got = command(p, mav.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, home.altitude / 1e3 - 10.0, settle=1.0)
    return got


def statustexts(p: Probe) -> dict:
    """Rejections with and without a ground station listening: the texts PX4 sends."""
    out = {}
    t = p.now()
    p.command(mav.MAV_CMD_MISSION_START, settle=0.3)
    out["mission start, no GCS heartbeat"] = texts(p, t)
    gcs(p, 1.2)
    cases = [("mission start", (mav.MAV_CMD_MISSION_START,)),
             ("AUTO.READY", (mav.MAV_CMD_DO_SET_MODE, 1.0, 4.0, 1.0)),
             ("arm", (mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)),
             ("disarm", (mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.0))]
    for label, cmd in cases:
        t = p.now()
        p.command(*cmd, settle=0.2)
        gcs(p, 2.0)  # PX4 sends some of them a moment after the ACK (later on a loaded machine)
        out[label] = texts(p, t)
    p.set_mode(4, 6, settle=0.1)
    t = p.now()
    p.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, settle=0.2)
    gcs(p, 1.5)
    out["arm in Land"] = texts(p, t)
    to_hold(p)
    return out


#: A REQUEST_MESSAGE answered DENIED or TEMPORARILY_REJECTED is asked again, REQUEST_AGAIN_S later, up to
#: REQUEST_TRIES times in all.  PX4 denies one of a streamed message whose stream has nothing new at that instant
#: (MavlinkReceiver::handle_request_message_command answers ACCEPTED only if the stream's send() sent, and
#: SYS_STATUS's and VFR_HUD's send only when one of their uORB topics changed since their last send).  Measured,
#: rounds of requests on one boot: idle, 100 rounds, SYS_STATUS denied 12 times (its stream's message not in the
#: window after: the diff CI saw), VFR_HUD 7; at load 10 on 2 cores, 150 rounds, 5 and 7; each accepted when asked
#: a second time; MESSAGE_INTERVAL, PARAM_VALUE and STORAGE_INFORMATION denied every time (as by the simulator).
REQUEST_TRIES = 3
REQUEST_AGAIN_S = 0.25


def request_message(p: Probe, name: str) -> tuple[list[int], bool]:
    """REQUEST_MESSAGE ``name``, asked again while it is refused (:data:`REQUEST_TRIES`): the COMMAND_ACK results of
    the last request, and whether the message came after it."""
    for attempt in range(REQUEST_TRIES):
        if attempt:
            p.pump(REQUEST_AGAIN_S)
        t = acked(p, mav.MAV_CMD_REQUEST_MESSAGE, float(message_id(name)))
        results = acks(p, t, mav.MAV_CMD_REQUEST_MESSAGE)
        if results[-1:] not in ([mav.MAV_RESULT_DENIED], [mav.MAV_RESULT_TEMPORARILY_REJECTED]):
            break  # (no answer at all is not asked again either: ANSWER_S was waited)
    return results, bool(p.since(t, name))


def requests(p: Probe) -> dict:
    """REQUEST_MESSAGE (:func:`request_message`), SET/GET_MESSAGE_INTERVAL, other commands: results and what came
    with them."""
    out = {}
    for name in ("AUTOPILOT_VERSION", "HOME_POSITION", "GPS_GLOBAL_ORIGIN", "FLIGHT_INFORMATION", "VFR_HUD",
                 "SYS_STATUS", "HEARTBEAT", "STORAGE_INFORMATION", "PARAM_VALUE", "MESSAGE_INTERVAL"):
        out[f"REQUEST_MESSAGE {name}"] = request_message(p, name)
    t = acked(p, mav.MAV_CMD_REQUEST_MESSAGE, 397.0)
    out["REQUEST_MESSAGE 397 COMPONENT_METADATA"] = (acks(p, t, mav.MAV_CMD_REQUEST_MESSAGE), None)
    vfr = float(message_id("VFR_HUD"))
    for label, params in (("VFR_HUD 2 Hz", (vfr, 5e5)), ("HEARTBEAT", (0.0, 5e5)), ("id 9999", (9999.0, 5e5)),
                          ("VFR_HUD default", (vfr, 0.0))):
        t = acked(p, mav.MAV_CMD_SET_MESSAGE_INTERVAL, *params, settle=0.05)
        out[f"SET_MESSAGE_INTERVAL {label}"] = acks(p, t, mav.MAV_CMD_SET_MESSAGE_INTERVAL)
    t = acked(p, mav.MAV_CMD_GET_MESSAGE_INTERVAL, vfr)
    mi = p.since(t, "MESSAGE_INTERVAL")
    out["GET_MESSAGE_INTERVAL VFR_HUD"] = (acks(p, t, mav.MAV_CMD_GET_MESSAGE_INTERVAL),
                                           mi[0].interval_us if mi else None)
    for label, cmd in (("unknown 31999", (31999,)), ("REQUEST_AUTOPILOT_CAPABILITIES", (520, 1.0)),
                       ("REQUEST_PROTOCOL_VERSION", (519, 1.0)), ("GET_HOME_POSITION", (410,)),
                       ("MISSION_START", (300,)), ("DO_REPOSITION NaN", (192,))):
        t = acked(p, *cmd, settle=0.05)
        out[label] = acks(p, t, cmd[0])
    av = p.since(0, "AUTOPILOT_VERSION")[-1]
    out["capabilities"] = av.capabilities
    out["flight_sw_version"] = av.flight_sw_version
    return out


def params(p: Probe) -> dict:
    """Parameter protocol: reads, accepted and refused sets (everything restored)."""
    out = {}

    def read(name, index=-1, answer=True):
        t = p.send(Msg("PARAM_REQUEST_READ", {"target_system": p.target, "target_component": 1,
                                              "param_id": name.encode(), "param_index": index}))
        if answer:
            p.wait(t, "PARAM_VALUE", timeout=ANSWER_S)
        p.pump(0.1 if answer else SILENCE_S)
        return [(m.param_id, m.param_type, f2i(m.param_value) if m.param_type == INT32 else m.param_value)
                for m in p.since(t, "PARAM_VALUE")]

    out["read MIS_TAKEOFF_ALT"] = read("MIS_TAKEOFF_ALT")
    out["read NAV_DLL_ACT"] = read("NAV_DLL_ACT")
    out["read COM_OBL_RC_ACT"] = read("COM_OBL_RC_ACT")
    out["read COM_DL_LOSS_T"] = read("COM_DL_LOSS_T")
    out["read unknown"] = read("NO_SUCH_PARAM", answer=False)
    out["read index 30000"] = read("", 30000, answer=False)
    out["set MIS_TAKEOFF_ALT 3.0"] = param_set(p, "MIS_TAKEOFF_ALT", 3.0, REAL32)
    out["set MIS_TAKEOFF_ALT back"] = param_set(p, "MIS_TAKEOFF_ALT", 2.5, REAL32)
    out["set unknown"] = param_set(p, "NO_SUCH_PARAM", 1.0, REAL32, answer=False)
    out["set REAL32 as INT32"] = param_set(p, "MIS_TAKEOFF_ALT", 3, INT32, answer=False)
    out["set INT32 as REAL32"] = param_set(p, "NAV_DLL_ACT", 1.0, REAL32, answer=False)
    out["set NAV_DLL_ACT 1"] = param_set(p, "NAV_DLL_ACT", 1, INT32)
    out["set NAV_DLL_ACT back"] = param_set(p, "NAV_DLL_ACT", 0, INT32)
    out["set MIS_TAKEOFF_ALT 5000"] = param_set(p, "MIS_TAKEOFF_ALT", 5000.0, REAL32)
    param_set(p, "MIS_TAKEOFF_ALT", 2.5, REAL32)
    t = p.send(Msg("PARAM_REQUEST_LIST", {"target_system": p.target, "target_component": 1}))
    p.pump(3.0)
    values = p.since(t, "PARAM_VALUE")
    out["list"] = {"count_field": values[0].param_count if values else None, "received": len(values),
                   "names": {m.param_id for m in values}}
    return out


def missions(p: Probe) -> dict:
    """The mission protocol, client side done right (every download ACKed), plus PX4's busy state."""
    out = {}
    peer = (p.codec.sysid, p.codec.compid)
    kinds = ("MISSION_COUNT", "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "MISSION_ITEM_INT")

    previous: list = []

    def exchange(*msgs, settle=0.35, answer=True):
        t = p.send(*msgs)
        if answer:  # (a late answer must not spill over into the next step)
            p.wait(t, None, lambda m: m.get_type() in kinds, timeout=ANSWER_S)
        p.pump(settle if answer else SILENCE_S)
        # distinct replies in order: how many of an upload's requests (sent again every 0.25 s) fall in the
        # window depends on their phase, and a request of the previous step sent again before this step arrived
        # (PX4 on a loaded machine) is not an answer to it
        got = list(dict.fromkeys(_mission_fields(m) for m in p.since(t) if m.get_type() in kinds))
        got = [r for r in got if not (r[0] == "MISSION_REQUEST_INT" and r in previous and len(got) > 1)]
        previous[:] = got
        return got

    def msg(name, **f):
        return Msg(name, {"target_system": p.target, "target_component": 1, **f})

    def item(seq, command=16):
        return msg("MISSION_ITEM_INT", seq=seq, frame=mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command=command,
                   current=0, autocontinue=1, param1=0.0, param2=0.0, param3=0.0, param4=NAN, x=473977420,
                   y=85455940, z=10.0, mission_type=0)

    out["clear"] = exchange(msg("MISSION_CLEAR_ALL", mission_type=0))
    out["list empty"] = exchange(msg("MISSION_REQUEST_LIST", mission_type=0))
    exchange(msg("MISSION_ACK", type=0, mission_type=0), answer=False)
    for mtype, name in ((1, "fence"), (2, "rally")):
        out[f"list {name}"] = exchange(msg("MISSION_REQUEST_LIST", mission_type=mtype))
        exchange(msg("MISSION_ACK", type=0, mission_type=mtype), answer=False)
    out["upload count 2"] = exchange(msg("MISSION_COUNT", count=2, mission_type=0), settle=0.1)
    out["upload item 0"] = exchange(item(0, 22), settle=0.1)
    out["upload item 1"] = exchange(item(1), settle=0.3)
    out["current after upload"] = _current(p)
    out["download list"] = exchange(msg("MISSION_REQUEST_LIST", mission_type=0))
    out["download item 0"] = exchange(msg("MISSION_REQUEST_INT", seq=0, mission_type=0))
    out["download item 1"] = exchange(msg("MISSION_REQUEST_INT", seq=1, mission_type=0))
    out["download ack"] = exchange(msg("MISSION_ACK", type=0, mission_type=0), answer=False)
    out["request outside a transfer"] = exchange(msg("MISSION_REQUEST_INT", seq=0, mission_type=0), answer=False)
    out["clear again"] = exchange(msg("MISSION_CLEAR_ALL", mission_type=0))
    out["current after clear"] = _current(p)
    out["busy: list"] = exchange(msg("MISSION_REQUEST_LIST", mission_type=0))
    out["busy: count"] = exchange(msg("MISSION_COUNT", count=1, mission_type=0))
    exchange(msg("MISSION_ACK", type=0, mission_type=0), answer=False)
    out["wrong seq: count"] = exchange(msg("MISSION_COUNT", count=1, mission_type=0), settle=0.1)
    out["wrong seq: item 3"] = exchange(item(3), settle=0.2)
    p.pump(0.3)
    out["count 0 during an upload"] = exchange(msg("MISSION_COUNT", count=0, mission_type=0))
    out["the upload finished"] = exchange(item(0), settle=0.2)
    out["clear at the end"] = exchange(msg("MISSION_CLEAR_ALL", mission_type=0))
    out["count 0"] = exchange(msg("MISSION_COUNT", count=0, mission_type=0))
    assert peer
    return out


def _mission_fields(m) -> tuple:
    kind = m.get_type()
    if kind == "MISSION_ACK":
        return kind, m.type, m.mission_type
    if kind == "MISSION_COUNT":
        return kind, m.count, m.mission_type
    if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
        return kind, m.seq, m.mission_type
    return kind, m.seq, m.command, m.current, m.frame, m.x, m.y, m.z


def _current(p: Probe) -> tuple:
    """The MISSION_CURRENT of a moment from now (the stream's 1 Hz, or later on a loaded machine)."""
    t = p.now() + 0.2
    p.pump(1.2)
    if not p.since(t, "MISSION_CURRENT"):
        p.wait(t, "MISSION_CURRENT", timeout=ANSWER_S)
    mc = p.since(t, "MISSION_CURRENT")
    return (mc[-1].seq, mc[-1].total, mc[-1].mission_state) if mc else None


def ping_timesync_ftp(p: Probe) -> dict:
    out = {}
    t = p.send(Msg("PING", {"time_usec": 123456, "seq": 7, "target_system": 0, "target_component": 0}))
    p.wait(t, "PING", lambda m: m.target_system != 0, timeout=ANSWER_S)
    out["ping"] = [(m.time_usec, m.seq, m.target_system, m.target_component) for m in p.since(t, "PING")
                   if m.target_system != 0]
    t = p.send(Msg("TIMESYNC", {"tc1": 0, "ts1": 999}))
    p.wait(t, "TIMESYNC", lambda m: m.tc1 != 0, timeout=ANSWER_S)
    out["timesync reply"] = [(m.tc1 != 0, m.ts1) for m in p.since(t, "TIMESYNC") if m.tc1 != 0]
    seq = 100
    for label, op, session, data in (("ResetSessions", 2, 0, b""), ("TerminateSession", 1, 0, b""),
                                     ("ListDirectory /nope", 3, 0, b"/nope\0"),
                                     ("OpenFileRO @PARAM/param.pck", 4, 0, b"@PARAM/param.pck?withdefaults=1\0"),
                                     ("OpenFileRO /nope", 4, 0, b"/nope\0"), ("ReadFile session 7", 5, 7, b""),
                                     ("BurstReadFile session 7", 15, 7, b""), ("CalcFileCRC32 /nope", 14, 0, b"/nope\0"),
                                     ("RemoveFile /nope", 8, 0, b"/nope\0"), ("opcode 99", 99, 0, b""),
                                     ("None", 0, 0, b""), ("ListDirectory /", 3, 0, b"/\0")):
        seq += 1
        head = struct.pack("<HBBBBBBI", seq, session, op, len(data), 0, 0, 0, 0)
        t = p.send(Msg("FILE_TRANSFER_PROTOCOL", {"target_network": 0, "target_system": p.target,
                                                  "target_component": 1,
                                                  "payload": list(head + data) + [0] * (251 - 12 - len(data))}))
        reply_to = (seq + 1) & 0xFFFF

        def answer(m):
            return struct.unpack("<H", bytes(m.payload[:2]))[0] == reply_to

        if p.wait(t, "FILE_TRANSFER_PROTOCOL", answer, timeout=2.0) is None:  # once more, as MAVProxy does
            p.send(Msg("FILE_TRANSFER_PROTOCOL", {"target_network": 0, "target_system": p.target,
                                                  "target_component": 1,
                                                  "payload": list(head + data) + [0] * (251 - 12 - len(data))}))
            p.wait(t, "FILE_TRANSFER_PROTOCOL", answer, timeout=2.0)
        p.pump(0.05)
        replies = []
        for m in p.since(t, "FILE_TRANSFER_PROTOCOL", answer)[:1]:
            b = bytes(m.payload)
            rseq, _s, opcode, size, req, _b, _p, _o = struct.unpack("<HBBBBBBI", b[:12])
            replies.append({"seq": rseq - seq, "opcode": opcode, "req_opcode": req,
                            "error": b[12] if opcode == 129 and size else None,
                            "to": (m.target_system, m.target_component)})
        out[f"ftp {label}"] = replies
    return out


def frames(p: Probe) -> dict:
    """HOME_POSITION, GPS_GLOBAL_ORIGIN and the local frame on the ground: the relations between them."""
    p.command(mav.MAV_CMD_REQUEST_MESSAGE, float(message_id("GPS_GLOBAL_ORIGIN")), settle=0.1)
    p.command(mav.MAV_CMD_GET_HOME_POSITION, settle=0.1)
    t = p.now()
    p.pump(3.0)
    origin = p.since(0, "GPS_GLOBAL_ORIGIN")[-1]
    home = p.since(0, "HOME_POSITION")[-1]
    lpn = p.since(t, "LOCAL_POSITION_NED")
    gpi = p.since(t, "GLOBAL_POSITION_INT")
    z = sum(m.z for m in lpn) / len(lpn)
    alt = sum(m.alt for m in gpi) / len(gpi) / 1e3
    return {"origin_alt": origin.altitude / 1e3, "home_alt": home.altitude / 1e3, "home_z": home.z,
            "ground_z": z, "ground_alt": alt, "relative_alt": sum(m.relative_alt for m in gpi) / len(gpi) / 1e3}


def offboard_loss_flight(p: Probe) -> dict:
    """A GCS (HEARTBEATs throughout): arm, take off, OFFBOARD on a position setpoint stream holding where the takeoff
    ended, stop it 2.5 s (the failsafe), resume (OFFBOARD again), stop it for good (the failsafe lands the
    vehicle and it disarms)."""
    to_hold(p)
    gcs(p, 1.5)
    ground_z = statistics.median(m.z for m in p.since(p.now() - 1.0, "LOCAL_POSITION_NED"))
    p.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, settle=0.1)
    _, t_takeoff = p.command(mav.MAV_CMD_NAV_TAKEOFF, settle=0.1)
    gcs(p, 9.0)
    here = p.since(p.now() - 0.5, "LOCAL_POSITION_NED")[-1]
    hold = (here.x, here.y, here.z)

    def stream(seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            p.setpoint(*hold)
            gcs(p, 0.05)

    stream(1.0)
    p.set_mode(6, 0, settle=0.0)
    stream(3.0)
    t_stop = p.now()
    gcs(p, 2.0)  # the failsafe from 1 s on: longer than a heartbeat period, so that a HEARTBEAT shows it
    heartbeat_now(p)  # (and one asked for, in case a loaded machine delays the periodic ones)
    gcs(p, 0.5)
    t_resume = p.now()
    stream(4.0)
    t_stop2 = p.now()
    gcs(p, 16.0)
    hb = [(tm, custom_mode_of(m), bool(m.base_mode & 128), m.system_status) for tm, m in p.log
          if m.get_type() == "HEARTBEAT" and tm >= t_takeoff]
    lpn = [(tm, m.z, m.vz) for tm, m in p.log if m.get_type() == "LOCAL_POSITION_NED" and tm >= t_takeoff]
    ext = [(tm, m.landed_state) for tm, m in p.log if m.get_type() == "EXTENDED_SYS_STATE" and tm >= t_takeoff]
    said = [(tm, m.text) for tm, m in p.log if m.get_type() == "STATUSTEXT" and tm >= t_takeoff
            and not m.text.startswith("[logger]")]
    to_hold(p)
    return {"t_takeoff": t_takeoff, "t_stop": t_stop, "t_resume": t_resume, "t_stop2": t_stop2, "heartbeats": hb,
            "lpn": lpn, "landed": ext, "texts": said, "ground_z": ground_z, "hold_z": hold[2]}


def transitions(series, t0: float, t1: float = math.inf) -> list:
    """(time after t0, value) at each change of value in [t0, t1)."""
    out, last = [], None
    for t, *v in series:
        if t0 <= t < t1 and tuple(v) != last:
            out.append((t - t0, *v))
            last = tuple(v)
    return out
