"""PX4's flight-mode encoding in HEARTBEAT.custom_mode and the base_mode flags it sets.

``custom_mode = main_mode << 16 | sub_mode << 24`` (PX4 ``src/modules/commander/px4_custom_mode.h``;
the low 16 bits are zero).  MAVSDK (``flight_mode.cpp``) and pymavlink (``interpret_px4_mode``)
decode it by main mode, and for AUTO by sub mode.  References: docs/px4-reference.md.
"""
from __future__ import annotations

from enum import Enum

from .codec import mav

# main modes
MANUAL, ALTCTL, POSCTL, AUTO, ACRO, OFFBOARD, STABILIZED = 1, 2, 3, 4, 5, 6, 7
# AUTO sub modes
AUTO_READY, AUTO_TAKEOFF, AUTO_LOITER, AUTO_MISSION, AUTO_RTL, AUTO_LAND = 1, 2, 3, 4, 5, 6


class FlightMode(Enum):
    """The modes our vehicle knows, as (main, sub).  MISSION and the manual modes (POSCTL ... ACRO) can be selected
    on the ground, as on PX4, but never armed in (no mission is flown, no manual input exists); PX4's failsafes
    enter POSCTL, ALTCTL and STABILIZED after an offboard loss (swarm_sim.failsafe)."""

    HOLD = (AUTO, AUTO_LOITER)
    TAKEOFF = (AUTO, AUTO_TAKEOFF)
    LAND = (AUTO, AUTO_LAND)
    RTL = (AUTO, AUTO_RTL)
    OFFBOARD = (OFFBOARD, 0)
    MISSION = (AUTO, AUTO_MISSION)
    POSCTL = (POSCTL, 0)
    ALTCTL = (ALTCTL, 0)
    STABILIZED = (STABILIZED, 0)
    MANUAL = (MANUAL, 0)
    ACRO = (ACRO, 0)

    @property
    def custom_mode(self) -> int:
        main, sub = self.value
        return encode_custom_mode(main, sub)


def encode_custom_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


def decode_custom_mode(custom_mode: int) -> tuple[int, int]:
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def mode_from_main_sub(main: int, sub: int) -> FlightMode | None:
    """The implemented mode a DO_SET_MODE (main, sub) asks for, or None."""
    if main == OFFBOARD:
        return FlightMode.OFFBOARD
    for mode in FlightMode:
        if mode.value == (main, sub):
            return mode
    return None


#: HEARTBEAT.base_mode flags PX4 sets per mode family (without SAFETY_ARMED), measured on PX4 SITL a70a5583:
#: AUTO modes 29 (AUTO | GUIDED | STABILIZE), OFFBOARD 17 (STABILIZE) once a setpoint came (PX4 keeps the flags of
#: the last one, fresh or not) and 1 (no flag) before any, the manual modes 81 (MANUAL_INPUT | STABILIZE), ACRO 65.
_AUTO_FLAGS = mav.MAV_MODE_FLAG_AUTO_ENABLED | mav.MAV_MODE_FLAG_GUIDED_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
_MANUAL_FLAGS = mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED


def base_mode(mode: FlightMode, armed: bool, offboard_controlling: bool = True) -> int:
    flags = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    main = mode.value[0]
    if mode is FlightMode.OFFBOARD:
        flags |= mav.MAV_MODE_FLAG_STABILIZE_ENABLED if offboard_controlling else 0
    elif main == AUTO:
        flags |= _AUTO_FLAGS
    elif mode is FlightMode.ACRO:
        flags |= mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    else:
        flags |= _MANUAL_FLAGS
    if armed:
        flags |= mav.MAV_MODE_FLAG_SAFETY_ARMED
    return flags


#: time_boot_ms we give keep-alive setpoints that belong to no slot (before a lockstep run's start, a
#: takeback's stream): never a slot's stamp t * slot_ms of a run, so no slot's setpoint is mistaken for one.
KEEPALIVE_STAMP = 0xFFFFFFFF
