"""Distributed lockstep slots per second beside the in-process engine, and real-time jitter at 50 Hz.

    python bench/lockstep_rate.py [--ms 4,12,50] [--slots 600] [--realtime-slots 10000]

Lockstep: for each M the same scenario (the feasible family, semantic policy, quadrotor-free paper
model) runs once through `swarm run` (followers, channel emulator and leader as separate processes on
loopback, Zenoh peer to peer) and once through the in-process engine; the distributed rate is the
run's own pace after start-up (slots 10 to the last, measured by the metrics collector).
Real time: M = 12 at 50 Hz (20 ms slots) for --realtime-slots slots: the followers' slot-step
lateness (the clock's jitter), the leader's decision latency and the deadline misses.
The machine is shared: compare the ratio, not absolute rates across runs.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from groundstation.lab.engine import run  # noqa: E402
from groundstation.launcher import run_distributed  # noqa: E402
from swarm_scenario.load import dump_toml, load_scenario, merge  # noqa: E402
from bench.feasible import FEASIBLE  # noqa: E402

BASE = merge(FEASIBLE, {"run": {"name": "bench", "seed": 1}, "zenoh": {"prefix": "bench"}})


def scenario_file(folder: Path, m: int, slots: int, clock: str) -> Path:
    table = merge(BASE, {"swarm": {"followers": m}, "run": {"slots": slots, "clock": clock}})
    path = folder / f"bench-{m}-{clock}.toml"
    path.write_text(dump_toml(table))
    return path


def distributed(path: Path, folder: Path) -> dict:
    sc = load_scenario(path)
    code, out = run_distributed(sc, str(path), [], folder, str(folder), progress=False, plots=False)
    summary = json.loads((out / "summary.json").read_text())
    if code != 0 or summary["status"] != "completed":
        raise SystemExit(f"distributed run failed ({summary.get('stopped_because')}); logs in {out / 'logs'}")
    return summary


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ms", default="4,12,50")
    ap.add_argument("--slots", type=int, default=600)
    ap.add_argument("--realtime-slots", type=int, default=10000, help="0 skips the real-time part")
    args = ap.parse_args()
    print(f"# lockstep_rate: {platform.machine()}, {os.cpu_count()} CPUs")
    tmp = Path(tempfile.mkdtemp(prefix="lockstep-bench-"))
    print("| M | distributed lockstep [slots/s] | in-process engine [slots/s] | ratio distributed / engine |")
    print("|---|---|---|---|")
    for m in (int(v) for v in args.ms.split(",")):
        path = scenario_file(tmp, m, args.slots, "lockstep")
        d = distributed(path, tmp / f"d{m}")
        e = run(load_scenario(path)).summary
        print(f"| {m} | {d['slots_per_second']:.0f} | {e['slots_per_second']:.0f} | "
              f"{d['slots_per_second'] / e['slots_per_second']:.4f} |", flush=True)
        if d["average_error_cost"] != e["average_error_cost"]:
            print(f"  (!) summaries differ: {d['average_error_cost']} vs {e['average_error_cost']}")
    if args.realtime_slots:
        path = scenario_file(tmp, 12, args.realtime_slots, "realtime")
        t = distributed(path, tmp / "rt")["timing"]
        print()
        print(f"real time, M = 12, 50 Hz, {args.realtime_slots} slots:")
        print("| quantity | p50 [ms] | p99 [ms] | max [ms] |")
        print("|---|---|---|---|")
        for name, label in (("slot_step", "followers' slot step lateness (clock jitter)"),
                            ("leader_decision", "leader's decision latency after the slot start")):
            print(f"| {label} | {t[name + '_lateness_ms_p50']:.3f} | {t[name + '_lateness_ms_p99']:.3f} | "
                  f"{t[name + '_lateness_ms_max']:.3f} |")
        print(f"deadline misses (decision after its slot ended): {t['deadline_misses']} of {args.realtime_slots}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
