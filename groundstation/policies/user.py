"""A policy of one's own (``leader.policy = "user"``, or an object handed to the engine): the protocol, and the
wrapper that checks what such a policy returns in every slot.

The protocol (docs/api.md, "Policies of your own"), the same as every built-in policy's:

- **design**: the class is built once per run as ``cls(ctx)`` with the run's
  :class:`~groundstation.policies.base.PolicyContext` (the model's A and B_m, N_t, receiver noise, CSI
  statistics, mean delivery probability, the leader's configuration: ``p_on``, ``gamma``, the power budget, the
  slot length, the target at the start);
- **per slot**: ``decide(obs) -> Decision`` with ``obs`` an
  :class:`~groundstation.policies.base.Observation` (slot index, states x (M, 9), targets r (M, 9), CSI
  estimates Hhat (M, 9, N_t)); it returns ``Decision(delta (M,) bool, u (M, N_t))``, u the vector to radiate
  (the engine radiates it only where delta is true and charges ``||u_m||^2`` W); it may keep state across slots
  but does no I/O and draws no random numbers of its own (a seeded generator of its own is fine), so that the
  in-process engine and the distributed leader, which call it alike, agree;
- an optional ``name`` (str) attribute, shown in the summary's ``user_policy``.

With a power budget (``[leader.power]``) the power limiter holds it to it, as it holds the baselines.
"""
from __future__ import annotations

import numpy as np

from .base import Decision, Observation, PolicyContext


class PolicyOutputError(ValueError):
    """A user policy returned something that is not a decision for this slot."""


def describe(policy) -> str:
    """``module:Class`` of a policy object (or its ``name``)."""
    cls = type(policy)
    return getattr(policy, "name", None) or f"{cls.__module__}:{cls.__qualname__}"


class Checked:
    """A user policy whose every decision is checked: delta (M,) of booleans (or 0/1), u (M, N_t) finite."""

    def __init__(self, inner, ctx: PolicyContext):
        self.inner = inner
        self.name = describe(inner)
        self.m, self.n_t = ctx.followers, ctx.n_t

    def decide(self, obs: Observation) -> Decision:
        d = self.inner.decide(obs)
        where = f"user policy {self.name}, slot {obs.slot}"
        if not isinstance(d, Decision):
            raise PolicyOutputError(f"{where}: decide returned {type(d).__name__}, not a Decision(delta, u)")
        delta, u = np.asarray(d.delta), np.asarray(d.u)
        if delta.shape != (self.m,):
            raise PolicyOutputError(f"{where}: delta has shape {delta.shape}, expected ({self.m},)")
        if u.shape != (self.m, self.n_t):
            raise PolicyOutputError(f"{where}: u has shape {u.shape}, expected ({self.m}, {self.n_t})")
        if delta.dtype != bool:
            if not np.all((delta == 0) | (delta == 1)):
                raise PolicyOutputError(f"{where}: delta must be booleans (or 0/1), got {delta}")
            delta = delta.astype(bool)
        if not np.all(np.isfinite(u)):
            raise PolicyOutputError(f"{where}: u has non-finite entries")
        return Decision(delta, u.astype(float, copy=False))


def make_user_policy(ctx: PolicyContext, source: str = "leader.user.object"):
    """The scenario's user policy (``leader.user.object``), built for ``ctx`` and checked."""
    from swarm_scenario.user_policy import find_class

    cfg = ctx.leader.user
    return Checked(find_class(cfg.object, cfg.path, source)(ctx), ctx)
