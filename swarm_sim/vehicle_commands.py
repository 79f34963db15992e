"""COMMAND_LONG / COMMAND_INT handlers of the follower: each returns the MAV_RESULT of the COMMAND_ACK, or None
when PX4 sends no ACK; the texts PX4 logs go to the vehicle's STATUSTEXT log.

Every result and text below was measured on PX4 SITL a70a5583 unless it says otherwise (docs/px4-reference.md,
"Differential tests"; tests/test_px4_differential.py compares them with the live PX4).
"""
from __future__ import annotations

import math

from mavwire import px4
from mavwire.codec import message_name, mav

from . import statustext as st
from . import telemetry as tm
from .vehicle_rules import ACCEPTED, DENIED, FAILED, TEMPORARILY_REJECTED, UNSUPPORTED, Request

FORCE_MAGIC = 21196
NOT_SIMULATED_AUTO = frozenset({8, 9, *range(11, 19)})  # FOLLOW_TARGET, PRECLAND, EXTERNAL1..8
UNSUPPORTED_AUTO = frozenset({1, 7, 10})  # READY, RTGS, VTOL_TAKEOFF: PX4 "Unsupported auto mode"
MANUAL_MAIN = {px4.MANUAL: px4.FlightMode.MANUAL, px4.ALTCTL: px4.FlightMode.ALTCTL,
               px4.POSCTL: px4.FlightMode.POSCTL, px4.ACRO: px4.FlightMode.ACRO,
               px4.STABILIZED: px4.FlightMode.STABILIZED}
#: PX4's names of the modes, as its texts say them
MODE_NAMES = {px4.FlightMode.HOLD: "Hold", px4.FlightMode.TAKEOFF: "Takeoff", px4.FlightMode.LAND: "Land",
              px4.FlightMode.RTL: "Return", px4.FlightMode.OFFBOARD: "Offboard", px4.FlightMode.MISSION: "Mission",
              px4.FlightMode.POSCTL: "Position", px4.FlightMode.ALTCTL: "Altitude",
              px4.FlightMode.STABILIZED: "Stabilized", px4.FlightMode.MANUAL: "Manual", px4.FlightMode.ACRO: "Acro"}


def _round(v: float) -> int | None:
    """C's lroundf (halves away from zero), None for a non-finite value."""
    if not (isinstance(v, (int, float)) and math.isfinite(v)):
        return None
    return int(math.copysign(math.floor(abs(v) + 0.5), v))


def _byte(v: float) -> int:
    """PX4 casts these params to uint8_t; a NaN becomes 0 there (measured: sub mode NaN selects MISSION)."""
    r = _round(v)
    return 0 if r is None else r & 0xFF


def arm(core, link, p, now):
    """400: p1 rounded 1 arm / 0 disarm; NaN counts 0, as PX4's lroundf on x86-64 (measured: an armed vehicle on
    the ground disarms, ACCEPTED); any other p1: no ACK at all (PX4 logs "Unsupported ARM_DISARM param" and
    answers nothing, measured for 2 and -1)."""
    action = 0 if isinstance(p[0], float) and math.isnan(p[0]) else _round(p[0])
    if action not in (0, 1):
        core.say(now, st.CRITICAL, f"Unsupported ARM_DISARM param: {p[0]:.3f}\t")
        return None
    forced = _round(p[1]) == FORCE_MAGIC
    was_armed = core.status.armed
    result = core.request(Request("arm" if action == 1 else "disarm", forced=forced), now)
    if action == 1 and result != ACCEPTED:
        core.say(now, st.CRITICAL, "Arming denied: Resolve system health failures first\t")
        s = core.status
        if s.gcs_required and s.gcs_lost:  # PX4's health report follows (measured, no tab)
            core.say(now, st.CRITICAL, "Preflight Fail: No connection to the GCS")
    elif action == 1 and not was_armed:
        core.say(now, st.INFO, "Armed by external command\t")
    elif action == 0 and was_armed and not core.status.armed:
        core.say(now, st.INFO, "Disarmed by external command\t")
    return result


