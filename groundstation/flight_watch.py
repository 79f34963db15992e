"""What the leader watches of each flying vehicle during the slots, and when that is a fault of the run (pure).

Every slot, for every vehicle in the run (not lost, not being taken back), from what it reports: is it on the
ground (EXTENDED_SYS_STATE), how high is it above its ground (:class:`mavwire.vehicle_frame.VehicleFrame`), is
it below the envelope's floor, how far is it from its target.  A stretch of consecutive slots on the ground,
below the floor (by more than ``FLOOR_TOLERANCE_M``) or farther than ``off_target_m`` from the target that lasts
longer than ``hold_s`` is a fault: the run did not do what it was asked, whatever its last slot says.
"""
from __future__ import annotations

import math

import numpy as np

#: A vehicle this far below the floor is below it (the setpoints are clamped to the floor; the vehicle
#: itself may dip under it by a few centimetres in a transient).
FLOOR_TOLERANCE_M = 0.3

#: The per-slot columns of vehicles.csv (besides slot and sysid).
ROW_FIELDS = ("px4_time_usec", "height_m", "commanded_height_m", "target_height_m", "target_error_m", "on_ground",
              "active", "ground_local_z_m")

_WHAT = {"ground": "on the ground", "floor": "below the envelope's floor", "off": "off its target"}


class FlightWatch:
    def __init__(self, sysids: list[int], slot_s: float, floor_m: float, off_target_m: float, hold_s: float,
                 slots: int = 0):
        m = len(sysids)
        self.sysids = sysids
        self.slot_s = slot_s
        self.floor_m = floor_m
        self.off_target_m = off_target_m
        self.hold = max(1, int(math.ceil(hold_s / slot_s - 1e-9))) if slot_s > 0 else 1
        self.counts = {k: np.zeros(m, dtype=int) for k in _WHAT}
        self.active = np.zeros(m, dtype=int)
        self._run = {k: np.zeros(m, dtype=int) for k in _WHAT}  # current stretch, slots
        self._since = {k: np.zeros(m, dtype=int) for k in _WHAT}
        self.stretches: list[tuple[int, str, int, int]] = []  # (vehicle index, kind, first slot, slots) > hold
        self._height_err = np.zeros(m)
        self._height_n = np.zeros(m, dtype=int)
        self.min_height = np.full(m, np.inf)
        self.max_error = np.zeros(m)
        #: per slot and vehicle (vehicles.csv): what the leader saw and what it had commanded
        self.rows = {name: np.full((slots, m), np.nan) for name in ROW_FIELDS}
        self.recorded = 0

    def slot(self, t: int, active, on_ground, height, target_height, error, commanded=None, px4_time=None,
             ground=None) -> None:
        """Slot t: ``active`` (M,) vehicles in the run; ``on_ground``; ``height`` above ground (NaN: unknown);
        ``target_height``; ``error`` the 3-D distance from the target; ``commanded`` the height above ground of
        the setpoint the vehicle holds, as the leader meant it when it sent it; ``px4_time`` its clock (us);
        ``ground`` the local z of its ground as the leader estimates it."""
        if t < len(self.rows["height_m"]):
            for name, value in zip(ROW_FIELDS, (px4_time, height, commanded, target_height, error, on_ground, active,
                                                ground)):
                if value is not None:
                    self.rows[name][t] = np.asarray(value, dtype=float)
            self.recorded = t + 1
        active = np.asarray(active, dtype=bool)
        height = np.asarray(height, dtype=float)
        known = active & np.isfinite(height)
        flags = {"ground": active & np.asarray(on_ground, dtype=bool),
                 "floor": known & (np.where(known, height, np.inf) < self.floor_m - FLOOR_TOLERANCE_M),
                 "off": active & (np.asarray(error, dtype=float) > self.off_target_m)}
        self.active += active
        for kind, flag in flags.items():
            self.counts[kind] += flag
            run = self._run[kind]
            started = flag & (run == 0)
            self._since[kind][started] = t
            ended = ~flag & (run > 0)
            for k in np.nonzero(ended)[0]:
                self._close(int(k), kind)
            run[flag] += 1
            run[~flag] = 0
        err = np.where(known, np.abs(height - np.asarray(target_height, dtype=float)), 0.0)
        self._height_err += err
        self._height_n += known
        self.min_height = np.where(known, np.minimum(self.min_height, np.where(known, height, np.inf)),
                                   self.min_height)
        self.max_error = np.where(active, np.maximum(self.max_error, np.asarray(error, dtype=float)), self.max_error)

    def _close(self, k: int, kind: str) -> None:
        n = int(self._run[kind][k])
        if n > self.hold:
            self.stretches.append((k, kind, int(self._since[kind][k]), n))

    def finish(self) -> None:
        """The run ended: close the stretches still open."""
        for kind in _WHAT:
            for k in np.nonzero(self._run[kind] > 0)[0]:
                self._close(int(k), kind)
                self._run[kind][k] = 0

    def faults(self) -> list[str]:
        out = []
        for k, kind, first, n in sorted(self.stretches, key=lambda s: (s[0], s[2])):
            out.append(f"vehicle {self.sysids[k]} {_WHAT[kind]} for {n * self.slot_s:.1f} s from slot {first}")
        return out

    def csv(self) -> str:
        """vehicles.csv: one row per slot and vehicle, the slots recorded so far."""
        lines = ["slot,sysid," + ",".join(ROW_FIELDS)]
        for t in range(self.recorded):
            for k, sysid in enumerate(self.sysids):
                vals = []
                for name in ROW_FIELDS:
                    x = self.rows[name][t, k]
                    vals.append("" if not np.isfinite(x) else (str(int(x)) if name in ("px4_time_usec", "on_ground",
                                                                                      "active") else f"{x:.4f}"))
                lines.append(f"{t},{sysid}," + ",".join(vals))
        return "\n".join(lines) + "\n"

    def per_vehicle(self) -> list[dict]:
        out = []
        for k in range(len(self.sysids)):
            n = int(self._height_n[k])
            out.append({
                "slots_watched": int(self.active[k]),
                "slots_on_ground": int(self.counts["ground"][k]),
                "slots_below_floor": int(self.counts["floor"][k]),
                "slots_off_target": int(self.counts["off"][k]),
                "height_error_m_mean": float(self._height_err[k] / n) if n else None,
                "height_min_m": float(self.min_height[k]) if np.isfinite(self.min_height[k]) else None,
                "target_error_m_max": float(self.max_error[k]),
            })
        return out
