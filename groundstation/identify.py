r"""``swarm identify``: each follower's closed-loop setpoint response (A_mm, B_m) from recorded tlogs.

Per follower, on a grid of slots of ``slot_s`` seconds, the linear model the leader plans with::

    x(k+1) = A x(k) + B u(k)      x = [p (3), v (3), omega (3)],  u = [p_sp (3), v_sp (3), a_ff (3)]

``x`` at the slot boundaries: position NED [m], velocity NED [m/s], body rates FRD [rad/s] (the leader's
view of ODOMETRY); ``u``: the nine SET_POSITION_TARGET_LOCAL_NED fields in effect during the slot
[m, m/s, m/s^2].  No affine term: hover is an equilibrium at every position, and the leader's model
(:class:`swarm_sim.paper_model.PaperModel`) has none.

How a log becomes slots (pure core, below the readers):

- **State at a boundary** ``t_k``: linear interpolation between the two state samples around ``t_k``,
  never extrapolated; a boundary in a telemetry gap (samples more than 2.5 median intervals apart) has
  no state.  Interpolation rather than "last sample": the last sample is up to one telemetry period
  old (33 ms at PX4's 30 Hz, more than a 20 ms slot), a delay that correlates with the motion and
  biases ``A``; linear interpolation has no delay and an error of order ``T^2 x''`` (T the interval).
- **Input of slot k**: the last accepted setpoint at or before the slot's midpoint (zero-order hold:
  PX4 keeps the last setpoint until another arrives).  The grid's phase is the circular mean of the
  setpoint arrival times modulo the slot, so a leader sending once per slot has its setpoints at
  the boundaries; the report counts setpoints arriving more than a quarter slot off a boundary.
- **Ignored fields** (``type_mask`` bits): an ignored velocity or acceleration is 0 (PX4 adds both as
  feed-forward, so "ignored" and "0" command the same); an ignored position on any axis makes that
  axis velocity-controlled, a different closed loop, so slots under such a setpoint are excluded
  ("setpoint not modelled"), as are setpoints in frames other than MAV_FRAME_LOCAL_NED.  A NaN field
  counts as ignored; setpoints PX4 rejects (nothing set, an infinite field, the force bit with an
  acceleration) are dropped: the previous one stays in effect.  ``yaw`` and ``yaw_rate`` are not inputs.
- **Flight**: only slots in which the vehicle flies in OFFBOARD: its HEARTBEAT at or before the slot's
  start and the one at or after its end both say OFFBOARD and armed, and, where the log has
  EXTENDED_SYS_STATE, in the air by the same rule.

The fit is least squares over the usable slots (numpy ``lstsq``, optionally ridge); by default with
exact translation invariance ``A[:, :3] + B[:, :3] = [I; 0; 0]`` (shifting the positions and the
position setpoints together changes nothing), as ``swarm_sim.quadrotor_linear.fit_reduced``.

Shell: :func:`read_tlog` (pymavlink), :func:`write_outputs` (.npz, ``identify.json``, scenario TOML),
:func:`add_parser` and :func:`main` for the ``swarm identify`` command.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from swarm_scenario.validate import ScenarioError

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


# ============================================================================ pure core: fit and scores
@dataclass(frozen=True)
class Fit:
    """Identified ``a`` (9, 9), ``b`` (9, 9); regressors left out for lack of excitation."""

    a: np.ndarray
    b: np.ndarray
    not_excited: tuple[str, ...]


def fit(x: np.ndarray, u: np.ndarray, x_next: np.ndarray, *, translation_invariant: bool = True,
        ridge: float = 0.0) -> Fit:
    r"""Least-squares ``(A, B)`` from slot triples ``x``, ``u``, ``x_next``, each (K, 9).

    .. math:: \min_{A, B} \sum_k \|x_{k+1} - A x_k - B u_k\|^2
              + \rho K \sum_j s_j^2 \theta_j^2

    with ``theta`` the free coefficients of one row, ``s_j`` the RMS of regressor j and ``rho =
    ridge`` (0: plain least squares).  ``translation_invariant``: regressors ``[p - p_sp, v, omega,
    v_sp, a_ff]`` for the target ``x_{k+1} - [p_sp; 0; 0]``, which makes ``A[:, :3] + B[:, :3] =
    [I; 0; 0]`` exact; else regressors ``[x, u]``.  A regressor with RMS below ``MIN_RMS`` (not
    excited, e.g. the yaw rate when yaw is not commanded) gets coefficient 0.
    """
    x, u, y = (np.asarray(a, dtype=float) for a in (x, u, x_next))
    if x.shape != u.shape or x.shape != y.shape or x.ndim != 2 or x.shape[1] != 9:
        raise ValueError(f"x, u, x_next must all be (K, 9); got {x.shape}, {u.shape}, {y.shape}")
    if translation_invariant:
        reg = np.concatenate([x[:, :3] - u[:, :3], x[:, 3:], u[:, 3:]], axis=1)
        names = [f"{s} - {f}" for s, f in zip(STATE_NAMES[:3], FIELDS[:3])] + list(STATE_NAMES[3:]) + list(FIELDS[3:])
        y = y.copy()
        y[:, :3] -= u[:, :3]
    else:
        reg, names = np.concatenate([x, u], axis=1), list(STATE_NAMES) + list(FIELDS)
    rms = np.sqrt(np.mean(reg * reg, axis=0))
    keep = rms >= MIN_RMS
    r, target = reg[:, keep], y
    if ridge > 0:
        r = np.concatenate([r, math.sqrt(ridge * len(reg)) * np.diag(rms[keep])])
        target = np.concatenate([y, np.zeros((int(keep.sum()), 9))])
    theta = np.zeros((reg.shape[1], 9))
    theta[keep] = np.linalg.lstsq(r, target, rcond=None)[0]
    theta = theta.T
    if translation_invariant:
        a = np.concatenate([theta[:, :3], theta[:, 3:9]], axis=1)
        b = np.concatenate([-theta[:, :3], theta[:, 9:15]], axis=1)
        b[:3, :3] += np.eye(3)
    else:
        a, b = theta[:, :9], theta[:, 9:]
    return Fit(a, b, tuple(n for n, k in zip(names, keep) if not k))


@dataclass(frozen=True)
class Quality:
    """Prediction errors over a set of slots, RMS per state group (position m, velocity m/s, rate rad/s).

    ``one_step`` (3,): error of ``A x_k + B u_k`` against ``x_{k+1}``; ``one_step_scale`` (3,): RMS of
    ``x_{k+1} - x_k`` (the error of predicting "no change").  ``horizon`` (3,): error over every step of
    open-loop runs of ``horizon_slots`` slots from the true state with the recorded inputs (``windows``
    non-overlapping runs inside stretches of consecutive usable slots; None if none fits);
    ``horizon_scale``: RMS deviation of the true state from the run's start.
    """

    slots: int
    one_step: np.ndarray
    one_step_scale: np.ndarray
    horizon_slots: int
    windows: int
    horizon: np.ndarray | None
    horizon_scale: np.ndarray | None

    def as_dict(self) -> dict:
        def rel(e, s):
            return None if e is None else [float(v) for v in e / np.maximum(s, 1e-300)]

        def lst(a):
            return None if a is None else [float(v) for v in a]

        return {"slots": self.slots, "one_step_rms": lst(self.one_step), "one_step_scale": lst(self.one_step_scale),
                "one_step_relative": rel(self.one_step, self.one_step_scale), "horizon_slots": self.horizon_slots,
                "windows": self.windows, "horizon_rms": lst(self.horizon), "horizon_scale": lst(self.horizon_scale),
                "horizon_relative": rel(self.horizon, self.horizon_scale)}


def group_rms(d: np.ndarray) -> np.ndarray:
    """RMS (3,) per state group (position, velocity, body rate) of differences (..., 9)."""
    return np.sqrt(np.mean(d.reshape(-1, 3, 3) ** 2, axis=(0, 2)))


def windows(mask: np.ndarray, segment: np.ndarray, horizon: int) -> list[int]:
    """Start slots of non-overlapping runs of ``horizon`` consecutive masked slots of one segment."""
    starts, run = [], 0
    for k in range(len(mask)):
        run = run + 1 if mask[k] and (run == 0 or segment[k] == segment[k - 1]) else (1 if mask[k] else 0)
        if run == horizon:
            starts.append(k - horizon + 1)
            run = 0
    return starts


def predict(a: np.ndarray, b: np.ndarray, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Open-loop run from ``x0`` (W, 9) under inputs ``u`` (W, H, 9): states (W, H, 9) after each slot."""
    out, x = np.empty_like(u), x0
    for i in range(u.shape[1]):
        x = x @ a.T + u[:, i] @ b.T
        out[:, i] = x
    return out


