"""What every leader policy sees and returns, and the static knowledge it is built with.

A policy is an object with ``decide(obs) -> Decision``.  It may keep state across slots
(integrators, last-trigger states, virtual queues), but it does no I/O and draws no random
numbers: the same observations give the same decisions in the in-process engine and in the
distributed leader.

Shapes: M followers, N_t leader antennas, 9 = N_r = state dimension per follower.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from link.csi import CsiStats
from swarm_scenario.schema import LeaderConfig, PowerConfig, dbw_to_w
from swarm_sim.paper_model import PaperModel


@dataclass(frozen=True)
class Observation:
    """What the leader knows at the start of slot ``slot``."""

    slot: int
    x: np.ndarray  # (M, 9) follower states
    r: np.ndarray  # (M, 9) targets
    hhat: np.ndarray  # (M, 9, N_t) CSI estimates


@dataclass(frozen=True)
class Decision:
    """delta_m(t) and the intended radiated vector u_m(t) (zero where delta_m = 0)."""

    delta: np.ndarray  # (M,) bool
    u: np.ndarray  # (M, N_t)


@dataclass(frozen=True)
class PolicyContext:
    """Static knowledge a policy is built with."""

    model: PaperModel
    n_t: int
    noise_var: float
    noise_only_when_received: bool
    csi: CsiStats
    mean_delivery: float
    leader: LeaderConfig
    slot_s: float = 0.0  # the slot length (keep-alive periods are in seconds)
    #: The target at the start, r(0) (M, 9): a design input of ``semantic_riccati`` (the power it takes to hold it).
    r0: np.ndarray | None = None

    @property
    def followers(self) -> int:
        return self.model.followers


@dataclass(frozen=True)
class Budget:
    """The power budget in watts; ``None`` where unset."""

    scope: str
    average_w: float | None
    peak_w: float | None

    @classmethod
    def from_config(cls, cfg: PowerConfig) -> "Budget":
        return cls(
            scope=cfg.scope,
            average_w=None if cfg.average_dbw is None else dbw_to_w(cfg.average_dbw),
            peak_w=None if cfg.peak_dbw is None else dbw_to_w(cfg.peak_dbw),
        )

    def as_dict(self) -> dict:
        return {"scope": self.scope, "average_w": self.average_w, "peak_w": self.peak_w}


def stacked_copy(policies: list, model):
    """The first of several runs' policies, copied for their stacked rows (``model``: their stacked model,
    :func:`swarm_sim.paper_model.stack_models`); the caller stacks what differs from run to run."""
    first = policies[0]
    out = type(first).__new__(type(first))
    out.__dict__.update(first.__dict__)
    out.ctx = dataclasses.replace(first.ctx, model=model)
    return out


def error(obs: Observation) -> np.ndarray:
    """``e = x - r`` (M, 9)."""
    return obs.x - obs.r


def predicted_error(model: PaperModel, obs: Observation) -> np.ndarray:
    """``c = [A x - G r]``: next slot's error if nothing is received and there is no noise, (M, 9)."""
    return model.a_times(obs.x) - model.target_step(obs.r)


def no_transmission(followers: int, n_t: int) -> Decision:
    return Decision(np.zeros(followers, dtype=bool), np.zeros((followers, n_t)))
