"""Check the claims of the paper's Section IV against a sweep's aggregated numbers.

Claims, by sweep axis:

- ``swarm.followers``: the average tracking error cost grows with M (Fig. 2), for all schemes;
- ``channel.n_t``: it falls with N_t (Fig. 3);
- ``leader.power.average_dbw`` / ``peak_dbw``: it falls with the power budget (Fig. 4);
- every axis: the proposed scheme has lower error than every baseline at every point.

A point's score orders outcomes: a point where no seed diverged scores by its mean error cost;
one where any seed diverged is worse than every stable point and scores by its mean growth
rate (a faster blow-up is worse).  A trend claim holds for a policy if every step along the
axis moves the score in the claimed direction, holds partly if most steps do.
"""
from __future__ import annotations

PROPOSED = ("semantic", "paper")
BASELINES = ("periodic_pid", "triggered_pid", "triggered_lqr")
TRENDS = {
    "swarm.followers": (+1, "the average error cost grows with the number of followers M"),
    "channel.n_t": (-1, "the average error cost falls with the number of transmit antennas N_t"),
    "leader.power.average_dbw": (-1, "the average error cost falls with the average transmit power"),
    "leader.power.peak_dbw": (-1, "the average error cost falls with the transmit power"),
}


def score(cell: dict) -> tuple[int, float]:
    """Lexicographic badness of one (policy, value) cell: (diverged?, cost or growth)."""
    if cell["diverged"]:
        g = cell["mean_growth_db_per_slot"]
        return (1, g if g is not None else float("inf"))
    c = cell["mean_error_cost"]
    return (0, c if c is not None else float("inf"))


def describe(cell: dict) -> str:
    if cell["diverged"]:
        g = cell["mean_growth_db_per_slot"]
        return f"diverged {cell['diverged']}/{cell['seeds']} ({g:+.3g} dB/slot)" if g is not None else "diverged"
    c = cell["mean_error_cost"]
    return f"{c:.4g}" if c is not None else "n/a"


def check(parameter: str, agg: dict[str, dict[float, dict]]) -> list[dict]:
    """The claims that apply to this sweep, each with a verdict and the numbers behind it."""
    out = []
    if parameter in TRENDS:
        direction, text = TRENDS[parameter]
        for policy, cells in agg.items():
            xs = sorted(cells)
            if len(xs) < 2:
                continue
            scores = [score(cells[x]) for x in xs]
            steps = list(zip(scores, scores[1:]))
            good = sum(1 for a, b in steps if (b > a if direction > 0 else b < a))
            verdict = "held" if good == len(steps) else ("partly held" if good * 2 > len(steps) else "not held")
            detail = ", ".join(f"{x:g}: {describe(cells[x])}" for x in xs)
            out.append({"claim": text, "policy": policy, "verdict": verdict,
                        "steps_in_claimed_direction": f"{good}/{len(steps)}", "detail": detail})
    baselines = [b for b in BASELINES if b in agg]
    for proposed in PROPOSED:
        if proposed not in agg or not baselines:
            continue
        xs = sorted(agg[proposed])
        wins, losses = 0, []
        for x in xs:
            mine = score(agg[proposed][x])
            rivals = [(b, score(agg[b][x])) for b in baselines if x in agg[b]]
            beaten = [b for b, s in rivals if not mine < s]
            if beaten:
                losses.append(f"{x:g} (not better than {', '.join(beaten)})")
            else:
                wins += 1
        verdict = "held" if not losses else ("partly held" if wins * 2 > len(xs) else "not held")
        out.append({"claim": f"{proposed} has lower error than every baseline at every point", "policy": proposed,
                    "verdict": verdict, "steps_in_claimed_direction": f"{wins}/{len(xs)}",
                    "detail": "all points" if not losses else "fails at " + "; ".join(losses)})
    return out


def markdown(parameter: str, xlabel: str, agg: dict[str, dict[float, dict]], claims: list[dict]) -> str:
    """A table of the aggregated sweep and the claim verdicts, as Markdown."""
    policies = list(agg)
    xs = sorted({x for cells in agg.values() for x in cells})
    lines = [f"| {xlabel or parameter} | " + " | ".join(policies) + " |",
             "|---|" + "---|" * len(policies)]
    for x in xs:
        cells = [describe(agg[p][x]) if x in agg[p] else "" for p in policies]
        lines.append(f"| {x:g} | " + " | ".join(cells) + " |")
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
        lines.append(f"- **{c['verdict']}** ({c['policy']}, {c['steps_in_claimed_direction']}): {c['claim']}."
                     f" {c['detail']}")
    return "\n".join(lines) + "\n"
