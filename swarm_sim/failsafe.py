"""Which failsafe PX4 flies, from its parameters: offboard loss (``COM_OBL_RC_ACT``) and GCS loss (``NAV_DLL_ACT``).

No RC or joystick is ever simulated, so PX4's offboard-loss fallback is what PX4 does without manual control.
Measured on PX4 SITL a70a5583 (SIH, ``COM_RC_IN_MODE = 1``; docs/px4-reference.md, "Failsafes"), 1.0 s
(``COM_OF_LOSS_T``) after the last setpoint, "Failsafe activated":

- ``COM_OBL_RC_ACT`` 0 (Position, the default): the HEARTBEAT says POSCTL, system_status CRITICAL, and with
  no sticks the vehicle descends at ``MPC_LAND_SPEED``, lands and disarms after ``COM_DISARM_LAND``; then the
  HEARTBEAT shows OFFBOARD again (the user's mode), disarmed.  With a GCS connected or not (measured both: the
  ULog's ``gcs_connection_lost`` was 0 in one flight, 1 in another).  1 (Altitude): the same in ALTCTL.
  2 (Stabilized): STABILIZED, and the vehicle roughly held its height (here: it holds).
- 3 Return, 4 Land, 5 Hold: that mode.  6 Terminate, 7 Disarm: motors off (not measured: PX4's own names).
- the offboard fallback ends when the condition does: setpoints back, PX4 returns to OFFBOARD by itself
  (measured, docs/px4-reference.md); a mode chosen by the user ends it too.

GCS loss (``NAV_DLL_ACT`` not 0, armed, not landing): Hold for ``COM_FAIL_ACT_T``, then 1 Hold, 2 Return,
3 Land, 5 Terminate, 6 Disarm (measured for 2: Hold at +12.5 s, Return 5 s later); it lasts until a mode
change or disarming.
"""
from __future__ import annotations

from dataclasses import dataclass

from mavwire.px4 import FlightMode


@dataclass(frozen=True)
class Action:
    """What a failsafe does: the mode it shows and how the vehicle flies in it."""

    mode: FlightMode | None  # None: motors off (Terminate, Disarm)
    behaviour: str  # "hold", "descend" (a manual mode without sticks), "return", "land", "motors_off"


HOLD = Action(FlightMode.HOLD, "hold")


def offboard_loss(com_obl_rc_act: int) -> Action:
    """The failsafe after an offboard loss (``COM_OBL_RC_ACT``), without manual control."""
    a = int(com_obl_rc_act)
    if a in (0, 1, 2):
        mode = (FlightMode.POSCTL, FlightMode.ALTCTL, FlightMode.STABILIZED)[a]
        return Action(mode, "hold" if a == 2 else "descend")
    return {3: Action(FlightMode.RTL, "return"), 4: Action(FlightMode.LAND, "land"), 5: HOLD,
            6: Action(None, "motors_off"), 7: Action(None, "motors_off")}.get(a, HOLD)


def fixed(action: str) -> Action | None:
    """The failsafe of ``sim.offboard_loss_action`` 'hold' / 'land' (not PX4's), or None for 'none'."""
    return {"hold": HOLD, "land": Action(FlightMode.LAND, "land")}.get(action)


def datalink_loss(nav_dll_act: int) -> Action | None:
    """The action after the GCS connection is lost (and ``COM_FAIL_ACT_T`` in Hold), or None when off."""
    return {1: HOLD, 2: Action(FlightMode.RTL, "return"), 3: Action(FlightMode.LAND, "land"),
            5: Action(None, "motors_off"), 6: Action(None, "motors_off")}.get(int(nav_dll_act))
