"""What the follower believes about its height, and where its home is, as PX4's estimator and commander report it.

Three things real PX4 SITL showed (measured on a70a5583, SIH; docs/px4-reference.md, "Frames and home"):

- the local NED frame is centred on the estimator's origin (GPS_GLOBAL_ORIGIN), not on home: the origin was
  0.35 m below the ground, so a vehicle on the ground reports local z of about -0.35 (``origin_below_ground_m``);
- the estimate of height wanders: local z on the ground had a standard deviation of 0.10 m, 2-s means spread
  over 0.45 m; the vehicle flies its estimate (``height_error_m``: a first-order Gauss-Markov process with time
  constant ``height_error_tau_s``, sampled every tenth of it and interpolated, so that it drifts smoothly);
- HOME_POSITION's altitude is re-set from the GNSS altitude while the vehicle is landed and disarmed (and set
  to the current position at arming): after a flight it took 47 values in 30 s, between 487.9 and 490.9 m over
  a 489.4 m ground, its z moving with it (``home_alt_noise_m``, ``home_reset_s``).

Frames: the physics works about the follower's home at its ground (z_phys = 0 on the ground).  The estimator's
frame is shifted by ``d`` (the origin's depth below the ground) and carries the error ``e``:
``z_est = z_phys - d + e``; a setpoint or target z in the estimator's frame is flown at
``z_phys = z - (e - d)``.  With every key 0 (the defaults) the frames coincide and home is the ground, as before.
Pure: the random draws come from the ``numpy.random.Generator`` given, times are arguments.
"""
from __future__ import annotations

import math

import numpy as np


class Estimator:
    def __init__(self, ground_alt_m: float, origin_below_ground_m: float = 0.0, height_error_m: float = 0.0,
                 height_error_tau_s: float = 10.0, home_alt_noise_m: float = 0.0, home_reset_s: float = 1.0,
                 rng: np.random.Generator | None = None):
        self.ground_alt = float(ground_alt_m)
        self.depth = float(origin_below_ground_m)
        self.sigma, self.tau = float(height_error_m), float(height_error_tau_s)
        self.home_noise, self.home_reset_s = float(home_alt_noise_m), float(home_reset_s)
        self.rng = rng if rng is not None else np.random.default_rng(0)
        # the error is a Gauss-Markov process sampled every tau / 10 and interpolated linearly in between (smooth,
        # as an estimator's drift is): knots (t0, e0) and (t1, e1)
        self._knot_s = self.tau / 10.0
        e0 = self.sigma * float(self.rng.standard_normal()) if self.sigma > 0 else 0.0
        self._knots = (0.0, e0, self._knot_s, self._next_knot(e0))
        self.error = e0
        self.home_alt = self.ground_alt  # reported HOME_POSITION altitude (AMSL)
        self.home_updates = 0
        self._next_reset = self._draw_reset(0.0)

    @property
    def active(self) -> bool:
        return self.depth != 0.0 or self.sigma > 0.0 or self.home_noise > 0.0

    @property
    def origin_alt(self) -> float:
        """GPS_GLOBAL_ORIGIN's altitude (AMSL): the centre of the local frame."""
        return self.ground_alt - self.depth

    @property
    def home_z(self) -> float:
        """HOME_POSITION.z: the reported home in the local frame."""
        return self.origin_alt - self.home_alt

    def z_est(self, z_phys: float) -> float:
        return z_phys - self.depth + self.error

    def z_phys(self, z_est: float) -> float:
        """Where the vehicle flies a target ``z_est`` of the estimator's frame."""
        return z_est + self.depth - self.error

    def alt_est(self, z_phys: float) -> float:
        """The AMSL altitude the follower reports for a true ``z_phys``."""
        return self.origin_alt - self.z_est(z_phys)

    def _next_knot(self, e: float) -> float:
        if self.sigma <= 0:
            return 0.0
        a = math.exp(-self._knot_s / self.tau)
        return a * e + self.sigma * math.sqrt(1.0 - a * a) * float(self.rng.standard_normal())

    def step(self, now: float, on_ground_disarmed: bool) -> None:
        if self.sigma > 0:
            t0, e0, t1, e1 = self._knots
            while now >= t1:
                t0, e0, t1, e1 = t1, e1, t1 + self._knot_s, self._next_knot(e1)
            self._knots = (t0, e0, t1, e1)
            self.error = e0 + (e1 - e0) * (now - t0) / (t1 - t0)
        if self.home_noise > 0 and on_ground_disarmed and now >= self._next_reset:
            self.home_alt = self.ground_alt + self.home_noise * float(self.rng.standard_normal())
            self.home_updates += 1
            self._next_reset = self._draw_reset(now)

    def set_home_here(self, z_phys: float) -> None:
        """PX4 sets home at arming, to the current (estimated) position."""
        if self.active:
            self.home_alt = self.alt_est(z_phys)
            self.home_updates += 1

    def _draw_reset(self, now: float) -> float:
        if self.home_noise <= 0:
            return math.inf
        return now + float(self.rng.exponential(self.home_reset_s))
