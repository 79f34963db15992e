"""A scenario run distributed from Python: followers, channel emulator and leader as separate processes on loopback,
as ``swarm run`` without ``--in-process`` starts them, the results folder read back as a :class:`~swarm.Result`
(docs/api.md, "Distributed runs")."""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

from swarm_scenario.files import atomic_write
from swarm_scenario.load import dump_toml, to_table

from .api import Result, scenario


class RunFailed(RuntimeError):
    """A distributed run that did not finish (a process failed or the run was interrupted): its folder has the logs."""


def run_distributed(source, *overrides: str, policy: str | None = None, seed: int | None = None,
                    slots: int | None = None, out: str | os.PathLike | None = None, **sections) -> Result:
    """Run a scenario as processes (lockstep or real time, as ``run.clock`` says) and return its :class:`Result`.

    ``source``, ``overrides`` and keyword sections as :func:`swarm.scenario` takes them; ``policy`` is a name (a
    policy of your own goes in the scenario, ``leader.policy = "user"``: the processes build it from there).  The
    results folder (``out``, or a new temporary folder that is kept) is what ``swarm run --out`` writes, and
    ``Result.folder`` names it.  ``x``, ``r``, ``u``, ``uhat``, ``csi_error`` and ``lost`` are None (the folder
    keeps per-slot costs, delta and power).  Raises :class:`RunFailed` if the run did not complete or diverge.
    """
    from groundstation.launcher import run_distributed as launch

    if policy is not None and not isinstance(policy, str):
        raise TypeError("a distributed run builds its policy in the leader process from the scenario: name a policy "
                        "of your own there (leader.policy = 'user', leader.user.object = 'module:Class')")
    sc = scenario(source, *overrides, policy=policy, seed=seed, slots=slots, **sections)
    folder = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix=f"swarm-{sc.run.name}-"))
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "requested.toml"  # (every file it names is absolute already: swarm.scenario resolved them)
    atomic_write(path, dump_toml(to_table(sc)))
    code, folder = launch(sc, str(path), [], folder, str(folder.parent), progress=False, plots=False)
    summary = json.loads((folder / "summary.json").read_text())
    if summary["status"] not in ("completed", "diverged"):
        raise RunFailed(f"the distributed run ended {summary['status']} (exit status {code}): see {folder}")
    return read_folder(folder, sc, summary)


def read_folder(folder: Path, sc, summary: dict) -> Result:
    """A :class:`Result` of a results folder's tables (read and checked as ``swarm report`` reads them)."""
    from groundstation.record.report import read_log

    log = read_log(folder, summary["slots_requested"], sc.run.divergence_factor)
    n = log.completed
    return Result(scenario=sc, summary=summary, error_cost=log.cost[:n + 1].copy(),
                  delta=log.delta[:n].astype(bool), power=log.power[:n].copy(), lost=None, x=None, r=None, u=None,
                  uhat=None, csi_error=None, folder=folder)
