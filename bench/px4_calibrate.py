"""Calibrate ``swarm sim``'s quadrotor against real PX4 SITL: fly the calibration flight, measure, write the numbers.

    python bench/px4_calibrate.py --flights 3 --vehicles 3 --data /tmp/px4-cal --out docs/data/px4_calibration.json
    python bench/px4_calibrate.py --analyse /tmp/px4-cal --out docs/data/px4_calibration.json   # no new flights

Each flight starts ``--vehicles`` PX4 SITL instances (tests/px4_sitl.py's pool, SIH quadrotor, defaults), flies
bench/calibration_flight.py's schedule on all of them at once with pymavlink, lands, stops them (by PID) and keeps
their ULogs and link recordings under ``--data``.  From every vehicle's ULog (pyulog): EKF2's estimate against SIH's
ground truth (position, velocity, body rates; distance sensor), the estimate against the setpoint in hover (what a
leader sees), the truth against it, and the step responses.  The estimator-error model is the Gauss-Markov fit of
the pooled covariances of every vehicle (``model``); ``swarm_sim.estimator_error.PX4_SIH_FIT`` holds it (a test keeps the two
equal).  Then the same flight on ``swarm sim``'s quadrotor (``--sim-seeds`` seeds, ``swarm.airframe`` sih_quadx),
measured by the same code, for the table in docs/models.md: with the fitted error (``swarm.estimator`` px4_fit,
``sim_summary``), whose hover wander against PX4's gives the closed-loop scale per axis (``closed_loop_scale``), and
with the fit scaled by ``swarm_sim.estimator_error.CLOSED_LOOP_SCALE`` (``swarm.estimator`` px4, the default,
``sim_summary_closed_loop``).
"""
from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import pickle
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path[:0] = [str(HERE), str(ROOT / "tests"), str(ROOT)]

import calibration_flight as cf  # noqa: E402
import calibration_series as cs  # noqa: E402

PX4_PARAMS = ("MPC_XY_P", "MPC_Z_P", "MPC_XY_VEL_P_ACC", "MPC_XY_VEL_I_ACC", "MPC_XY_VEL_D_ACC", "MPC_Z_VEL_P_ACC",
              "MPC_Z_VEL_I_ACC", "MPC_Z_VEL_D_ACC", "MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN",
              "MPC_TILTMAX_AIR", "MPC_THR_HOVER", "MPC_THR_MIN", "MPC_THR_MAX", "MPC_USE_HTE", "MC_ROLL_P",
              "MC_PITCH_P", "MC_YAW_P", "MC_ROLLRATE_P", "MC_ROLLRATE_I", "MC_ROLLRATE_D", "MC_PITCHRATE_P",
              "MC_YAWRATE_P", "SIH_MASS", "SIH_IXX", "SIH_IYY", "SIH_IZZ", "SIH_T_MAX", "SIH_Q_MAX", "SIH_L_ROLL",
              "SIH_L_PITCH", "SIH_KDV", "SIH_KDW", "SIH_T_TAU", "EKF2_HGT_REF", "EKF2_RNG_CTRL", "EKF2_GPS_P_NOISE",
              "EKF2_GPS_V_NOISE", "EKF2_BARO_NOISE", "IMU_GYRO_CUTOFF", "SIM_GPS_USED")


def fly_all(flights: int, vehicles: int, data: Path) -> list[Path]:
    import px4_fly_calibration as fc
    import px4_sitl

    done = []
    for k in range(flights):
        root = data / f"flight-{k}-{int(time.time())}"
        sw, locks = px4_sitl.start(vehicles, root)
        try:
            print(f"flight {k}: PX4 SITL instances {sw.instances} in {root}", flush=True)
            recs = fc.fly(sw, log=lambda s: print("  " + s, flush=True))
        finally:
            sw.stop()
            locks.release()
        if any(sw.alive()):
            raise RuntimeError(f"PX4 instances left running: {sw.pids}")
        with open(root / "recordings.pkl", "wb") as fh:
            pickle.dump([{k2: getattr(r, k2) for k2 in ("sysid", "ulog", "ground", "hover", "sent", "odometry", "t0")}
                         for r in recs], fh)
        (root / "loadavg").write_text(" ".join(f"{x:.2f}" for x in os.getloadavg()))
        done.append(root)
    return done


def _records(root: Path):
    from px4_fly_calibration import Recording

    with open(root / "recordings.pkl", "rb") as fh:
        return [Recording(**r) for r in pickle.load(fh)]


MAX_LAG_S = 5.0  # the lags the model's correlations are fitted over (the closed loop's band: 0.2-1 Hz and below)


