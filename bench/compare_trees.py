"""Per-slot time of the leader policies in two source trees, measured side by side (interleaved).

    python bench/compare_trees.py --before /path/to/old/tree [--after .] [--ms 12,50,100] [--slots 200] [--rounds 5] [--policies a,b]

Two worker processes, one per tree (``PYTHONPATH`` set to it), build the same scenario as
``bench/policy_scaling.py`` (feasible family, N_t = 12, pilot CSI, 8 dBW total) and the same
observations; the parent asks them in turn to time each policy over ``--slots`` slots, ``--rounds``
times, and keeps each tree's fastest round.  Interleaving puts both trees under the same load (the
machine is shared: absolute times drift, the ratio after / before is what this measures).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

POLICIES = ("paper-reduced", "semantic", "semantic (peak cap binding)", "periodic_pid", "triggered_pid",
            "triggered_lqr", "csi_lqr", "semantic_riccati")


def worker() -> None:
    """Serve requests on stdin: {"m": M, "policy": name, "slots": N} -> {"ms": per-slot ms}."""
    import copy
    import time

    import numpy as np

    try:
        from groundstation.lab.engine import prepare
    except ImportError:  # a tree from before issue 18 (the engine at groundstation/engine.py)
        from groundstation.engine import prepare
    from groundstation.policies import Observation, make_policy
    from groundstation.policies.paper import PaperPolicy
    from link.csi import estimate
    from swarm_scenario.load import scenario_from_table

    base = {"run": {"name": "bench", "seed": 1, "slots": 10},
            "swarm": {"a_spectral_radius": 0.95, "x0": 0.01, "r0": 1.0},
            "channel": {"n_t": 12, "noise_var": 0.01, "noise_only_when_received": True, "csi": "pilot",
                        "pilot_power_dbw": 20.0},
            "leader": {"policy": "semantic", "p_on": 0.0, "power": {"scope": "total", "average_dbw": 8.0}}}
    cache: dict = {}

    def setup(m: int, slots: int, capped: bool):
        key = (m, slots, capped)
        if key not in cache:
            table = copy.deepcopy(base)
            table["swarm"]["followers"] = m
            table["run"]["slots"] = slots + 1
            if capped:
                table["leader"]["power"] = {"scope": "per_follower", "peak_dbw": -20.0}
            st = prepare(scenario_from_table(table, "bench"))
            rng = np.random.default_rng(m)
            obs = []
            for t in range(slots + 1):
                d = st.draws.slot(t)
                obs.append(Observation(t, st.r0 + 0.3 * rng.standard_normal((m, 9)), st.r0,
                                       estimate(st.scenario.channel, d.fading, d.pilot_noise)))
            cache[key] = (st, obs)
        return cache[key]

    for line in sys.stdin:
        req = json.loads(line)
        name = req["policy"]
        st, obs = setup(req["m"], req["slots"], name == "semantic (peak cap binding)")
        if name == "paper-reduced":
            decide = PaperPolicy(st.ctx, form="reduced").decide_reduced
        else:
            decide = make_policy(st.ctx, "semantic" if name.startswith("semantic (") else name).decide
        decide(obs[0])  # (warm start: not timed)
        t0 = time.perf_counter()
        for o in obs[1:]:
            decide(o)
        print(json.dumps({"ms": (time.perf_counter() - t0) / (len(obs) - 1) * 1e3}), flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", required=True, help="the source tree before (a checkout or `git archive` of it)")
    ap.add_argument("--after", default=str(Path(__file__).resolve().parent.parent), help="the tree after (default: this one)")
    ap.add_argument("--ms", default="12,50,100", help="comma-separated M values")
    ap.add_argument("--slots", type=int, default=200, help="timed slots per policy and round")
    ap.add_argument("--rounds", type=int, default=5, help="rounds per tree (the fastest counts)")
    ap.add_argument("--policies", default=",".join(POLICIES),
                    help="comma-separated subset of: " + ", ".join(POLICIES) + " (default: all)")
    a = ap.parse_args()
    chosen = [v.strip() for v in a.policies.split(",") if v.strip()]
    unknown = [v for v in chosen if v not in POLICIES]
    if unknown:
        ap.error(f"--policies: unknown {', '.join(unknown)} (choose from {', '.join(POLICIES)})")
    trees = {"before": str(Path(a.before).resolve()), "after": str(Path(a.after).resolve())}
    procs = {}
    for tag, tree in trees.items():
        env = {**os.environ, "PYTHONPATH": tree}
        procs[tag] = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--worker"], cwd=tree, env=env,
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    print(f"# compare_trees: before {trees['before']}, after {trees['after']}; {a.slots} slots, best of {a.rounds}")
    print("| M | policy | before ms/slot | after ms/slot | after / before |")
    print("|---|---|---|---|---|")
    try:
        for m in [int(v) for v in a.ms.split(",")]:
            for name in chosen:
                if name == "semantic_riccati" and m > 50:
                    continue  # its design is cubic in 9M
                best = {tag: float("inf") for tag in procs}
                for _ in range(a.rounds):
                    for tag, p in procs.items():
                        p.stdin.write(json.dumps({"m": m, "policy": name, "slots": a.slots}) + "\n")
                        p.stdin.flush()
                        best[tag] = min(best[tag], json.loads(p.stdout.readline())["ms"])
                print(f"| {m} | {name} | {best['before']:.4f} | {best['after']:.4f} | "
                      f"{best['after'] / best['before']:.2f} |", flush=True)
    finally:
        for p in procs.values():
            p.stdin.close()
            p.wait(timeout=30)
    return 0


if __name__ == "__main__":
    if "--worker" in sys.argv:
        worker()
    else:
        sys.exit(main())
