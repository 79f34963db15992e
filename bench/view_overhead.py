"""What watching a run costs it: the same distributed run with and without `swarm view` open in a browser.

    python bench/view_overhead.py [--rt-m 12] [--m 50] [--slots 3000] [--lockstep-slots 1500] [--rounds 2]

Real time: --rt-m followers at 50 Hz (20 ms slots), once as `swarm run` alone and once as `swarm run --view`
with headless Chromium showing the page the whole run, alternately, --rounds times each (M = 50 at 50 Hz, the
issue's case, misses nearly every deadline on a 2-core machine with no view at all: --rt-m 50 shows it).  Per run:
the deadline misses, the leader's decision latency and the followers' slot-step lateness (summary.json), and
for the watched runs the page's lag behind the run's clock as the browser shows it (read from the browser every
half second: how long ago the slot it shows ended, by the run's clock).  Lockstep: the same M as fast as it goes, slots per second with and without the
page.  The machine is shared: the two cases alternate, and the ratios are of runs measured side by side.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import browser  # noqa: E402
from bench.feasible import FEASIBLE  # noqa: E402
from swarm_scenario.load import dump_toml, merge  # noqa: E402

SWARM = [sys.executable, "-m", "groundstation.cli"]
FPS: list[float] = []  # frames per second the page drew, per watched run


def scenario_file(folder: Path, m: int, slots: int, clock: str) -> Path:
    table = merge(FEASIBLE, {"run": {"name": f"view-{clock}", "seed": 1, "slots": slots, "clock": clock,
                                     "slot_ms": 20.0}, "swarm": {"followers": m}})
    path = folder / f"view-{m}-{clock}.toml"
    path.write_text(dump_toml(table))
    return path


def one_run(path: Path, out: Path, view: bool, drv) -> tuple[dict, list[float], list[int]]:
    """(summary, the page's lag samples in ms, the slot counter samples) of one `swarm run`."""
    cmd = [*SWARM, "run", str(path), "--quiet", "--no-plots", "--out", str(out)] + (["--view"] if view else [])
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lags: list[float] = []
    slots: list[int] = []
    lines: list[str] = []
    try:
        if view:
            url = None
            for line in proc.stdout:
                lines.append(line)
                if line.startswith("view: "):
                    url = line.split()[1]
                    break
            if url is None:
                raise SystemExit("no view URL: " + "".join(lines)[-2000:])
            drv.get(url)
            rest = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
            rest.start()
            frames = []  # (time, frames the page has drawn)
            while proc.poll() is None:
                got = browser.model_field(drv, "status", "return [m.text, Date.now() / 1000, m.tags[0] || 0]") \
                    or ["", 0.0, 0]
                text, now, drawn = got
                frames.append((now, drawn))
                if "class='lag'>" in text:  # the page's lag: the frame's, and how long ago the frame was made
                    at = float(text.split("class='at' style='display:none'>")[1].split("<")[0])
                    lags.append(float(text.split("class='lag'>")[1].split("<")[0]) + 1e3 * (now - at))
                if "class='slot'>" in text:
                    slots.append(int(text.split("class='slot'>")[1].split("<")[0]))
                time.sleep(0.5)
            drv.get("about:blank")
            if len(frames) > 2:
                FPS.append((frames[-1][1] - frames[1][1]) / (frames[-1][0] - frames[1][0]))
        else:
            lines.extend(proc.stdout)
        proc.wait()
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGTERM)
            proc.wait()
    summary = json.loads((out / "summary.json").read_text())
    if summary["status"] != "completed":
        raise SystemExit(f"run {out} did not complete: {summary.get('stopped_because')}\n" + "".join(lines)[-2000:])
    return summary, lags, slots


