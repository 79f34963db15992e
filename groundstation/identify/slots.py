"""How a log becomes slots (pure): states interpolated at the slot boundaries, the setpoint in effect, the
flight filter (the package docstring has the rules)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


GROUPS = ("position [m]", "velocity [m/s]", "body rate [rad/s]")
STATE_NAMES = ("p_N", "p_E", "p_D", "v_N", "v_E", "v_D", "omega_x", "omega_y", "omega_z")
FIELDS = ("x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz")
MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_NED, MAV_FRAME_BODY_FRD = 1, 8, 12
FORCE_BIT = 512  # POSITION_TARGET_TYPEMASK_FORCE_SET
MIN_RMS = 1e-6  # a regressor with a smaller RMS (SI units) counts as not excited: its coefficient is 0
GAP_FACTOR = 2.5  # a boundary between samples more than this many median intervals apart has no state


# ============================================================================ pure core: data
@dataclass(frozen=True)
class VehicleLog:
    """One vehicle's decoded log; times in seconds on the log's clock, each stream sorted.

    ``pv_t`` (N,), ``pv`` (N, 6): position NED [m] and velocity NED [m/s]; ``rate_t`` (R,),
    ``rates`` (R, 3): body rates FRD [rad/s]; ``sp_t`` (S,), ``sp`` (S, 9): accepted setpoints, NaN
    where a field is ignored; ``sp_modelled`` (S,): the setpoint is one the model covers (local NED,
    position set on every axis); ``status``: streams ``(t (H,), ok (H,) bool)`` that must all say ok
    for a slot to count (OFFBOARD and armed; in air).
    """

    sysid: int
    source: str
    state_source: str
    pv_t: np.ndarray
    pv: np.ndarray
    rate_t: np.ndarray
    rates: np.ndarray
    sp_t: np.ndarray
    sp: np.ndarray
    sp_modelled: np.ndarray
    status: tuple


@dataclass(frozen=True)
class SlotData:
    """Slots of one or more logs: ``x`` (K, 9) state at each slot's start, ``x_next`` (K, 9) at its end,
    ``u`` (K, 9) input, ``usable`` (K,) bool, ``segment`` (K,) int (consecutive slots of one segment
    chain: slot k+1 starts where slot k ends); ``excluded`` counts unusable slots by first reason."""

    slot_s: float
    x: np.ndarray
    x_next: np.ndarray
    u: np.ndarray
    usable: np.ndarray
    segment: np.ndarray
    excluded: dict
    setpoints: int
    off_grid_setpoints: int
    state_interval_s: float


def setpoint_rows(type_mask: np.ndarray, frame: np.ndarray, fields: np.ndarray):
    """Decode SET_POSITION_TARGET_LOCAL_NED rows as PX4 does.

    ``type_mask`` (S,) int, ``frame`` (S,) int, ``fields`` (S, 9) as sent.  Returns ``values`` (S, 9)
    with NaN where ignored, ``accepted`` (S,) (PX4 takes it: a frame it knows, something set, nothing
    infinite, no force setpoint) and ``modelled`` (S,) (local NED and a position on all three axes).
    """
    mask, frame = np.asarray(type_mask, dtype=np.int64), np.asarray(frame)
    ignored = (mask[:, None] >> np.arange(9)[None, :]) & 1 == 1
    values = np.where(ignored, np.nan, np.asarray(fields, dtype=float).reshape(-1, 9))  # a NaN field: unset too
    used = np.isfinite(values)
    accepted = (np.isin(frame, (MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_NED)) & used.any(axis=1)
                & ~np.isinf(values).any(axis=1) & ~((mask & FORCE_BIT != 0) & used[:, 6:].any(axis=1)))
    return values, accepted, accepted & (frame == MAV_FRAME_LOCAL_NED) & used[:, :3].all(axis=1)


def setpoint_input(values: np.ndarray) -> np.ndarray:
    """The model input (S, 9) of decoded setpoints: ignored velocity / acceleration fields -> 0."""
    u = np.array(values, dtype=float)
    u[:, 3:] = np.where(np.isnan(u[:, 3:]), 0.0, u[:, 3:])
    return u


def interpolate(t: np.ndarray, values: np.ndarray, at: np.ndarray, max_gap: float):
    """Linear interpolation of samples ``values`` (N, k) at times ``t`` (N,) to ``at`` (G,).

    Returns ``(out (G, k), ok (G,))``; ``ok`` is False outside the samples' span and where the two
    samples around a time are more than ``max_gap`` seconds apart.
    """
    if len(t) < 2:
        return np.full((len(at), values.shape[1]), np.nan), np.zeros(len(at), dtype=bool)
    hi = np.clip(np.searchsorted(t, at, side="left"), 1, len(t) - 1)
    lo = hi - 1
    span = t[hi] - t[lo]
    ok = (at >= t[0] - 1e-9) & (at <= t[-1] + 1e-9) & (span <= max_gap)  # 1 ns: float slack of the grid
    w = np.where(span > 0, (at - t[lo]) / np.where(span > 0, span, 1.0), 0.0)[:, None]
    out = (1.0 - w) * values[lo] + w * values[hi]
    ok &= np.isfinite(out).all(axis=1)  # a non-finite sample (PX4: "invalid") spoils the times next to it
    return np.where(ok[:, None], out, np.nan), ok


def held(t: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Index (G,) of the last sample at or before each time in ``at`` (-1: none yet)."""
    return np.searchsorted(t, at, side="right") - 1


