"""Sweeps: one scenario key varied over values, for several policies and seeds.

Every point's scenario is built and validated before the first run starts.  The points are cut into
groups (:func:`plan_groups`), each computed by :func:`run_group` wherever :mod:`.runs` sends it (this
process, a pool of worker processes, a Dask cluster); a run that raises is an error beside its point,
not the end of the group.  Rows land in ``sweep.csv`` as they finish (:mod:`.runs`, resumable:
:mod:`.resume`).  Then the rows are aggregated per (policy, value), plotted, and the paper's claims for
that axis are checked (:mod:`.claims`).
"""
from __future__ import annotations

import copy
import csv
import io
import math
import os
import traceback
from dataclasses import dataclass
from typing import Callable

from swarm_scenario.load import load_sweep, merge, scenario_from_table, set_dotted
from swarm_scenario.schema import INTEGER_KEYS, Scenario, SweepConfig
from swarm_scenario.validate import ScenarioError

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


@dataclass(frozen=True)
class RunError:
    """A run that raised instead of giving a row: the exception's type and text, and where (the traceback)."""
    kind: str
    message: str
    where: str = ""

    @classmethod
    def of(cls, exc: BaseException) -> "RunError":
        return cls(type(exc).__name__, str(exc), "".join(traceback.format_exception(exc))[-4000:])

    def __str__(self) -> str:
        return f"{self.kind}: {self.message}" if self.message else self.kind


def plan_groups(points: list[Point]) -> list[list[Point]]:
    """The units of work, each computed in one place by :func:`run_group`: the batches of the batched engine
    (:func:`.batch.groups`: points alike but for seed and leader, at most 32 runs), the largest first (runs x M x
    N_t x slots: so that the workers do not end on one long batch while the others wait)."""
    from .batch import groups

    def size(g: list[Point]) -> int:
        sc = g[0].scenario
        return len(g) * sc.swarm.followers * sc.channel.n_t * sc.run.slots

    batches = [[points[i] for i in g] for g in groups([p.scenario for p in points])]
    return sorted(batches, key=size, reverse=True)


def run_group(group: list[Point], run: Callable[[Point], dict] | None = None) -> list[tuple[Point, dict | RunError]]:
    """Compute a group: each point's row, or the :class:`RunError` its run raised (the others still run).

    By default the group is one batch of the batched engine (:func:`run_batched`, the same rows as each point run
    alone); if the batch raises, its points are run one by one (:func:`run_point`), so that an error is its own
    run's.  ``run`` computes one point instead (for tests).  Ctrl-C (KeyboardInterrupt) is not an error: it stops
    the group.
    """
    if run is None and len(group) > 1:
        try:
            return list(zip(group, run_batched(group)))
        except Exception:  # (KeyboardInterrupt and SystemExit pass) which run? each alone says
            pass
    run = run or run_point
    out: list[tuple[Point, dict | RunError]] = []
    for p in group:
        try:
            out.append((p, run(p)))
        except Exception as exc:
            out.append((p, RunError.of(exc)))
    return out


#: The columns that name a row's point, in the order rows are sorted (those a file's rows have).
KEY_ORDER = ("series", "parameter", "value", "policy", "seed", "budget_dbw")


def cell(v) -> str:
    """A value as its ``sweep.csv`` cell (what :class:`csv.DictWriter` writes; None is empty)."""
    return "" if v is None else str(v)


def _sort_value(k: str, v):
    if k in TEXT_FIELDS:
        return (0, str(v))
    return (0, float(v)) if v not in (None, "") else (-1, 0.0)


def rows_csv(rows: list[dict], fields: list[str] = ROW_FIELDS) -> str:
    """The rows as ``sweep.csv`` text, sorted by their point (rows as parsed or as the file's text alike)."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields)
    w.writeheader()
    for r in sort_rows(rows, fields):
        w.writerow({k: ("" if r.get(k) is None else r[k]) for k in fields})
    return buf.getvalue()


def sort_rows(rows: list[dict], fields: list[str] = ROW_FIELDS) -> list[dict]:
    """The rows in ``sweep.csv``'s order: by series, parameter, value, policy, seed, budget (those in ``fields``)."""
    keys = [k for k in KEY_ORDER if k in fields]
    return sorted(rows, key=lambda r: tuple(_sort_value(k, r.get(k)) for k in keys))


def read_rows(path: str | os.PathLike) -> list[dict]:
    """Read a ``sweep.csv`` back (numbers parsed, empty cells as None); ScenarioError for what is not one."""
    out = []
    for i, r in enumerate(read_text_rows(path)):
        try:
            out.append(parse_row(r))
        except (TypeError, ValueError) as exc:
            raise ScenarioError([(str(path), f"line {i + 2}", f"malformed row ({exc})")]) from None
    return out


def read_text_rows(path: str | os.PathLike) -> list[dict]:
    """The rows of a ``sweep.csv`` as the file's text, cell by cell; ScenarioError for what is not one."""
    from swarm_scenario.files import NotReadable, check_regular

    try:
        check_regular(path, "a sweep.csv")
    except NotReadable as exc:
        raise ScenarioError([(str(path), "", str(exc))]) from None
    with open(path, newline="", errors="replace") as fh:
        return [dict(r) for r in csv.DictReader(fh)]


def parse_row(r: dict) -> dict:
    """A row of text cells with its numbers parsed (empty cells as None, True/False as booleans)."""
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
