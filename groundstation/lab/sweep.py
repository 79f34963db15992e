"""In-process sweeps: one scenario key varied over values, for several policies and seeds.

Every point's scenario is built and validated before the first run starts.  Runs go to a pool
of worker processes (``--jobs``); rows land in ``sweep.csv`` as they finish, so an interrupted
sweep keeps what it measured (``status.json`` says partial).  Then the rows are aggregated per
(policy, value), plotted, and the paper's claims for that axis are checked (:mod:`.claims`).
"""
from __future__ import annotations

import copy
import csv
import io
import json
import math
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

from swarm_scenario.load import load_sweep, merge, scenario_from_table, set_dotted
from swarm_scenario.schema import INTEGER_KEYS, Scenario, SweepConfig
from swarm_scenario.validate import ScenarioError

from swarm_scenario.files import atomic_write

ROW_FIELDS = [
    "value", "policy", "seed", "status", "slots_completed", "average_error_cost", "average_error_cost_until_stop",
    "growth_db_per_slot", "trend_db_per_slot", "transmission_rate", "average_power_w", "peak_power_w",
    "within_average_budget", "lost_fraction", "wall_time_s",
]


#: Columns read back as text.
TEXT_FIELDS = ("policy", "status", "series", "parameter")


@dataclass(frozen=True)
class Point:
    value: float
    policy: str
    seed: int
    scenario: Scenario
    #: Extra columns of this point's row (a trade-off file's series label and parameter).
    tags: tuple[tuple[str, str], ...] = ()


def _typed(parameter: str, value: float):
    return int(value) if parameter in INTEGER_KEYS else float(value)


def build_points(path: str | os.PathLike, overrides=(), seeds: int | None = None) -> tuple[SweepConfig, list[Point]]:
    """All points of a sweep file, validated; problems name the file, the key and the value."""
    sweep_file, base = load_sweep(path, overrides)
    sw = sweep_file.sweep
    n_seeds = seeds if seeds is not None else sw.seeds
    root_seed = sweep_file.run.seed
    points, problems = [], []
    for value in sw.values:
        for policy in sw.policies:
            for k in range(n_seeds):
                table = merge(copy.deepcopy(base), {})  # set_dotted below must not reach into base
                set_dotted(table, sw.parameter, _typed(sw.parameter, value))
                set_dotted(table, "leader.policy", policy)
                set_dotted(table, "run.seed", root_seed + k)
                try:
                    scenario = scenario_from_table(table, f"{path} ({sw.parameter} = {value:g}, policy {policy})")
                except ScenarioError as exc:
                    problems.extend(exc.problems)
                    continue
                if scenario.replay.trace is not None:
                    problems.append((str(path), "replay.trace", "sweeps draw fresh randomness; remove [replay]"))
                points.append(Point(value, policy, root_seed + k, scenario))
    if problems:
        unique = list(dict.fromkeys(problems))
        raise ScenarioError(unique)
    return sw, points


def run_point(point: Point) -> dict:
    """Run one point in this process and reduce its summary to a CSV row."""
    from .engine import run

    return row_of(point, run(point.scenario).summary)


def run_batched(points: list[Point]) -> list[dict]:
    """Run points of one batch (:func:`.batch.groups`) together in this process: their rows, in order."""
    from .batch import run_batch

    return [row_of(p, r.summary) for p, r in zip(points, run_batch([p.scenario for p in points]))]


def row_of(point: Point, s: dict) -> dict:
    """A point's CSV row from its run's summary."""
    if s["status"] == "interrupted":  # Ctrl-C / SIGTERM in the middle of this run: not a finished row
        raise KeyboardInterrupt
    return {
        **dict(point.tags),
        "value": point.value,
        "policy": point.policy,
        "seed": point.seed,
        "status": s["status"],
        "slots_completed": s["slots_completed"],
        "average_error_cost": s["average_error_cost"],
        "average_error_cost_until_stop": s["average_error_cost_until_stop"],
        "growth_db_per_slot": s["divergence"]["growth_db_per_slot"],
        "trend_db_per_slot": s["trend_db_per_slot"],
        "transmission_rate": s["transmission_rate_mean"],
        "average_power_w": s["power"]["average_w"],
        "peak_power_w": s["power"]["peak_w"],
        "within_average_budget": s["power"]["within_average_budget"],
        "lost_fraction": s["lost_fraction_of_transmissions"],
        "wall_time_s": s["wall_time_s"],
    }


