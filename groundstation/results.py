"""The results folder of a run: per-slot CSVs, ``summary.json``, the resolved scenario, plots.

Layout (every file written atomically: a temporary file in the folder, then ``os.replace``)::

    scenario.toml   the scenario as run (all defaults filled in), replayable with `swarm run`
    slots.csv       slot, error_cost, power_w, transmissions, lost, theorem3, lateness_ms,
                    deadline_missed (one row per slot; row 0 is the initial state, before any
                    slot; the last two only in distributed real-time runs)
    delta.csv       slot, then delta of each follower (0/1), one row per slot
    power.csv       slot, then each follower's radiated power ||z_m||^2 in W
    summary.json    the run summary (written last; its ``status`` says completed, diverged or
                    interrupted)
    *.png           error cost vs slot, delta raster, transmit power
"""
from __future__ import annotations

import io
import json
import os
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from swarm_scenario.files import atomic_write
from swarm_scenario.load import dump_toml, to_table

from .metrics import SlotLog


def default_folder(root: str | os.PathLike, name: str) -> Path:
    """``root/<name>-<UTC timestamp>``, made unique if it exists."""
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    base = Path(root) / f"{name}-{stamp}"
    out, k = base, 1
    while out.exists():
        k += 1
        out = Path(f"{base}-{k}")
    return out


def _csv(header: list[str], columns: list[np.ndarray], formats: list[str]) -> str:
    buf = io.StringIO()
    buf.write(",".join(header) + "\n")
    table = np.column_stack(columns) if columns else np.empty((0, 0))
    np.savetxt(buf, table, fmt=formats, delimiter=",")
    return buf.getvalue()


def slot_tables(log: SlotLog) -> dict[str, str]:
    """The three per-slot CSV files as text."""
    n, m = log.completed, log.followers
    slot0 = np.arange(0, n + 1)
    tx = np.concatenate([[0], log.delta[:n].sum(axis=1)])
    lost = np.concatenate([[0], (log.lost[:n] & log.delta[:n]).sum(axis=1)])
    power = np.concatenate([[0.0], log.power[:n].sum(axis=1)])
    th3 = np.concatenate([[np.nan], log.theorem3[:n]])
    late = np.concatenate([[np.nan], log.lateness[:n] * 1e3])
    missed = np.concatenate([[0], log.missed[:n]])
    slots = _csv(["slot", "error_cost", "power_w", "transmissions", "lost", "theorem3", "lateness_ms",
                  "deadline_missed"],
                 [slot0, log.cost[: n + 1], power, tx, lost, th3, late, missed],
                 ["%d", "%.17g", "%.17g", "%d", "%d", "%.6g", "%.4f", "%d"])
    slot = np.arange(n)
    followers = [f"f{i + 1}" for i in range(m)]
    delta = _csv(["slot", *followers], [slot, *log.delta[:n].T], ["%d"] * (m + 1))
    pw = _csv(["slot", *followers], [slot, *log.power[:n].T], ["%d"] + ["%.9g"] * m)
    return {"slots.csv": slots, "delta.csv": delta, "power.csv": pw}


def write_results(folder: str | os.PathLike, result, *, plots: bool = True) -> Path:
    """Write a run's results folder (see module docstring); returns its path."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    atomic_write(folder / "scenario.toml", dump_toml(to_table(result.setup.scenario)))
    for name, text in slot_tables(result.log).items():
        atomic_write(folder / name, text)
    if plots:
        from .plots import plot_run

        plot_run(result.log, result.summary, folder)
    atomic_write(folder / "summary.json", json.dumps(result.summary, indent=2, sort_keys=True, allow_nan=False) + "\n")
    return folder
