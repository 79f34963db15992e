"""Per-slot time of each leader policy at M = 12, 50, 100, 200, side by side in one run.

    python bench/policy_scaling.py [--slots N] [--ms 12,50,100,200]

Every policy decides on the same observations (the feasible family of docs/results.md,
N_t = 12, pilot CSI, average budget 8 dBW total; states drawn around the target).  Each
policy is warmed up with one slot (that slot is not timed: it holds the semantic policy's
warm start), then timed over ``--slots`` slots; the dense Theorem 2 oracle is timed over
fewer slots and, for M >= 100, on a few followers only, scaled by M / followers timed
(its followers are independent: the work is exactly linear in the number of followers done).
Ratios are to paper-dense in the same run.  The machine is shared and noisy: compare ratios.
"""
from __future__ import annotations

import argparse
import copy
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from groundstation.lab.engine import prepare  # noqa: E402
from groundstation.policies import Observation, make_policy  # noqa: E402
from groundstation.policies.paper import PaperPolicy  # noqa: E402
from link.csi import estimate  # noqa: E402
from swarm_scenario.load import merge, scenario_from_table  # noqa: E402
from bench.feasible import FEASIBLE  # noqa: E402

BASE = merge(FEASIBLE, {"run": {"name": "bench", "seed": 1, "slots": 10}})


def observations(setup, slots: int, seed: int):
    rng = np.random.default_rng(seed)
    m = setup.model.followers
    out = []
    for t in range(slots):
        d = setup.draws.slot(t)
        hhat = estimate(setup.scenario.channel, d.fading, d.pilot_noise)
        x = setup.r0 + 0.3 * rng.standard_normal((m, 9))
        out.append(Observation(t, x, setup.r0, hhat))
    return out


def time_policy(decide, obs) -> float:
    decide(obs[0])
    t0 = time.perf_counter()
    for o in obs[1:]:
        decide(o)
    return (time.perf_counter() - t0) / (len(obs) - 1)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--slots", type=int, default=400, help="timed slots per policy (default 400)")
    ap.add_argument("--ms", default="12,50,100,200", help="comma-separated M values")
    ap.add_argument("--dense-followers", type=int, default=4, help="followers timed by the dense oracle at M >= 100")
    args = ap.parse_args()
    ms = [int(v) for v in args.ms.split(",")]
    print(f"# policy_scaling: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, numpy "
          f"{np.__version__}, {args.slots} timed slots per policy")
    rows = []
    for m in ms:
        table = copy.deepcopy(BASE)
        table["swarm"]["followers"] = m
        table["run"]["slots"] = args.slots + 1
        scenario = scenario_from_table(table, "bench")
        setup = prepare(scenario)
        obs = observations(setup, args.slots + 1, seed=m)
        results = {}
        paper = PaperPolicy(setup.ctx, form="dense")
        if m < 100:
            k = max(3, min(args.slots, int(200 / m)))
            per = time_policy(paper.decide_dense, obs[: k + 1])
            results["paper-dense"] = (per, f"{k} slots")
        else:
            subset = list(range(args.dense_followers))
            per = time_policy(lambda o: paper.decide_dense(o, followers=subset), obs[:3]) * m / len(subset)
            results["paper-dense"] = (per, f"2 slots x {len(subset)} followers, x {m // len(subset)}")
        results["paper-reduced"] = (time_policy(PaperPolicy(setup.ctx, form="reduced").decide_reduced, obs), "")
        results["semantic"] = (time_policy(make_policy(setup.ctx, "semantic").decide, obs), "average budget")
        capped = copy.deepcopy(table)
        capped["leader"]["power"] = {"scope": "per_follower", "peak_dbw": -20.0}
        cap_setup = prepare(scenario_from_table(capped, "bench"))
        results["semantic (peak cap binding)"] = (time_policy(make_policy(cap_setup.ctx, "semantic").decide, obs),
                                                  "per-follower cap -20 dBW")
        for name in ("periodic_pid", "triggered_pid", "triggered_lqr", "csi_lqr", "semantic_riccati"):
            if name == "semantic_riccati" and m > 50:
                continue  # its design is cubic in 9M (minutes at M >= 100): docs/performance.md
            t0 = time.perf_counter()
            pol = make_policy(setup.ctx, name)
            design = time.perf_counter() - t0
            results[name] = (time_policy(pol.decide, obs), f"design {design:.2f} s")
        dense = results["paper-dense"][0]
        for name, (per, note) in results.items():
            rows.append((m, name, per, dense / per, note))
            print(f"M={m:4d}  {name:28s} {per * 1e3:12.4f} ms/slot   x{dense / per:12.1f} vs dense   {note}")
        sys.stdout.flush()
    print()
    print("| M | policy | ms per slot | speed-up vs paper-dense | note |")
    print("|---|---|---|---|---|")
    for m, name, per, ratio, note in rows:
        print(f"| {m} | {name} | {per * 1e3:.4f} | {ratio:.1f} | {note} |")
    target = [r for r in rows if r[0] == 100 and r[1] in ("paper-reduced", "semantic")]
    for m, name, per, _, _ in target:
        print(f"target at M = 100: {name} {per * 1e3:.3f} ms/slot ({'met' if per < 0.5e-3 else 'MISSED'}: < 0.5 ms)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
