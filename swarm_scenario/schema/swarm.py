"""``[swarm]``: the followers and their linear model."""
from __future__ import annotations

from dataclasses import dataclass, field

from ..validate import spec
from .units import STATE_DIM, BIG, BIG_GAIN, SMALL


@dataclass(frozen=True)
class SwarmConfig:
    """``[swarm]``: the followers and the paper's linear model (eq. 2, ring coupling of Sec. IV)."""

    followers: int = field(default=4, metadata=spec("Number of followers M.", ge=1, le=10_000))
    model: str = field(default="paper", metadata=spec(
        "Physics of the followers: 'paper' (the linear model of eq. 2) or 'quadrotor' (a multicopter under"
        " PX4-style cascaded control, docs/models.md).", choices=("paper", "quadrotor")))
    airframe: str = field(default="sih_quadx", metadata=spec(
        "Quadrotor followers: the physical parameters, 'sih_quadx' (PX4 SITL's SIH quadrotor, the vehicle swarm sim"
        " is calibrated against) or 'x500' (x500-like); the leader's hover linearisation uses the same"
        " (docs/models.md, 'Airframes').", choices=("sih_quadx", "x500")))
    estimator: str = field(default="px4", metadata=spec(
        "Quadrotor followers: what their controllers and telemetry see, 'px4' (the state plus PX4 EKF2's error as"
        " measured on PX4 SITL, drawn from run.seed per follower, scaled per axis so that the closed loop wanders in"
        " hover as PX4's does), 'px4_fit' (that error as fitted, unscaled: its own statistics are PX4's, the"
        " closed loop's wander is short of PX4's) or 'ideal' (the true state); docs/models.md, 'Estimator error'.",
        choices=("px4", "px4_fit", "ideal")))
    a_scale: float | None = field(default=None, metadata=spec(
        "Multiply every N(0,1) block of A by this factor (default 1: the paper's A).", gt=0.0, le=BIG_GAIN))
    a_spectral_radius: float | None = field(default=None, metadata=spec(
        "Rescale A so that its spectral radius is exactly this value (exclusive with a_scale).", gt=0.0, le=BIG_GAIN))
    b_scale: float = field(default=1.0, metadata=spec("Multiply every N(0,1) block B_m by this factor.", ge=SMALL,
                                                      le=BIG_GAIN))
    plant_noise_var: float = field(default=1e-5, metadata=spec("Variance of each entry of the plant noise w_m(t).",
                                                               ge=0.0, le=BIG))
    x0: float | tuple[float, ...] = field(default=1.0, metadata=spec(
        "Paper model: initial state x_m(0) of every follower, one value for all 9 entries or 9 values (flying"
        " followers start hovering at their targets' height over their homes).", length=STATE_DIM, ge=-BIG, le=BIG))
    r0: float | tuple[float, ...] = field(default=100.0, metadata=spec(
        "Paper model: initial target r_m(0) of every follower, one value for all 9 entries or 9 values (flying"
        " followers: formation_origin_m and formation_velocity_mps).", length=STATE_DIM, ge=-BIG, le=BIG))
    target_gain: float = field(default=1.0, metadata=spec("Target transition G = target_gain * I (the paper: 1).",
                                                          gt=0.0, le=BIG_GAIN))
    matrices: str | None = field(default=None, metadata=spec(
        "Path of an .npz with the model's blocks a_self, a_next, b (each (M, 9, 9)) instead of random draws,"
        " e.g. written by `swarm identify`; relative to the scenario file."))
    formation_origin_m: tuple[float, ...] = field(default=(0.0, 0.0, -2.5), metadata=spec(
        "Flying followers: where the formation's reference point is at slot 0, NED in the shared frame about"
        " sim.home_* (follower m's target is this plus its home's offset, sim.spacing_m * (m - 1) east).",
        unit="m", length=3, ge=-1e5, le=1e5))
    formation_velocity_mps: tuple[float, ...] = field(default=(0.0, 0.0, 0.0), metadata=spec(
        "Flying followers: constant NED velocity of the formation target (r(t+1) moves the target positions by"
        " slot_ms times this; the target's velocity entries carry it).", unit="m/s", length=3, ge=-100.0, le=100.0))

    def _check(self):
        if self.a_scale is not None and self.a_spectral_radius is not None:
            yield "a_spectral_radius", "set either a_scale or a_spectral_radius, not both"
        if self.model != "paper" and self.target_gain != 1.0:
            yield "target_gain", f"is {self.target_gain:g}, but a formation target of flying followers moves at" \
                                 " formation_velocity_mps (target_gain must be 1)"