def _pooled_covariances(series: list[cs.Series], ax: int, lags: int) -> np.ndarray:
    """(lags + 1, 2, 2): E[(e_p, e_v)(t + k GM_DT) (e_p, e_v)(t)^T] over every vehicle's flight, each flight's mean
    removed, the biased estimator (sums over all flights divided by all their samples)."""
    a, b = cf.phase_window("hover")[0] + cf.SETTLE_S, cf.DURATION_S
    step = int(round(cs.GM_DT / cs.DT))
    c, n = np.zeros((lags + 1, 2, 2)), np.zeros(lags + 1)
    for s in series:
        sel = s.window(a, b)
        ep, ev = (s.est_p - s.true_p)[sel, ax][::step], (s.est_v - s.true_v)[sel, ax][::step]
        x = np.stack([ep - ep.mean(), ev - ev.mean()])
        for k in range(lags + 1):
            c[k] += x[:, k:] @ x[:, :x.shape[1] - k].T
            n[k] += x.shape[1]
    return c / n[:, None, None]


def fit_axis(c: np.ndarray, dt: float) -> dict:
    """The 2-state Gauss-Markov process (F, Q) whose correlations ``expm(F k dt) P`` (P: F P + P F^T + Q = 0) are
    nearest, in least squares over every lag k of ``c`` (each entry scaled by the two stds), to the measured ones.
    Started from the Yule-Walker fit at one lag (``F = logm(C1 C0^-1) / dt``), which matches lag 0 and 1 exactly
    but not the longer ones; Q is kept positive semi-definite by fitting its Cholesky factor."""
    from scipy.linalg import expm, logm, solve_continuous_lyapunov
    from scipy.optimize import least_squares

    sd = np.sqrt(np.diag(c[0]))
    scale = np.outer(sd, sd)
    f0 = np.real(logm(c[1] @ np.linalg.inv(c[0]))) / dt
    q0 = -(f0 @ c[0] + c[0] @ f0.T)
    l0 = np.linalg.cholesky(q0 + 1e-12 * np.eye(2))

    def unpack(z):
        lo = np.array([[z[4], 0.0], [z[5], z[6]]])
        return z[:4].reshape(2, 2), lo @ lo.T

    def residuals(z):
        f, q = unpack(z)
        if np.max(np.real(np.linalg.eigvals(f))) >= 0:
            return np.full(c.size, 10.0)
        p = solve_continuous_lyapunov(f, -q)
        return np.concatenate([((expm(f * k * dt) @ p - c[k]) / scale).ravel() for k in range(len(c))])

    z0 = np.concatenate([f0.ravel(), [l0[0, 0], l0[1, 0], l0[1, 1]]])
    sol = least_squares(residuals, z0)
    f, q = unpack(sol.x)
    p = solve_continuous_lyapunov(f, -q)
    check = {}
    for lag_s in (0.5, 1.0, 2.0, 3.0, 5.0):
        k = int(round(lag_s / dt))
        if k < len(c):
            check[f"{lag_s:g}"] = {"data": (c[k] / scale).ravel().tolist(),
                                   "model": (expm(f * lag_s) @ p / scale).ravel().tolist()}
    return {"F": f.tolist(), "Q": [q[0, 0], q[0, 1], q[1, 1]], "std_p": math.sqrt(p[0, 0]),
            "std_v": math.sqrt(p[1, 1]), "corr_pv": p[0, 1] / math.sqrt(p[0, 0] * p[1, 1]),
            "F_eigenvalues": [str(complex(round(z.real, 4), round(z.imag, 4))) for z in np.linalg.eigvals(f)],
            "data_std_p": float(sd[0]), "data_std_v": float(sd[1]),
            "squared_residual": float(np.sum(sol.fun ** 2)), "squared_residual_yule_walker": float(np.sum(
                residuals(z0) ** 2)), "yule_walker": {"F": f0.tolist(), "Q": [q0[0, 0], q0[0, 1], q0[1, 1]]},
            "correlations_ee_pv_vp_vv_at_lag_s": check}


def pooled_model(series: list[cs.Series]) -> dict:
    """The estimator-error model from every vehicle's flight: per NED axis the Gauss-Markov process fitted to the
    pooled correlation matrices at lags 0 to MAX_LAG_S (:func:`fit_axis`), per body axis the rms std and mean
    correlation time of the body-rate error (:func:`calibration_series.rate_error`)."""
    a, b = cf.phase_window("hover")[0] + cf.SETTLE_S, cf.DURATION_S
    lags = int(round(MAX_LAG_S / cs.GM_DT))
    out = {}
    for ax, name in enumerate("ned"):
        out[name] = fit_axis(_pooled_covariances(series, ax, lags), cs.GM_DT)
        out[name]["samples"] = int(sum(np.count_nonzero(s.window(a, b)[::int(round(cs.GM_DT / cs.DT))])
                                       for s in series))
    for ax, name in enumerate(("roll", "pitch", "yaw")):
        fits = [cs.rate_error(s, a, b, ax) for s in series]
        out[f"rate_{name}"] = {"std": float(np.sqrt(np.mean([f_["std"] ** 2 for f_ in fits]))),
                               "tau_s": float(np.mean([f_["tau_s"] for f_ in fits]))}
    return out