def quality(a: np.ndarray, b: np.ndarray, data: SlotData, mask: np.ndarray, horizon: int) -> Quality:
    """Score ``(a, b)`` on the slots of ``data`` selected by ``mask`` (K,) (see :class:`Quality`)."""
    x, u, y = data.x[mask], data.u[mask], data.x_next[mask]
    one = group_rms(x @ a.T + u @ b.T - y)
    scale = group_rms(y - x)
    starts = np.array(windows(mask, data.segment, horizon), dtype=int)
    if len(starts) == 0:
        return Quality(int(mask.sum()), one, scale, horizon, 0, None, None)
    span = starts[:, None] + np.arange(horizon)[None, :]
    pred = predict(a, b, data.x[starts], data.u[span])
    true = data.x_next[span]
    return Quality(int(mask.sum()), one, scale, horizon, len(starts), group_rms(pred - true),
                   group_rms(true - data.x[starts][:, None]))


@dataclass(frozen=True)
class FollowerFit:
    """One follower's identification: its data, the fit on the training slots and both scores."""

    sysid: int
    sources: tuple[str, ...]
    state_source: str
    data: SlotData
    train: np.ndarray  # (K,) bool
    heldout: np.ndarray  # (K,) bool
    fit: Fit
    train_quality: Quality
    heldout_quality: Quality | None

    def report(self) -> dict:
        d, a = self.data, self.fit.a
        return {
            "sysid": self.sysid, "sources": list(self.sources), "state_source": self.state_source,
            "state_interval_ms": 1000.0 * d.state_interval_s,
            "slots": {"total": len(d.usable), "usable": int(d.usable.sum()), "train": int(self.train.sum()),
                      "heldout": int(self.heldout.sum()), "excluded": d.excluded},
            "setpoints": d.setpoints, "setpoints_off_grid": d.off_grid_setpoints,
            "not_excited": list(self.fit.not_excited),
            "spectral_radius": float(np.max(np.abs(np.linalg.eigvals(a)))),
            "train": self.train_quality.as_dict(),
            "heldout": None if self.heldout_quality is None else self.heldout_quality.as_dict(),
        }


