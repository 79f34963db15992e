"""One vehicle's calibration flight as uniformly sampled series, and the statistics taken from them.

The same :class:`Series` comes from a PX4 ULog (``calibration_ulog.py``) and from ``swarm sim``'s quadrotor
(``calibration_sim.py``), so every number of the two is computed by the same code.  Times are seconds since
the calibration flight began (its first setpoint of ``takeoff``); positions in the vehicle's estimator frame
(PX4: EKF2's local frame; the ground truth is moved into it), NED.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

import calibration_flight as cf

DT = 0.02  # position / velocity grid [s]
DT_RATE = 0.008  # body-rate grid [s] (PX4 logs vehicle_angular_velocity every 8 ms)
GM_DT = 0.1  # the step of the Gauss-Markov fit [s]


@dataclass
class Series:
    t: np.ndarray  # (n,) grid, DT
    est_p: np.ndarray  # (n, 3) the estimate (what the controller and the telemetry see)
    est_v: np.ndarray
    true_p: np.ndarray  # (n, 3) ground truth, in the estimator's frame
    true_v: np.ndarray
    sp: np.ndarray  # (n, 9) the setpoint fields in effect
    t_rate: np.ndarray  # (m,) grid, DT_RATE
    est_w: np.ndarray  # (m, 3) body rates the controller and the telemetry see
    true_w: np.ndarray
    hover: np.ndarray  # (3,) H
    distance: np.ndarray | None = None  # (n,) distance sensor [m], if any
    true_agl: np.ndarray | None = None  # (n,) true height above the ground [m]
    rate_pairs: tuple[np.ndarray, np.ndarray] | None = None  # PX4: (times, (m, 3) rate errors) as logged

    def window(self, t0: float, t1: float, rate: bool = False) -> np.ndarray:
        t = self.t_rate if rate else self.t
        return (t >= t0) & (t < t1)


# -- estimator error ------------------------------------------------------------------------------------
def gauss_markov_fit(ep: np.ndarray, ev: np.ndarray, dt: float) -> dict:
    """Fit ``d/dt [e_p, e_v] = F [e_p, e_v] + noise`` (a 2-state Gauss-Markov process) to one axis.

    The VAR(1) matrix at step ``dt`` by Yule-Walker, ``A = C1 C0^-1`` (``C0``, ``C1`` the covariances at lags
    0 and 1 of the mean-removed pair), ``F = logm(A) / dt``; the stationary covariance is ``C0``.  Returns ``F``,
    ``std_p``, ``std_v``, ``corr_pv`` and, as a check of the model, its auto- and cross-correlations at 0.5, 1, 2
    and 5 s beside the data's."""
    from scipy.linalg import expm, logm

    x = np.stack([ep - np.mean(ep), ev - np.mean(ev)])
    n = x.shape[1]
    c0 = x @ x.T / n
    c1 = x[:, 1:] @ x[:, :-1].T / (n - 1)
    a = c1 @ np.linalg.inv(c0)
    f = np.real(logm(a)) / dt
    sp, sv = math.sqrt(c0[0, 0]), math.sqrt(c0[1, 1])
    check = {}
    for lag_s in (0.5, 1.0, 2.0, 5.0):
        k = int(round(lag_s / dt))
        if k >= n // 2:
            continue
        ck = x[:, k:] @ x[:, :-k].T / (n - k)
        mk = expm(f * lag_s) @ c0
        check[f"{lag_s:g}"] = {"data": [ck[0, 0] / c0[0, 0], ck[1, 1] / c0[1, 1], ck[0, 1] / (sp * sv)],
                               "model": [mk[0, 0] / c0[0, 0], mk[1, 1] / c0[1, 1], mk[0, 1] / (sp * sv)]}
    return {"F": f.tolist(), "std_p": sp, "std_v": sv, "corr_pv": float(c0[0, 1] / (sp * sv)),
            "mean_p": float(np.mean(ep)), "mean_v": float(np.mean(ev)), "samples": n,
            "rho_pp_rho_vv_rho_p(t+L)v(t)": check}


def estimator_errors(s: Series, t0: float, t1: float) -> dict:
    """Per axis: the 2-state Gauss-Markov fit of (position error, velocity error) at GM_DT, OU fits of each,
    and the body-rate errors' OU fits, over ``[t0, t1)``."""
    sel = s.window(t0, t1)
    step = max(1, int(round(GM_DT / DT)))
    out = {}
    for ax, name in enumerate("ned"):
        ep = (s.est_p - s.true_p)[sel, ax]
        ev = (s.est_v - s.true_v)[sel, ax]
        out[name] = {"gauss_markov": gauss_markov_fit(ep[::step], ev[::step], DT * step),
                     "position_ou": cf.fit_ou(ep, DT, 20.0), "velocity_ou": cf.fit_ou(ev, DT, 20.0)}
    for ax, name in enumerate(("roll", "pitch", "yaw")):
        out[f"rate_{name}"] = rate_error(s, t0, t1, ax)
    if s.distance is not None and s.true_agl is not None:
        e = (s.distance - s.true_agl)[sel]
        out["distance_sensor"] = {"mean": float(np.mean(e)), "std": float(np.std(e))}
    return out


