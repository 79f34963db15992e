"""The follower's arming / flight-mode state machine, as a table (PX4 commander semantics).

State: armed or not, the flight mode, whether the land detector says landed, whether offboard
setpoints are fresh (younger than the offboard-loss timeout, PX4's ``COM_OF_LOSS_T``), and
whether the vehicle has taken off since it was armed.

Requests (from COMMAND_LONG / COMMAND_INT) are matched against :data:`RULES` in order; the first
rule whose event matches and whose guard holds gives the MAV_RESULT of the COMMAND_ACK and the
transition to apply (``None``: nothing changes, which makes repeats idempotent).  Internal events
(offboard loss, takeoff done, landed, timers) are in :data:`INTERNAL`.  An event with no rule, or an
internal event in a state where it cannot happen, raises :class:`IllegalEvent`.

What PX4 does and we mirror (docs/px4-reference.md): arming when already armed is ACCEPTED;
OFFBOARD is TEMPORARILY_REJECTED without a fresh setpoint stream, and so is arming in OFFBOARD
without one; disarming in the air is TEMPORARILY_REJECTED unless forced (param2 = 21196); modes PX4
has but that cannot run here (manual modes without RC, MISSION without a mission) are
TEMPORARILY_REJECTED; unknown modes are DENIED.  Our choice where PX4 versions differ: a takeoff
while disarmed is TEMPORARILY_REJECTED (arm first), and RTL on the ground is TEMPORARILY_REJECTED.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from mavwire.codec import mav
from mavwire.px4 import FlightMode

ACCEPTED = mav.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = mav.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mav.MAV_RESULT_DENIED
UNSUPPORTED = mav.MAV_RESULT_UNSUPPORTED
FAILED = mav.MAV_RESULT_FAILED


class IllegalEvent(RuntimeError):
    """An event arrived in a state where the table has no rule for it."""


@dataclass
class Status:
    """The state the rules look at (owned by the vehicle core)."""

    armed: bool = False
    mode: FlightMode = FlightMode.HOLD
    landed: bool = True
    offboard_fresh: bool = False
    taken_off: bool = False  # since the last arming
    failsafe: bool = False  # the offboard-loss failsafe fired and no mode was chosen since


@dataclass(frozen=True)
class Request:
    """A command decoded into what the rules need."""

    event: str  # "arm", "disarm", "set_mode", "takeoff", "land"
    mode: FlightMode | None = None  # set_mode: the implemented mode asked for
    known_mode: bool = True  # set_mode: PX4 has such a mode (even if it cannot run here)
    forced: bool = False


Guard = Callable[[Status, Request], bool]


def always(s: Status, r: Request) -> bool:
    return True


def is_armed(s: Status, r: Request) -> bool:
    return s.armed


def is_disarmed(s: Status, r: Request) -> bool:
    return not s.armed


def offboard_without_signal(s: Status, r: Request) -> bool:
    return s.mode is FlightMode.OFFBOARD and not s.offboard_fresh


def in_air_not_forced(s: Status, r: Request) -> bool:
    return not s.landed and not r.forced


def asks_offboard_without_signal(s: Status, r: Request) -> bool:
    return r.mode is FlightMode.OFFBOARD and not s.offboard_fresh


def asks_mode_we_cannot_run(s: Status, r: Request) -> bool:
    return r.mode is None and r.known_mode


def asks_unknown_mode(s: Status, r: Request) -> bool:
    return r.mode is None and not r.known_mode


def asks_takeoff_disarmed(s: Status, r: Request) -> bool:
    return r.mode is FlightMode.TAKEOFF and not s.armed


def asks_rtl_on_ground(s: Status, r: Request) -> bool:
    return r.mode is FlightMode.RTL and s.landed


def asks_current_mode(s: Status, r: Request) -> bool:
    return r.mode is s.mode and not s.failsafe


@dataclass(frozen=True)
class Rule:
    event: str
    guard: Guard
    result: int
    transition: str | None


#: Command rules, first match wins.  ``takeoff`` and ``land`` commands arrive as ``set_mode``
#: requests for TAKEOFF and LAND (PX4 turns NAV_TAKEOFF / NAV_LAND into those mode intentions).
RULES: tuple[Rule, ...] = (
    Rule("arm", is_armed, ACCEPTED, None),
    Rule("arm", offboard_without_signal, TEMPORARILY_REJECTED, None),
    Rule("arm", always, ACCEPTED, "arm"),
    Rule("disarm", is_disarmed, ACCEPTED, None),
    Rule("disarm", in_air_not_forced, TEMPORARILY_REJECTED, None),
    Rule("disarm", always, ACCEPTED, "disarm"),
    Rule("set_mode", asks_unknown_mode, DENIED, None),
    Rule("set_mode", asks_mode_we_cannot_run, TEMPORARILY_REJECTED, None),
    Rule("set_mode", asks_offboard_without_signal, TEMPORARILY_REJECTED, None),
    Rule("set_mode", asks_takeoff_disarmed, TEMPORARILY_REJECTED, None),
    Rule("set_mode", asks_rtl_on_ground, TEMPORARILY_REJECTED, None),
    Rule("set_mode", asks_current_mode, ACCEPTED, None),
    Rule("set_mode", always, ACCEPTED, "enter_mode"),
)


@dataclass(frozen=True)
class Internal:
    event: str
    guard: Callable[[Status], bool]
    transition: str


#: Internal events: each may only happen when its guard holds.
INTERNAL: tuple[Internal, ...] = (
    Internal("offboard_lost", lambda s: s.mode is FlightMode.OFFBOARD and not s.offboard_fresh, "failsafe"),
    Internal("takeoff_done", lambda s: s.mode is FlightMode.TAKEOFF and s.armed, "enter_hold"),
    Internal("auto_disarm", lambda s: s.armed and s.landed, "disarm"),
)


def decide(status: Status, request: Request) -> tuple[int, str | None]:
    """The (MAV_RESULT, transition) of a command request."""
    for rule in RULES:
        if rule.event == request.event and rule.guard(status, request):
            return rule.result, rule.transition
    raise IllegalEvent(f"no rule for {request.event!r} in {status}")


def internal(status: Status, event: str) -> str:
    """The transition of an internal event; raises :class:`IllegalEvent` if it cannot happen now."""
    for rule in INTERNAL:
        if rule.event == event:
            if not rule.guard(status):
                raise IllegalEvent(f"internal event {event!r} cannot happen in {status}")
            return rule.transition
    raise IllegalEvent(f"unknown internal event {event!r}")