def identify_follower(logs: list[VehicleLog], slot_s: float, *, horizon: int = 50, holdout: float = 0.25,
                      ridge: float = 0.0, translation_invariant: bool = True) -> FollowerFit:
    """Fit one vehicle from its logs (same sysid): slots, split, least squares on the training part, scores."""
    data = concat([to_slots(log, slot_s) for log in logs])
    train, heldout = split(data, holdout)
    if train.sum() < 150:
        raise ValueError(f"only {int(train.sum())} usable slots to fit on (in offboard flight, with state and a "
                         f"modelled setpoint; excluded: {data.excluded}); need at least 150")
    f = fit(data.x[train], data.u[train], data.x_next[train], translation_invariant=translation_invariant,
            ridge=ridge)
    hq = quality(f.a, f.b, data, heldout, horizon) if heldout.any() else None
    return FollowerFit(logs[0].sysid, tuple(log.source for log in logs), logs[0].state_source, data, train,
                       heldout, f, quality(f.a, f.b, data, train, horizon), hq)


def body_to_ned(q: np.ndarray, v_body: np.ndarray) -> np.ndarray:
    """``R(q) v`` for quaternions (N, 4) w-x-y-z (body -> NED, normalised here) and body vectors (N, 3)."""
    w, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])  # (3, 3, N)
    return np.einsum("ijn,nj->ni", r, v_body)


