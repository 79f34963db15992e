"""Power enforcement for policies that have no budget of their own (the paper's Theorem 2, baselines).

- Peak cap: a transmission is scaled down radially to the cap (per follower, or one common
  factor for all followers when the scope is ``total``).
- Long-run average: a token bucket filled with ``average_w`` per slot, ``bucket_slots`` slots
  deep, starting full; a transmission may use at most the tokens present and is scaled down to
  them.  This holds any policy to the average whatever its duty cycle.

Scaling keeps the direction of u: the policy's intent, with less power.
"""
from __future__ import annotations

import numpy as np

from swarm_scenario.batched import rowdot

from .base import Budget, Decision


class PowerLimiter:
    """Applies a :class:`Budget` to decisions, slot after slot."""

    def __init__(self, budget: Budget, followers: int, bucket_slots: float):
        self.budget = budget
        n = followers if budget.scope == "per_follower" else 1
        self.depth = None if budget.average_w is None else budget.average_w * bucket_slots
        self.tokens = None if self.depth is None else np.full(n, self.depth)

    @property
    def active(self) -> bool:
        return self.budget.average_w is not None or self.budget.peak_w is not None

    def apply(self, decision: Decision) -> Decision:
        if not self.active:
            return decision
        u = np.where(decision.delta[:, None], decision.u, 0.0)
        power = rowdot(u, u)
        per_follower = self.budget.scope == "per_follower"
        allowed = np.full(1 if not per_follower else power.shape[0], np.inf)
        if self.budget.peak_w is not None:
            allowed = np.minimum(allowed, self.budget.peak_w)
        if self.tokens is not None:
            self.tokens = np.minimum(self.tokens + self.budget.average_w, self.depth)
            allowed = np.minimum(allowed, self.tokens)
        demand = power if per_follower else np.array([power.sum()])
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(demand > allowed, np.sqrt(allowed / demand), 1.0)
        scale = np.where(np.isfinite(scale), scale, 0.0)
        if self.tokens is not None:
            self.tokens = self.tokens - np.minimum(demand, allowed)
        u = u * (scale[:, None] if per_follower else scale[0])
        return Decision(decision.delta, u)
