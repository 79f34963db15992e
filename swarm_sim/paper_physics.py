"""The paper's linear model as SITL physics for the followers hosted in one process.

One step is one slot of eq. (2): ``x_m <- a_self[m] x_m + a_next[m] x_{m+1} + B_m uhat_m + w_m``,
with ``uhat_m`` the nine fields of the setpoint follower m received in that slot (zero if none,
or if it is not armed in OFFBOARD: the paper's "no transmission").  The plant noise comes from
the scenario's ``plant_noise`` stream (seeded, or a trace's), drawn whole (M, 9) every slot and sliced, so a follower
hosted alone draws exactly what the in-process engine draws for it.  The neighbour state
``x_{m+1}`` comes from this process if it hosts follower m + 1, otherwise from ``neighbours``
(a callable ``(follower index, slot) -> (9,) state``, e.g. over Zenoh).

The state's position / velocity / angular-rate blocks are reported as such; attitude is level.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from swarm_sim.paper_model import PaperModel

from .physics import Control, Snapshot

IDENTITY_Q = np.array([1.0, 0.0, 0.0, 0.0])


class PaperPhysics:
    """Slot-discrete physics of the hosted followers (0-based indices ``hosted`` of M)."""

    discrete = True

    def __init__(self, model: PaperModel, x0: np.ndarray, hosted: list[int], draws,
                 neighbours: Callable[[int, int], np.ndarray] | None = None):
        self.model = model
        self.hosted = list(hosted)
        self.count = len(self.hosted)
        self.x = np.array(x0[self.hosted], dtype=float)  # (K, 9)
        self._draws = draws  # .take("plant_noise", slot) -> (M, 9): seeded or replayed from a trace
        self._neighbours = neighbours
        self._position_of = {g: k for k, g in enumerate(self.hosted)}
        self.slot = 0

    def start_at(self, slot: int) -> None:
        """A restarted process joins the run at ``slot`` (from x(0): it rebooted), with that slot's draws."""
        if hasattr(self._draws, "seek"):  # (a trace's draws are indexed by slot already)
            self._draws.seek("plant_noise", slot)
        self.slot = slot

    def neighbour_state(self, k: int, slot: int) -> np.ndarray:
        """x_{m+1}(slot) for hosted follower k (global m = hosted[k])."""
        m = self.model.followers
        nxt = (self.hosted[k] + 1) % m
        local = self._position_of.get(nxt)
        if local is not None:
            return self.x[local]
        if self._neighbours is None:
            raise RuntimeError(f"follower {nxt + 1}'s state is needed by follower {self.hosted[k] + 1} but is "
                               "not hosted here and no neighbour source is configured")
        return self._neighbours(nxt, slot)

    def step(self, controls: list[Control], dt: float) -> list[Snapshot]:
        """One slot for every hosted follower (``dt`` is the slot length, used for nothing but the battery)."""
        model = self.model
        idx = self.hosted
        u = np.array([c.raw if (c.raw is not None and c.armed) else (0.0,) * 9 for c in controls], dtype=float)
        w = self._draws.take("plant_noise", self.slot)[idx]
        nxt = np.array([self.neighbour_state(k, self.slot) for k in range(self.count)]) if model.followers > 1 \
            else np.zeros_like(self.x)
        with np.errstate(over="ignore", invalid="ignore"):  # a diverging model is a legitimate state
            ax = (model.a_self[idx] @ self.x[..., None])[..., 0]
            if model.followers > 1:
                ax += (model.a_next[idx] @ nxt[..., None])[..., 0]
            self.x = ax + (model.b[idx] @ u[..., None])[..., 0] + model.plant_noise_std * w
        self.slot += 1
        return self.snapshots(controls)

    def snapshots(self, controls: list[Control] | None = None) -> list[Snapshot]:
        out = []
        for k in range(self.count):
            x = self.x[k]
            armed = controls[k].armed if controls is not None else False
            out.append(Snapshot(position=x[0:3].copy(), velocity=x[3:6].copy(), quaternion=IDENTITY_Q,
                                euler=np.zeros(3), body_rates=x[6:9].copy(), landed=not armed,
                                thrust=0.5 if armed else 0.0))
        return out
