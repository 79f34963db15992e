"""Trade-off fronts: transmission rate against average error, the target check and comparisons at equal rate.

A front is a series of a trade-off file (:mod:`.tradeoff`): one policy over its own parameter (P_on, a
trigger constant, a period), every point run on the same seeds.  Rows are the runs of ``sweep.csv``.

- :func:`fronts`: per series and value, the mean transmission rate, mean average error (None if a seed
  diverged), its spread over seeds and the mean power.
- :func:`target_check`: does a front get within ``target_error_ratio`` of its reference's error (the
  always-transmit series) with at most ``target_rate`` of the transmissions?  Judged on the measured
  points (means over seeds); the report also interpolates, along the mean front (log error linear in the
  rate), the error ratio at the target rate and the rate at which the ratio is reached.
- :func:`compare_at_equal_rate`: for every point of every other series and every seed, the compared
  series' error at the same transmission rate, interpolated along that seed's front (log error linear in
  the rate; points of equal rate merged by their mean).  The paired log differences over seeds are
  judged with Student's t (:func:`.claims.paired`).  A rate outside the compared front's range (by more
  than ``RATE_SLACK``) is reported, not extrapolated.  The power each side used is reported too.  If the
  compared series is a single point, every other point is compared with it seed by seed as run (an
  ablation: variants of one operating point).
"""
from __future__ import annotations

import math

from .claims import by_value_and_seed, paired

#: A rate this close outside a front's range is clamped to its end instead of being out of range.
RATE_SLACK = 0.01


def _stable(r: dict) -> bool:
    return r["status"] != "diverged" and r["average_error_cost"] is not None and r["average_error_cost"] > 0


def _mean(xs):
    xs = [x for x in xs if x is not None and math.isfinite(x)]
    return sum(xs) / len(xs) if xs else None


def fronts(rows: list[dict]) -> dict[str, list[dict]]:
    """Per series, its points sorted by value: value, policy, parameter, seeds, diverged, rate, error, sd, power."""
    out: dict[str, list[dict]] = {}
    for label, by_value in by_value_and_seed(rows, "series").items():
        cells = []
        for value, by_seed in sorted(by_value.items()):
            rs = list(by_seed.values())
            div = sum(not _stable(r) for r in rs)
            errs = [r["average_error_cost"] for r in rs if _stable(r)]
            mean = _mean(errs) if not div else None
            sd = (math.sqrt(sum((e - mean) ** 2 for e in errs) / (len(errs) - 1)) if mean is not None
                  and len(errs) > 1 else None)
            cells.append({"series": label, "policy": rs[0]["policy"], "parameter": rs[0].get("parameter") or "",
                          "value": value, "seeds": len(rs), "diverged": div,
                          "rate": _mean([r["transmission_rate"] for r in rs]), "error": mean, "error_sd": sd,
                          "power": _mean([r["average_power_w"] for r in rs])})
        out[label] = cells
    return out


def _interp(points: list[tuple[float, float]], x: float) -> float | None:
    """Piecewise-linear y(x) through points (x sorted, ties merged by mean); None outside the range + slack."""
    merged: dict[float, list[float]] = {}
    for px, py in points:
        merged.setdefault(px, []).append(py)
    xs = sorted(merged)
    ys = [sum(merged[v]) / len(merged[v]) for v in xs]
    if not xs or x < xs[0] - RATE_SLACK or x > xs[-1] + RATE_SLACK:
        return None
    if x <= xs[0]:
        return ys[0]
    if x >= xs[-1]:
        return ys[-1]
    for (x0, y0), (x1, y1) in zip(zip(xs, ys), zip(xs[1:], ys[1:])):
        if x0 <= x <= x1:
            return y0 + (y1 - y0) * (x - x0) / (x1 - x0)
    return None  # pragma: no cover


def target_check(cfg, rows: list[dict]) -> list[dict]:
    """The trade-off target for every series with a ``reference`` (module docstring)."""
    fr = fronts(rows)
    out = []
    for series in cfg.series:
        if series.reference is None or series.label not in fr or series.reference not in fr:
            continue
        ref_cells = [c for c in fr[series.reference] if c["error"] is not None]
        cells = [c for c in fr[series.label] if c["error"] is not None]
        if not ref_cells or not cells:
            out.append({"series": series.label, "reference": series.reference, "verdict": "undecided",
                        "detail": "diverged runs"})
            continue
        ref = max(ref_cells, key=lambda c: c["rate"])
        goal = cfg.target_error_ratio * ref["error"]
        hits = [c for c in cells if c["rate"] <= cfg.target_rate and c["error"] <= goal]
        pts = sorted((c["rate"], math.log(c["error"])) for c in cells)
        at_rate = _interp(pts, cfg.target_rate)
        ratio_at_rate = None if at_rate is None else math.exp(at_rate) / ref["error"]
        needed = _rate_reaching(pts, math.log(goal))
        best = min((c for c in cells if c["rate"] <= cfg.target_rate), key=lambda c: c["error"], default=None)
        out.append({
            "series": series.label, "reference": series.reference, "verdict": "met" if hits else "not met",
            "reference_rate": ref["rate"], "reference_error": ref["error"], "goal_error": goal,
            "error_ratio_at_target_rate": ratio_at_rate, "rate_for_target_error": needed,
            "best_within_rate": None if best is None else {"value": best["value"], "rate": best["rate"],
                                                            "error": best["error"],
                                                            "ratio": best["error"] / ref["error"]},
            "points_meeting": [{"value": c["value"], "rate": c["rate"], "error": c["error"]} for c in hits],
        })
    return out


