"""The few PX4 parameters a follower exposes over the MAVLink parameter protocol.

QGroundControl reads the whole list on connect and MAVSDK's ``set_takeoff_altitude`` writes
``MIS_TAKEOFF_ALT``; these are the parameters the simulator actually uses, with PX4's names and
meanings.  All are REAL32 (sidestepping the int32 encoding question).
"""
from __future__ import annotations

from dataclasses import dataclass

from mavwire.codec import Msg, mav


@dataclass(frozen=True)
class ParamSpec:
    name: str
    minimum: float
    maximum: float
    doc: str


SPECS = (
    ParamSpec("MIS_TAKEOFF_ALT", 0.1, 1000.0, "takeoff altitude above home [m]"),
    ParamSpec("COM_OF_LOSS_T", 0.001, 60.0, "offboard loss timeout [s]"),
    ParamSpec("COM_DISARM_LAND", 0.0, 600.0, "auto-disarm delay after landing [s]"),
    ParamSpec("COM_DISARM_PRFLT", 0.0, 3600.0, "auto-disarm if no takeoff after arming [s] (0: off)"),
    ParamSpec("MPC_LAND_SPEED", 0.1, 5.0, "landing descent speed [m/s]"),
    ParamSpec("MPC_XY_CRUISE", 0.1, 20.0, "horizontal cruise speed of auto modes [m/s]"),
)


class ParamTable:
    """Parameter values of one follower, in a fixed order (indices are stable)."""

    def __init__(self, values: dict[str, float]):
        self._specs = {s.name: s for s in SPECS}
        self.values = {s.name: float(values[s.name]) for s in SPECS}
        self.names = [s.name for s in SPECS]

    def value_msg(self, name: str) -> Msg:
        return Msg("PARAM_VALUE", {"param_id": name.encode(), "param_value": self.values[name],
                                   "param_type": mav.MAV_PARAM_TYPE_REAL32, "param_count": len(self.names),
                                   "param_index": self.names.index(name)})

    def all_msgs(self) -> list[Msg]:
        return [self.value_msg(n) for n in self.names]

    def lookup(self, param_id: bytes | str, index: int) -> str | None:
        name = _name(param_id)
        if index >= 0:
            return self.names[index] if index < len(self.names) else None
        return name if name in self.values else None

    def set(self, param_id: bytes | str, value: float) -> str | None:
        """Set a parameter if it exists and the value is in range; returns its name or None."""
        name = _name(param_id)
        spec = self._specs.get(name)
        if spec is None or not (spec.minimum <= value <= spec.maximum):
            return None
        self.values[name] = float(value)
        return name


def _name(param_id: bytes | str) -> str:
    if isinstance(param_id, bytes):
        param_id = param_id.decode("ascii", errors="replace")
    return param_id.rstrip("\x00")