def set_mode(core, link, p, now):
    """176: p1 base mode (custom-mode flag 1), p2 main, p3 sub (uint8 casts, as PX4)."""
    if not math.isfinite(p[0]):
        return DENIED  # ours: PX4 casts a NaN base mode to whatever (measured: it selected LAND)
    base, main, sub = _round(p[0]) & 0xFF, _byte(p[1]), _byte(p[2])
    if not base & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return core.request(_standard_mode(base), now)
    if main == px4.OFFBOARD:
        return _mode(core, px4.FlightMode.OFFBOARD, now)
    if main in MANUAL_MAIN:
        if main == px4.POSCTL and sub != 0:  # ORBIT, SLOW
            return core.request(Request("set_mode", not_simulated=True), now)
        return _mode(core, MANUAL_MAIN[main], now)
    if main != px4.AUTO:  # 0, 8 (RATTITUDE), 9, 10 (TERMINATION), above: PX4 ACCEPTS and changes nothing
        return core.request(Request("set_mode", noop=True), now)
    if sub in UNSUPPORTED_AUTO or sub > 18:
        core.say(now, st.CRITICAL, "Unsupported auto mode\t")
        return core.request(Request("set_mode", unsupported=True), now)
    if sub in NOT_SIMULATED_AUTO:
        return core.request(Request("set_mode", not_simulated=True), now)
    mode = px4.FlightMode.MISSION if sub == 0 else px4.mode_from_main_sub(px4.AUTO, sub)
    return _mode(core, mode, now)


def _standard_mode(base: int) -> Request:
    """DO_SET_MODE without the custom-mode flag, by PX4's base-mode rules (Commander.cpp)."""
    manual = base & mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    if base & mav.MAV_MODE_FLAG_AUTO_ENABLED:
        return Request("set_mode", mode=px4.FlightMode.MISSION)
    if manual and base & mav.MAV_MODE_FLAG_GUIDED_ENABLED:
        return Request("set_mode", mode=px4.FlightMode.POSCTL)
    if manual and base & mav.MAV_MODE_FLAG_STABILIZE_ENABLED:
        return Request("set_mode", mode=px4.FlightMode.STABILIZED)
    if manual:
        return Request("set_mode", mode=px4.FlightMode.MANUAL)
    return Request("set_mode", noop=True)


def _mode(core, mode, now, text: str | None = None):
    before = core.status.mode
    result = core.request(Request("set_mode", mode=mode), now)
    if result == TEMPORARILY_REJECTED:
        core.say(now, st.CRITICAL, f"Switching to {MODE_NAMES[mode]} is currently not available\t")
    elif text and core.status.mode is mode and before is not mode:
        core.say(now, st.INFO, text)
    return result


def takeoff(core, link, p, now):
    """22: p7 altitude AMSL, NaN: MIS_TAKEOFF_ALT above home ("Using default takeoff altitude"); a target at or
    below the current altitude is accepted, no climb ("Already higher than takeoff altitude")."""
    mis = core.params.values["MIS_TAKEOFF_ALT"]
    if math.isfinite(p[6]):
        target = p[6]
    else:
        target = core.est.home_alt + mis
        core.say(now, st.INFO, f"Using default takeoff altitude: {mis:.1f} m\t")
    core.pending_takeoff_alt = target
    try:
        result = _mode(core, px4.FlightMode.TAKEOFF, now)
    finally:
        core.pending_takeoff_alt = None
    if result == ACCEPTED and target <= core.altitude_estimate() + 0.1:
        core.say(now, st.INFO, "Already higher than takeoff altitude\t")
    return result


def land(core, link, p, now):
    return _mode(core, px4.FlightMode.LAND, now, "Landing at current position\t")


def rtl(core, link, p, now):
    return _mode(core, px4.FlightMode.RTL, now, "Returning to launch\t")


