"""``python -m fuzz``: run the fuzz targets and print one line per target (exit status 1 on any failure)."""
from __future__ import annotations

import argparse
import json
import sys
import time

from . import HEADER, TARGETS, run


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else list(argv)
    if "--live" in args:  # a whole run's UDP ports (fuzz.live)
        from .live import main as live

        return live(args)
    p = argparse.ArgumentParser(prog="python -m fuzz", description=__doc__ + " --live: a whole unsigned run's UDP "
                                "ports (python -m fuzz --live --help).")
    p.add_argument("--inputs", type=int, default=100_000, help="inputs per target (default 100000)")
    p.add_argument("--seed", type=int, default=0, help="seed of every input stream (default 0)")
    p.add_argument("--targets", default=",".join(TARGETS), help="comma-separated targets (default: all): "
                                                                 + ", ".join(TARGETS))
    p.add_argument("--hang-s", type=float, default=2.0, help="an input taking longer is a hang (default 2 s)")
    p.add_argument("--json", metavar="PATH", help="also write the reports (with failing inputs) as JSON")
    a = p.parse_args(argv)
    names = [n.strip() for n in a.targets.split(",") if n.strip()]
    unknown = [n for n in names if n not in TARGETS]
    if unknown:
        p.error(f"unknown target(s) {unknown}; targets: {', '.join(TARGETS)}")
    print(f"fuzz: {a.inputs} inputs per target, seed {a.seed}", flush=True)
    print(HEADER, flush=True)
    t0 = time.perf_counter()
    reports = run(names, a.inputs, a.seed, a.hang_s, progress=lambda r: print(r.line(), flush=True))
    total = sum(r.inputs for r in reports)
    print(f"total: {total} inputs in {time.perf_counter() - t0:.1f} s; "
          f"{'no crash, violation or hang' if all(r.ok for r in reports) else 'FAILURES'}")
    for r in reports:
        for ex in r.examples:
            print(f"  {r.name} input {ex['input']}: {ex['what'].strip()}\n    {ex['hex'][:160]}")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump([r.__dict__ for r in reports], fh, indent=1)
    return 0 if all(r.ok for r in reports) else 1


if __name__ == "__main__":
    sys.exit(main())
