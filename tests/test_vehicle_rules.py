"""The arming / flight-mode rules (swarm_sim/vehicle_rules.py) as a table of PX4 behaviours, one row per case.

Each row is what PX4's commander answers (docs/px4-reference.md; the module docstring lists them): the
MAV_RESULT of the COMMAND_ACK and the transition, for a state and a request.  The rows are written by hand from
that list, not from the rule table, so a changed guard shows as a wrong row.
"""
from __future__ import annotations

import pytest

from mavwire.px4 import FlightMode
from swarm_sim.vehicle_rules import (ACCEPTED, DENIED, TEMPORARILY_REJECTED, IllegalEvent, Request, Status,
                                     decide, internal)

H, T, L, R, O = FlightMode.HOLD, FlightMode.TAKEOFF, FlightMode.LAND, FlightMode.RTL, FlightMode.OFFBOARD
ground = Status()  # disarmed, HOLD, landed
armed_ground = Status(armed=True)
flying = Status(armed=True, landed=False, taken_off=True)
offboard_fresh = Status(armed=True, landed=False, taken_off=True, mode=O, offboard_fresh=True)
offboard_stale = Status(armed=True, landed=False, taken_off=True, mode=O, offboard_fresh=False)
failsafe_hold = Status(armed=True, landed=False, taken_off=True, mode=H, failsafe=True)

CASES = [
    # arming
    ("arm on the ground", ground, Request("arm"), ACCEPTED, "arm"),
    ("arm when armed: accepted, nothing changes", armed_ground, Request("arm"), ACCEPTED, None),
    ("arm in OFFBOARD without a stream", Status(mode=O), Request("arm"), TEMPORARILY_REJECTED, None),
    ("arm in OFFBOARD with a stream", Status(mode=O, offboard_fresh=True), Request("arm"), ACCEPTED, "arm"),
    # disarming
    ("disarm when disarmed", ground, Request("disarm"), ACCEPTED, None),
    ("disarm on the ground", armed_ground, Request("disarm"), ACCEPTED, "disarm"),
    ("disarm in the air", flying, Request("disarm"), TEMPORARILY_REJECTED, None),
    ("disarm in the air, forced", flying, Request("disarm", forced=True), ACCEPTED, "disarm"),
    ("arm in a manual mode (no sticks)", Status(mode=FlightMode.POSCTL), Request("arm"), TEMPORARILY_REJECTED, None),
    ("arm in MISSION", Status(mode=FlightMode.MISSION), Request("arm"), TEMPORARILY_REJECTED, None),
    ("arm without the GCS NAV_DLL_ACT wants", Status(gcs_required=True, gcs_lost=True), Request("arm"),
     TEMPORARILY_REJECTED, None),
    ("arm with that GCS heard", Status(gcs_required=True, gcs_lost=False), Request("arm"), ACCEPTED, "arm"),
    # modes
    ("unknown main mode / no custom-mode flag: accepted, nothing changes", flying, Request("set_mode", noop=True),
     ACCEPTED, None),
    ("an AUTO sub mode PX4 does not know", flying, Request("set_mode", unsupported=True), TEMPORARILY_REJECTED, None),
    ("a PX4 mode we cannot run", ground, Request("set_mode", not_simulated=True), TEMPORARILY_REJECTED, None),
    ("OFFBOARD disarmed without a stream: selected", ground, Request("set_mode", mode=O), ACCEPTED, "enter_mode"),
    ("MISSION disarmed: selected", ground, Request("set_mode", mode=FlightMode.MISSION), ACCEPTED, "enter_mode"),
    ("MISSION armed", flying, Request("set_mode", mode=FlightMode.MISSION), TEMPORARILY_REJECTED, None),
    ("a manual mode disarmed: selected", ground, Request("set_mode", mode=FlightMode.POSCTL), ACCEPTED,
     "enter_mode"),
    ("a manual mode armed (no sticks)", flying, Request("set_mode", mode=FlightMode.POSCTL), TEMPORARILY_REJECTED,
     None),
    ("OFFBOARD without a stream", flying, Request("set_mode", mode=O), TEMPORARILY_REJECTED, None),
    ("OFFBOARD with a stream", Status(armed=True, landed=False, offboard_fresh=True), Request("set_mode", mode=O),
     ACCEPTED, "enter_mode"),
    ("takeoff disarmed: selected", ground, Request("set_mode", mode=T), ACCEPTED, "enter_mode"),
    ("takeoff armed", armed_ground, Request("set_mode", mode=T), ACCEPTED, "enter_mode"),
    ("RTL disarmed: selected", ground, Request("set_mode", mode=R), ACCEPTED, "enter_mode"),
    ("RTL in the air", flying, Request("set_mode", mode=R), ACCEPTED, "enter_mode"),
    ("the mode it is in: accepted, nothing changes", flying, Request("set_mode", mode=H), ACCEPTED, None),
    ("the mode it is in after a failsafe: entered again (clears it)", failsafe_hold, Request("set_mode", mode=H),
     ACCEPTED, "enter_mode"),
    ("land in the air", flying, Request("set_mode", mode=L), ACCEPTED, "enter_mode"),
    ("OFFBOARD again while in OFFBOARD", offboard_fresh, Request("set_mode", mode=O), ACCEPTED, None),
]


@pytest.mark.parametrize("what, status, request_, result, transition", CASES, ids=[c[0] for c in CASES])
def test_commands_get_px4s_answer(what, status, request_, result, transition):
    assert decide(status, request_) == (result, transition)


def test_internal_events_happen_only_where_they_can():
    assert internal(offboard_stale, "offboard_lost") == "failsafe"
    assert internal(Status(armed=True, landed=False, mode=T), "takeoff_done") == "enter_hold"
    assert internal(armed_ground, "auto_disarm") == "disarm"
    for status, event in [(offboard_fresh, "offboard_lost"), (flying, "offboard_lost"),
                          (Status(mode=T), "takeoff_done"), (flying, "auto_disarm"), (ground, "auto_disarm")]:
        with pytest.raises(IllegalEvent, match=f"internal event '{event}' cannot happen in Status"):
            internal(status, event)
    with pytest.raises(IllegalEvent, match="unknown internal event 'explode'"):
        internal(flying, "explode")
    with pytest.raises(IllegalEvent, match="no rule for 'reboot' in Status"):
        decide(flying, Request("reboot"))
