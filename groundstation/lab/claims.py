"""Check the claims of the paper's Section IV against a sweep's runs, with the noise of the seeds.

Claims, by sweep axis:

- ``swarm.followers``: the average tracking error cost grows with M (Fig. 2), for all schemes;
- ``channel.n_t``: it falls with N_t (Fig. 3);
- ``leader.power.average_dbw`` / ``peak_dbw``: it falls with the power budget (Fig. 4);
- every axis: the proposed scheme has lower error than every baseline at every point.

Comparing two cells (a policy at a value, over the same seeds):

1. the cell where fewer seeds diverged is better;
2. if no seed diverged in either, compare the per-seed log average error costs, paired by seed
   (seed k of every cell draws the same random streams, so pairing removes most of the noise);
3. if the same seeds diverged in both, compare their growth rates (dB/slot), paired by seed.

A difference counts only if the mean paired difference is beyond its 95% confidence interval
(Student's t with n - 1 degrees of freedom; with one seed, any difference counts).

Trend claims use, per seed, the Spearman rank correlation between the axis value and the run's
outcome (stable runs ordered by cost, every diverged run after them, ordered by growth rate); the
trend is significant if the mean correlation over seeds is outside its 95% confidence interval
around 0.  Verdicts: **held** (significant in the claimed direction and no step between neighbouring
values significantly against it), **partly held** (significant, but some step against),
**not held** (significant in the other direction), **no significant trend**.

"Beats the baselines" claims: at each point the proposed policy must be significantly better than
every baseline; verdicts **held** (at every point), **partly held** (at some points, worse at
none), **not held** (worse than some baseline somewhere), **no significant difference**.  The count
of paired runs (same seed) in which it beat every baseline is reported too.

The ``idle`` policy (never transmit) is plotted and tabulated as a reference, not claimed about.
"""
from __future__ import annotations

import math

PROPOSED = ("semantic", "paper")
BASELINES = ("periodic_pid", "triggered_pid", "triggered_lqr")
#: Plotted and tabulated, but not the subject of any claim (the open-loop reference).
REFERENCES = ("idle",)
TRENDS = {
    "swarm.followers": (+1, "the average error cost grows with the number of followers M"),
    "channel.n_t": (-1, "the average error cost falls with the number of transmit antennas N_t"),
    "leader.power.average_dbw": (-1, "the average error cost falls with the average transmit power"),
    "leader.power.peak_dbw": (-1, "the average error cost falls with the transmit power"),
}


def by_value_and_seed(rows: list[dict], key: str = "policy") -> dict[str, dict[float, dict[int, dict]]]:
    """Rows grouped ``{row[key]: {value: {seed: row}}}`` (key: the scheme of a sweep, the series of a trade-off)."""
    out: dict[str, dict[float, dict[int, dict]]] = {}
    for r in rows:
        out.setdefault(r[key], {}).setdefault(r["value"], {})[int(r["seed"])] = r
    return out


def _diverged(r: dict) -> bool:
    return r["status"] == "diverged"


def compare(a: dict[int, dict], b: dict[int, dict]) -> tuple[int, str]:
    """+1 if cell ``a`` is significantly worse than ``b``, -1 if better, 0 if neither; and why."""
    seeds = sorted(set(a) & set(b))
    if not seeds:
        return 0, "no common seeds"
    da = {s for s in seeds if _diverged(a[s])}
    db = {s for s in seeds if _diverged(b[s])}
    if len(da) != len(db):
        return (1 if len(da) > len(db) else -1), f"{len(da)} vs {len(db)} of {len(seeds)} seeds diverged"
    if not da:
        diffs = []
        for s in seeds:
            ca, cb = a[s]["average_error_cost"], b[s]["average_error_cost"]
            if ca is None or cb is None or ca <= 0 or cb <= 0:
                return 0, "incomplete runs"
            diffs.append(math.log(ca) - math.log(cb))
        what, unit = "log cost", ""
    else:
        both = sorted(da & db)
        diffs = [a[s]["growth_db_per_slot"] - b[s]["growth_db_per_slot"] for s in both
                 if a[s]["growth_db_per_slot"] is not None and b[s]["growth_db_per_slot"] is not None]
        if not diffs:
            return 0, "diverged on different seeds"
        what, unit = "growth", " dB/slot"
    return paired(diffs, what, unit)