def rows_csv(rows: list[dict], fields: list[str] = ROW_FIELDS) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields)
    w.writeheader()
    order = sorted(rows, key=lambda r: tuple(str(r[k]) if k in TEXT_FIELDS else r[k]
                                             for k in fields if k in ("series", "value", "policy", "seed")))
    for r in order:
        w.writerow({k: ("" if r.get(k) is None else r[k]) for k in fields})
    return buf.getvalue()


def read_rows(path: str | os.PathLike) -> list[dict]:
    """Read a ``sweep.csv`` back (numbers parsed, empty cells as None); ScenarioError for what is not one."""
    from swarm_scenario.files import NotReadable, check_regular

    try:
        check_regular(path, "a sweep.csv")
    except NotReadable as exc:
        raise ScenarioError([(str(path), "", str(exc))]) from None
    out = []
    with open(path, newline="", errors="replace") as fh:
        for i, r in enumerate(csv.DictReader(fh)):
            try:
                out.append(_parse_row(r))
            except (TypeError, ValueError) as exc:
                raise ScenarioError([(str(path), f"line {i + 2}", f"malformed row ({exc})")]) from None
    return out


def _parse_row(r: dict) -> dict:
    row = {}
    for k, v in r.items():
        if k in TEXT_FIELDS:
            row[k] = v
        elif v == "" or v is None:
            row[k] = None
        elif v in ("True", "False"):
            row[k] = v == "True"
        else:
            row[k] = float(v)
    return row


def execute(points: list[Point], folder: Path, jobs: int, progress: bool = True,
            fields: list[str] = ROW_FIELDS) -> tuple[list[dict], bool]:
    """Run the points; returns (rows, complete).  Ctrl-C stops early and keeps finished rows."""
    from tqdm import tqdm

    folder.mkdir(parents=True, exist_ok=True)
    rows: list[dict] = []
    complete = True
    bar = tqdm(total=len(points), desc="sweep", unit="run", disable=not progress, dynamic_ncols=True)

    def land(row: dict) -> None:
        rows.append(row)
        atomic_write(folder / "sweep.csv", rows_csv(rows, fields))
        bar.update(1)
        bar.set_postfix_str(f"{row.get('series', row['policy'])} @ {row['value']:g}")

    from .batch import groups

    batches = [[points[i] for i in g] for g in groups([p.scenario for p in points])]
    try:
        if jobs <= 1:
            for b in batches:
                for row in run_batched(b):
                    land(row)
        else:
            with ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn")) as pool:
                futures = [pool.submit(run_batched, b) for b in batches]
                try:
                    for fut in as_completed(futures):
                        for row in fut.result():
                            land(row)
                except KeyboardInterrupt:
                    for f in futures:
                        f.cancel()
                    raise
    except KeyboardInterrupt:
        complete = False
    finally:
        bar.close()
    atomic_write(folder / "sweep.csv", rows_csv(rows, fields))
    atomic_write(folder / "status.json", json.dumps({
        "complete": complete, "runs_done": len(rows), "runs_planned": len(points)}, indent=2) + "\n")
    return rows, complete


def aggregate(rows: list[dict]) -> dict[str, dict[float, dict]]:
    """Per policy and value: seeds, how many diverged, mean error cost (if none did), mean growth, rate, power."""
    out: dict[str, dict[float, dict]] = {}
    for r in rows:
        out.setdefault(r["policy"], {}).setdefault(r["value"], []).append(r)
    agg: dict[str, dict[float, dict]] = {}
    for policy, by_value in out.items():
        agg[policy] = {}
        for value, rs in sorted(by_value.items()):
            stable = [r for r in rs if r["status"] != "diverged" and r["average_error_cost"] is not None]
            div = [r for r in rs if r["status"] == "diverged"]
            growth = [r["growth_db_per_slot"] for r in div if r["growth_db_per_slot"] is not None]
            agg[policy][value] = {
                "seeds": len(rs),
                "diverged": len(div),
                "mean_error_cost": _mean([r["average_error_cost"] for r in stable]) if not div else None,
                "mean_growth_db_per_slot": _mean(growth) if growth else None,
                "mean_transmission_rate": _mean([r["transmission_rate"] for r in rs]),
                "mean_power_w": _mean([r["average_power_w"] for r in rs]),
            }
    return agg


def _mean(xs):
    xs = [x for x in xs if x is not None and math.isfinite(x)]
    return sum(xs) / len(xs) if xs else None
