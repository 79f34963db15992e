"""The in-process engine a slot at a time, for callers that decide between slots (the Gymnasium environment of
:mod:`swarm.env`): :class:`SlotStepper` makes, in order, the calls :func:`.engine.run`'s loop makes, so that
stepping with the scenario's own policy is that run, bit for bit (``tests/test_gym_env.py``).

Per slot: :meth:`SlotStepper.observe` draws the slot and returns what the leader knows (the
:class:`~groundstation.policies.Observation`); :meth:`SlotStepper.step` radiates a decision, steps the
followers and the target, and records the slot.  The paper's linear followers only (``swarm.model = "paper"``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from link.slot_radio import Delivery, SlotRadio
from swarm_scenario.schema import Scenario

from ..policies import Decision, Observation
from ..record.metrics import SlotLog
from ..record.stability import generic_ranks, theorem3_value
from ..record.summary import make_summary
from .engine import Setup, _f32, _same, prepare


@dataclass(frozen=True)
class Step:
    """What one slot did: the error cost after it, the radio's delivery, whether the run goes on."""

    cost: float
    delivery: Delivery
    alive: bool


class SlotStepper:
    """One run of a scenario, a slot at a time (module docstring)."""

    def __init__(self, scenario: Scenario, setup: Setup | None = None):
        if scenario.swarm.model != "paper":
            raise ValueError(f"stepping slot by slot takes the paper's linear followers (swarm.model = 'paper'), "
                             f"not {scenario.swarm.model!r}")
        self.scenario = scenario
        self.setup = setup or prepare(scenario)
        model, ch = self.setup.model, scenario.channel
        self.model = model
        self.x, self.r = self.setup.x0.copy(), self.setup.r0.copy()
        self.log = SlotLog(scenario.run.slots, model.followers, float(np.sum((self.x - self.r) ** 2)),
                           scenario.run.divergence_factor)
        self.radio = SlotRadio(ch, model.followers, self.setup.loss, hold=model.hold_input)
        self.ranks = generic_ranks(model.b, ch.n_t)
        self.wire = _f32 if scenario.run.wire_float32 else _same
        self.t = 0
        self.alive = True
        self._draws = None

    @property
    def done(self) -> bool:
        """No slot is left: all were run, or the run diverged."""
        return not self.alive or self.t >= self.scenario.run.slots

    def observe(self) -> Observation:
        """Draw slot ``t`` and return what the leader knows at its start (the CSI estimate of this slot)."""
        if self.done:
            raise RuntimeError("observe() after the run's last slot")
        if self._draws is None:
            d = self.setup.draws.slot(self.t)
            self._draws = d
            self._hhat = self.radio.begin(d.fading, d.pilot_noise, d.channel_noise, d.loss_uniform)
            self._csi_error = self.radio.csi_error()
        return Observation(self.t, self.wire(self.x), self.r, self._hhat)

    def csi_error(self) -> np.ndarray:
        """``Hhat - H`` of the observed slot (M, 9, N_t)."""
        self.observe()
        return self._csi_error

    def step(self, decision: Decision) -> Step:
        """Radiate ``decision`` in the observed slot, step the followers and the target, record the slot."""
        self.observe()
        d, t = self._draws, self.t
        out = self.radio.deliver_u(decision.u, decision.delta)
        uhat = self.wire(out.uhat)
        self.x = self.model.step(self.x, uhat, d.plant_noise)
        self.r = self.model.target_step(self.r)
        err = self.x - self.r
        cost = float(np.sum(err * err))
        self.alive = self.log.record(t, cost, decision.delta, out.lost, out.power,
                                     theorem3_value(decision.delta, self.ranks))
        self._draws = None
        self.t += 1
        return Step(cost, out, self.alive)

    def summary(self, policy=None, status: str = "completed", wall: float = 0.0) -> dict:
        """The run's summary (``summary.json``) as far as it went."""
        return make_summary(self.scenario, self.model, self.log, status, wall, 0.0, policy, self.setup.trace_path)
