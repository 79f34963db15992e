"""Compare a policy with rivals at equal measured average power, on every point of a sweep (docs/results.md).

Budgets are not powers: the semantic policies' virtual queues meet an average budget, the power
limiter holds other policies at or *below* it (below where a trigger seldom fires: at M = 2 and 4 on the feasible
families), and a policy whose budget does not bind spends what it wants.  So, for every point of a sweep file and every seed:

1. run the reference and every rival at the point's scenario (stage 1);
2. for each rival whose measured average power differs from the reference's by more than the tolerance,
   rerun the one that spent more with its average budget set to the other's measured power (the
   reference's reruns are shared between rivals within half the tolerance of each other); while the
   mismatch is above the tolerance, rerun with the closest rerun's budget scaled by target / measured
   (a limiter policy whose trigger skips slots spends a fixed fraction of its budget), at most
   ``MAX_ROUNDS`` reruns per pair (policy, rival, point, seed);
3. compare the two runs at matched power, seed-paired (log error, Student's t: :func:`.claims.compare`).

A comparison folder that already holds complete stages is resumed: their runs are kept and only the
missing reruns are made.

A pair still off by more than the tolerance after the last round is reported as unmatched, with its
mismatch, and not counted either way.  The scenario must have an average budget
(``leader.power.average_dbw``); with ``scope = 'per_follower'`` the budget is the total over M.
"""
from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import os
from pathlib import Path

from swarm_scenario.files import atomic_write
from swarm_scenario.schema import POLICIES, w_to_dbw
from swarm_scenario.validate import ScenarioError

from . import claims
from .runs import execute, failed_note
from .sweep import ROW_FIELDS, Point, build_points, read_rows

FIELDS = ["budget_dbw", *ROW_FIELDS]
#: Rounds of reruns (stage 2) before a pair is declared unmatched.
MAX_ROUNDS = 3
MATCH_FIELDS = ["value", "seed", "rival", "power_w", "reference_error", "rival_error", "reference_power_w",
                "rival_power_w", "mismatch", "matched", "reference_budget_dbw", "rival_budget_dbw"]


def check_names(reference: str, rivals: list[str]) -> None:
    """Reject unknown, duplicate or self-compared policy names (``--reference``/``--rivals``)."""
    problems = []
    for flag, names in (("--reference", [reference]), ("--rivals", rivals)):
        for n in names:
            if n not in POLICIES:
                problems.append((flag, n, f"unknown policy; one of {', '.join(POLICIES)}"))
    if reference in rivals:
        problems.append(("--rivals", reference, "the reference cannot be its own rival"))
    if len(set(rivals)) != len(rivals):
        problems.append(("--rivals", ",".join(rivals), "contains duplicates"))
    if not rivals:
        problems.append(("--rivals", "", "name at least one rival"))
    if problems:
        raise ScenarioError(problems)


def _budget_dbw(scenario, total_w: float) -> float:
    m = scenario.swarm.followers if scenario.leader.power.scope == "per_follower" else 1
    return min(200.0, max(-100.0, w_to_dbw(total_w / m)))


def _rerun(point: Point, total_w: float) -> Point:
    sc = point.scenario
    dbw = _budget_dbw(sc, total_w)
    power = dataclasses.replace(sc.leader.power, average_dbw=dbw)
    sc = dataclasses.replace(sc, leader=dataclasses.replace(sc.leader, power=power))
    return Point(point.value, point.policy, point.seed, sc, (("budget_dbw", f"{dbw:.6f}"),))


def _mismatch(a: float, b: float) -> float:
    return abs(a - b) / max(a, b) if max(a, b) > 0 else 0.0


