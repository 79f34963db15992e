"""What a policy knows of a scenario: :func:`policy_context` builds the :class:`PolicyContext` that the in-process
engine and the distributed leader both hand to :func:`~groundstation.policies.make_policy`."""
from __future__ import annotations

import numpy as np

from link import csi as csi_mod
from link.loss import LossProcess
from swarm_scenario.schema import Scenario
from swarm_sim.paper_model import PaperModel

from .base import PolicyContext


def policy_context(scenario: Scenario, model: PaperModel, loss: LossProcess | None = None,
                   r0: np.ndarray | None = None) -> PolicyContext:
    """What a policy knows: the model, the channel's statistics and the leader's configuration."""
    ch = scenario.channel
    loss = loss or LossProcess(ch.loss, scenario.swarm.followers)
    return PolicyContext(
        model=model,
        n_t=ch.n_t,
        noise_var=0.0 if ch.medium == "direct" else ch.noise_var,
        noise_only_when_received=ch.noise_only_when_received,
        csi=csi_mod.csi_stats(ch),
        mean_delivery=1.0 if ch.medium == "direct" else loss.mean_delivery(),
        leader=scenario.leader,
        slot_s=scenario.run.slot_ms / 1000.0,
        r0=r0,
    )
