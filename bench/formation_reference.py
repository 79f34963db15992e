"""What `swarm sim` predicts the PX4 formations cost: per-seed average error costs in process, for the real-PX4 tests.

    python bench/formation_reference.py --seeds 20 --slots 1200 --jobs 2     # ~5 min on 2 cores

configs/px4/formation.toml (direct) and configs/px4/formation_mimo.toml (through the channel emulator) flown in
process (``groundstation.lab.engine``: the SIH airframe, PX4's estimator error scaled to PX4's closed loop, heights from
the rangefinder, the emulator's radio) for ``run.seed`` = 0 .. seeds - 1 at ``run.slots = --slots``.  Written to
docs/data/px4_formation_reference.json; tests/test_px4_real.py sets each PX4 flight against the mean there (issue
11: within 1.5x), and tests/test_formation_reference.py recomputes two seeds of each so that the file cannot
drift from the code (a change to the plant, the estimator or the policies fails it until this is run again).
"""
from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT)]
SCENARIOS = {"direct": "configs/px4/formation.toml", "emulator": "configs/px4/formation_mimo.toml"}
OUT = ROOT / "docs" / "data" / "px4_formation_reference.json"


def cost(path: str, slots: int, seed: int) -> float:
    """The in-process average error cost of one seed of a scenario at ``slots`` slots."""
    from groundstation.lab import engine
    from swarm_scenario.load import load_scenario

    sc = load_scenario(ROOT / path)
    sc = dataclasses.replace(sc, run=dataclasses.replace(sc.run, seed=seed, slots=slots))
    return float(engine.run(sc).summary["average_error_cost"])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--slots", type=int, default=1200)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    out = {"what": __doc__.split("\n\n")[0], "command": "python bench/formation_reference.py "
           + " ".join(argv if argv is not None else sys.argv[1:]), "date": datetime.date.today().isoformat(),
           "commit": subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                                    text=True).stdout.strip(), "slots": args.slots, "scenarios": {}}
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        futures = {(k, s): pool.submit(cost, path, args.slots, s) for k, path in SCENARIOS.items()
                   for s in range(args.seeds)}
        for k, path in SCENARIOS.items():
            costs = [futures[(k, s)].result() for s in range(args.seeds)]
            out["scenarios"][k] = {"scenario": path, "costs": costs, "mean": float(np.mean(costs)),
                                   "std_log": float(np.std(np.log(costs))), "min": min(costs), "max": max(costs)}
            print(f"{k}: mean {np.mean(costs):.3f}, {min(costs):.3f}-{max(costs):.3f}, std of the log "
                  f"{np.std(np.log(costs)):.3f} over {args.seeds} seeds of {args.slots} slots")
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
