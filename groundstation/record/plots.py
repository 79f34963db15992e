"""PNG plots of a run (matplotlib, Agg backend; files written atomically)."""
from __future__ import annotations

import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .metrics import SlotLog  # noqa: E402


def save_figure(fig, path: Path) -> None:
    from swarm_scenario.files import atomic_write

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    atomic_write(path, buf.getvalue())


def plot_run(log: SlotLog, summary: dict, folder: Path) -> list[Path]:
    """error_cost.png, delta.png and power.png for one run."""
    n = log.completed
    title = f"{summary.get('scenario', '')} / {summary.get('policy', '')} (seed {summary.get('seed', '')})"
    out = []

    fig, ax = plt.subplots(figsize=(7, 3.5))
    cost = log.cost[: n + 1]
    ax.semilogy(np.arange(n + 1), np.where(cost > 0, cost, np.nan), lw=0.8)
    ax.set_xlabel("slot")
    ax.set_ylabel(r"error cost $\|x(t)-r(t)\|^2$")
    status = summary.get("status")
    if status == "diverged":
        g = summary["divergence"]["growth_db_per_slot"]
        ax.set_title(f"{title}: diverged at slot {summary['divergence']['at_slot']}"
                     + (f" ({g:+.2f} dB/slot)" if g is not None else ""))
    else:
        avg = summary.get("average_error_cost")
        ax.set_title(f"{title}: average {avg:.4g}" if avg is not None else title)
    ax.grid(True, which="both", alpha=0.3)
    out.append(folder / "error_cost.png")
    save_figure(fig, out[-1])

    fig, ax = plt.subplots(figsize=(7, 3.5))
    if n:
        ax.imshow(log.delta[:n].T, aspect="auto", interpolation="nearest", cmap="Greys",
                  extent=(-0.5, n - 0.5, log.followers + 0.5, 0.5), vmin=0, vmax=1)
    ax.set_xlabel("slot")
    ax.set_ylabel("follower")
    ax.set_title(f"transmissions (black = delta 1), rate {summary.get('transmission_rate_mean', 0):.3f}")
    out.append(folder / "delta.png")
    save_figure(fig, out[-1])

    fig, ax = plt.subplots(figsize=(7, 3.5))
    total = log.power[:n].sum(axis=1)
    ax.plot(np.arange(n), total, lw=0.6, label="per slot")
    if n:
        ax.plot(np.arange(n), np.cumsum(total) / np.arange(1, n + 1), lw=1.2, label="running average")
    budget = summary.get("power", {}).get("budget", {})
    if budget.get("average_w") is not None:
        ax.axhline(budget["average_w"], color="k", ls="--", lw=0.8, label=f"average budget ({budget['scope']})")
    ax.set_xlabel("slot")
    ax.set_ylabel("transmit power [W] (sum over followers)")
    ax.set_yscale("symlog", linthresh=1e-3)
    ax.legend(loc="best", fontsize=8)
    ax.grid(True, alpha=0.3)
    out.append(folder / "power.png")
    save_figure(fig, out[-1])
    return out


def _style_index(policy: str) -> int:
    from swarm_scenario.schema import POLICIES

    return POLICIES.index(policy) if policy in POLICIES else len(POLICIES)


def _style(policy: str) -> dict:
    """The same colour and marker for a policy in every figure."""
    i = _style_index(policy)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    style = {"color": colors[i % len(colors)], "marker": "osD^v<>pPX*"[i % 11]}
    if policy == "idle":
        style.update(color="0.4", marker="", ls=":")
    return style