class Comparison:
    """The bookkeeping of one matched-power comparison: the runs, the pairs and what to run next."""

    def __init__(self, points: list[Point], reference: str, rivals: list[str], tolerance: float):
        self.reference, self.rivals, self.tolerance = reference, rivals, tolerance
        self.points = {(p.value, p.policy, p.seed): p for p in points}
        self.runs: dict[tuple, list[dict]] = {}  # (value, policy, seed) -> rows, nominal first
        #: (value, seed, rival) -> (reference row, rival row) at matched power (or the closest tried)
        self.pairs: dict[tuple, tuple[dict, dict]] = {}
        #: (value, seed, rival) -> reruns requested for that pair
        self.requests: dict[tuple, int] = {}

    def add(self, rows: list[dict]) -> None:
        """Record runs; nominal runs (no ``budget_dbw``) go first in each list."""
        for r in rows:
            runs = self.runs.setdefault((r["value"], r["policy"], int(r["seed"])), [])
            if r.get("budget_dbw") in (None, ""):
                runs.insert(0, r)
            else:
                runs.append(r)

    def _closest(self, key, power: float) -> dict:
        return min(self.runs[key], key=lambda r: _mismatch(r["average_power_w"], power))

    def plan(self) -> list[Point]:
        """Pair every rival with the reference; return the reruns the unmatched pairs need."""
        wanted: dict[tuple, list[float]] = {}
        for (value, policy, seed), rows in self.runs.items():
            ref_key = (value, self.reference, seed)
            if policy not in self.rivals or ref_key not in self.runs:
                continue
            ref_nom, riv_nom = self.runs[ref_key][0], rows[0]
            if _mismatch(ref_nom["average_power_w"], riv_nom["average_power_w"]) <= self.tolerance:
                self.pairs[(value, seed, policy)] = (ref_nom, riv_nom)
                continue
            # the one that spent more follows the other's measured power
            mover_key, fixed = ((ref_key, riv_nom) if ref_nom["average_power_w"] > riv_nom["average_power_w"]
                                else ((value, policy, seed), ref_nom))
            target = fixed["average_power_w"]
            best = self._closest(mover_key, target)
            self.pairs[(value, seed, policy)] = (best, fixed) if mover_key == ref_key else (fixed, best)
            if target <= 0 or _mismatch(best["average_power_w"], target) <= self.tolerance:
                continue
            pair = (value, seed, policy)
            if self.requests.get(pair, 0) >= MAX_ROUNDS:
                continue  # stays unmatched
            # first the target itself; then the closest rerun's budget scaled by what it spent against it (a
            # limiter policy whose trigger skips slots spends a fixed fraction of a binding budget)
            sc = self.points[mover_key].scenario
            budget = _next_budget([(_row_budget_w(r, sc), r["average_power_w"]) for r in self.runs[mover_key][1:]],
                                  target)
            tried = [_row_budget_w(r, sc) for r in self.runs[mover_key]]
            if any(_mismatch(budget, b) < 1e-3 for b in tried):
                continue  # the correction would repeat a try: stays unmatched
            self.requests[pair] = self.requests.get(pair, 0) + 1
            wanted.setdefault(mover_key, []).append(budget)
        out = []
        for key, totals in wanted.items():
            for total in _distinct(totals, self.tolerance / 2):
                out.append(_rerun(self.points[key], total))
        return out

    def matched_rows(self) -> list[dict]:
        out = []
        for (value, seed, rival), (ref, riv) in sorted(self.pairs.items()):
            mm = _mismatch(ref["average_power_w"], riv["average_power_w"])
            out.append({"value": value, "seed": seed, "rival": rival,
                        "power_w": 0.5 * (ref["average_power_w"] + riv["average_power_w"]),
                        "reference_error": ref["average_error_cost"], "rival_error": riv["average_error_cost"],
                        "reference_power_w": ref["average_power_w"], "rival_power_w": riv["average_power_w"],
                        "mismatch": mm, "matched": mm <= self.tolerance,
                        "reference_budget_dbw": ref.get("budget_dbw") or "", "rival_budget_dbw": riv.get("budget_dbw")
                        or "", "_ref": ref, "_rival": riv})
        return out


def _next_budget(tries: list[tuple[float, float]], target: float) -> float:
    """The budget to try next for a measured power ``target``, from the reruns' (budget, power) pairs.

    None yet: the target itself.  One: that budget scaled by target / power.  More: the secant in
    log-log through the two closest to the target (proportional if they spent the same).  Clamped to
    [target / 4, 4 target].
    """
    tries = [(b, p) for b, p in tries if b and p > 0]
    if not tries:
        return target
    tries.sort(key=lambda bp: abs(math.log(bp[1] / target)))
    b0, p0 = tries[0]
    budget = b0 * target / p0
    if len(tries) > 1:
        b1, p1 = tries[1]
        if abs(math.log(p1 / p0)) > 1e-9 and abs(math.log(b1 / b0)) > 1e-9:
            slope = math.log(p1 / p0) / math.log(b1 / b0)
            if slope > 0.1:  # spending grows with the budget, as it should
                budget = b0 * math.exp(math.log(target / p0) / slope)
    return min(max(budget, 0.25 * target), 4.0 * target)


def _row_budget_w(row: dict, scenario) -> float | None:
    b = row.get("budget_dbw")
    dbw = float(b) if b not in (None, "") else scenario.leader.power.average_dbw
    if dbw is None:
        return None
    m = scenario.swarm.followers if scenario.leader.power.scope == "per_follower" else 1
    return 10.0 ** (dbw / 10.0) * m


