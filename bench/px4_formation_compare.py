"""The formation on real PX4 SITL and on ``swarm sim`` side by side: the leader's average error cost of each, per run.

    python bench/px4_formation_compare.py --runs 5 --out /tmp/formation-compare.json
    python bench/px4_formation_compare.py --runs 3 --sim-only --sim-set 'swarm.estimator="ideal"'

Each run flies configs/px4/formation.toml (or ``--scenario``) at the same time on 3 PX4 SITL instances
(tests/px4_sitl.py's pool, stopped by PID) and on 3 ``swarm sim`` quadrotors (one process on free loopback ports),
each under its own ``swarm leader``, as tests/test_px4_real.py does; ``--sim-set`` overrides scenario keys of the
``swarm sim`` side only (e.g. its estimator), ``run.seed`` is the run's number unless set.  From each leader's
summary.json the average error cost, and from its tlogs what part of it is velocity and body rates (the leader's
state is ODOMETRY's; the rest is position).  It needs the leader of issue 11 (GCS heartbeat, frames from PX4's
origin and ground): an older leader flies PX4's vehicles at the wrong height.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path[:0] = [str(ROOT / "tests"), str(ROOT)]


def _windows(out: Path) -> dict[int, tuple[int, int]]:
    """Per system id, the first and last PX4 clock (ODOMETRY time_usec) of the run's slots (vehicles.csv)."""
    import csv

    w: dict[int, list[int]] = {}
    with open(out / "vehicles.csv") as fh:
        for r in csv.DictReader(fh):
            if r["px4_time_usec"]:
                w.setdefault(int(r["sysid"]), []).append(int(float(r["px4_time_usec"])))
    return {k: (min(v), max(v)) for k, v in w.items()}


def _velocity_and_rates(tlog: Path, target_velocity, windows) -> tuple[float, float, int]:
    """Mean over the ODOMETRY samples the leader got during the slots of |v - v_target|^2 and |rates|^2 (NED
    velocity from the body-frame one with the quaternion, as the leader does)."""
    from pymavlink import mavutil

    from groundstation.leader.core import _body_to_ned

    log = mavutil.mavlink_connection(str(tlog))
    v_err, w_sq = [], []
    while True:
        m = log.recv_match(type="ODOMETRY")
        if m is None:
            break
        first, last = windows.get(m.get_srcSystem(), (1, 0))
        if first <= m.time_usec <= last:
            v = _body_to_ned(np.array(m.q, dtype=float), np.array([m.vx, m.vy, m.vz], dtype=float))
            v_err.append(float(np.sum((v - target_velocity) ** 2)))
            w_sq.append(m.rollspeed ** 2 + m.pitchspeed ** 2 + m.yawspeed ** 2)
    return (float(np.mean(v_err)) if v_err else float("nan"), float(np.mean(w_sq)) if w_sq else float("nan"),
            len(v_err))


def _result(out: Path, target_velocity) -> dict:
    summary = json.loads((out / "summary.json").read_text())
    windows = _windows(out)
    parts = [_velocity_and_rates(p, target_velocity, windows) for p in sorted((out / "tlogs").glob("*.tlog"))]
    vel, rates = sum(p[0] for p in parts), sum(p[1] for p in parts)
    cost = summary["average_error_cost"]
    return {"status": summary["status"], "average_error_cost": cost, "velocity_part": vel, "rates_part": rates,
            "position_part": cost - vel - rates, "transmission_rate": summary.get("transmission_rate_mean"),
            "faults": summary.get("vehicles", {}).get("faults")}


def one_run(k: int, args, work: Path) -> dict:
    import px4_sitl
    from net_helpers import Proc, sim_ports, swarm, toml_table

    from swarm_scenario.load import read_toml

    table = read_toml(args.scenario)
    target_velocity = np.array(table.get("swarm", {}).get("formation_velocity_mps", [0.0, 0.0, 0.0]), dtype=float)
    ports = sim_ports(3)
    table.setdefault("sim", {}).update(ports)
    sim_scen = work / "sim.toml"
    sim_scen.write_text(toml_table(table))
    sim_set = [f"run.seed={k}"] + list(args.sim_set)
    sets = [a for s in sim_set for a in ("--set", s)]
    res: dict = {"run": k, "sim_set": sim_set}
    sim = Proc(swarm("sim", str(sim_scen), "--duration", "150", *sets), work / "sim.log")
    urls = [f"--connect=udpin://127.0.0.1:{ports['api_remote_base'] + i}" for i in range(3)]
    on_sim = Proc(swarm("leader", str(sim_scen), "--out", str(work / "sim-out"), "--no-plots", *urls, *sets),
                  work / "leader-sim.log")
    sw = locks = leader = None
    try:
        if not args.sim_only:
            sw, locks = px4_sitl.start(3, work / "px4")
            leader = Proc(swarm("leader", str(args.scenario), "--out", str(work / "out"), "--no-plots",
                                *[f"--connect={u}" for u in sw.connect_urls()],
                                "--set", f"leader.connection.sysids={sw.sysids}"), work / "leader.log")
            leader.p.wait(timeout=300)
            res["px4_exit"] = leader.p.returncode
            res["px4"] = _result(work / "out", target_velocity)
        on_sim.p.wait(timeout=300)
        res["sim_exit"] = on_sim.p.returncode
        res["sim"] = _result(work / "sim-out", target_velocity)
    finally:
        for p in (leader, on_sim, sim):
            if p is not None:
                p.stop()
        if sw is not None:
            sw.stop()
            locks.release()
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--scenario", type=Path, default=ROOT / "configs" / "px4" / "formation.toml")
    ap.add_argument("--sim-set", action="append", default=[], help="KEY=VALUE for the swarm sim side only")
    ap.add_argument("--sim-only", action="store_true")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--keep", type=Path, help="keep every run's folder here")
    args = ap.parse_args(argv)
    runs = []
    for k in range(args.runs):
        work = Path(tempfile.mkdtemp(prefix=f"formation-{k}-", dir=args.keep))
        t = time.monotonic()
        r = one_run(k, args, work)
        r["wall_s"] = time.monotonic() - t
        runs.append(r)
        line = f"run {k}: "
        for side in ("px4", "sim"):
            if side in r:
                s = r[side]
                line += (f"{side} cost {s['average_error_cost']:.3f} (position {s['position_part']:.3f}, velocity "
                         f"{s['velocity_part']:.3f}, rates {s['rates_part']:.4f}; {s['status']}) ")
        if "px4" in r:
            line += f"ratio {r['px4']['average_error_cost'] / r['sim']['average_error_cost']:.2f}"
        print(line, flush=True)
    out = {"command": "python bench/px4_formation_compare.py " + " ".join(argv if argv is not None else sys.argv[1:]),
           "date": time.strftime("%Y-%m-%d"), "runs": runs}
    for side in ("px4", "sim"):
        costs = [r[side]["average_error_cost"] for r in runs if side in r]
        if costs:
            out[f"{side}_mean"] = float(np.mean(costs))
            print(f"{side}: mean {np.mean(costs):.3f}, range {min(costs):.3f}-{max(costs):.3f} over {len(costs)} runs")
    if "px4_mean" in out:
        out["ratio_of_means"] = out["px4_mean"] / out["sim_mean"]
        print(f"PX4 / swarm sim (means): {out['ratio_of_means']:.2f}")
    if args.out:
        args.out.write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