def paired(diffs: list[float], what: str = "difference", unit: str = "") -> tuple[int, str]:
    """Sign of the mean of seed-paired differences if beyond its 95% confidence interval (Student's t), and why.

    +1: significantly positive, -1: significantly negative, 0: within noise (any nonzero difference counts
    with one seed).
    """
    n = len(diffs)
    if n == 0:
        return 0, "no paired runs"
    mean = sum(diffs) / n
    if n == 1:
        sign = (mean > 0) - (mean < 0)
        return sign, f"{what} difference {mean:+.3g}{unit} (one seed)"
    se = math.sqrt(sum((d - mean) ** 2 for d in diffs) / (n - 1) / n)
    if abs(mean) > _t975(n - 1) * se:
        sign = 1 if mean > 0 else -1
        return sign, f"{what} difference {mean:+.3g} +- {se:.2g}{unit}"
    return 0, f"{what} difference {mean:+.3g} +- {se:.2g}{unit} (within noise)"


def _t975(dof: int) -> float:
    """Two-sided 95% quantile of Student's t with ``dof`` degrees of freedom."""
    from scipy.stats import t

    return float(t.ppf(0.975, dof))


def _verdict(with_: int, against: int, total: int) -> str:
    if with_ == total:
        return "held"
    if against:
        return "not held"
    if with_:
        return "partly held"
    return "no significant difference"


def describe(cell: dict) -> str:
    """One aggregated cell (see :func:`groundstation.lab.sweep.aggregate`) as text."""
    if cell["diverged"]:
        g = cell["mean_growth_db_per_slot"]
        return f"diverged {cell['diverged']}/{cell['seeds']} ({g:+.3g} dB/slot)" if g is not None else "diverged"
    c = cell["mean_error_cost"]
    return f"{c:.4g}" if c is not None else "n/a"


def _outcome(r: dict) -> tuple[int, float]:
    """Lexicographic badness of one run: a stable run by its log cost, a diverged one after all stable ones."""
    if _diverged(r):
        g = r["growth_db_per_slot"]
        return (1, g if g is not None else math.inf)
    c = r["average_error_cost"]
    return (0, math.log(c) if c is not None and c > 0 else -math.inf)


def trend(by_value: dict[float, dict[int, dict]]) -> tuple[float, float | None, list[float]]:
    """Per-seed Spearman correlation between the axis value and the run's badness.

    Returns (mean rho, half-width of its 95% confidence interval or None with one seed, per-seed rho).
    """
    from scipy.stats import rankdata, spearmanr

    xs = sorted(by_value)
    seeds = sorted(set.intersection(*(set(by_value[x]) for x in xs)))
    rhos = []
    for s in seeds:
        outcomes = [_outcome(by_value[x][s]) for x in xs]
        order = sorted(set(outcomes))
        ranks = rankdata([order.index(o) for o in outcomes])
        if len(set(ranks)) == 1:
            rhos.append(0.0)
            continue
        rhos.append(float(spearmanr(xs, ranks).statistic))
    n = len(rhos)
    mean = sum(rhos) / n if n else 0.0
    if n < 2:
        return mean, None, rhos
    se = math.sqrt(sum((r - mean) ** 2 for r in rhos) / (n - 1) / n)
    return mean, _t975(n - 1) * se, rhos


