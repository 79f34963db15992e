"""What streaming the results folder costs: the in-process engine with and without it, side by side.

    python bench/results_stream.py [--followers 4] [--slots 20000] [--repeats 5] [--flush-slots 100]

The same scenario (the feasible family, semantic policy) runs ``--repeats`` times each way, alternating:

- ``end``: :func:`groundstation.lab.engine.run`, then :func:`groundstation.record.results.write_results` (every
  file written once, at the end: what runs did before durable results);
- ``stream``: the engine with a :class:`groundstation.record.results.ResultsStream` (rows appended every
  ``--flush-slots`` slots, ``status.json`` after every block), then ``finish``.

Plots are off in both (they cost the same either way).  Printed: the best and the median wall time of
each, and their ratio stream / end.  The machine is shared: compare the ratio, not absolute times.
"""
from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from groundstation.lab.engine import run  # noqa: E402
from groundstation.record.results import ResultsStream, write_results  # noqa: E402
from swarm_scenario.load import merge, scenario_from_table  # noqa: E402
from bench.feasible import FEASIBLE  # noqa: E402

BASE = merge(FEASIBLE, {"run": {"name": "bench-stream", "seed": 1}})


def at_end(sc, folder: Path) -> float:
    t = time.perf_counter()
    write_results(folder, run(sc), plots=False)
    return time.perf_counter() - t


def streamed(sc, folder: Path) -> float:
    t = time.perf_counter()
    stream = ResultsStream(folder, sc, engine="in-process")
    stream.finish(run(sc, stream=stream), plots=False)
    return time.perf_counter() - t


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--followers", type=int, default=4)
    ap.add_argument("--slots", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--flush-slots", type=int, default=100)
    ap.add_argument("--fsync", action="store_true", help="also fsync every block (run.flush_fsync)")
    args = ap.parse_args()
    table = merge(BASE, {"swarm": {"followers": args.followers},
                         "run": {"slots": args.slots, "flush_slots": args.flush_slots, "flush_fsync": args.fsync}})
    sc = scenario_from_table(table, "<bench>")
    print(f"# results_stream: {platform.machine()}, {os.cpu_count()} CPUs; M = {args.followers}, {args.slots} slots, "
          f"flush every {args.flush_slots} slots{' with fsync' if args.fsync else ''}, {args.repeats} repeats")
    times: dict[str, list[float]] = {"end": [], "stream": []}
    with tempfile.TemporaryDirectory() as tmp:
        at_end(sc, Path(tmp) / "warm")  # imports, caches
        for k in range(args.repeats):
            times["end"].append(at_end(sc, Path(tmp) / f"end{k}"))
            times["stream"].append(streamed(sc, Path(tmp) / f"stream{k}"))
            for name in ("slots.csv", "delta.csv", "power.csv"):  # the same files either way
                if (Path(tmp) / f"end{k}" / name).read_bytes() != (Path(tmp) / f"stream{k}" / name).read_bytes():
                    raise SystemExit(f"{name} differs between the two ways")
    print("| way | best s | median s | slots/s (best) |")
    print("|---|---|---|---|")
    for way, ts in times.items():
        print(f"| {way} | {min(ts):.3f} | {statistics.median(ts):.3f} | {args.slots / min(ts):,.0f} |")
    best = min(times["stream"]) / min(times["end"])
    median = statistics.median(times["stream"]) / statistics.median(times["end"])
    print(f"ratio stream / end: {best:.3f} (best), {median:.3f} (median)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