def plot_sweep(agg: dict, parameter: str, title: str, xlabel: str, logx: bool, path: Path) -> Path:
    """Two panels: mean error cost of points where no seed diverged; growth rate where some did."""
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 6.5), sharex=True)
    any_div = False
    for policy, cells in sorted(agg.items(), key=lambda kv: _style_index(kv[0])):
        xs = sorted(cells)
        stable = [(x, cells[x]["mean_error_cost"]) for x in xs if not cells[x]["diverged"]
                  and cells[x]["mean_error_cost"] is not None]
        div = [(x, cells[x]["mean_growth_db_per_slot"]) for x in xs if cells[x]["diverged"]
               and cells[x]["mean_growth_db_per_slot"] is not None]
        style = _style(policy)
        if stable:
            ax1.plot(*zip(*stable), label=policy, **style)
        if div:
            any_div = True
            ax2.plot(*zip(*div), label=policy, **{**style, "ls": "--"})
    ax1.set_yscale("log")
    ax1.set_ylabel("average error cost\n(points where no seed diverged)")
    ax1.grid(True, which="both", alpha=0.3)
    if ax1.lines:
        ax1.legend(fontsize=8)
    else:
        ax1.text(0.5, 0.5, "every point diverged", ha="center", va="center", transform=ax1.transAxes)
    ax2.set_ylabel("growth rate [dB/slot]\n(points where a seed diverged)")
    ax2.grid(True, alpha=0.3)
    if any_div:
        ax2.legend(fontsize=8)
    else:
        ax2.text(0.5, 0.5, "no point diverged", ha="center", va="center", transform=ax2.transAxes)
    ax2.set_xlabel(xlabel or parameter)
    if logx:
        ax2.set_xscale("log")
    fig.suptitle(title or parameter)
    save_figure(fig, path)
    return path


def plot_fronts(fr: dict[str, list[dict]], cfg, path: Path) -> Path:
    """Transmission rate against mean average error, one line per series (single points as markers).

    Left: every series, logarithmic error axis.  Right: the same, linear and zoomed on the best fronts
    (from the smallest error to 1.3 times the error of the points that never transmit).  Dashed lines
    mark each target (``target_error_ratio`` times a reference's error), the dotted line the target rate.
    """
    fig, axes = plt.subplots(1, 2, figsize=(13, 5))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    errors, silent = [], []
    for i, (label, cells) in enumerate(fr.items()):
        pts = sorted((c["rate"], c["error"]) for c in cells if c["error"] is not None and c["rate"] is not None)
        if not pts:
            continue
        errors += [e for _, e in pts]
        silent += [e for r, e in pts if r == 0.0]
        style = {"color": colors[i % len(colors)], "marker": "osD^v<>pPX*"[i % 11]}
        for ax in axes:
            if len(pts) == 1:
                ax.plot(*zip(*pts), ls="", ms=9, label=label, **style)
            else:
                ax.plot(*zip(*pts), lw=1.2, ms=5, label=label, **style)
    for s in cfg.series:
        if s.reference is not None and s.reference in fr:
            ref = [c for c in fr[s.reference] if c["error"] is not None]
            if ref:
                goal = cfg.target_error_ratio * max(ref, key=lambda c: c["rate"])["error"]
                for ax in axes:
                    ax.axhline(goal, color="0.5", ls="--", lw=0.8)
                    ax.text(0.01, goal, f" {cfg.target_error_ratio:g} x {s.reference}", va="bottom", fontsize=7,
                            color="0.3")
    for ax in axes:
        ax.axvline(cfg.target_rate, color="0.5", ls=":", lw=0.8)
        ax.set_xlim(-0.02, 1.02)
        ax.set_xlabel("transmission rate (fraction of follower-slots with delta = 1)")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_yscale("log")
    axes[0].set_ylabel("average error cost (mean over seeds)")
    axes[0].legend(fontsize=7, loc="upper left")
    if errors:
        top = 1.3 * (max(silent) if silent else 3.0 * min(errors))
        axes[1].set_ylim(0.9 * min(errors), top)
    axes[1].set_title("zoom (linear)", fontsize=9)
    fig.suptitle(cfg.title or cfg.name, fontsize=10)
    save_figure(fig, path)
    return path