def check(parameter: str, rows: list[dict]) -> list[dict]:
    """The claims that apply to this sweep, each with a verdict and the comparisons behind it."""
    cells = by_value_and_seed(rows)
    out = []
    if parameter in TRENDS:
        direction, text = TRENDS[parameter]
        for policy, by_value in cells.items():
            if policy in REFERENCES:
                continue
            xs = sorted(by_value)
            if len(xs) < 2:
                continue
            rho, half, rhos = trend(by_value)
            signed = direction * rho
            significant = (half is None and rho != 0) or (half is not None and abs(rho) > half)
            against, notes = 0, []
            for x0, x1 in zip(xs, xs[1:]):
                sign, why = compare(by_value[x1], by_value[x0])  # +1: the later value is worse
                if sign == -direction:
                    against += 1
                notes.append(f"{x0:g}->{x1:g}: {'+' if sign > 0 else '-' if sign < 0 else '='} ({why})")
            if significant and signed > 0:
                verdict = "held" if against == 0 else "partly held"
            elif significant and signed < 0:
                verdict = "not held"
            else:
                verdict = "no significant trend"
            ci = f" +- {half:.2f}" if half is not None else ""
            out.append({"claim": text, "policy": policy, "verdict": verdict,
                        "steps": f"Spearman rho {rho:+.2f}{ci} over {len(rhos)} seeds, "
                                 f"{against} of {len(xs) - 1} steps significantly against",
                        "detail": "per-seed rho " + ", ".join(f"{r:+.2f}" for r in rhos) + "; " + "; ".join(notes)})
    baselines = [b for b in BASELINES if b in cells]
    for proposed in PROPOSED:
        if proposed not in cells or not baselines:
            continue
        xs = sorted(cells[proposed])
        wins, losses, notes = 0, 0, []
        pairs = better = 0
        for x in xs:
            rivals = [b for b in baselines if x in cells[b]]
            for seed, r in cells[proposed][x].items():
                if all(seed in cells[b][x] for b in rivals):
                    pairs += 1
                    better += all(_outcome(r) < _outcome(cells[b][x][seed]) for b in rivals)
            signs = {b: compare(cells[proposed][x], cells[b][x]) for b in rivals}
            if all(s == -1 for s, _ in signs.values()):
                wins += 1
            elif any(s == 1 for s, _ in signs.values()):
                losses += 1
                worse = [b for b, (s, _) in signs.items() if s == 1]
                notes.append(f"{x:g}: worse than {', '.join(worse)} ("
                             + "; ".join(signs[b][1] for b in worse) + ")")
            else:
                tied = [b for b, (s, _) in signs.items() if s == 0]
                notes.append(f"{x:g}: not distinguishable from {', '.join(tied)}")
        out.append({"claim": f"{proposed} has lower error than every baseline at every point", "policy": proposed,
                    "verdict": _verdict(wins, losses, len(xs)),
                    "steps": f"significantly better at {wins}, worse at {losses}, undecided at "
                             f"{len(xs) - wins - losses} of {len(xs)} points; better than every baseline in "
                             f"{better} of {pairs} paired runs",
                    "detail": "; ".join(notes) if notes else "significantly better at every point"})
    return out


def markdown(parameter: str, xlabel: str, agg: dict[str, dict[float, dict]], claims: list[dict]) -> str:
    """A table of the aggregated sweep and the claim verdicts, as Markdown."""
    policies = list(agg)
    xs = sorted({x for cells in agg.values() for x in cells})
    lines = [f"| {xlabel or parameter} | " + " | ".join(policies) + " |",
             "|---|" + "---|" * len(policies)]
    for x in xs:
        row = [describe(agg[p][x]) if x in agg[p] else "" for p in policies]
        lines.append(f"| {x:g} | " + " | ".join(row) + " |")
    lines.append("")
    lines.append("| policy | transmission rate (mean over points) | average power [W] (mean over points) |")
    lines.append("|---|---|---|")
    for p in policies:
        rates = [c["mean_transmission_rate"] for c in agg[p].values() if c["mean_transmission_rate"] is not None]
        pw = [c["mean_power_w"] for c in agg[p].values() if c["mean_power_w"] is not None]
        lines.append(f"| {p} | {sum(rates) / len(rates):.3f} | {sum(pw) / len(pw):.4g} |" if rates and pw
                     else f"| {p} | n/a | n/a |")
    lines.append("")
    for c in claims:
        lines.append(f"- **{c['verdict']}** ({c['policy']}; {c['steps']}): {c['claim']}.")
        lines.append(f"  <details><summary>comparisons</summary>{c['detail']}</details>")
    return "\n".join(lines) + "\n"
