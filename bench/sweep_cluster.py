"""A sweep's wall time locally (--jobs 1, 2) and on a local Dask cluster of 1, 2 and 4 workers, in one run.

    python bench/sweep_cluster.py [--sweep configs/paper/fig2_feasible.toml] [--slots 1000] [--seeds 1]
                                  [--workers 1,2,4] [--jobs 1,2]

Each case is ``swarm sweep SWEEP --slots N --seeds K --fresh --quiet`` into a folder of its own, timed from
the command's start to its exit (so it includes the driver's start, the report and the figure); a cluster
case starts ``dask scheduler`` and the workers first (one thread each, no nanny; not timed) and stops them by
PID after.  Every case's rows are checked equal to the first case's but wall time.  The machine is shared:
the load average is printed beside each case.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def rows(folder: Path) -> list[dict]:
    with open(folder / "sweep.csv", newline="") as fh:
        return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in csv.DictReader(fh)]


def start(args: list[str], log: Path) -> subprocess.Popen:
    return subprocess.Popen(args, cwd=ROOT, stdout=open(log, "wb"), stderr=subprocess.STDOUT, start_new_session=True)


def stop(procs: list[subprocess.Popen]) -> None:
    """The workers (``procs[1:]``) at once, then the scheduler (``procs[0]``), by PID: a worker told to stop while
    its scheduler closes can hang in its own close."""
    for batch in (procs[1:], procs[:1]):
        for p in batch:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in batch:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


def cluster(d: Path, n: int) -> tuple[str, list[subprocess.Popen]]:
    info = d / "scheduler.json"
    dask = [sys.executable, "-m", "dask"]
    procs = [start([*dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--dashboard-address", "127.0.0.1:0",
                    "--scheduler-file", str(info)], d / "scheduler.log")]
    while not info.exists() or "address" not in info.read_text():
        time.sleep(0.05)
    time.sleep(0.1)
    address = json.loads(info.read_text())["address"]
    for i in range(n):
        procs.append(start([*dask, "worker", address, "--nthreads", "1", "--no-nanny", "--dashboard-address",
                            "127.0.0.1:0", "--local-directory", str(d)], d / f"worker{i}.log"))
    while (d / "scheduler.log").read_text().count("Register worker") < n:
        time.sleep(0.05)
    return address, procs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sweep", default="configs/paper/fig2_feasible.toml")
    ap.add_argument("--slots", type=int, default=1000)
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--workers", default="1,2,4")
    ap.add_argument("--jobs", default="1,2")
    a = ap.parse_args()
    base = [sys.executable, "-m", "groundstation.cli", "sweep", a.sweep, "--slots", str(a.slots), "--seeds",
            str(a.seeds), "--fresh", "--quiet"]
    cases = [(f"local --jobs {j}", int(j), None) for j in a.jobs.split(",") if j] + \
            [(f"Dask, {w} worker(s)", None, int(w)) for w in a.workers.split(",") if w]
    print(f"{a.sweep}, --slots {a.slots} --seeds {a.seeds}; {os.cpu_count()} cores")
    first = None
    with tempfile.TemporaryDirectory() as tmp:
        for name, jobs, n in cases:
            d = Path(tmp) / name.replace(" ", "_").replace(",", "").replace("(", "").replace(")", "")
            d.mkdir()
            procs: list[subprocess.Popen] = []
            try:
                flags = ["--jobs", str(jobs)]
                if n is not None:
                    address, procs = cluster(d, n)
                    flags = ["--cluster", address]
                load = os.getloadavg()[0]
                t0 = time.perf_counter()
                subprocess.run([*base, "--out", str(d / "out"), *flags], cwd=ROOT, check=True,
                               stdout=subprocess.DEVNULL)
                wall = time.perf_counter() - t0
            finally:
                stop(procs)
            got = rows(d / "out")
            first = first or got
            same = "rows equal" if got == first else "ROWS DIFFER"
            print(f"{name:20s} {wall:7.1f} s  ({len(got)} runs, {same}; load average {load:.1f} at the start)",
                  flush=True)


if __name__ == "__main__":
    main()