def clock_ratio(log_t: np.ndarray, vehicle_t: np.ndarray) -> float:
    """Elapsed vehicle time over elapsed log time of the same samples (1 for a real-time log)."""
    if len(log_t) < 2 or log_t[-1] <= log_t[0]:
        return 1.0
    return float((vehicle_t[-1] - vehicle_t[0]) / (log_t[-1] - log_t[0]))


# ============================================================================ shell: reading tlogs
def _messages(path: Path):
    """All well-formed messages of a tlog, in order, with ``msg._timestamp`` (pymavlink)."""
    from pymavlink import mavutil

    mavutil.set_dialect("common")  # pymavlink's global dialect; our own codec (mavwire) does not use it
    conn = mavutil.mavlogfile(str(path), robust_parsing=True)
    try:
        out = []
        while True:
            m = conn.recv_msg()
            if m is None:
                return out
            if m.get_type() != "BAD_DATA" and not m.get_type().startswith("UNKNOWN"):
                out.append(m)
    finally:
        conn.close()


def read_tlog(path: str | Path) -> list[VehicleLog]:
    """One :class:`VehicleLog` per vehicle (a system sending ODOMETRY or LOCAL_POSITION_NED from component 1).

    Raises :class:`ScenarioError` ``(file, "", reason)`` for unreadable files and logs without
    telemetry or setpoints.  A clock check rejects logs whose timestamps do not follow the vehicle's
    own clock by 2 % (e.g. a lockstep run: its tlog is stamped in wall-clock time).
    """
    p = Path(path)

    def bad(reason: str) -> ScenarioError:
        return ScenarioError([(str(p), "", reason)])

    from swarm_scenario.files import NotReadable, check_regular

    try:
        check_regular(p, "a tlog")
    except NotReadable as exc:
        raise bad(str(exc)) from None
    try:
        msgs = _messages(p)
    except Exception as exc:  # noqa: BLE001 - pymavlink raises many kinds on garbage; report, never a traceback
        raise bad(f"not a readable tlog ({type(exc).__name__}: {exc})") from None
    if not msgs:
        raise bad("no MAVLink messages: not a tlog (8-byte big-endian microseconds + MAVLink frame per record)")
    rows: dict[int, dict[str, list]] = {}
    for m in msgs:
        if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
            rows.setdefault(-1, {}).setdefault("setpoints", []).append(m)
        elif m.get_srcComponent() == 1 and m.get_type() in _TELEMETRY:
            rows.setdefault(m.get_srcSystem(), {}).setdefault(m.get_type(), []).append(m)
    setpoints = rows.pop(-1, {}).get("setpoints", [])
    vehicles = sorted(s for s, r in rows.items() if "ODOMETRY" in r or "LOCAL_POSITION_NED" in r)
    if not vehicles:
        raise bad("no vehicle telemetry (ODOMETRY, or LOCAL_POSITION_NED with ATTITUDE, from component 1)")
    return [_vehicle_log(str(p), sysid, rows[sysid], [m for m in setpoints if m.target_system in (0, sysid)], bad)
            for sysid in vehicles]


_TELEMETRY = ("ODOMETRY", "LOCAL_POSITION_NED", "ATTITUDE", "HEARTBEAT", "EXTENDED_SYS_STATE")


def _col(msgs: list, *names: str) -> np.ndarray:
    """Fields of messages as a float array (len(msgs), len(names))."""
    return np.array([[getattr(m, n) for n in names] for m in msgs], dtype=float).reshape(len(msgs), len(names))


