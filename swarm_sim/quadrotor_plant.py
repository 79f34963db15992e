"""The quadrotor fleet of a scenario, and as a plant for the in-process engine: setpoints in, the paper's 9-vector out.

:func:`scenario_batch` is the one place that turns a scenario into quadrotors: ``swarm.airframe``'s parameters and,
with ``swarm.estimator = "px4"``, PX4 EKF2's estimator error drawn per follower from ``run.seed``
(``swarm_sim.estimator_error``).  ``swarm sim`` (``swarm_sim.host``) and the in-process engine both build their vehicles
with it, so follower m flies the same physics and draws the same estimator error in both.

``swarm run --in-process`` with ``swarm.model = "quadrotor"`` flies that nonlinear physics
(:class:`~swarm_sim.quadrotor.QuadrotorBatch`, PX4-style cascaded control) without MAVLink, sockets or a wall clock:
each slot the followers hold their setpoint fields (position, velocity, acceleration; yaw 0) for ``slot_s``
seconds.  The state the leader reads is ``[position (NED), velocity (NED), body rates (FRD)]`` as the estimator
reports it, what it builds from ODOMETRY, except for the height: with ``leader.flight.height_reference =
"rangefinder"`` (the default) the leader measures heights above a ground that each DISTANCE_SENSOR reading (SIH's
rangefinder, ``sim.rates.DISTANCE_SENSOR``) moves towards ``z + d cos(tilt)`` (``mavwire.vehicle_frame``), and the
plant does the same at the same reading times, so that the height it reports is the one a leader of `swarm sim`
or PX4 vehicles computes (the true height plus the estimator's height error's fast part) and not the estimate's.
The leader's *model* stays the hover linearisation (or ``swarm.matrices``), so model error is part of the result.
"""
from __future__ import annotations

import math

import numpy as np

from mavwire.vehicle_frame import MAX_TILT, RANGE_TAU_S, range_ground_step

from .quadrotor import QuadrotorBatch, Target
from .quadrotor_params import QuadrotorParams, airframe


def scenario_batch(scenario, followers) -> QuadrotorBatch:
    """The quadrotors of ``followers`` (0-based numbers) of ``scenario``: its airframe, estimator and seed."""
    from .estimator_error import ESTIMATORS

    sw = scenario.swarm
    followers = list(followers)
    return QuadrotorBatch(airframe(sw.airframe), len(followers), estimator=ESTIMATORS[sw.estimator],
                          seed=scenario.run.seed, followers=followers)


class QuadrotorPlant:
    """M quadrotors hovering at ``x0``'s positions, stepped one slot at a time.

    ``batch``: the vehicles (:func:`scenario_batch`); default: ``params`` (x500-like) with an ideal estimator.
    ``range_hz``: the rangefinder's reading rate when the leader measures heights with it (None: the estimate's
    height, as ``height_reference = "ground"``)."""

    def __init__(self, x0: np.ndarray, slot_s: float, params: QuadrotorParams | None = None,
                 batch: QuadrotorBatch | None = None, range_hz: float | None = None):
        self.slot_s = float(slot_s)
        self.batch = batch if batch is not None else QuadrotorBatch(params or QuadrotorParams(), x0.shape[0])
        if self.batch.count != x0.shape[0]:
            raise ValueError(f"{self.batch.count} vehicles for {x0.shape[0]} initial states")
        for k in range(x0.shape[0]):
            self.batch.reset(np.arange(x0.shape[0]) == k, position=tuple(float(v) for v in x0[k, :3]),
                             in_flight=True)
        self._on = np.ones(x0.shape[0], dtype=bool)
        self.range_period = 1.0 / range_hz if range_hz else None
        self.time, self._readings = 0.0, 0  # simulated time; rangefinder readings so far
        # the leader's ground in the estimate's frame (truth's ground: z = 0): where the vehicle rested before it
        # took off, which the estimate then read as its error; here it starts in flight at the error of now
        self.ground = self.batch.estimate().position[:, 2] - self.batch.position[:, 2]
        self._local: np.ndarray | None = None  # the setpoints the vehicles fly, in their own frames

    @classmethod
    def for_scenario(cls, scenario, x0: np.ndarray) -> "QuadrotorPlant":
        """The scenario's followers 0..M-1 (:func:`scenario_batch`), one slot of ``run.slot_ms``, heights measured as
        ``leader.flight.height_reference`` says."""
        hz = scenario.sim.rates.DISTANCE_SENSOR if scenario.leader.flight.height_reference == "rangefinder" else 0.0
        return cls(x0, scenario.run.slot_ms / 1000.0, batch=scenario_batch(scenario, range(x0.shape[0])),
                   range_hz=hz or None)

    def state(self) -> np.ndarray:
        e = self.batch.estimate()
        pos = e.position.copy()
        pos[:, 2] -= self.ground
        return np.concatenate([pos, e.velocity, e.body_rates], axis=1)

    def step(self, setpoints: np.ndarray, fresh: np.ndarray | None = None) -> np.ndarray:
        """Fly ``setpoints`` (M, 9, the leader's frame) for one slot; returns the new state (M, 9) as the leader reads
        it.  ``fresh`` (M,) marks the followers whose setpoint was sent this slot (default: all): the leader sends a
        setpoint in the vehicle's own frame, height above the ground it measures then, and a vehicle holds what it
        got; the others keep flying their last one in the frame it came in."""
        fresh = np.ones(setpoints.shape[0], dtype=bool) if fresh is None else np.asarray(fresh, dtype=bool)
        local = np.array(setpoints, dtype=float)
        local[:, 2] += self.ground
        self._local = local if self._local is None else np.where(fresh[:, None], local, self._local)
        self.batch.advance(self.slot_s, Target.from_fields(self._local, yaw=0.0), self._on, self._on)
        self.time += self.slot_s
        if self.range_period is not None:
            self._range_readings()
        return self.state()

    def _range_readings(self) -> None:
        """The rangefinder readings of the slot just flown (at multiples of its period), each taken at the slot's end
        state: SIH's distance (the true height over cos(tilt), in whole cm), the leader's ground moved towards
        ``z_est + d cos(tilt)`` while the vehicle is within ``MAX_TILT`` of level."""
        due = int(math.floor(self.time / self.range_period + 1e-9))
        if due <= self._readings:
            return
        q = self.batch.quaternion
        cos_tilt = 1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2)
        height = -self.batch.position[:, 2]
        d = np.round(height / np.where(cos_tilt > 0, cos_tilt, np.nan) * 100.0) / 100.0
        ok = (cos_tilt >= math.cos(MAX_TILT)) & (d > 0) & (d < 100.0)
        measured = self.batch.estimate().position[:, 2] + d * cos_tilt
        for _ in range(due - self._readings):
            self.ground = np.where(ok, range_ground_step(self.ground, measured, self.range_period, RANGE_TAU_S),
                                   self.ground)
        self._readings = due