def _distinct(values: list[float], tol: float) -> list[float]:
    out: list[float] = []
    for v in sorted(values):
        if not out or _mismatch(out[-1], v) > tol:
            out.append(v)
    return out


def run_comparison(path: str | os.PathLike, reference: str, rivals: list[str], folder: Path, *, overrides=(),
                   seeds: int | None = None, tolerance: float = 0.02, jobs: int = 1, progress: bool = True,
                   cluster=None, fresh: bool = False) -> dict:
    """Stages 1 and 2 (module docstring); writes ``runs.csv``, ``matched.csv``, ``report.md``, ``claims.json``.

    Each stage runs in ``folder/stageK`` by :func:`.runs.execute` (here, ``jobs`` processes or the Dask scheduler
    ``cluster``, a :class:`.runs.Cluster`); a stage cut short resumes there.  ``fresh``: ignore what the folder holds.  The result's
    ``failed`` lists the runs that raised (the comparison stops after their stage), ``interrupted`` a Ctrl-C.
    """
    check_names(reference, rivals)
    policies = json.dumps([reference, *rivals])
    sw, points = build_points(path, [*overrides, f"sweep.policies={policies}"], seeds=seeds)
    if any(p.scenario.leader.power.average_dbw is None for p in points):
        raise ScenarioError([(str(path), "leader.power.average_dbw",
                              "a matched-power comparison needs an average budget to move")])
    folder.mkdir(parents=True, exist_ok=True)
    comp = Comparison(points, reference, rivals, tolerance)
    all_rows, stage = ([], 0) if fresh else _finished_stages(folder, points)
    failed, interrupted = [], False
    if not all_rows:
        out = execute(points, folder / "stage1", jobs, progress, fields=FIELDS, cluster=cluster, fresh=fresh)
        all_rows, stage, failed, interrupted = out.rows, 1, out.failed, out.interrupted
    comp.add(all_rows)
    # each pair may request MAX_ROUNDS reruns (a resumed comparison: MAX_ROUNDS more than its earlier stages)
    for _ in range(MAX_ROUNDS + 1):
        todo = comp.plan() if not (failed or interrupted) else []
        if not todo:
            break
        stage += 1
        out = execute(todo, folder / f"stage{stage}", jobs, progress, fields=FIELDS, cluster=cluster, fresh=fresh)
        failed, interrupted = out.failed, out.interrupted
        comp.add(out.rows)
        all_rows += out.rows
    comp.plan()
    from .sweep import rows_csv

    atomic_write(folder / "runs.csv", rows_csv(all_rows, FIELDS))
    result = write_report(sw, reference, rivals, comp, folder, not interrupted, failed_note(failed))
    return {**result, "failed": failed, "interrupted": interrupted}


def _finished_stages(folder: Path, points: list[Point]) -> tuple[list[dict], int]:
    """Rows of the complete stages already in ``folder`` (a resumed comparison) and the last stage number.

    Stage 1 must be complete (every point run) and, if its status says, of these points (else
    :class:`.resume.FolderInUse`); later stages are kept up to the first incomplete one.
    """
    from .resume import FolderInUse, fingerprint

    planned = len(points)
    rows: list[dict] = []
    k = 0
    while True:
        status = folder / f"stage{k + 1}" / "status.json"
        if not status.exists():
            break
        info = json.loads(status.read_text())
        if k == 0 and info.get("fingerprint") not in (None, fingerprint(points)):
            raise FolderInUse([(str(folder), "--out", "stage1 holds the runs of another comparison (another file, "
                                                      "--set, --slots, --seeds, reference or rivals); pass --fresh to "
                                                      "start over in it, or choose another --out")])
        if not info.get("complete") or (k == 0 and info.get("runs_done") != planned):
            break
        rows += read_rows(folder / f"stage{k + 1}" / "sweep.csv")
        k += 1
    return rows, k


def write_report(sw, reference: str, rivals: list[str], comp: Comparison, folder: Path, complete: bool,
                 head: str = "") -> dict:
    """matched.csv, report.md (``head`` first) and claims.json; ``complete``: no stage was interrupted."""
    matched = comp.matched_rows()
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=MATCH_FIELDS)
    w.writeheader()
    for r in matched:
        w.writerow({k: ("" if r[k] is None else r[k]) for k in MATCH_FIELDS})
    atomic_write(folder / "matched.csv", buf.getvalue())
    verdicts = judge(matched, reference, rivals)
    text = markdown(sw, reference, rivals, matched, verdicts)
    if not complete:
        text = "**PARTIAL: a stage was interrupted; these rows are what finished.**\n\n" + text
    text = head + text
    atomic_write(folder / "report.md", text)
    atomic_write(folder / "claims.json", json.dumps(verdicts, indent=2) + "\n")
    return {"report": text, "verdicts": verdicts}