def _vehicle_log(source: str, sysid: int, r: dict, setpoints: list, bad) -> VehicleLog:
    """One vehicle's streams (``r``: its messages by type) and the setpoints addressed to it."""
    from mavwire import px4

    name = f"system {sysid}"
    if "ODOMETRY" in r:
        od = [m for m in r["ODOMETRY"] if m.frame_id == MAV_FRAME_LOCAL_NED
              and m.child_frame_id in (MAV_FRAME_BODY_FRD, MAV_FRAME_LOCAL_NED)]
        if not od:
            raise bad(f"{name}: no ODOMETRY in frame LOCAL_NED with child frame BODY_FRD or LOCAL_NED")
        t = rt = _col(od, "_timestamp")[:, 0]
        vb, body = _col(od, "vx", "vy", "vz"), _col(od, "child_frame_id")[:, 0] == MAV_FRAME_BODY_FRD
        v = np.where(body[:, None], body_to_ned(np.array([m.q for m in od], dtype=float), vb), vb)
        pv = np.concatenate([_col(od, "x", "y", "z"), v], axis=1)
        rates = _col(od, "rollspeed", "pitchspeed", "yawspeed")
        src, vehicle_t = "ODOMETRY", _col(od, "time_usec")[:, 0] * 1e-6
    else:
        if "ATTITUDE" not in r:
            raise bad(f"{name}: LOCAL_POSITION_NED without ATTITUDE (no body rates) and no ODOMETRY")
        lp, at = r["LOCAL_POSITION_NED"], r["ATTITUDE"]
        t, pv = _col(lp, "_timestamp")[:, 0], _col(lp, "x", "y", "z", "vx", "vy", "vz")
        rt, rates = _col(at, "_timestamp")[:, 0], _col(at, "rollspeed", "pitchspeed", "yawspeed")
        src, vehicle_t = "LOCAL_POSITION_NED+ATTITUDE", _col(lp, "time_boot_ms")[:, 0] * 1e-3
    if not setpoints:
        raise bad(f"{name}: no SET_POSITION_TARGET_LOCAL_NED setpoints for it (identification needs the inputs)")
    if "HEARTBEAT" not in r:
        raise bad(f"{name}: no HEARTBEAT from it (cannot tell when it flew in OFFBOARD)")
    values, accepted, modelled = setpoint_rows(_col(setpoints, "type_mask")[:, 0].astype(int),
                                               _col(setpoints, "coordinate_frame")[:, 0], _col(setpoints, *FIELDS))
    hb = r["HEARTBEAT"]
    status = [(_col(hb, "_timestamp")[:, 0], np.array([px4.decode_custom_mode(m.custom_mode)[0] == px4.OFFBOARD
                                                       and bool(m.base_mode & 128) for m in hb]))]  # armed
    if "EXTENDED_SYS_STATE" in r:  # landed_state 2: MAV_LANDED_STATE_IN_AIR
        status.append((_col(r["EXTENDED_SYS_STATE"], "_timestamp")[:, 0],
                       _col(r["EXTENDED_SYS_STATE"], "landed_state")[:, 0] == 2))
    status = [(ts[o], ok[o]) for ts, ok in status for o in [np.argsort(ts, kind="stable")]]
    o, ro = np.argsort(t, kind="stable"), np.argsort(rt, kind="stable")  # two writer threads: nearly sorted
    ratio = clock_ratio(t[o], vehicle_t[o])
    if abs(ratio - 1.0) > 0.02:
        raise bad(f"{name}: the log's timestamps do not follow the vehicle's clock ({ratio:.3f} s of vehicle "
                  f"time per second of log; a lockstep run's wall-clock tlog?); identify needs a real-time log")
    sp_t = _col(setpoints, "_timestamp")[accepted, 0]
    so = np.argsort(sp_t, kind="stable")
    return VehicleLog(sysid, source, src, t[o], pv[o], rt[ro], rates[ro], sp_t[so], values[accepted][so],
                      modelled[accepted][so], tuple(status))