def measure(series: list[cs.Series]) -> dict:
    """The statistics of a set of vehicles' flights: per vehicle, and the steps over all of them."""
    a, b = cf.phase_window("hover")[0] + cf.SETTLE_S, cf.DURATION_S
    per = []
    for s in series:
        cruise = np.zeros(len(s.t), dtype=bool)
        for name in cf.CRUISE:
            w0, w1 = cf.phase_window(name)
            cruise |= s.window(w0 + 3.0, w1)
        e_cruise = {ax: {"est_minus_true_p_std": float(np.std((s.est_p - s.true_p)[cruise, i])),
                         "est_minus_true_v_std": float(np.std((s.est_v - s.true_v)[cruise, i])),
                         "est_v_minus_sp_std": float(np.std((s.est_v[:, i] - s.sp[:, 3 + i])[cruise]))}
                    for i, ax in enumerate("ned")}
        per.append({"estimator": cs.estimator_errors(s, a, b), "hover": cs.hover_stats(s), "cruise": e_cruise})
    return {"vehicles": per,
            "position_steps_truth": cs.step_stats(series, "true_p"),
            "position_steps_estimate": cs.step_stats(series, "est_p"),
            "velocity_steps_estimate": cs.step_stats(series, "est_v", velocity=True),
            "velocity_steps_truth": cs.step_stats(series, "true_v", velocity=True)}


def summary(m: dict) -> dict:
    """Means and ranges over the vehicles of the numbers the docs compare."""
    def col(path):
        vals = []
        for v in m["vehicles"]:
            x = v
            for k in path:
                x = x[k]
            vals.append(x)
        return {"mean": float(np.mean(vals)), "min": float(np.min(vals)), "max": float(np.max(vals))}

    out = {}
    for ax in "ned":
        out[f"hover_est_minus_sp_std_{ax}"] = col(("hover", ax, "est_minus_sp_std"))
        out[f"hover_true_minus_sp_std_{ax}"] = col(("hover", ax, "true_minus_sp_std"))
        out[f"hover_true_v_std_{ax}"] = col(("hover", ax, "true_v_std"))
        out[f"hover_est_v_std_{ax}"] = col(("hover", ax, "est_v_std"))
        out[f"estimate_error_p_std_{ax}"] = col(("estimator", ax, "gauss_markov", "std_p"))
        out[f"estimate_error_v_std_{ax}"] = col(("estimator", ax, "gauss_markov", "std_v"))
        out[f"cruise_error_p_std_{ax}"] = col(("cruise", ax, "est_minus_true_p_std"))
        out[f"cruise_error_v_std_{ax}"] = col(("cruise", ax, "est_minus_true_v_std"))
    for i, name in enumerate(("roll", "pitch", "yaw")):
        out[f"rate_error_std_{name}"] = col(("estimator", f"rate_{name}", "std"))
        vals = [v["hover"]["est_rate_mean_square"][i] for v in m["vehicles"]]
        out[f"hover_est_rate_ms_{name}"] = {"mean": float(np.mean(vals)), "min": float(np.min(vals)),
                                           "max": float(np.max(vals))}
        vals = [v["hover"]["true_rate_mean_square"][i] for v in m["vehicles"]]
        out[f"hover_true_rate_ms_{name}"] = {"mean": float(np.mean(vals)), "min": float(np.min(vals)),
                                            "max": float(np.max(vals))}
    return out


def sim_series(seeds: int, model=None) -> list[cs.Series]:
    """The calibration flight on `swarm sim`'s sih_quadx with ``model`` (default: the fitted error, PX4_SIH_FIT)."""
    import calibration_sim as csim

    from swarm_sim.estimator_error import PX4_SIH_FIT
    from swarm_sim.quadrotor_params import airframe

    out = []
    for seed in range(seeds):
        out += csim.fly(airframe("sih_quadx"), 3, seed=seed, estimator=model or PX4_SIH_FIT)
    return out


def closed_loop_scale(px4: dict, sim: dict) -> dict:
    """Per NED axis, PX4's hover wander in the leader's view (std of estimate - setpoint) over the fit's."""
    return {ax: px4[f"hover_est_minus_sp_std_{ax}"]["mean"] / sim[f"hover_est_minus_sp_std_{ax}"]["mean"]
            for ax in "ned"}


