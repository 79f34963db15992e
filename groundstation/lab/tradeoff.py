"""Trade-off sweeps: ``[tradeoff]`` files, each series a policy over its own parameter (docs/results.md).

A trade-off file is a base scenario plus ``[tradeoff]`` with ``[[tradeoff.series]]`` tables
(:class:`swarm_scenario.schema.SeriesConfig`): ``semantic`` over P_on, ``triggered_pid`` over its trigger
constant, ``periodic_pid`` over its period, a single always-transmit point, ...  Every point of every
series runs on the same seeds, so fronts are compared seed by seed.  Points are built and validated
before the first run (problems name the file, the series and the key), run by :func:`.runs.execute`
into ``sweep.csv`` (with ``series`` and ``parameter`` columns), then reduced to ``fronts.csv``, a figure,
``report.md`` and ``claims.json`` (:mod:`.fronts`).
"""
from __future__ import annotations

import copy
import csv
import io
import json
import os
from pathlib import Path

from swarm_scenario.files import atomic_write
from swarm_scenario.load import load_tradeoff, merge, parse_overrides, scenario_from_table, set_dotted
from swarm_scenario.schema import INTEGER_KEYS, TradeoffConfig
from swarm_scenario.validate import ScenarioError

from . import fronts as fronts_mod
from .sweep import ROW_FIELDS, Point

FIELDS = ["series", "parameter", *ROW_FIELDS]
FRONT_FIELDS = ["series", "policy", "parameter", "value", "seeds", "diverged", "transmission_rate",
                "average_error_cost", "error_sd", "average_power_w"]


def build_points(path: str | os.PathLike, overrides=(), seeds: int | None = None) -> tuple[TradeoffConfig, list[Point]]:
    """All points of a trade-off file, validated; problems name the file, the series, the key and the value."""
    whole, base = load_tradeoff(path, overrides)
    cfg = whole.tradeoff
    n_seeds = seeds if seeds is not None else cfg.seeds
    root_seed = whole.run.seed
    points, problems = [], []
    for i, series in enumerate(cfg.series):
        try:
            fixed = parse_overrides(series.overrides or (), f"{path}: tradeoff.series[{i}].overrides")
        except ScenarioError as exc:
            problems.extend(exc.problems)
            continue
        for value in series.values or (None,):
            for k in range(n_seeds):
                table = merge(copy.deepcopy(base), fixed)  # set_dotted below must not reach into base
                where = f"{path} (series {series.label!r}"
                if value is not None:
                    typed = int(value) if series.parameter in INTEGER_KEYS else float(value)
                    set_dotted(table, series.parameter, typed)
                    where += f", {series.parameter} = {value:g}"
                set_dotted(table, "leader.policy", series.policy)
                set_dotted(table, "run.seed", root_seed + k)
                try:
                    scenario = scenario_from_table(table, where + ")")
                except ScenarioError as exc:
                    problems.extend(exc.problems)
                    continue
                if scenario.replay.trace is not None:
                    problems.append((str(path), "replay.trace", "sweeps draw fresh randomness; remove [replay]"))
                tags = (("series", series.label), ("parameter", series.parameter or ""))
                points.append(Point(0.0 if value is None else float(value), series.policy, root_seed + k, scenario,
                                    tags))
    if problems:
        raise ScenarioError(list(dict.fromkeys(problems)))
    return cfg, points


def fronts_csv(fr: dict[str, list[dict]]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=FRONT_FIELDS)
    w.writeheader()
    for cells in fr.values():
        for c in cells:
            w.writerow({"series": c["series"], "policy": c["policy"], "parameter": c["parameter"],
                        "value": c["value"] if c["parameter"] else "", "seeds": c["seeds"], "diverged": c["diverged"],
                        "transmission_rate": c["rate"], "average_error_cost": "" if c["error"] is None else c["error"],
                        "error_sd": "" if c["error_sd"] is None else c["error_sd"], "average_power_w": c["power"]})
    return buf.getvalue()