def judge(matched: list[dict], reference: str, rivals: list[str]) -> dict:
    """Per rival and point: +1 (reference worse), -1 (better), 0 (undecided), None (unmatched seeds)."""
    cells: dict[tuple, dict] = {}
    for r in matched:
        cells.setdefault((r["rival"], r["value"]), {})[r["seed"]] = r
    out: dict = {"points": {}, "claims": []}
    for rival in rivals:
        xs = sorted(v for (rv, v) in cells if rv == rival)
        better = worse = unmatched = 0
        for x in xs:
            pair = cells[(rival, x)]
            bad = sorted(s for s, r in pair.items() if not r["matched"])
            ok = {s: r for s, r in pair.items() if r["matched"]}
            if bad:
                sign, why = None, f"unmatched power on seeds {bad} (mismatch up to " \
                                   f"{max(pair[s]['mismatch'] for s in bad):.1%})"
                unmatched += 1
            else:
                sign, why = claims.compare({s: r["_ref"] for s, r in ok.items()}, {s: r["_rival"] for s, r in ok.items()})
                better += sign == -1
                worse += sign == 1
            errs = [(r["reference_error"], r["rival_error"]) for r in ok.values()
                    if r["reference_error"] and r["rival_error"]]
            ratio = math.exp(sum(math.log(a / b) for a, b in errs) / len(errs)) if errs else None
            out["points"].setdefault(f"{x:g}", {})[rival] = {
                "sign": sign, "why": why, "error_ratio": ratio,
                "power_w": sum(r["power_w"] for r in pair.values()) / len(pair),
                "max_mismatch": max(r["mismatch"] for r in pair.values())}
        verdict = ("held" if better == len(xs) else "not held" if worse else "partly held" if better else
                   "no significant difference")
        out["claims"].append({"claim": f"{reference} has lower error than {rival} at equal measured power at every "
                                       f"point", "rival": rival, "verdict": verdict,
                              "steps": f"better at {better}, worse at {worse}, undecided at "
                                       f"{len(xs) - better - worse - unmatched}, unmatched at {unmatched} of {len(xs)}"
                                       f" points"})
    return out


def markdown(sw, reference: str, rivals: list[str], matched: list[dict], verdicts: dict) -> str:
    """Per point: the error ratio reference / rival at matched power (geometric mean over seeds) and the sign."""
    mark = {-1: "better", 1: "**worse**", 0: "undecided", None: "unmatched"}
    lines = [f"{reference} against each rival at equal measured average power: error ratio {reference} / rival "
             f"(geometric mean over seeds; below 1 means {reference} is better), the matched power, and the "
             f"seed-paired verdict.", "",
             f"| {sw.xlabel or sw.parameter} | " + " | ".join(rivals) + " |", "|---|" + "---|" * len(rivals)]
    for x, per in sorted(verdicts["points"].items(), key=lambda kv: float(kv[0])):
        cells = []
        for rival in rivals:
            c = per.get(rival)
            if c is None:
                cells.append("")
                continue
            ratio = "n/a" if c["error_ratio"] is None else f"{c['error_ratio']:.3f}"
            cells.append(f"{ratio} at {c['power_w']:.3g} W ({mark[c['sign']]})")
        lines.append(f"| {x} | " + " | ".join(cells) + " |")
    lines.append("")
    for c in verdicts["claims"]:
        lines.append(f"- **{c['verdict']}** ({c['steps']}): {c['claim']}.")
    worst = max((r["mismatch"] for r in matched if r["matched"]), default=0.0)
    lines.append(f"- largest power mismatch among matched pairs: {worst:.2%}.")
    return "\n".join(lines) + "\n"


def report_from_folder(path, reference: str, rivals: list[str], folder: Path, tolerance: float = 0.02,
                       overrides=(), seeds: int | None = None) -> dict:
    """Rebuild matched.csv, report.md and claims.json from ``runs.csv`` (no runs)."""
    check_names(reference, rivals)
    policies = json.dumps([reference, *rivals])
    sw, points = build_points(path, [*overrides, f"sweep.policies={policies}"], seeds=seeds)
    comp = Comparison(points, reference, rivals, tolerance)
    comp.add(read_rows(folder / "runs.csv"))
    comp.plan()
    return write_report(sw, reference, rivals, comp, folder, True)