# ============================================================================ shell: outputs and CLI
def identify_tlogs(paths, slot_s: float, **kw) -> list[FollowerFit]:
    """Read every tlog, group the vehicles by sysid and fit each; followers ordered by sysid (1..M)."""
    by_sysid: dict[int, list[VehicleLog]] = {}
    for path in paths:
        for log in read_tlog(path):
            by_sysid.setdefault(log.sysid, []).append(log)
    ids = sorted(by_sysid)
    if ids != list(range(1, len(ids) + 1)):
        raise ScenarioError([(", ".join(map(str, paths)), "", f"vehicles with system ids {ids}: the leader "
                              f"addresses follower m as system m, so the logs must cover systems 1..M")])
    fits = []
    for sysid in ids:
        try:
            fits.append(identify_follower(by_sysid[sysid], slot_s, **kw))
        except ValueError as exc:
            raise ScenarioError([(", ".join(log.source for log in by_sysid[sysid]), "", f"system {sysid}: {exc}")]) \
                from None
    return fits


#: The scenario `swarm identify` writes when it does not know the one flown: a formation flight of the identified
#: vehicles on direct links (what flies), hovering where they took off (docs/px4.md).
FLIGHT_TEMPLATE = {
    "swarm": {"model": "quadrotor", "formation_origin_m": [0.0, 0.0, -2.5]},
    "channel": {"medium": "direct", "n_t": 9},
    "run": {"clock": "realtime", "slots": 400, "divergence_factor": 1e6},
    "leader": {"policy": "semantic", "p_on": 5.0},
}


def flown_scenario(tlogs: list[str], given: str | None) -> Path | None:
    """The scenario the tlogs were flown with: ``--scenario``, else the ``scenario.toml`` of the results folder
    the tlogs lie in (``<results>/tlogs/follower-<m>.tlog``, as ``swarm leader --out`` writes them)."""
    if given:
        return Path(given)
    found = {Path(t).resolve().parent.parent / "scenario.toml" for t in tlogs}
    found = {p for p in found if p.is_file()}
    return found.pop() if len(found) == 1 else None


def write_outputs(fits: list[FollowerFit], out: Path, settings: dict, base: Path | None = None) -> dict[str, Path]:
    """Write ``identified.npz``, ``identify.json`` and ``scenario.toml`` into ``out``; returns their paths.

    The scenario is ``base`` (the scenario flown) with ``swarm.matrices`` set to the fit and ``run.slot_ms`` to
    the model's slot, or, without one, :data:`FLIGHT_TEMPLATE`; it is validated before it is written."""
    from swarm_scenario.files import atomic_open, atomic_write
    from swarm_scenario.load import dump_toml, merge, read_toml, scenario_from_table, to_table

    out.mkdir(parents=True, exist_ok=True)
    a = np.stack([f.fit.a for f in fits])
    paths = {"npz": out / "identified.npz", "report": out / "identify.json", "scenario": out / "scenario.toml"}
    with atomic_open(paths["npz"]) as fh:
        np.savez(fh, a_self=a, a_next=np.zeros_like(a), b=np.stack([f.fit.b for f in fits]))
    report = {**settings, "groups": list(GROUPS), "followers": [f.report() for f in fits]}
    atomic_write(paths["report"], json.dumps(report, indent=2) + "\n")
    table = read_toml(base) if base is not None else json.loads(json.dumps(FLIGHT_TEMPLATE))
    table = merge(table, {"run": {"name": "identified", "slot_ms": float(settings["slot_ms"])},
                          "swarm": {"followers": len(fits), "matrices": paths["npz"].name}})
    table.get("replay", {}).pop("trace", None)
    full = to_table(scenario_from_table(table, str(base or "<identify template>")))
    full["swarm"]["matrices"] = paths["npz"].name  # (relative to the scenario, beside it)
    origin = f"the scenario flown ({base})" if base is not None else "a template (no scenario flown was given)"
    header = ("# Written by `swarm identify` from " + ", ".join(settings["tlogs"]) + ".\n"
              f"# {origin}, with swarm.matrices: the identified (A_mm, B_m) of follower m (fit report: identify.json).\n")
    atomic_write(paths["scenario"], header + dump_toml(full))
    return paths