def _num(x, fmt=".4g") -> str:
    return "n/a" if x is None else format(x, fmt)


def markdown(cfg: TradeoffConfig, fr: dict[str, list[dict]], targets: list[dict], comparisons: list[dict]) -> str:
    """Fronts, target verdicts and the equal-rate comparison as Markdown."""
    lines = ["| series | parameter | value | transmission rate | average error cost (sd over seeds) | average power [W] |",
             "|---|---|---|---|---|---|"]
    for cells in fr.values():
        for c in cells:
            err = (f"diverged {c['diverged']}/{c['seeds']}" if c["error"] is None
                   else f"{c['error']:.4g}" + (f" ({c['error_sd']:.2g})" if c["error_sd"] is not None else ""))
            value = f"{c['value']:g}" if c["parameter"] else "-"
            lines.append(f"| {c['series']} | {c['parameter'] or '-'} | {value} | {_num(c['rate'], '.3f')} | {err} | "
                         f"{_num(c['power'])} |")
    lines.append("")
    for t in targets:
        if t["verdict"] == "undecided":
            lines.append(f"- target for **{t['series']}**: undecided ({t['detail']}).")
            continue
        best = t["best_within_rate"]
        best_txt = ("no point at or below that rate" if best is None else
                    f"its best point at rate <= {cfg.target_rate:g} is {best['error']:.4g} at rate {best['rate']:.3f}"
                    f" ({best['ratio']:.2f} x)")
        need = t["rate_for_target_error"]
        lines.append(
            f"- target for **{t['series']}** (within {cfg.target_error_ratio:g} x of {t['reference']}'s error "
            f"{t['reference_error']:.4g} at rate {t['reference_rate']:.3f}, with rate <= {cfg.target_rate:g}): "
            f"**{t['verdict']}**; {best_txt}; interpolated: {_num(t['error_ratio_at_target_rate'], '.2f')} x at rate "
            f"{cfg.target_rate:g}, {cfg.target_error_ratio:g} x reached at rate "
            f"{'never on this front' if need is None else format(need, '.3f')}.")
    if comparisons:
        lines += ["", f"{cfg.compare} at the same transmission rate as each point (seed-paired, interpolated along "
                      f"its front):", "",
                  "| series | value | rate | verdict | error ratio (ours / theirs) | power ratio (ours / theirs) | why |",
                  "|---|---|---|---|---|---|---|"]
        for c in comparisons:
            value = f"{c['value']:g}" if c["parameter"] else "-"
            lines.append(f"| {c['series']} | {value} | {_num(c['rate'], '.3f')} | {c['verdict']} | "
                         f"{_num(c['error_ratio'], '.3f')} | {_num(c['power_ratio'], '.3f')} | {c['why']} |")
    return "\n".join(lines) + "\n"


def report(cfg: TradeoffConfig, rows: list[dict], folder: Path, complete: bool, head: str = "") -> str:
    """Write fronts.csv, the figure, report.md and claims.json; returns the report text (``head`` first: the
    runs that failed).  ``complete``: not interrupted."""
    from ..record.plots import plot_fronts

    fr = fronts_mod.fronts(rows)
    fr = {s.label: fr[s.label] for s in cfg.series if s.label in fr}  # the file's order
    targets = fronts_mod.target_check(cfg, rows)
    comparisons = fronts_mod.compare_at_equal_rate(cfg, rows)
    atomic_write(folder / "fronts.csv", fronts_csv(fr))
    plot_fronts(fr, cfg, folder / f"{cfg.name}.png")
    text = markdown(cfg, fr, targets, comparisons)
    if not complete:
        text = "**PARTIAL: the sweep was interrupted; these rows are what finished.**\n\n" + text
    text = head + text
    atomic_write(folder / "report.md", text)
    atomic_write(folder / "claims.json", json.dumps({"targets": targets, "equal_rate": comparisons}, indent=2) + "\n")
    return text
