"""Scenarios from Python, runs in process, results as arrays (docs/api.md).

:func:`scenario` builds a validated :class:`~swarm_scenario.schema.Scenario` from a TOML file, a dict or an
existing scenario, with ``--set``-style ``"key=value"`` overrides and keyword sections; :func:`run` runs it in
this process (the engine of ``swarm run --in-process``) and returns a :class:`Result` of numpy arrays.  Bad input
raises :class:`~swarm_scenario.validate.ScenarioError`, whose lines are the CLI's ``file: key: reason``.
"""
from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from swarm_scenario.load import load_scenario, scenario_from, to_table
from swarm_scenario.schema import Scenario
from swarm_scenario.validate import ScenarioError

#: Keyword sections :func:`scenario` takes: the scenario file's tables.
SECTIONS = tuple(f.name for f in dataclasses.fields(Scenario))


def scenario(source: str | os.PathLike | dict | Scenario | None = None, *overrides: str,
             policy: str | None = None, seed: int | None = None, slots: int | None = None,
             **sections: dict) -> Scenario:
    """A validated scenario.

    ``source``: a TOML file (a sweep or trade-off file gives its base point, as ``swarm run`` does), a nested
    dict of the file's tables, a :class:`Scenario`, or nothing (every key at its default).  ``overrides``:
    ``"key=value"`` strings exactly as ``swarm run --set`` takes them (``"swarm.followers=8"``, ``"key=unset"``).
    ``policy``, ``seed``, ``slots``: ``--policy``, ``--seed``, ``--slots``.  Keyword sections, e.g.
    ``leader={"policy": "paper", "power": {"average_dbw": 8}}``, are merged over the source before the overrides.

    Raises :class:`ScenarioError` (``file: key: reason``, the problem of an override or a keyword section named
    after it) for anything the CLI would refuse.
    """
    unknown = [k for k in sections if k not in SECTIONS]
    if unknown:
        raise ScenarioError([("keyword", k, f"not a section of a scenario; one of {', '.join(SECTIONS)}")
                             for k in unknown])
    bad = [k for k, v in sections.items() if not isinstance(v, dict)]
    if bad:
        raise ScenarioError([("keyword", k, f"expected a dict (the [{k}] table), got {type(sections[k]).__name__}")
                             for k in bad])
    items = [str(o) for o in overrides]
    for key, value in (("leader.policy", policy), ("run.seed", seed), ("run.slots", slots)):
        if value is not None:
            items.append(f"{key}={json.dumps(value)}")
    extra = {k: v for k, v in sections.items()}
    if source is None:
        return scenario_from({}, "<defaults>", items, extra)
    if isinstance(source, Scenario):
        return scenario_from(to_table(source), "<scenario>", items, extra)
    if isinstance(source, dict):
        return scenario_from(source, "<dict>", items, extra)
    if isinstance(source, (str, os.PathLike)):
        return load_scenario(source, items, extra)
    raise TypeError(f"a scenario comes from a file path, a dict or a Scenario, not {type(source).__name__}")