def _summary(fits: list[FollowerFit]) -> str:
    lines = []
    for f in fits:
        r, q = f.report(), f.heldout_quality or f.train_quality
        lines.append(f"system {f.sysid}: {r['slots']['usable']} of {r['slots']['total']} slots usable "
                     f"({r['slots']['train']} fitted), state from {f.state_source}; "
                     f"{'held-out' if f.heldout_quality else 'training'} RMS error (vs predicting no change):")
        for g, name in enumerate(GROUPS):
            h = "n/a" if q.horizon is None else f"{q.horizon[g]:.2e} ({q.horizon[g] / q.horizon_scale[g]:.0%})"
            lines.append(f"  {name:18s} one-step {q.one_step[g]:.2e} ({q.one_step[g] / q.one_step_scale[g]:.0%}), "
                         f"{q.horizon_slots}-step {h}")
    return "\n".join(lines)


def add_parser(subparsers) -> None:
    """Register ``swarm identify`` on an ``add_subparsers()`` object."""
    p = subparsers.add_parser(
        "identify", help="fit each follower's (A_mm, B_m) from tlogs and write a scenario the leader can run",
        description="Least-squares fit of each follower's closed-loop setpoint response x(t+1) = A x(t) + B u(t) "
                    "from tlogs (setpoints in, ODOMETRY out, resampled to the slot); writes identified.npz, "
                    "identify.json (fit quality) and scenario.toml into --out (docs/models.md, Identification).")
    p.add_argument("tlogs", nargs="+", help="tlog files, e.g. a leader's follower-<m>.tlog (one or more per vehicle)")
    p.add_argument("--slot-ms", type=float, default=20.0, help="slot length of the model (default 20 ms)")
    p.add_argument("--out", default="identified", help="output folder (default: ./identified)")
    p.add_argument("--scenario", default=None,
                   help="the scenario the tlogs were flown with (default: the scenario.toml of the results folder the "
                        "tlogs are in); the written scenario is it with the identified matrices")
    p.add_argument("--horizon", type=int, default=50, help="slots of the open-loop prediction error (default 50)")
    p.add_argument("--holdout", type=float, default=0.25,
                   help="fraction of each follower's usable slots (the last ones) held out for scoring (default 0.25)")
    p.add_argument("--ridge", type=float, default=0.0, help="ridge weight on standardised regressors (default 0)")
    p.add_argument("--no-translation-invariance", action="store_true",
                   help="fit A and B freely instead of enforcing A[:, :3] + B[:, :3] = [I; 0; 0]")
    p.set_defaults(func=main)


def main(args) -> int:
    """``swarm identify``: fit, write the three files, print a summary; :class:`ScenarioError` on bad input."""
    problems = [(flag, "", reason) for flag, ok, reason in (
        ("--slot-ms", args.slot_ms > 0 and math.isfinite(args.slot_ms), f"must be > 0, got {args.slot_ms}"),
        ("--horizon", args.horizon >= 1, f"must be >= 1, got {args.horizon}"),
        ("--holdout", 0 <= args.holdout < 1, f"must be in [0, 1), got {args.holdout}"),
        ("--ridge", args.ridge >= 0, f"must be >= 0, got {args.ridge}")) if not ok]
    if problems:
        raise ScenarioError(problems)
    invariant = not getattr(args, "no_translation_invariance", False)
    fits = identify_tlogs(args.tlogs, args.slot_ms / 1000.0, horizon=args.horizon, holdout=args.holdout,
                          ridge=args.ridge, translation_invariant=invariant)
    settings = {"tlogs": [str(t) for t in args.tlogs], "slot_ms": args.slot_ms, "horizon_slots": args.horizon,
                "holdout": args.holdout, "ridge": args.ridge, "translation_invariant": invariant}
    base = flown_scenario(args.tlogs, getattr(args, "scenario", None))
    paths = write_outputs(fits, Path(args.out), settings, base)
    print(_summary(fits))
    print(f"matrices: {paths['npz']}\nreport:   {paths['report']}\nscenario: {paths['scenario']}")
    return 0
