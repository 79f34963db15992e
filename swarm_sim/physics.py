"""What the vehicle core asks of the physics, and what it reads back, for one follower.

The physics of all followers hosted in one process is a batch (``swarm_sim.quadrotor`` or
``swarm_sim.paper_physics``); the host gathers each core's :class:`Control`, steps the batch and
hands each core its :class:`Snapshot`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

NAN3 = (float("nan"),) * 3


@dataclass(frozen=True)
class Control:
    """One follower's request to its physics for the next step.

    ``position``/``velocity``/``acceleration`` are NED targets with NaN meaning "not set" (PX4
    trajectory_setpoint semantics); ``raw`` is the nine setpoint fields as received (the paper
    model's input uhat_m), or None when nothing is applied this step.
    """

    armed: bool
    controlling: bool
    position: tuple[float, float, float] = NAN3
    velocity: tuple[float, float, float] = NAN3
    acceleration: tuple[float, float, float] = NAN3
    yaw: float = float("nan")
    yaw_rate: float = float("nan")
    raw: tuple[float, ...] | None = None


@dataclass(frozen=True)
class Snapshot:
    """One follower's physical state after a step (local NED about its home; body FRD)."""

    position: np.ndarray  # (3,) m
    velocity: np.ndarray  # (3,) m/s, NED
    quaternion: np.ndarray  # (4,) w, x, y, z, body -> NED
    euler: np.ndarray  # (3,) roll, pitch, yaw, rad
    body_rates: np.ndarray  # (3,) rad/s
    acceleration: np.ndarray = field(default_factory=lambda: np.zeros(3))  # (3,) m/s^2, NED
    landed: bool = True
    thrust: float = 0.0  # fraction of maximum thrust
    true_position: np.ndarray | None = None  # (3,) m: where the vehicle is, when ``position`` is an estimate

    @property
    def truth(self) -> np.ndarray:
        """The true position (``position`` itself when there is no estimator error)."""
        return self.position if self.true_position is None else self.true_position

    @property
    def state9(self) -> np.ndarray:
        """The paper's state x_m: position, velocity, angular rate."""
        return np.concatenate([self.position, self.velocity, self.body_rates])


def rotate_to_body(quaternion: np.ndarray, vector: np.ndarray) -> np.ndarray:
    """Express an NED vector in the body frame of ``quaternion`` (w, x, y, z; body -> NED)."""
    w, x, y, z = quaternion
    r = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])
    return r.T @ vector
