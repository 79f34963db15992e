"""The quadrotor fleet of a scenario, and as a plant for the in-process engine: setpoints in, the paper's 9-vector out.

:func:`scenario_batch` is the one place that turns a scenario into quadrotors: ``swarm.airframe``'s parameters and,
with ``swarm.estimator = "px4"``, PX4 EKF2's estimator error drawn per follower from ``run.seed``
(``swarm_sim.estimator_error``).  ``swarm sim`` (``swarm_sim.host``) and the in-process engine both build their vehicles
with it, so follower m flies the same physics and draws the same estimator error in both.

``swarm run --in-process`` with ``swarm.model = "quadrotor"`` flies that nonlinear physics
(:class:`~swarm_sim.quadrotor.QuadrotorBatch`, PX4-style cascaded control) without MAVLink, sockets or a wall clock:
each slot the followers hold their setpoint fields (position, velocity, acceleration; yaw 0) for ``slot_s``
seconds.  The state the leader reads is ``[position (NED), velocity (NED), body rates (FRD)]`` as the estimator
reports it, what it builds from ODOMETRY.  The leader's *model* stays the hover linearisation (or
``swarm.matrices``), so model error is part of the result.
"""
from __future__ import annotations

import numpy as np

from .quadrotor import QuadrotorBatch, Target
from .quadrotor_params import QuadrotorParams, airframe


def scenario_batch(scenario, followers) -> QuadrotorBatch:
    """The quadrotors of ``followers`` (0-based numbers) of ``scenario``: its airframe, estimator and seed."""
    from .estimator_error import PX4_SIH

    sw = scenario.swarm
    followers = list(followers)
    return QuadrotorBatch(airframe(sw.airframe), len(followers), estimator=PX4_SIH if sw.estimator == "px4" else None,
                          seed=scenario.run.seed, followers=followers)


class QuadrotorPlant:
    """M quadrotors hovering at ``x0``'s positions, stepped one slot at a time.

    ``batch``: the vehicles (:func:`scenario_batch`); default: ``params`` (x500-like) with an ideal estimator."""

    def __init__(self, x0: np.ndarray, slot_s: float, params: QuadrotorParams | None = None,
                 batch: QuadrotorBatch | None = None):
        self.slot_s = float(slot_s)
        self.batch = batch if batch is not None else QuadrotorBatch(params or QuadrotorParams(), x0.shape[0])
        if self.batch.count != x0.shape[0]:
            raise ValueError(f"{self.batch.count} vehicles for {x0.shape[0]} initial states")
        for k in range(x0.shape[0]):
            self.batch.reset(np.arange(x0.shape[0]) == k, position=tuple(float(v) for v in x0[k, :3]),
                             in_flight=True)
        self._on = np.ones(x0.shape[0], dtype=bool)

    @classmethod
    def for_scenario(cls, scenario, x0: np.ndarray) -> "QuadrotorPlant":
        """The scenario's followers 0..M-1 (:func:`scenario_batch`), one slot of ``run.slot_ms``."""
        return cls(x0, scenario.run.slot_ms / 1000.0, batch=scenario_batch(scenario, range(x0.shape[0])))

    def state(self) -> np.ndarray:
        e = self.batch.estimate()
        return np.concatenate([e.position, e.velocity, e.body_rates], axis=1)

    def step(self, setpoints: np.ndarray) -> np.ndarray:
        """Hold ``setpoints`` (M, 9) for one slot; returns the new state (M, 9) as the estimators report it."""
        self.batch.advance(self.slot_s, Target.from_fields(setpoints, yaw=0.0), self._on, self._on)
        return self.state()