def _rate_reaching(pts: list[tuple[float, float]], log_goal: float) -> float | None:
    """Smallest rate at which the interpolated (rate-sorted) front is at or below ``log_goal``."""
    if not pts:
        return None
    if pts[0][1] <= log_goal:
        return pts[0][0]
    for (x0, y0), (x1, y1) in zip(pts, pts[1:]):
        if y1 <= log_goal < y0:
            return x0 + (x1 - x0) * (y0 - log_goal) / (y0 - y1)
    return None


def compare_at_equal_rate(cfg, rows: list[dict]) -> list[dict]:
    """Every point of every other series against the ``compare`` series at equal rate (module docstring)."""
    if cfg.compare is None:
        return []
    by = by_value_and_seed(rows, "series")
    if cfg.compare not in by:
        return []
    ours = by[cfg.compare]
    if len(ours) == 1:
        return _compare_at_the_point(cfg.compare, next(iter(ours.values())), by)
    per_seed: dict[int, list[tuple[float, float, float]]] = {}
    for by_seed in ours.values():
        for seed, r in by_seed.items():
            if _stable(r):
                per_seed.setdefault(seed, []).append((r["transmission_rate"], math.log(r["average_error_cost"]),
                                                      r["average_power_w"]))
    out = []
    for label, by_value in by.items():
        if label == cfg.compare:
            continue
        for value, by_seed in sorted(by_value.items()):
            diffs, power_ratio, missing, theirs_div = [], [], [], 0
            for seed, r in sorted(by_seed.items()):
                front = per_seed.get(seed, [])
                le = _interp([(x, y) for x, y, _ in front], r["transmission_rate"])
                pw = _interp([(x, p) for x, _, p in front], r["transmission_rate"])
                if le is None:
                    missing.append(seed)
                    continue
                if not _stable(r):
                    theirs_div += 1
                    continue
                diffs.append(le - math.log(r["average_error_cost"]))
                if r["average_power_w"]:
                    power_ratio.append(pw / r["average_power_w"])
            if missing:
                verdict, why = "out of range", f"rate outside {cfg.compare}'s front for seeds {missing}"
            elif theirs_div == len(by_seed):
                verdict, why = "better", f"{label} diverged on every seed"
            elif diffs and not theirs_div and all(d == 0.0 for d in diffs):
                verdict, why = "equal", "the same error on every seed (identical runs)"
            else:
                sign, why = paired(diffs, "log error")
                if theirs_div:
                    why += f"; {label} diverged on {theirs_div} seeds"
                verdict = {-1: "better", 1: "worse", 0: "undecided"}[sign]
            out.append(_comparison_row(label, value, by_seed, verdict, why, diffs, power_ratio))
    return out


def _compare_at_the_point(label_ours: str, ours: dict[int, dict], by: dict) -> list[dict]:
    """A single compared point: every other point against it seed by seed, as run (no interpolation)."""
    out = []
    for label, by_value in by.items():
        if label == label_ours:
            continue
        for value, by_seed in sorted(by_value.items()):
            seeds = sorted(set(by_seed) & set(ours))
            pairs = [(ours[s], by_seed[s]) for s in seeds if _stable(ours[s]) and _stable(by_seed[s])]
            diffs = [math.log(a["average_error_cost"]) - math.log(b["average_error_cost"]) for a, b in pairs]
            if len(pairs) < len(seeds):
                verdict, why = "undecided", "diverged runs"
            elif diffs and all(d == 0.0 for d in diffs):
                verdict, why = "equal", "the same error on every seed (identical runs)"
            else:
                sign, why = paired(diffs, "log error")
                verdict = {-1: "better", 1: "worse", 0: "undecided"}[sign]
            ratios = [a["average_power_w"] / b["average_power_w"] for a, b in pairs if b["average_power_w"]]
            out.append(_comparison_row(label, value, by_seed, verdict, why, diffs, ratios))
    return out


def _comparison_row(label: str, value, by_seed: dict, verdict: str, why: str, diffs: list[float],
                    power_ratio: list[float]) -> dict:
    """One compared point: its series, the verdict, and the geometric-mean error ratio over the seeds."""
    first = next(iter(by_seed.values()))
    return {"series": label, "policy": first["policy"], "parameter": first.get("parameter") or "",
            "value": value, "verdict": verdict, "why": why,
            "rate": _mean([r["transmission_rate"] for r in by_seed.values()]),
            "error_ratio": math.exp(sum(diffs) / len(diffs)) if diffs else None,
            "power_ratio": _mean(power_ratio)}
