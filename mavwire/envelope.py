"""The safety envelope of one flying vehicle: no position setpoint leaves it (pure).

A SET_POSITION_TARGET_LOCAL_NED for a vehicle is clamped, field by field as its ``type_mask`` uses them, in the
vehicle's own local NED frame:

- height above its ground (``ground_z``, :class:`mavwire.vehicle_frame.VehicleFrame`) into
  ``[min_height_m, max_height_m]``;
- horizontal distance from its home (``home_xy``) to at most ``max_distance_m``, and into ``box_m`` (north min,
  north max, east min, east max, about its home) if one is set;
- horizontal speed to ``max_speed_mps`` (the direction kept), vertical speed to ``max_vertical_speed_mps``;
- acceleration (feed-forward) to ``max_accel_mps2`` (its norm; the direction kept);
- near the floor, no push down: a position setpoint ``d`` metres above the floor may ask to descend at most
  ``d / FLOOR_TIME_S`` m/s, and, within ``FLOOR_NO_PUSH_M``, with no downward acceleration (measured on swarm sim through an emulator with the
  paper's noise: setpoints clamped to the floor alone, but carrying 1.5 m/s down, took vehicles 0.4 m under it).

A setpoint with a used field that is not finite is refused (None): PX4 reads NaN in a used field as "not
controlled", which is not what the sender meant.  :func:`clamp` returns the setpoint it would send and the names
of the limits it applied; the callers (the leader before it sends, the channel emulator's receiving half before
it hands a frame to a vehicle: the companion computer's job) count them per vehicle.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

#: POSITION_TARGET_TYPEMASK bits: x, y, z, vx, vy, vz, afx, afy, afz ignored
IGNORE = tuple(1 << i for i in range(9))
#: The names a clamp reports, in a fixed order (summary keys).
KINDS = ("min_height", "max_height", "distance", "box", "speed", "vertical_speed", "accel", "descent_near_floor",
         "not_finite", "no_ground")
#: Near the floor a setpoint may descend at (height above the floor) / FLOOR_TIME_S at most ...
FLOOR_TIME_S = 1.0
#: ... and ask for no downward acceleration less than this above it.
FLOOR_NO_PUSH_M = 0.5


@dataclass(frozen=True)
class Limits:
    min_height_m: float
    max_height_m: float
    max_distance_m: float
    max_speed_mps: float
    max_vertical_speed_mps: float
    max_accel_mps2: float
    box_m: tuple[float, float, float, float] | None = None

    @classmethod
    def of(cls, cfg) -> "Limits":
        """From the scenario's ``[envelope]`` section."""
        return cls(cfg.min_height_m, cfg.max_height_m, cfg.max_distance_m, cfg.max_speed_mps,
                   cfg.max_vertical_speed_mps, cfg.max_accel_mps2, tuple(cfg.box_m) if cfg.box_m else None)


def _used(mask: int, i: int) -> bool:
    return not mask & IGNORE[i]


def clamp(fields, type_mask: int, lim: Limits, ground_z: float | None,
          home_xy: tuple[float, float]) -> tuple[list[float] | None, tuple[str, ...]]:
    """``fields`` (x, y, z, vx, vy, vz, afx, afy, afz) inside the envelope, and the limits applied.

    Returns (None, ("not_finite",)) for a setpoint with a used non-finite field, and (None, ("no_ground",)) for a
    position setpoint while the vehicle's ground is not known (its height cannot be checked)."""
    f = [float(v) for v in fields]
    used = [_used(type_mask, i) for i in range(9)]
    if any(u and not math.isfinite(v) for u, v in zip(used, f)):
        return None, ("not_finite",)
    hit: list[str] = []
    if used[2]:
        if ground_z is None:
            return None, ("no_ground",)
        height = ground_z - f[2]
        if height < lim.min_height_m:
            f[2] = ground_z - lim.min_height_m
            hit.append("min_height")
        elif height > lim.max_height_m:
            f[2] = ground_z - lim.max_height_m
            hit.append("max_height")
    if used[0] and used[1]:
        hx, hy = home_xy
        dn, de = f[0] - hx, f[1] - hy
        d = math.hypot(dn, de)
        if d > lim.max_distance_m:
            s = lim.max_distance_m / d
            dn, de = dn * s, de * s
            hit.append("distance")
        if lim.box_m is not None:
            n0, n1, e0, e1 = lim.box_m
            cn, ce = min(max(dn, n0), n1), min(max(de, e0), e1)
            if (cn, ce) != (dn, de):
                dn, de = cn, ce
                hit.append("box")
        f[0], f[1] = hx + dn, hy + de
    elif used[0] or used[1]:  # one horizontal coordinate alone: the box's side of it
        hx, hy = home_xy
        for i, h, lo_hi in ((0, hx, (0, 1)), (1, hy, (2, 3))):
            if used[i]:
                d = f[i] - h
                lo, hi = -lim.max_distance_m, lim.max_distance_m
                if lim.box_m is not None:
                    lo, hi = max(lo, lim.box_m[lo_hi[0]]), min(hi, lim.box_m[lo_hi[1]])
                c = min(max(d, lo), hi)
                if c != d:
                    f[i] = h + c
                    hit.append("distance" if abs(c) == lim.max_distance_m else "box")
    if used[3] and used[4]:
        sp = math.hypot(f[3], f[4])
        if sp > lim.max_speed_mps:
            s = lim.max_speed_mps / sp
            f[3], f[4] = f[3] * s, f[4] * s
            hit.append("speed")
    else:
        for i in (3, 4):
            if used[i] and abs(f[i]) > lim.max_speed_mps:
                f[i] = math.copysign(lim.max_speed_mps, f[i])
                hit.append("speed")
    if used[5] and abs(f[5]) > lim.max_vertical_speed_mps:
        f[5] = math.copysign(lim.max_vertical_speed_mps, f[5])
        hit.append("vertical_speed")
    if used[2]:  # near the floor: no push down (NED: down is positive)
        above = (ground_z - f[2]) - lim.min_height_m
        if used[5] and f[5] > max(0.0, above / FLOOR_TIME_S):
            f[5] = max(0.0, above / FLOOR_TIME_S)
            hit.append("descent_near_floor")
        if used[8] and f[8] > 0.0 and above < FLOOR_NO_PUSH_M:
            f[8] = 0.0
            hit.append("descent_near_floor")
    acc = [i for i in (6, 7, 8) if used[i]]
    if acc:
        a = math.sqrt(sum(f[i] * f[i] for i in acc))
        if a > lim.max_accel_mps2:
            s = lim.max_accel_mps2 / a
            for i in acc:
                f[i] *= s
            hit.append("accel")
    return f, tuple(dict.fromkeys(hit))


class ClampCounts:
    """How often each limit was applied to one vehicle's setpoints, and how many setpoints were touched."""

    def __init__(self):
        self.by_kind = {k: 0 for k in KINDS}
        self.setpoints = 0  # setpoints checked
        self.clamped = 0  # setpoints changed or refused

    def add(self, kinds: tuple[str, ...]) -> None:
        self.setpoints += 1
        if kinds:
            self.clamped += 1
            for k in kinds:
                self.by_kind[k] += 1

    def as_dict(self) -> dict:
        return {"setpoints": self.setpoints, "clamped": self.clamped,
                **{k: v for k, v in self.by_kind.items() if v}}