def status_ok(streams, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """Slots ``[start, end]`` (K,) during which every status stream says ok before and after.

    For each stream ``(t, ok)``: the last sample at or before ``start`` and the first at or after
    ``end`` must both be ok, and no sample in between may say otherwise.
    """
    good = np.ones(len(start), dtype=bool)
    for t, flag in streams:
        bad_before = np.concatenate([[0], np.cumsum(~flag)])  # bad samples among the first i
        i0 = held(t, start)
        i1 = np.searchsorted(t, end, side="left")
        inside = (i0 >= 0) & (i1 < len(t))
        i0c, i1c = np.clip(i0, 0, len(t) - 1), np.clip(i1, 0, len(t) - 1)
        good &= inside & (bad_before[i1c + 1] - bad_before[i0c] == 0)
    return good


def to_slots(log: VehicleLog, slot_s: float) -> SlotData:
    """Resample one vehicle's log onto slots of ``slot_s`` seconds (rules in the module docstring)."""
    if len(log.sp_t) == 0:
        raise ValueError("no accepted setpoints")
    phase = slot_s / (2 * math.pi) * math.atan2(np.mean(np.sin(2 * math.pi * log.sp_t / slot_s)),
                                                np.mean(np.cos(2 * math.pi * log.sp_t / slot_s)))
    lo = max(log.pv_t[0], log.rate_t[0]) if len(log.pv_t) and len(log.rate_t) else 0.0
    hi = min(log.pv_t[-1], log.rate_t[-1]) if len(log.pv_t) and len(log.rate_t) else 0.0
    k0 = math.ceil((lo - phase) / slot_s - 1e-9)
    count = max(0, math.floor((hi - phase) / slot_s + 1e-9) - k0)  # slots
    bounds = phase + slot_s * (k0 + np.arange(count + 1))
    dt = np.median(np.diff(log.pv_t)) if len(log.pv_t) > 1 else math.inf
    dr = np.median(np.diff(log.rate_t)) if len(log.rate_t) > 1 else math.inf
    pv, ok_pv = interpolate(log.pv_t, log.pv, bounds, GAP_FACTOR * dt)
    rates, ok_r = interpolate(log.rate_t, log.rates, bounds, GAP_FACTOR * dr)
    xs, ok_x = np.concatenate([pv, rates], axis=1), ok_pv & ok_r
    idx = held(log.sp_t, bounds[:-1] + 0.5 * slot_s)
    have_sp = idx >= 0
    u = setpoint_input(log.sp)[np.maximum(idx, 0)]
    modelled = have_sp & log.sp_modelled[np.maximum(idx, 0)]
    flying = status_ok(log.status, bounds[:-1], bounds[1:])
    state = ok_x[:-1] & ok_x[1:]
    reasons = (("not in offboard flight", ~flying), ("no state sample", ~state), ("no setpoint yet", ~have_sp),
               ("setpoint not modelled", ~modelled))
    excluded, left = {}, np.ones(count, dtype=bool)
    for name, bad in reasons:
        excluded[name] = int(np.sum(left & bad))
        left &= ~bad
    inside = (log.sp_t >= bounds[0]) & (log.sp_t <= bounds[-1]) if count else np.zeros(0, dtype=bool)
    offset = (log.sp_t[inside] - phase) / slot_s
    off_grid = int(np.sum(np.abs(offset - np.round(offset)) > 0.25))
    return SlotData(slot_s, xs[:-1], xs[1:], np.where(modelled[:, None], u, np.nan), left,
                    np.zeros(count, dtype=int), excluded, int(np.sum(inside)), off_grid, float(dt))


def concat(parts: list[SlotData]) -> SlotData:
    """Slots of several logs of one vehicle, each its own segment (no window crosses a join)."""
    arrays = (np.concatenate([getattr(p, f) for p in parts]) for f in ("x", "x_next", "u", "usable"))
    return SlotData(parts[0].slot_s, *arrays, np.concatenate([np.full(len(p.usable), i) for i, p in enumerate(parts)]),
                    {k: sum(p.excluded[k] for p in parts) for k in parts[0].excluded},
                    sum(p.setpoints for p in parts), sum(p.off_grid_setpoints for p in parts),
                    float(np.median([p.state_interval_s for p in parts])))


def split(data: SlotData, holdout: float) -> tuple[np.ndarray, np.ndarray]:
    """Masks (K,) of the training slots (the first ``1 - holdout`` of the usable ones) and the held-out rest."""
    idx = np.flatnonzero(data.usable)
    cut = len(idx) - int(round(holdout * len(idx)))
    train = np.zeros(len(data.usable), dtype=bool)
    train[idx[:cut]] = True
    return train, data.usable & ~train