def ideal_steps() -> dict:
    """The step responses of the two airframes with an ideal estimator (the dynamics alone)."""
    import calibration_sim as csim

    from swarm_sim.quadrotor_params import airframe

    out = {}
    for name in ("sih_quadx", "x500"):
        s = csim.fly(airframe(name), 1, seed=0, estimator=None)
        out[name] = {"position_steps": cs.step_stats(s, "true_p"),
                     "velocity_steps": cs.step_stats(s, "true_v", velocity=True)}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--flights", type=int, default=3)
    ap.add_argument("--vehicles", type=int, default=3)
    ap.add_argument("--data", type=Path, default=Path("/tmp/px4-calibration"), help="where flights are kept")
    ap.add_argument("--analyse", type=Path, help="analyse the flights kept in this folder instead of flying")
    ap.add_argument("--sim-seeds", type=int, default=3)
    ap.add_argument("--fly-only", action="store_true")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "data" / "px4_calibration.json")
    args = ap.parse_args(argv)
    command = "python bench/px4_calibrate.py " + " ".join(argv if argv is not None else sys.argv[1:])
    if args.analyse is None:
        args.data.mkdir(parents=True, exist_ok=True)
        (args.data / "flown_by.txt").write_text(command + "\n")
        roots = fly_all(args.flights, args.vehicles, args.data)
        if args.fly_only:
            return 0
    else:
        roots = sorted(p for p in args.analyse.iterdir() if (p / "recordings.pkl").is_file())
    data = args.data if args.analyse is None else args.analyse
    flown_by = (data / "flown_by.txt").read_text().strip() if (data / "flown_by.txt").exists() else command
    import calibration_ulog as cu

    series, facts = [], []
    for root in roots:
        for rec in _records(root):
            s, f = cu.series(rec)
            f["flight"] = root.name
            f["loadavg_after"] = (root / "loadavg").read_text() if (root / "loadavg").exists() else None
            series.append(s)
            facts.append(f)
    px4 = measure(series)
    sim = measure(sim_series(args.sim_seeds)) if args.sim_seeds else None
    scale = closed = None
    if sim:
        from swarm_sim.estimator_error import CLOSED_LOOP_SCALE, PX4_SIH_FIT

        scale = closed_loop_scale(summary(px4), summary(sim))
        # flown with the constants as written in swarm_sim (a test keeps them equal to ``scale`` to 1e-3)
        closed = measure(sim_series(args.sim_seeds, PX4_SIH_FIT.scaled(*CLOSED_LOOP_SCALE)))
    result = {
        "what": "PX4 SITL (SIH quadrotor x, default parameters) flown through bench/calibration_flight.py's schedule; "
                "estimator error = EKF2 estimate - SIH ground truth; 'model' = swarm_sim.estimator_error.PX4_SIH_FIT's source; "
                "'sim_summary': swarm sim with it; 'closed_loop_scale': PX4's hover wander over that; "
                "'sim_summary_closed_loop': swarm sim with the fit scaled by CLOSED_LOOP_SCALE (PX4_SIH)",
        "flown_by": flown_by,
        "command": command,
        "date": datetime.date.today().isoformat(),
        "px4": {"version": facts[0]["ver_sw"], "build": "PX4-Autopilot main a70a5583931d (2025-08-18), "
                "px4_sitl_default, ../shared/px4-sitl", "parameters": cu.parameters(series and facts[0]["ulog"],
                                                                                   PX4_PARAMS)},
        "schedule": [{"phase": p.name, "duration_s": p.duration_s, "offset_m": p.offset, "velocity_mps": p.velocity}
                     for p in cf.PHASES],
        "flights": facts,
        "model": pooled_model(series),
        "px4_summary": summary(px4),
        "sim_summary": summary(sim) if sim else None,
        "closed_loop_scale": scale,
        "sim_summary_closed_loop": summary(closed) if closed else None,
        "px4_steps": {k: v for k, v in px4.items() if k != "vehicles"},
        "sim_steps": {k: v for k, v in sim.items() if k != "vehicles"} if sim else None,
        "ideal_estimator_steps": ideal_steps() if args.sim_seeds else None,
        "px4_vehicles": px4["vehicles"],
        "sim_vehicles": sim["vehicles"] if sim else None,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1, default=float) + "\n")
    print(f"wrote {args.out}")
    for key, v in result["px4_summary"].items():
        s = result["sim_summary"][key] if sim else None
        print(f"{key:34s} PX4 {v['mean']:.4f} [{v['min']:.4f}, {v['max']:.4f}]"
              + (f"   sim {s['mean']:.4f} [{s['min']:.4f}, {s['max']:.4f}]" if s else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