def mission_start(core, link, p, now):
    if not core.missions.has_mission:
        core.say(now, st.CRITICAL, "Mission start denied! No valid mission\t")
        return DENIED
    core.say(now, st.WARNING, "swarm sim: missions are stored, not flown")
    return TEMPORARILY_REJECTED


def flight_termination(core, link, p, now):
    """185: p1 > 0.5 terminates (motors off) when armed; DENIED when disarmed (PX4's Commander)."""
    if not (math.isfinite(p[0]) and p[0] > 0.5):
        return ACCEPTED
    if not core.status.armed:
        return DENIED
    core.motors_off(now, "flight termination")
    return ACCEPTED


def set_message_interval(core, link, p, now):
    """511: p1 message id, p2 interval us (< 0 off, 0 default); FAILED for HEARTBEAT, unknown ids and p3/p4/p7."""
    msg_id, interval = _round(p[0]), p[1]
    name = message_name(msg_id) if msg_id is not None else None
    if name not in core.streams or not math.isfinite(interval):
        return FAILED
    if any(math.isfinite(v) and v != 0 for v in (p[2], p[3], p[6])):
        return FAILED
    core.set_interval(link, name, None if interval < 0 else (core.default_interval(name, link) if interval == 0
                                                               else interval / 1e6), now)
    return ACCEPTED


def get_message_interval(core, link, p, now):
    """510: MESSAGE_INTERVAL (interval -1 off; 0 for a message we never stream: "not available"), ACCEPTED."""
    msg_id = _round(p[0])
    if msg_id is None or not 0 <= msg_id <= 0xFFFF:  # (MESSAGE_INTERVAL.message_id is a uint16)
        return DENIED
    name = message_name(msg_id)
    if name in core.streams:
        core.send(link, tm.message_interval(msg_id, core.interval(link, name)))
    else:
        core.send(link, tm.message_interval(msg_id, 0.0))
    return ACCEPTED


def request_message(core, link, p, now):
    """512: the message, then ACCEPTED; DENIED for messages we do not send."""
    msg_id = _round(p[0])
    name = message_name(msg_id) if msg_id is not None else None
    if name not in core.on_request:
        return DENIED
    core.send(link, core.build(name, now))
    return ACCEPTED


def capabilities(core, link, p, now):
    core.send(link, core.build("AUTOPILOT_VERSION", now))
    return ACCEPTED


def protocol_version(core, link, p, now):
    """519: PX4 answers PROTOCOL_VERSION, which pymavlink's common dialect (2.4.50) does not have: UNSUPPORTED."""
    return UNSUPPORTED


def home(core, link, p, now):
    core.send(link, core.build("HOME_POSITION", now))
    return ACCEPTED


def flight_information(core, link, p, now):
    core.send(link, core.build("FLIGHT_INFORMATION", now))
    return ACCEPTED


COMMANDS = {
    mav.MAV_CMD_COMPONENT_ARM_DISARM: arm,
    mav.MAV_CMD_DO_SET_MODE: set_mode,
    mav.MAV_CMD_NAV_TAKEOFF: takeoff,
    mav.MAV_CMD_NAV_LAND: land,
    mav.MAV_CMD_NAV_RETURN_TO_LAUNCH: rtl,
    mav.MAV_CMD_MISSION_START: mission_start,
    mav.MAV_CMD_DO_FLIGHTTERMINATION: flight_termination,
    mav.MAV_CMD_SET_MESSAGE_INTERVAL: set_message_interval,
    mav.MAV_CMD_GET_MESSAGE_INTERVAL: get_message_interval,
    mav.MAV_CMD_REQUEST_MESSAGE: request_message,
    mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: capabilities,
    mav.MAV_CMD_REQUEST_PROTOCOL_VERSION: protocol_version,
    mav.MAV_CMD_GET_HOME_POSITION: home,
    mav.MAV_CMD_REQUEST_FLIGHT_INFORMATION: flight_information,
}