def pct(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    v = sorted(values)
    return v[min(len(v) - 1, int(round(q * (len(v) - 1))))]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--m", type=int, default=50, help="followers of the lockstep runs")
    ap.add_argument("--rt-m", type=int, default=12, help="followers of the real-time runs")
    ap.add_argument("--slots", type=int, default=3000, help="real-time slots per run (50 Hz: 3000 is 60 s)")
    ap.add_argument("--lockstep-slots", type=int, default=1500, help="0 skips the lockstep part")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--browser-nice", type=int, default=0, help="run Chromium at this nice value (default 0)")
    args = ap.parse_args()
    why = browser.install()
    if why is not None:
        raise SystemExit(f"no headless Chromium: {why}")
    drv = browser.driver(nice=args.browser_nice)
    tmp = Path(tempfile.mkdtemp(prefix="view-bench-"))
    print(f"# view_overhead: {platform.machine()}, {os.cpu_count()} CPUs, browser nice {args.browser_nice}, "
          f"view nice {os.environ.get('SWARM_VIEW_NICE', 10)}, load average "
          f"{os.getloadavg()[0]:.1f} at the start")
    try:
        rt = scenario_file(tmp, args.rt_m, args.slots, "realtime")
        rows = {False: [], True: []}
        for k in range(args.rounds):
            for view in (False, True):
                s, lags, slots = one_run(rt, tmp / f"rt-{k}-{int(view)}", view, drv)
                t = s["timing"]
                rows[view].append((t, lags, slots))
                print(f"round {k + 1}, {'with' if view else 'without'} the view: misses {t['deadline_misses']}, "
                      f"decision p99 {t['leader_decision_lateness_ms_p99']:.2f} ms"
                      + (f", page lag p50 {pct(lags, 0.5):.0f} ms, max {max(lags) if lags else float('nan'):.0f} ms"
                         if view else ""), flush=True)
        print()
        print(f"real time, M = {args.rt_m}, 50 Hz, {args.slots} slots per run, {args.rounds} runs each (means):")
        print("| quantity | without the view | with the view open | ratio with / without |")
        print("|---|---|---|---|")
        for key, label in (("deadline_misses", "deadline misses"),
                           ("leader_decision_lateness_ms_p50", "leader decision latency p50 [ms]"),
                           ("leader_decision_lateness_ms_p99", "leader decision latency p99 [ms]"),
                           ("slot_step_lateness_ms_p99", "followers' slot-step lateness p99 [ms]")):
            a = statistics.mean(r[0][key] for r in rows[False])
            b = statistics.mean(r[0][key] for r in rows[True])
            print(f"| {label} | {a:.3f} | {b:.3f} | {b / a if a else float('nan'):.3f} |")
        print(f"\nframes the page drew per second (each watched run): {', '.join(f'{v:.2f}' for v in FPS)}")
        FPS.clear()
        lags = [v for r in rows[True] for v in r[1]]
        print(f"\npage lag behind the run's clock (status line, every 0.5 s, {len(lags)} samples): p50 "
              f"{pct(lags, 0.5):.0f} ms, p99 {pct(lags, 0.99):.0f} ms, max {max(lags) if lags else float('nan'):.0f} ms")
        if args.lockstep_slots:
            ls = scenario_file(tmp, args.m, args.lockstep_slots, "lockstep")
            rates = {False: [], True: []}
            for k in range(args.rounds):
                for view in (False, True):
                    s, _, _ = one_run(ls, tmp / f"ls-{k}-{int(view)}", view, drv)
                    rates[view].append(s["slots_per_second"])
            a, b = statistics.mean(rates[False]), statistics.mean(rates[True])
            print(f"\nframes the page drew per second (each watched run): {', '.join(f'{v:.2f}' for v in FPS)}")
            print(f"\nlockstep, M = {args.m}, {args.lockstep_slots} slots, as fast as it goes: "
                  f"{a:.1f} slots/s without the view, {b:.1f} with it open (ratio {b / a:.3f}; runs: "
                  f"{', '.join(f'{v:.1f}' for v in rates[False])} / {', '.join(f'{v:.1f}' for v in rates[True])})")
    finally:
        drv.quit()
    print(f"load average {os.getloadavg()[0]:.1f} at the end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
