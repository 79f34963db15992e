"""The least-squares fit of (A_mm, B_m) over the usable slots and its quality on held-out windows (pure)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .slots import STATE_NAMES, FIELDS, MIN_RMS, VehicleLog, SlotData, to_slots, concat, split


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
