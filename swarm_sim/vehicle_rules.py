"""The follower's arming / flight-mode state machine, as a table (PX4 commander semantics).

State: armed or not, the flight mode shown (``mode``) and the one the user asked for (``intended``: PX4's
``nav_state_user_intention``, which a failsafe leaves alone), whether the land detector says landed, whether
offboard setpoints are fresh (younger than ``COM_OF_LOSS_T``), whether the vehicle has taken off since it was
armed, and what blocks arming (the GCS link lost while ``NAV_DLL_ACT`` wants one, a diverged model).

Requests (from COMMAND_LONG / COMMAND_INT) are matched against :data:`RULES` in order; the first rule whose
event matches and whose guard holds gives the MAV_RESULT of the COMMAND_ACK and the transition to apply
(``None``: nothing changes, which makes repeats idempotent).  Internal events (offboard loss, takeoff done,
landed, timers) are in :data:`INTERNAL`.  An event with no rule, or an internal event in a state where it
cannot happen, raises :class:`IllegalEvent`.

What PX4 does and we mirror (measured on PX4 SITL a70a5583, docs/px4-reference.md, "Differential tests"):
arming when already armed is ACCEPTED; arming is TEMPORARILY_REJECTED in a mode that cannot fly now
(OFFBOARD without a fresh setpoint stream, LAND, RTL, MISSION, the manual modes without manual control);
disarming in the air is TEMPORARILY_REJECTED unless forced (param2 = 21196).  A disarmed vehicle accepts
every mode it knows (OFFBOARD without setpoints, LAND, RTL, MISSION, TAKEOFF, the manual modes: PX4 selects
them and then refuses to arm, its HEARTBEAT saying MAV_STATE_UNINIT); an armed one refuses with
TEMPORARILY_REJECTED those that cannot run.  DO_SET_MODE with an unknown main mode, or without the custom-mode
flag, is ACCEPTED and changes nothing; AUTO sub modes PX4 does not know are TEMPORARILY_REJECTED.  Ours, not
PX4's: the sub modes PX4 has that we cannot simulate (FOLLOW_TARGET, PRECLAND, EXTERNAL1..8) are
TEMPORARILY_REJECTED, armed or not.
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

#: modes that need manual control input (none is ever simulated): selectable on the ground, never armed in
MANUAL_MODES = frozenset({FlightMode.POSCTL, FlightMode.ALTCTL, FlightMode.STABILIZED, FlightMode.MANUAL,
                          FlightMode.ACRO})


class IllegalEvent(RuntimeError):
    """An event arrived in a state where the table has no rule for it."""


@dataclass
class Status:
    """The state the rules look at (owned by the vehicle core)."""

    armed: bool = False
    mode: FlightMode = FlightMode.HOLD
    intended: FlightMode = FlightMode.HOLD  # the user's mode (PX4's nav_state_user_intention)
    landed: bool = True
    offboard_fresh: bool = False
    taken_off: bool = False  # since the last arming
    failsafe: bool = False  # a failsafe chose the mode and no mode was chosen since
    failsafe_cause: str = ""  # "offboard" or "datalink" while failsafe
    gcs_lost: bool = True  # no GCS HEARTBEAT for COM_DL_LOSS_T (PX4: lost until the first one)
    gcs_required: bool = False  # NAV_DLL_ACT != 0
    diverged: bool = False  # the paper model left its bound: it cannot fly


@dataclass(frozen=True)
class Request:
    """A command decoded into what the rules need."""

    event: str  # "arm", "disarm", "set_mode"
    mode: FlightMode | None = None  # set_mode: the mode asked for
    forced: bool = False
    noop: bool = False  # set_mode: PX4 accepts it and changes nothing (unknown main mode, no custom-mode flag)
    unsupported: bool = False  # set_mode: an AUTO sub mode PX4 does not know
    not_simulated: bool = False  # set_mode: a mode PX4 has that we cannot run (FOLLOW_TARGET, PRECLAND, ...)


Guard = Callable[[Status, Request], bool]


def mode_can_fly(s: Status, mode: FlightMode) -> bool:
    """Whether ``mode`` can control an armed vehicle now (PX4's ``modeCanRun``)."""
    if mode is FlightMode.OFFBOARD:
        return s.offboard_fresh
    return mode not in MANUAL_MODES and mode is not FlightMode.MISSION


def can_arm(s: Status) -> bool:
    """Whether an arm request would be accepted now: PX4's ``pre_flight_checks_pass`` (HEARTBEAT STANDBY)."""
    if s.diverged or (s.gcs_required and s.gcs_lost):
        return False
    return s.mode in (FlightMode.HOLD, FlightMode.TAKEOFF) or (s.mode is FlightMode.OFFBOARD and s.offboard_fresh)


def always(s: Status, r: Request) -> bool:
    return True


def is_armed(s: Status, r: Request) -> bool:
    return s.armed


def is_disarmed(s: Status, r: Request) -> bool:
    return not s.armed


def cannot_arm(s: Status, r: Request) -> bool:
    return not can_arm(s)


def in_air_not_forced(s: Status, r: Request) -> bool:
    return not s.landed and not r.forced


def asks_noop(s: Status, r: Request) -> bool:
    return r.noop


def asks_unsupported(s: Status, r: Request) -> bool:
    return r.unsupported


def asks_not_simulated(s: Status, r: Request) -> bool:
    return r.not_simulated


def armed_asks_mode_that_cannot_fly(s: Status, r: Request) -> bool:
    return s.armed and not mode_can_fly(s, r.mode)


def asks_current_mode(s: Status, r: Request) -> bool:
    return r.mode is s.mode and not s.failsafe


@dataclass(frozen=True)
class Rule:
    event: str
    guard: Guard
    result: int
    transition: str | None


#: Command rules, first match wins.  ``takeoff``, ``land`` and ``rtl`` commands arrive as ``set_mode`` requests for
#: TAKEOFF, LAND and RTL (PX4 turns NAV_TAKEOFF / NAV_LAND / NAV_RETURN_TO_LAUNCH into those mode intentions).
RULES: tuple[Rule, ...] = (
    Rule("arm", is_armed, ACCEPTED, None),
    Rule("arm", cannot_arm, TEMPORARILY_REJECTED, None),
    Rule("arm", always, ACCEPTED, "arm"),
    Rule("disarm", is_disarmed, ACCEPTED, None),
    Rule("disarm", in_air_not_forced, TEMPORARILY_REJECTED, None),
    Rule("disarm", always, ACCEPTED, "disarm"),
    Rule("set_mode", asks_noop, ACCEPTED, None),
    Rule("set_mode", asks_unsupported, TEMPORARILY_REJECTED, None),
    Rule("set_mode", asks_not_simulated, TEMPORARILY_REJECTED, None),
    Rule("set_mode", armed_asks_mode_that_cannot_fly, TEMPORARILY_REJECTED, None),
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
    Internal("offboard_back", lambda s: s.failsafe and s.failsafe_cause == "offboard" and s.offboard_fresh
             and s.intended is FlightMode.OFFBOARD and s.armed, "resume"),
    Internal("datalink_lost", lambda s: s.armed and s.gcs_lost and s.gcs_required, "datalink_failsafe"),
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