def rate_error(s: Series, t0: float, t1: float, ax: int) -> dict:
    """Std and correlation time of the body-rate error of axis ``ax``: from the logged samples themselves where the
    series has them (their lag-1 correlation over their mean spacing), else from the grid (an OU fit)."""
    if s.rate_pairs is None:
        sel = s.window(t0, t1, rate=True)
        f = cf.fit_ou((s.est_w - s.true_w)[sel, ax], DT_RATE, 1.0)
        return {"std": f["std"], "tau_s": f["tau_s"], "mean": f["mean"], "samples": f["samples"]}
    t, e = s.rate_pairs
    sel = (t >= t0) & (t < t1)
    x = e[sel, ax] - np.mean(e[sel, ax])
    rho = float(np.dot(x[:-1], x[1:]) / np.dot(x, x))
    spacing = float(np.mean(np.diff(t[sel])))
    return {"std": float(np.std(x)), "tau_s": -spacing / math.log(rho) if 0 < rho < 1 else float("nan"),
            "mean": float(np.mean(e[sel, ax])), "lag1": rho, "spacing_s": spacing, "samples": int(sel.sum())}


# -- hover and steps --------------------------------------------------------------------------------------
def hover_stats(s: Series) -> dict:
    """In hover (after SETTLE_S): the estimate against the setpoint (the leader's view), the truth against it,
    velocity spreads and body-rate mean squares."""
    a, b = cf.phase_window("hover")
    sel = s.window(a + cf.SETTLE_S, b)
    rsel = s.window(a + cf.SETTLE_S, b, rate=True)
    out = {}
    for ax, name in enumerate("ned"):
        e = s.est_p[sel, ax] - s.sp[sel, ax]
        g = s.true_p[sel, ax] - s.sp[sel, ax]
        out[name] = {"est_minus_sp_mean": float(np.mean(e)), "est_minus_sp_std": float(np.std(e)),
                     "true_minus_sp_std": float(np.std(g)), "est_v_std": float(np.std(s.est_v[sel, ax])),
                     "true_v_std": float(np.std(s.true_v[sel, ax]))}
    out["est_rate_mean_square"] = np.mean(s.est_w[rsel] ** 2, axis=0).tolist()
    out["true_rate_mean_square"] = np.mean(s.true_w[rsel] ** 2, axis=0).tolist()
    return out


def _responses(s: Series, steps, which: str, field_offset: int, window_s: float):
    """Normalised responses of every step in ``steps``: (time grid, list of curves per axis group)."""
    curves = {"horizontal": [], "vertical": []}
    n = int(round(window_s / DT))
    for name, ax, amp in steps:
        a, _ = cf.phase_window(name)
        i = int(np.searchsorted(s.t, a))
        if i < 1 or i + n > len(s.t):
            continue
        y = {"true_p": s.true_p, "est_p": s.est_p, "true_v": s.true_v, "est_v": s.est_v}[which][:, ax]
        y0 = s.sp[i - 1, field_offset + ax]  # from the setpoint before the step (position, or velocity)
        curves["vertical" if ax == 2 else "horizontal"].append((y[i:i + n] - y0) / amp)
    return np.arange(n) * DT, {k: np.mean(v, axis=0) for k, v in curves.items() if v}


def step_stats(s_list: list[Series], which: str = "true_p", velocity: bool = False) -> dict:
    """Rise time, overshoot and settling of the mean normalised response over the vehicles and steps."""
    steps, off, window = (cf.VELOCITY_STEPS, 3, 8.0) if velocity else (cf.STEPS, 0, 8.0)
    groups: dict[str, list] = {}
    for s in s_list:
        ts, c = _responses(s, steps, which, off, window)
        for k, v in c.items():
            groups.setdefault(k, []).append(v)
    out = {}
    for k, v in groups.items():
        mean = np.mean(v, axis=0)
        out[k] = cf.step_metrics(ts, mean, 0.0, 0.0, 1.0, window)
        out[k]["response_at_s"] = {f"{x:g}": float(np.interp(x, ts, mean)) for x in (0.5, 1.0, 2.0, 3.0, 5.0, 7.5)}
        out[k]["curves"] = len(v)
    return out
