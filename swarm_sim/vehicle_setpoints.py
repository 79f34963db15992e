"""SET_POSITION_TARGET_LOCAL_NED decoded into what the follower flies (PX4 ``mavlink_receiver.cpp`` rules).

Frames LOCAL_NED (1) and BODY_NED (8: velocity and acceleration rotated by yaw, position ignored); the type_mask
says what is set.  Every field the mask uses must be finite and, for the quadrotor, within
:data:`QUADROTOR_LIMITS`; what is rejected is counted by the reason returned (docs/protocol.md, "Setpoints").
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from mavwire.codec import mav

#: Bounds (absolute value) on what a quadrotor follower applies: position m (local NED), velocity m/s,
#: acceleration m/s^2, yaw rate rad/s.  Far beyond any multicopter's envelope (PX4 clamps to MPC_XY_VEL_MAX etc.
#: within them); a setpoint past one is rejected and counted, not clamped.  The paper model's nine fields are a
#: linear model's input with no physical range: any finite value is applied.
QUADROTOR_LIMITS = {"position": 1e5, "velocity": 100.0, "acceleration": 100.0, "yaw_rate": 100.0}
_GROUPS = (("position", ("x", "y", "z")), ("velocity", ("vx", "vy", "vz")), ("acceleration", ("afx", "afy", "afz")),
           ("yaw", ("yaw",)), ("yaw_rate", ("yaw_rate",)))
_BITS = {"x": 1, "y": 2, "z": 4, "vx": 8, "vy": 16, "vz": 32, "afx": 64, "afy": 128, "afz": 256, "yaw": 1024,
         "yaw_rate": 2048}
NAN = float("nan")


@dataclass
class Setpoint:
    """The last accepted SET_POSITION_TARGET_LOCAL_NED, in local NED (the estimator's frame), NaN = not set."""

    position: tuple
    velocity: tuple
    acceleration: tuple
    yaw: float
    yaw_rate: float
    raw: tuple  # the nine fields, unset ones as 0 (the paper model's input)


def _nan_if(mask: int, bit: int, value: float) -> float:
    return NAN if mask & bit else float(value)


def _problem(m, mask: int, body_frame: bool, model: str) -> str | None:
    """The stats key that rejects a setpoint, or None: every field the type_mask uses must be finite (NaN is not
    a way to say "not set": only the mask is) and, for the quadrotor, within :data:`QUADROTOR_LIMITS`."""
    for group, names in _GROUPS:
        if group == "position" and body_frame:  # MAV_FRAME_BODY_NED ignores position (as PX4)
            continue
        limit = QUADROTOR_LIMITS.get(group) if model == "quadrotor" else None
        for name in names:
            if mask & _BITS[name]:
                continue
            v = getattr(m, name)
            if not math.isfinite(v):
                return "setpoint with a non-finite field rejected"
            if limit is not None and abs(v) > limit:
                return f"setpoint with {group} beyond {limit:g} rejected"
    return None


def parse(m, yaw_now: float, model: str) -> Setpoint | str:
    """The setpoint a SET_POSITION_TARGET_LOCAL_NED asks for, or the reason it is rejected."""
    mask = m.type_mask
    body = m.coordinate_frame == mav.MAV_FRAME_BODY_NED
    if not body and m.coordinate_frame != mav.MAV_FRAME_LOCAL_NED:
        return "setpoint in unsupported frame"
    problem = _problem(m, mask, body, model)
    if problem is not None:
        return problem
    pos = [_nan_if(mask, 1, m.x), _nan_if(mask, 2, m.y), _nan_if(mask, 4, m.z)]
    vel = [_nan_if(mask, 8, m.vx), _nan_if(mask, 16, m.vy), _nan_if(mask, 32, m.vz)]
    acc = [_nan_if(mask, 64, m.afx), _nan_if(mask, 128, m.afy), _nan_if(mask, 256, m.afz)]
    if body:
        c, s = math.cos(yaw_now), math.sin(yaw_now)
        pos = [NAN] * 3
        vel = [c * vel[0] - s * vel[1], s * vel[0] + c * vel[1], vel[2]] if not any(map(math.isnan, vel)) \
            else [NAN] * 3
        acc = [c * acc[0] - s * acc[1], s * acc[0] + c * acc[1], acc[2]]
    used = pos + vel + acc
    if not all(math.isnan(v) for v in acc) and mask & mav.POSITION_TARGET_TYPEMASK_FORCE_SET:
        return "force setpoint rejected"
    if all(math.isnan(v) for v in used):
        return "setpoint without position, velocity or acceleration"
    raw = tuple(0.0 if math.isnan(v) else v for v in used)
    return Setpoint(tuple(pos), tuple(vel), tuple(acc), _nan_if(mask, 1024, m.yaw), _nan_if(mask, 2048, m.yaw_rate),
                    raw)
