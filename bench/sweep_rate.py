"""Slot-runs per second per core of the in-process engine, per run and batched, side by side in one run.

    python bench/sweep_rate.py [--ms 4,12,50,200] [--runs 8] [--slots 1000] [--policies semantic,paper,idle]
                               [--rounds 3]

For each M and policy: ``--runs`` seeds of one scenario (configs/paper/fig4_unstable.toml at that M: the
open-loop-unstable feasible family, N_t = 12, pilot CSI, a total average budget of 8 dBW) run one after
another with :func:`groundstation.lab.engine.run` (per run), and together with
:func:`groundstation.lab.batch.run_batch` (batched), in one process (one core).  The two are interleaved over
``--rounds`` rounds and the median rate of each is printed with their ratio.  Slot-runs are counted as the
runs' completed slots (a run that diverges stops early, in both), over the time of the slot loops (each run's
``wall_time_s``; for a batch, its loop): the set-up of a run (its model, the policy's design, the summary's
norms) is the same work either way and is left out; at M = 200 it is seconds per run.  Every batched run is
checked to give what it gives alone (the error costs, bit for bit).  The machine is shared and noisy: read the
ratios.
"""
from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from groundstation.lab.batch import run_batch  # noqa: E402
from groundstation.lab.engine import run  # noqa: E402
from swarm_scenario.load import load_scenario  # noqa: E402

SCENARIO = ROOT / "configs" / "paper" / "fig4_unstable.toml"


def scenarios(m: int, policy: str, runs: int, slots: int):
    return [load_scenario(SCENARIO, [f"swarm.followers={m}", f"leader.policy={policy}", f"run.seed={1 + k}",
                                     f"run.slots={slots}"]) for k in range(runs)]


def per_run(scs):
    out = [run(sc) for sc in scs]
    return out, sum(r.wall_time_s for r in out)


def batched(scs):
    out = run_batch(scs)
    return out, sum(r.wall_time_s for r in out)  # (the runs' shares of the batch's loop)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ms", default="4,12,50,200")
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument("--slots", type=int, default=1000)
    ap.add_argument("--policies", default="semantic,paper,idle")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args(argv)
    print(f"# bench/sweep_rate.py  {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"numpy {np.__version__}; {args.runs} runs x {args.slots} slots, median of {args.rounds} rounds")
    print("| M | policy | per run, slot-runs/s | batched, slot-runs/s | batched / per run |")
    print("|---|---|---|---|---|")
    for m in [int(v) for v in args.ms.split(",")]:
        slots = args.slots if m <= 50 else max(50, args.slots // 4)
        for policy in args.policies.split(","):
            scs = scenarios(m, policy, args.runs, slots)
            rates = {"per run": [], "batched": []}
            for _ in range(args.rounds):
                a, wa = per_run(scs)
                b, wb = batched(scs)
                for x, y in zip(a, b):
                    if not np.array_equal(x.log.cost, y.log.cost, equal_nan=True):
                        raise SystemExit(f"M = {m}, {policy}: a batched run differs from the run alone")
                done = sum(x.log.completed for x in a)
                rates["per run"].append(done / wa)
                rates["batched"].append(done / wb)
            one, many = statistics.median(rates["per run"]), statistics.median(rates["batched"])
            print(f"| {m} | {policy} | {one:,.0f} | {many:,.0f} | {many / one:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
