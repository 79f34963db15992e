"""A results folder as the live view's data: what ``swarm view RESULTS_DIR`` draws, with a time slider.

It reads the folder with the readers ``swarm report`` uses (:func:`~groundstation.record.report.inspect`,
:func:`~groundstation.record.report.read_log`): the per-slot tables, the summary (or the one rebuilt from the rows
of a run that died or is still going) and ``positions.csv`` for the formation.  A folder written before
positions.csv existed has no formation to draw (the page says so); per-follower losses are read back from the
per-slot totals of ``slots.csv`` as ``swarm report`` does, and the CSI error is not in a results folder (the
live view gets it from the emulator).  Each page load reads the folder again, so a run still going shows its
rows as far as they are on disk.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from swarm_scenario.validate import ScenarioError

from .frames import ViewData


def load_folder(folder: str | Path) -> ViewData:
    """The folder's slots as a :class:`ViewData` (capacity: the whole run); ScenarioError naming the file and
    the reason when it is not a readable results folder."""
    from swarm_scenario.load import load_scenario
    from swarm_sim.paper_model import paper_setup

    from ..policies.base import Budget
    from ..record.report import inspect, read_log

    folder = Path(folder)
    if not folder.is_dir():
        raise ScenarioError([(str(folder), "", "not a folder (swarm view takes a results folder or a scenario "
                                               "file)")])
    if not (folder / "scenario.toml").exists():
        raise ScenarioError([(str(folder / "scenario.toml"), "", "missing: not a run's results folder")])
    sc = load_scenario(str(folder / "scenario.toml"))
    state = inspect(folder)
    log = read_log(folder, sc.run.slots, sc.run.divergence_factor, positions=True)
    ps = paper_setup(sc, str(folder / "scenario.toml"), streams=())
    n, m = log.completed, log.followers
    data = ViewData(sc.run.slots, m, ps.r0, ps.model.target_step, Budget.from_config(sc.leader.power).as_dict())
    data.cost[: n + 1] = log.cost[: n + 1]
    data.delta[:n], data.lost[:n], data.power[:n] = log.delta[:n], log.lost[:n], log.power[:n]
    data.power_total[:n] = log.power[:n].sum(axis=1)
    data.tx_total[:n] = log.delta[:n].sum(axis=1)
    data.known[:n] = True
    if log.position is not None:
        data.position[: n + 1] = log.position[: n + 1]
    if n:
        data.latest, data.first = n - 1, 0
        data.targets_to(n)
    st = data.status
    summary = state.summary or {}
    st.name, st.policy = sc.run.name, sc.leader.policy
    st.state = summary.get("status", state.state) if state.state == "finished" else state.state
    st.lost_followers = {int(k): v for k, v in (summary.get("lost_followers") or {}).items()}
    st.missed = int(np.sum(log.missed[:n]))
    data.has_positions = log.position is not None
    return data
