"""A run's summary (``summary.json``): the same function for the in-process engine, the distributed collector,
the flying leader and a summary rebuilt from a results folder's rows."""
from __future__ import annotations

import numpy as np

from swarm_scenario.schema import Scenario
from swarm_sim.paper_model import PaperModel

from ..policies.base import Budget
from ..policies.paper import theorem1_alpha
from .metrics import SlotLog

def make_summary(cfg: Scenario, model: PaperModel, log: SlotLog, status: str, wall: float, design_s: float,
                 policy=None, trace_path: str | None = None, engine: str = "in-process") -> dict:
    """The run summary (summary.json) of a finished or stopped run."""
    alpha = theorem1_alpha(model.dense_a(), model.target_gain)
    summary = log.summary(status, Budget.from_config(cfg.leader.power).as_dict(), 1.0 / alpha, alpha)
    summary.update({
        "scenario": cfg.run.name,
        "policy": cfg.leader.policy,
        "seed": cfg.run.seed,
        "followers": model.followers,
        "n_t": cfg.channel.n_t,
        "engine": engine,
        "replayed_trace": trace_path,
        "wall_time_s": wall,
        "policy_design_s": design_s,
        "slots_per_second": log.completed / wall if wall > 0 else None,
    })
    if cfg.leader.policy == "user":
        summary["user_policy"] = cfg.leader.user.object
    if policy is not None and hasattr(policy, "queue"):
        summary["power"]["virtual_queue_final"] = [float(v) for v in np.atleast_1d(policy.queue)]
    return summary