@dataclass(frozen=True, eq=False)
class Result:
    """One run: its summary (``summary.json``'s dict) and per-slot numpy arrays.

    For T completed slots, M followers, N_t antennas (row 0 of the (T + 1)-row arrays is the start, row t + 1
    the state after slot t, as in ``slots.csv``):

    ============== ================ ===========================================================================
    ``x``          (T + 1, M, 9)    followers' states
    ``r``          (T + 1, M, 9)    targets
    ``error``      (T + 1, M, 9)    ``x - r``
    ``error_cost`` (T + 1,)         ``||x - r||^2`` summed over followers (``slots.csv`` error_cost)
    ``delta``      (T, M) bool      transmit decisions (``delta.csv``)
    ``u``          (T, M, N_t)      the radiated vectors (zero where delta is false)
    ``uhat``       (T, M, 9)        what each receiver output: ``H u + v``, noise, or zero (eq. 3)
    ``power``      (T, M)           radiated power ``||u_m||^2``, W (``power.csv``)
    ``lost``       (T, M) bool      transmissions the loss model dropped
    ``csi_error``  (T, M)           ``||Hhat_m - H_m||_F^2`` of the CSI the leader decided on
    ============== ================ ===========================================================================

    ``x``, ``r``, ``u``, ``uhat``, ``error`` and ``csi_error`` are None for a run made with
    ``trajectory=False``, and with ``lost`` for a distributed run (:func:`swarm.run_distributed`), whose results
    folder is ``folder``.
    """

    scenario: Scenario
    summary: dict
    error_cost: np.ndarray
    delta: np.ndarray
    power: np.ndarray
    lost: np.ndarray | None
    x: np.ndarray | None
    r: np.ndarray | None
    u: np.ndarray | None
    uhat: np.ndarray | None
    csi_error: np.ndarray | None
    engine_result: object = dataclasses.field(repr=False, default=None)
    folder: Path | None = None

    @property
    def error(self) -> np.ndarray | None:
        return None if self.x is None else self.x - self.r

    @property
    def slots(self) -> int:
        """Slots completed (T)."""
        return len(self.delta)

    def save(self, folder: str | os.PathLike, plots: bool = False) -> Path:
        """Write the run's results folder (``slots.csv``, ``delta.csv``, ``power.csv``, ``summary.json``,
        ``scenario.toml``; plots if asked), as ``swarm run --in-process --out FOLDER`` writes it."""
        from groundstation.record.results import write_results

        if self.engine_result is None:
            raise ValueError(f"a distributed run's folder is written already: {self.folder}")
        return write_results(folder, self.engine_result, plots=plots)

    def to_dataframe(self):
        """One row per (slot, follower) for slots 0..T-1, indexed by ``slot`` and ``follower`` (1..M): the state
        and target at the start of the slot (``x0..x8``, ``r0..r8``, what the policy saw), the slot's ``delta``,
        ``lost``, ``power``, ``csi_error``, ``u0..``, ``uhat0..uhat8``, and ``error_cost_m``, follower m's
        ``||x_m - r_m||^2`` after the slot.  Needs pandas (``pip install pandas``)."""
        try:
            import pandas as pd
        except ImportError:  # pragma: no cover - depends on the environment
            raise ImportError("Result.to_dataframe needs pandas: pip install pandas") from None
        t, m = self.delta.shape
        cols = {"delta": self.delta.reshape(-1), "power": self.power.reshape(-1)}
        if self.lost is not None:
            cols["lost"] = self.lost.reshape(-1)
        if self.x is not None:
            after = self.error[1:]
            cols["error_cost_m"] = np.einsum("tmi,tmi->tm", after, after).reshape(-1)
            cols["csi_error"] = self.csi_error.reshape(-1)
            for name, a in (("x", self.x[:-1]), ("r", self.r[:-1]), ("u", self.u), ("uhat", self.uhat)):
                for i in range(a.shape[2]):
                    cols[f"{name}{i}"] = a[:, :, i].reshape(-1)
        index = pd.MultiIndex.from_product([np.arange(t), np.arange(1, m + 1)], names=["slot", "follower"])
        return pd.DataFrame(cols, index=index)


def run(source, *overrides: str, policy=None, seed: int | None = None, slots: int | None = None,
        trajectory: bool = True, **sections) -> Result:
    """Run a scenario in this process (the engine of ``swarm run --in-process``, the same numbers).

    ``source`` and the overrides as :func:`scenario` takes them.  ``policy``: a policy name (``--policy``), or a
    policy of your own: an object with ``decide(obs)``, or a class or factory built as ``policy(ctx)`` with the
    run's :class:`~swarm.PolicyContext` (docs/api.md, "Policies of your own").  ``trajectory=False`` keeps only
    the per-slot log (cost, delta, power, lost), a little faster.
    """
    from groundstation.lab.engine import prepare, run as engine_run
    from groundstation.policies import user_policy
    from swarm_scenario.user_policy import protocol_problems

    own = policy is not None and not isinstance(policy, str)
    sc = scenario(source, *overrides, policy=None if own else policy, seed=seed, slots=slots, **sections)
    if own:
        if isinstance(policy, type):
            problems = protocol_problems(policy)
        elif callable(getattr(policy, "decide", None)) or callable(policy):
            problems = []
        else:
            problems = ["it has no method decide(obs), and is not a class or a factory f(ctx) -> policy"]
        if problems:
            raise TypeError(f"{policy!r} is not a policy: {'; '.join(problems)}")
        setup = prepare(sc)
        built = user_policy(policy, setup.ctx)
        res = engine_run(sc, setup=setup, policy=built, trajectory=trajectory)
        res.summary["policy"] = "user"
        res.summary["user_policy"] = _describe(built)
    else:
        res = engine_run(sc, trajectory=trajectory)
    return _result(sc, res)


def _describe(built) -> str:
    """The ``name`` of the policy object that ran, or its ``module:Class``."""
    from groundstation.policies.user import describe

    while hasattr(built, "inner"):  # (the limiter, the keep-alive, the check around it)
        built = built.inner
    return describe(built)


def _result(sc: Scenario, res) -> Result:
    log, n = res.log, res.log.completed
    tr = res.trajectory
    cut = (lambda a, k: a[:k]) if tr is not None else (lambda a, k: None)
    return Result(
        scenario=sc, summary=res.summary, error_cost=log.cost[:n + 1].copy(),
        delta=log.delta[:n].astype(bool), power=log.power[:n].copy(), lost=log.lost[:n].astype(bool),
        x=cut(tr.x, n + 1) if tr else None, r=cut(tr.r, n + 1) if tr else None,
        u=cut(tr.u, n) if tr else None, uhat=cut(tr.uhat, n) if tr else None,
        csi_error=cut(tr.csi_error, n) if tr else None, engine_result=res)
