"""Leader policies: which followers to transmit to in a slot (delta) and what (u).

``make_policy(ctx)`` builds the scenario's policy; policies without a native power budget are
wrapped so that :class:`~groundstation.policies.power.PowerLimiter` holds them to it.
"""
from __future__ import annotations

import dataclasses

from swarm_scenario.batched import run_rows

from .base import Budget, Decision, Observation, PolicyContext, no_transmission
from .baselines import BaselineDesignError, LqrPolicy, PidPolicy
from .csi_lqr import CsiLqrPolicy
from .paper import PaperPolicy
from .power import PowerLimiter
from .riccati import RiccatiDesignError
from .semantic import SemanticPolicy
from .semantic_hold import HoldSemanticPolicy, KeepAlive, ReferencePolicy, keepalive_slots
from .semantic_riccati import SemanticRiccatiPolicy
from .user import Checked, make_user_policy


class IdlePolicy:
    """Never transmits: the open-loop reference every other policy should beat."""

    name = "idle"

    def __init__(self, ctx: PolicyContext):
        self.ctx = ctx

    def decide(self, obs: Observation) -> Decision:
        return no_transmission(self.ctx.followers, self.ctx.n_t)

    @classmethod
    def stacked(cls, policies: list["IdlePolicy"], model) -> "IdlePolicy":
        return cls(dataclasses.replace(policies[0].ctx, model=model))

    def keep(self, runs, model) -> None:
        self.ctx = dataclasses.replace(self.ctx, model=model)


class Limited:
    """A policy followed by the power limiter."""

    def __init__(self, inner, limiter: PowerLimiter):
        self.inner = inner
        self.limiter = limiter
        self.name = inner.name

    def decide(self, obs: Observation) -> Decision:
        return self.limiter.apply(self.inner.decide(obs))

    def keep(self, runs, model) -> None:
        m = model.followers // len(runs)
        self.inner.keep(runs, model)
        self.limiter.keep(runs, run_rows(runs, m))


def stackable(ctx: PolicyContext) -> bool:
    """Whether the policy :func:`make_policy` builds for ``ctx`` has a stacked form (:func:`stacked_policy`)."""
    if ctx.model.hold_input or keepalive_slots(ctx):
        return False
    name = ctx.leader.policy
    return name in ("semantic", "idle", "periodic_pid", "triggered_pid", "triggered_lqr") or (
        name == "paper" and ctx.leader.paper.form == "reduced")


def stacked_policy(policies: list, model):
    """One policy for the stacked rows of several runs (``model``: their stacked model,
    :func:`swarm_sim.paper_model.stack_models`), from the policies :func:`make_policy` built for each: each run
    keeps its own design and state, and the stacked policy's decisions on its rows are, bit for bit, the run's own.
    It also has ``keep(runs, model)``, to go on with some of the runs only."""
    first = policies[0]
    if isinstance(first, Limited):
        return Limited(stacked_policy([p.inner for p in policies], model),
                       PowerLimiter.stacked([p.limiter for p in policies]))
    return type(first).stacked(policies, model)


def make_policy(ctx: PolicyContext, name: str | None = None):
    """The policy ``name`` (default: the scenario's ``leader.policy``) for this context.

    Followers that must hear from the leader every ``leader.flight.max_silence_s`` (PX4's offboard
    rule) get :class:`KeepAlive` around the policy.
    """
    return _kept_alive(_make(ctx, name or ctx.leader.policy), ctx)


def _kept_alive(policy, ctx: PolicyContext):
    """``policy`` inside :class:`KeepAlive` where the followers must hear from the leader every so many slots."""
    n = keepalive_slots(ctx)
    return KeepAlive(policy, n, ctx.model.hold_input, ctx.followers) if n else policy


def _make(ctx: PolicyContext, name: str):
    if name == "semantic":
        return HoldSemanticPolicy(ctx) if ctx.model.hold_input else SemanticPolicy(ctx)
    if name == "semantic_riccati":
        return SemanticRiccatiPolicy(ctx)
    if name == "idle":
        return IdlePolicy(ctx)
    if name == "reference":
        return ReferencePolicy(ctx)
    if name == "paper":
        inner = PaperPolicy(ctx)
    elif name == "periodic_pid":
        inner = PidPolicy(ctx, triggered=False)
    elif name == "triggered_pid":
        inner = PidPolicy(ctx, triggered=True)
    elif name == "triggered_lqr":
        inner = LqrPolicy(ctx)
    elif name == "csi_lqr":
        inner = CsiLqrPolicy(ctx)
    elif name == "user":
        inner = make_user_policy(ctx)
    else:
        raise ValueError(f"unknown policy {name!r}")
    return limited(inner, ctx)


def limited(policy, ctx: PolicyContext):
    """``policy`` held to the scenario's power budget by the limiter, as the baselines are (itself without one)."""
    limiter = PowerLimiter(Budget.from_config(ctx.leader.power), ctx.followers, ctx.leader.power.bucket_slots)
    return Limited(policy, limiter) if limiter.active else policy


def user_policy(obj, ctx: PolicyContext):
    """A policy of one's own: an object with ``decide``, or a class or factory built here as ``obj(ctx)``; checked
    every slot and held to the budget like :func:`make_policy`'s user policy (:mod:`.user`)."""
    inner = obj if callable(getattr(obj, "decide", None)) and not isinstance(obj, type) else obj(ctx)
    if not callable(getattr(inner, "decide", None)):
        raise TypeError(f"{obj!r}(ctx) gave {inner!r}, which has no method decide(obs)")
    return _kept_alive(limited(Checked(inner, ctx), ctx), ctx)


__all__ = ["user_policy", "stackable", "stacked_policy", "BaselineDesignError", "Decision", "Observation", "PolicyContext", "RiccatiDesignError", "make_policy"]
