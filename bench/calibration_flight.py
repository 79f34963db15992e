"""The calibration flight (not the formation) and the statistics taken from it: pure functions over arrays.

The flight, in OFFBOARD, relative to a hover point ``H`` (the vehicle's ground position, ``HOVER_HEIGHT_M`` up),
every setpoint with the leader's type mask (the nine fields, yaw and yaw rate ignored)::

    takeoff   12 s  position H
    hover     60 s  position H                        -> hover statistics (after SETTLE_S)
    step_n     8 s  position H + 2 m north            -> step responses (rise time, overshoot, settling)
    back_n     8 s  position H
    step_e     8 s  position H + 2 m east
    back_e     8 s  position H
    step_u     8 s  position H + 1 m up
    back_u     8 s  position H
    vel_n      8 s  velocity 1 m/s north (north and east velocity-controlled, height held)
    vel_s      8 s  velocity 1 m/s south                -> velocity step responses
    vel_e      8 s  velocity 1 m/s east
    vel_w      8 s  velocity 1 m/s west
    stop       6 s  velocity 0
    return    10 s  position H

:func:`setpoint` gives the nine fields and the MAVLink type mask at a time ``t`` since the flight began; the same
schedule flies PX4 (``bench/px4_calibrate.py``) and ``swarm sim``'s quadrotor, so the statistics of the two are
taken from the same flight.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

HOVER_HEIGHT_M = 2.5
SETTLE_S = 5.0  # the first seconds of a hold are the step's transient, not hover

#: MAVLink POSITION_TARGET_TYPEMASK bits
X_IGNORE, Y_IGNORE, Z_IGNORE = 1, 2, 4
YAW_IGNORE, YAW_RATE_IGNORE = 1024, 2048
NINE_FIELDS = YAW_IGNORE | YAW_RATE_IGNORE  # what the leader sends
VELOCITY_XY = NINE_FIELDS | X_IGNORE | Y_IGNORE


@dataclass(frozen=True)
class Phase:
    name: str
    duration_s: float
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)  # position setpoint - H (NED), position phases
    velocity: tuple[float, float, float] | None = None  # north/east velocity setpoint, velocity phases


PHASES = (
    Phase("takeoff", 12.0), Phase("hover", 60.0),
    Phase("step_n", 8.0, (2.0, 0.0, 0.0)), Phase("back_n", 8.0),
    Phase("step_e", 8.0, (0.0, 2.0, 0.0)), Phase("back_e", 8.0),
    Phase("step_u", 8.0, (0.0, 0.0, -1.0)), Phase("back_u", 8.0),
    Phase("vel_n", 8.0, velocity=(1.0, 0.0, 0.0)), Phase("vel_s", 8.0, velocity=(-1.0, 0.0, 0.0)),
    Phase("vel_e", 8.0, velocity=(0.0, 1.0, 0.0)), Phase("vel_w", 8.0, velocity=(0.0, -1.0, 0.0)),
    Phase("stop", 6.0, velocity=(0.0, 0.0, 0.0)),
    Phase("return", 10.0),
)
DURATION_S = sum(p.duration_s for p in PHASES)
#: the position steps: (phase, axis, amplitude [m])
STEPS = (("step_n", 0, 2.0), ("back_n", 0, -2.0), ("step_e", 1, 2.0), ("back_e", 1, -2.0),
         ("step_u", 2, -1.0), ("back_u", 2, 1.0))
#: the velocity steps: (phase, axis, amplitude [m/s])
VELOCITY_STEPS = (("vel_n", 0, 1.0), ("vel_s", 0, -2.0), ("vel_e", 1, 1.0), ("vel_w", 1, -2.0), ("stop", 1, 1.0))
#: the phases flown at a constant velocity after their first 3 s (the estimator error in motion)
CRUISE = ("vel_n", "vel_s", "vel_e", "vel_w")


def phase_window(name: str) -> tuple[float, float]:
    """(start, end) of a phase [s since the flight began]."""
    t = 0.0
    for p in PHASES:
        if p.name == name:
            return t, t + p.duration_s
        t += p.duration_s
    raise KeyError(name)


def phase_at(t: float) -> Phase:
    acc = 0.0
    for p in PHASES:
        acc += p.duration_s
        if t < acc:
            return p
    return PHASES[-1]


def setpoint(t: float, hover: np.ndarray, position_now: np.ndarray) -> tuple[np.ndarray, int]:
    """Nine setpoint fields (position, velocity, acceleration; NED) and the type mask at time ``t``.

    ``hover`` is H; ``position_now`` the vehicle's position (the x/y fields of a velocity setpoint, which PX4
    ignores, carry it so that a log shows where the vehicle was)."""
    p = phase_at(t)
    if p.velocity is None:
        pos = np.asarray(hover, dtype=float) + np.asarray(p.offset)
        return np.concatenate([pos, np.zeros(6)]), NINE_FIELDS
    pos = np.array([position_now[0], position_now[1], hover[2]], dtype=float)
    return np.concatenate([pos, np.asarray(p.velocity, dtype=float), np.zeros(3)]), VELOCITY_XY


# -- statistics -----------------------------------------------------------------------------------------
def autocorrelation(x: np.ndarray, lags: np.ndarray) -> np.ndarray:
    """Sample autocorrelation of ``x`` (mean removed) at integer ``lags`` (biased estimator, as usual)."""
    x = np.asarray(x, dtype=float) - np.mean(x)
    var = float(np.dot(x, x)) / len(x)
    if var == 0.0:
        return np.ones(len(lags))
    return np.array([float(np.dot(x[: len(x) - k], x[k:])) / len(x) / var for k in lags])


def fit_ou(x: np.ndarray, dt: float, max_lag_s: float = 5.0) -> dict:
    """Fit an Ornstein-Uhlenbeck process to a uniformly sampled series ``x`` (step ``dt`` [s]).

    Returns the mean, the standard deviation about it, the correlation time ``tau_s`` (least squares of
    ``log rho(k dt) = -k dt / tau`` over the lags where the autocorrelation rho is above 0.2, at most
    ``max_lag_s``), and the autocorrelation at 0.1, 0.5, 1, 2 and 5 s, so a reader sees how far from an
    exponential the series is."""
    x = np.asarray(x, dtype=float)
    n_max = max(2, min(int(max_lag_s / dt), len(x) // 4))
    lags = np.arange(0, n_max + 1)
    rho = autocorrelation(x, lags)
    below = np.nonzero(rho < 0.2)[0]
    last = int(below[0]) if below.size else len(lags)
    k = lags[1:last]
    if k.size == 0:
        tau = dt / max(-math.log(max(rho[1], 1e-6)), 1e-9) if len(rho) > 1 else float("nan")
    else:
        tau = -float(np.dot(k * dt, k * dt)) / float(np.dot(k * dt, np.log(np.maximum(rho[1:last], 1e-6))))
    at = {}
    for s in (0.1, 0.5, 1.0, 2.0, 5.0):
        j = int(round(s / dt))
        if j < len(x) // 2:
            at[f"{s:g}"] = float(autocorrelation(x, np.array([j]))[0])
    return {"mean": float(np.mean(x)), "std": float(np.std(x)), "tau_s": tau, "rho_at_s": at, "samples": len(x)}


def resample(t: np.ndarray, y: np.ndarray, dt: float, t0: float, t1: float) -> np.ndarray:
    """``y(t)`` linearly interpolated on the grid ``t0, t0 + dt, ... < t1``."""
    grid = np.arange(t0, t1, dt)
    return np.interp(grid, t, y)


def step_metrics(t: np.ndarray, y: np.ndarray, t_step: float, y0: float, amplitude: float,
                 window_s: float) -> dict:
    """Rise time (10 to 90 %), overshoot (fraction of the amplitude), 5 % settling time and the final error of a
    step of ``amplitude`` from ``y0`` at ``t_step``, from samples ``(t, y)`` over ``window_s``."""
    sel = (t >= t_step) & (t < t_step + window_s)
    ts, z = t[sel] - t_step, (y[sel] - y0) / amplitude
    if z.size < 10:
        return {"rise_time_s": float("nan"), "overshoot": float("nan"), "settling_time_s": float("nan"),
                "final": float("nan")}
    i10 = np.nonzero(z >= 0.1)[0]
    i90 = np.nonzero(z >= 0.9)[0]
    rise = float(ts[i90[0]] - ts[i10[0]]) if i10.size and i90.size else float("nan")
    outside = np.nonzero(np.abs(z - 1.0) > 0.05)[0]
    settle = float(ts[outside[-1]]) if outside.size else 0.0
    tail = z[ts > window_s - 2.0]
    return {"rise_time_s": rise, "overshoot": float(max(z.max() - 1.0, 0.0)), "settling_time_s": settle,
            "final": float(np.mean(tail)) if tail.size else float("nan")}
