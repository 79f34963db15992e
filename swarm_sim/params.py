"""The PX4 parameters a follower exposes over the MAVLink parameter protocol, with PX4's names, types and
encoding.

QGroundControl reads the whole list on connect and MAVSDK's ``set_takeoff_altitude`` writes
``MIS_TAKEOFF_ALT``; these are the parameters the simulator actually uses.  PX4 has two types: REAL32
(``MAV_PARAM_TYPE_REAL32``) and INT32, which PX4 puts on the wire byte for byte (the int32's four bytes
read as a float, ``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE``): INT32 ``NAV_DLL_ACT = 2`` travels
as the float 2.8e-45.  Measured on PX4 SITL a70a5583 (docs/px4-reference.md, "Parameters"): a PARAM_SET
of a known name with its own type is applied and echoed in a PARAM_VALUE; an unknown name or another
type gets no answer at all.  Unlike PX4, which sets any value of the right type (even NaN, or 5000 m for
``MIS_TAKEOFF_ALT``), a value outside the range the simulator can run is refused: answered with the
current value (so the client sees the write failed) and a STATUSTEXT saying why.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from mavwire.codec import Msg, mav

REAL32, INT32 = mav.MAV_PARAM_TYPE_REAL32, mav.MAV_PARAM_TYPE_INT32


@dataclass(frozen=True)
class ParamSpec:
    name: str
    type: int  # REAL32 or INT32
    minimum: float
    maximum: float
    doc: str


SPECS = (
    ParamSpec("MIS_TAKEOFF_ALT", REAL32, 0.1, 1000.0, "takeoff altitude above home [m]"),
    ParamSpec("COM_OF_LOSS_T", REAL32, 0.001, 60.0, "offboard loss timeout [s]"),
    ParamSpec("COM_OBL_RC_ACT", INT32, 0, 7, "offboard loss action: 0 Position, 1 Altitude, 2 Stabilized, 3 Return,"
                                             " 4 Land, 5 Hold, 6 Terminate, 7 Disarm"),
    ParamSpec("COM_RC_IN_MODE", INT32, 0, 8, "manual control input (no RC or joystick is ever simulated)"),
    ParamSpec("NAV_DLL_ACT", INT32, 0, 7, "GCS connection loss action: 0 off, 1 Hold, 2 Return, 3 Land,"
                                          " 5 Terminate, 6 Disarm"),
    ParamSpec("COM_DL_LOSS_T", INT32, 5, 300, "GCS connection loss timeout [s]"),
    ParamSpec("COM_FAIL_ACT_T", REAL32, 0.0, 25.0, "Hold this long before a failsafe action [s]"),
    ParamSpec("COM_DISARM_LAND", REAL32, 0.0, 600.0, "auto-disarm delay after landing [s]"),
    ParamSpec("COM_DISARM_PRFLT", REAL32, 0.0, 3600.0, "auto-disarm if no takeoff after arming [s] (0: off)"),
    ParamSpec("MPC_LAND_SPEED", REAL32, 0.1, 5.0, "landing descent speed [m/s]"),
    ParamSpec("MPC_XY_CRUISE", REAL32, 0.1, 20.0, "horizontal cruise speed of auto modes [m/s]"),
)


def int_to_wire(v: int) -> float:
    """An INT32 parameter value as PX4 puts it in PARAM_VALUE.param_value (the same four bytes)."""
    return struct.unpack("<f", struct.pack("<i", int(v)))[0]


def wire_to_int(f: float) -> int:
    """The INT32 a bytewise-encoded param_value carries."""
    return struct.unpack("<i", struct.pack("<f", f))[0]


class ParamTable:
    """Parameter values of one follower, in a fixed order (indices are stable)."""

    def __init__(self, values: dict[str, float]):
        self._specs = {s.name: s for s in SPECS}
        self.values = {s.name: (int(values[s.name]) if s.type == INT32 else float(values[s.name])) for s in SPECS}
        self.names = [s.name for s in SPECS]

    def value_msg(self, name: str) -> Msg:
        spec = self._specs[name]
        v = self.values[name]
        return Msg("PARAM_VALUE", {"param_id": name.encode(), "param_value": int_to_wire(v) if spec.type == INT32 else v,
                                   "param_type": spec.type, "param_count": len(self.names),
                                   "param_index": self.names.index(name)})

    def all_msgs(self) -> list[Msg]:
        return [self.value_msg(n) for n in self.names]

    def lookup(self, param_id: bytes | str, index: int) -> str | None:
        name = _name(param_id)
        if index >= 0:
            return self.names[index] if index < len(self.names) else None
        return name if name in self.values else None

    def set(self, param_id: bytes | str, wire_value: float, wire_type: int) -> tuple[str | None, str | None]:
        """Apply a PARAM_SET: ``(name, None)`` when set; ``(None, None)`` for an unknown name or another type (PX4
        answers neither); ``(name, reason)`` when the value is outside what the simulator runs (not set)."""
        name = _name(param_id)
        spec = self._specs.get(name)
        if spec is None or wire_type != spec.type:
            return None, None
        value = wire_to_int(wire_value) if spec.type == INT32 else float(wire_value)
        if not (math.isfinite(value) and spec.minimum <= value <= spec.maximum):
            shown = f"{value:d}" if spec.type == INT32 else f"{value:g}"
            return name, f"{name}: {shown} is outside {spec.minimum:g}..{spec.maximum:g}, not set"
        self.values[name] = value
        return name, None


def _name(param_id: bytes | str) -> str:
    if isinstance(param_id, bytes):
        param_id = param_id.decode("ascii", errors="replace")
    return param_id.rstrip("\x00")
