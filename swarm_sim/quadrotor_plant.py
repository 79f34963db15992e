"""The quadrotor fleet as a plant for the in-process engine: setpoints in, the paper's 9-vector out.

``swarm run --in-process`` with ``swarm.model = "quadrotor"`` flies the same nonlinear physics that
``swarm sim`` flies (:class:`~swarm_sim.quadrotor.QuadrotorBatch`, PX4-style cascaded control), without
MAVLink, sockets or a wall clock: each slot the followers hold their setpoint fields (position,
velocity, acceleration; yaw 0) for ``slot_s`` seconds.  The state the leader reads is
``[position (NED), velocity (NED), body rates (FRD)]``, what it builds from ODOMETRY.  The leader's
*model* stays the hover linearisation (or ``swarm.matrices``), so model error is part of the result.
"""
from __future__ import annotations

import numpy as np

from .quadrotor import QuadrotorBatch, Target
from .quadrotor_params import QuadrotorParams


class QuadrotorPlant:
    """M quadrotors hovering at ``x0``'s positions, stepped one slot at a time."""

    def __init__(self, x0: np.ndarray, slot_s: float, params: QuadrotorParams | None = None):
        self.slot_s = float(slot_s)
        self.batch = QuadrotorBatch(params or QuadrotorParams(), x0.shape[0])
        for k in range(x0.shape[0]):
            self.batch.reset(np.arange(x0.shape[0]) == k, position=tuple(float(v) for v in x0[k, :3]),
                             in_flight=True)
        self._on = np.ones(x0.shape[0], dtype=bool)

    def state(self) -> np.ndarray:
        b = self.batch
        return np.concatenate([b.position, b.velocity, b.body_rates], axis=1)

    def step(self, setpoints: np.ndarray) -> np.ndarray:
        """Hold ``setpoints`` (M, 9) for one slot; returns the new state (M, 9)."""
        self.batch.advance(self.slot_s, Target.from_fields(setpoints, yaw=0.0), self._on, self._on)
        return self.state()
