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
    """Applies a :class:`Budget` to decisions, slot after slot.  ``runs``: the rows are that many runs of
    ``followers / runs`` each (:mod:`groundstation.lab.batch`), a total budget holding each run apart."""

    def __init__(self, budget: Budget, followers: int, bucket_slots: float, runs: int = 1):
        self.budget = budget
        self.runs = runs
        n = followers if budget.scope == "per_follower" else runs
        # per follower (scope per_follower) or per run (total): stacked runs may differ in their budgets
        self.peak = None if budget.peak_w is None else np.full(n, budget.peak_w)
        self.average = None if budget.average_w is None else np.full(n, budget.average_w)
        self.depth = None if self.average is None else self.average * bucket_slots
        self.tokens = None if self.depth is None else self.depth.copy()

    @classmethod
    def stacked(cls, limiters: list["PowerLimiter"]) -> "PowerLimiter":
        """One limiter for the stacked rows of several runs' limiters (the same scope; their budgets may differ),
        their tokens carried over."""
        first = limiters[0]
        out = cls.__new__(cls)
        out.budget, out.runs = first.budget, sum(lim.runs for lim in limiters)
        for name in ("peak", "average", "depth", "tokens"):
            parts = [getattr(lim, name) for lim in limiters]
            setattr(out, name, None if parts[0] is None else np.concatenate(parts))
        return out

    def keep(self, runs: np.ndarray, rows: np.ndarray) -> None:
        """Go on with the runs ``runs`` (their rows ``rows``) of the stack only."""
        i = rows if self.budget.scope == "per_follower" else runs
        for name in ("peak", "average", "depth", "tokens"):
            v = getattr(self, name)
            setattr(self, name, None if v is None else v[i])
        self.runs = len(runs)

    @property
    def active(self) -> bool:
        return self.budget.average_w is not None or self.budget.peak_w is not None

    def apply(self, decision: Decision) -> Decision:
        if not self.active:
            return decision
        u = np.where(decision.delta[:, None], decision.u, 0.0)
        power = rowdot(u, u)
        per_follower = self.budget.scope == "per_follower"
        allowed = np.full(self.runs if not per_follower else power.shape[0], np.inf)
        if self.peak is not None:
            allowed = np.minimum(allowed, self.peak)
        if self.tokens is not None:
            self.tokens = np.minimum(self.tokens + self.average, self.depth)
            allowed = np.minimum(allowed, self.tokens)
        demand = power if per_follower else power.reshape(self.runs, -1).sum(axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(demand > allowed, np.sqrt(allowed / demand), 1.0)
        scale = np.where(np.isfinite(scale), scale, 0.0)
        if self.tokens is not None:
            self.tokens = self.tokens - np.minimum(demand, allowed)
        if not per_follower:
            scale = scale[0] if self.runs == 1 else np.repeat(scale, len(u) // self.runs)[:, None]
        u = u * (scale[:, None] if per_follower else scale)
        return Decision(decision.delta, u)
