"""What a quadrotor's state estimator gets wrong: PX4 EKF2's error, as a seeded Gauss-Markov process.

PX4's controllers and its telemetry see EKF2's estimate, not the vehicle's state.  On PX4 SITL (SIH) the
difference, measured against SIH's ground truth (``bench/px4_calibrate.py``, ``docs/data/px4_calibration.json``,
docs/models.md "Estimator error"), is slow and large: 0.1-0.4 m in position and 0.1-0.3 m/s in velocity, the two
strongly correlated, with correlation times of seconds; the body rates carry a fast gyro error.  Here that error
is a linear Gaussian process:

- per NED axis, ``e = (position error, velocity error)`` with ``de/dt = F e + w`` (``w`` white, intensity ``Q``):
  a damped second-order process fitted to PX4's error (stationary covariance ``P``: ``F P + P F^T + Q = 0``);
- per body axis, an Ornstein-Uhlenbeck body-rate error (``rate_std``, ``rate_tau_s``).

It is advanced exactly on a fixed grid of ``h`` seconds (``e(k+1) = A e(k) + L n(k)``, ``A = expm(F h)``,
``L L^T = P - A P A^T``, ``n`` standard normal) from the stationary distribution, so its statistics do not depend
on ``h``.  The draws of follower ``f`` (0-based) come from its own stream of the scenario's root seed
(``swarm_scenario.draws.follower_generator(seed, "estimator_error", f)``), one ``(9,)`` normal vector per grid step
and one for the start: what a follower gets depends on the seed, its number and the time only, not on which
process hosts it or how the time is cut into steps.  Pure: no clock, no I/O; randomness from those generators.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm_scenario.draws import follower_generator

STREAM = "estimator_error"
CHUNK = 256  # grid steps of normals drawn at once per follower (numpy fills in C order: equal to one by one)


@dataclass(frozen=True)
class AxisError:
    """One NED axis: ``d/dt (e_p, e_v) = F (e_p, e_v) + w``, ``w`` white with intensity ``Q`` (``E w w^T = Q dt``).

    The stationary covariance ``P`` solves ``F P + P F^T + Q = 0`` (:attr:`covariance`, :attr:`std_p`, ...)."""

    f: tuple[float, float, float, float]
    """F row-major ``(f_pp, f_pv, f_vp, f_vv)`` [1/s, -, 1/s^2, 1/s]."""
    q: tuple[float, float, float]
    """Q as ``(q_pp, q_pv, q_vv)`` [m^2/s, m^2/s^2, m^2/s^3], symmetric positive semi-definite."""

    @property
    def f_matrix(self) -> np.ndarray:
        return np.array(self.f, dtype=float).reshape(2, 2)

    @property
    def q_matrix(self) -> np.ndarray:
        return np.array([[self.q[0], self.q[1]], [self.q[1], self.q[2]]], dtype=float)

    @property
    def covariance(self) -> np.ndarray:
        """Stationary covariance of ``(e_p, e_v)``."""
        from scipy.linalg import solve_continuous_lyapunov

        p = solve_continuous_lyapunov(self.f_matrix, -self.q_matrix)
        return 0.5 * (p + p.T)

    @property
    def std_p(self) -> float:
        """Stationary std of the position error [m]."""
        return math.sqrt(self.covariance[0, 0])

    @property
    def std_v(self) -> float:
        """Stationary std of the velocity error [m/s]."""
        return math.sqrt(self.covariance[1, 1])

    @property
    def corr(self) -> float:
        """Correlation of the position and the velocity error."""
        c = self.covariance
        return float(c[0, 1] / math.sqrt(c[0, 0] * c[1, 1])) if c[0, 0] > 0 and c[1, 1] > 0 else 0.0


@dataclass(frozen=True)
class EstimatorError:
    """The estimator-error model of a quadrotor (defaults: ``PX4_SIH``; units in the fields)."""

    north: AxisError
    east: AxisError
    down: AxisError
    rate_std: tuple[float, float, float]
    """Std of the body-rate error, roll / pitch / yaw [rad/s]."""
    rate_tau_s: tuple[float, float, float]
    """Correlation time of the body-rate error [s]."""

    def __post_init__(self):
        bad = []
        for name in ("north", "east", "down"):
            ax: AxisError = getattr(self, name)
            if len(ax.f) != 4 or len(ax.q) != 3 or not all(map(math.isfinite, (*ax.f, *ax.q))):
                bad.append(f"{name}: f needs 4 and q 3 finite values")
                continue
            eig = np.linalg.eigvals(ax.f_matrix)
            if not np.all(np.real(eig) < 0):
                bad.append(f"{name}: F is not stable (eigenvalues {np.round(eig, 4).tolist()})")
            if np.min(np.linalg.eigvalsh(ax.q_matrix)) < 0:
                bad.append(f"{name}: Q is not positive semi-definite (eigenvalues "
                           f"{np.round(np.linalg.eigvalsh(ax.q_matrix), 8).tolist()})")
        if len(self.rate_std) != 3 or len(self.rate_tau_s) != 3 or min(self.rate_std) < 0 or min(self.rate_tau_s) <= 0:
            bad.append("rate_std (>= 0) and rate_tau_s (> 0) need three values each")
        if bad:
            raise ValueError("invalid EstimatorError: " + "; ".join(bad))

    def scaled(self, north: float, east: float, down: float) -> "EstimatorError":
        """The same process with each NED axis's error ``k`` times larger (``Q`` times ``k^2``: the covariance scales
        by ``k^2``, the correlations and times do not); the body-rate error unchanged."""
        def axis(ax: AxisError, k: float) -> AxisError:
            return AxisError(f=ax.f, q=tuple(q * k * k for q in ax.q))

        return EstimatorError(axis(self.north, north), axis(self.east, east), axis(self.down, down),
                              self.rate_std, self.rate_tau_s)

    def transition(self, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(A, L, S)`` (9 x 9 each) over a step of ``h`` seconds, in the layout ``[p (3), v (3), rates (3)]``:
        ``e(k+1) = A e(k) + L n(k)``; ``S S^T`` is the stationary covariance (``e(0) = S n``).  All three are
        block-diagonal (a 2 x 2 block per NED axis on rows and columns ``(i, 3 + i)``, a scalar per rate)."""
        from scipy.linalg import expm

        if not h > 0:
            raise ValueError(f"h must be > 0, got {h}")
        a, l_, s = np.zeros((9, 9)), np.zeros((9, 9)), np.zeros((9, 9))
        for i, ax in enumerate((self.north, self.east, self.down)):
            idx = np.ix_((i, 3 + i), (i, 3 + i))
            ai, cov = expm(ax.f_matrix * h), ax.covariance
            a[idx], l_[idx], s[idx] = ai, _psd_factor(cov - ai @ cov @ ai.T), _psd_factor(cov)
        for j in range(3):
            r = math.exp(-h / self.rate_tau_s[j])
            a[6 + j, 6 + j] = r
            l_[6 + j, 6 + j] = self.rate_std[j] * math.sqrt(1.0 - r * r)
            s[6 + j, 6 + j] = self.rate_std[j]
        return a, l_, s


def _psd_factor(m: np.ndarray) -> np.ndarray:
    """``L`` with ``L L^T = m`` for a symmetric positive semi-definite 2 x 2 ``m`` (eigen-decomposition: a zero
    std is allowed, where a Cholesky factor is not)."""
    w, v = np.linalg.eigh(0.5 * (m + m.T))
    return v * np.sqrt(np.clip(w, 0.0, None))


#: PX4 EKF2 on SIH (PX4 main a70a5583931d, quadrotor x, defaults), measured by bench/px4_calibrate.py: the fit to
#: the error's own statistics, pooled over the vehicles and flights of docs/data/px4_calibration.json ("model"),
#: which a test keeps equal to these (``swarm.estimator = "px4_fit"``).
PX4_SIH_FIT = EstimatorError(
    north=AxisError(f=(-0.694, 0.511, -0.753, 0.374), q=(0.00151, 0.0024, 0.00692)),
    east=AxisError(f=(-0.608, 0.452, -0.517, 0.177), q=(0.00304, 0.00705, 0.0261)),
    down=AxisError(f=(-0.229, 0.569, -0.0815, -0.0487), q=(0.00472, 0.00389, 0.00911)),
    rate_std=(0.0823, 0.0411, 0.0174),
    rate_tau_s=(0.00648, 0.00657, 0.00588),
)

#: How much larger the error must be, per NED axis, for `swarm sim`'s closed loop to wander in hover as much as
#: PX4's does in the leader's view (the estimate against the setpoint): PX4's std over the fit's, on the same
#: calibration flight (docs/data/px4_calibration.json ``closed_loop_scale``; the closed loop is linear in the
#: error's size, checked there).  Drawn independently of the motion, the fitted error moves the vehicle less than
#: EKF2's does (docs/models.md, "Estimator error"): the estimate wanders 60 % of PX4's variance east.
CLOSED_LOOP_SCALE = (1.093, 1.328, 1.063)

#: The default (``swarm.estimator = "px4"``): the fit, scaled so that the closed loop matches PX4's in hover.
PX4_SIH = PX4_SIH_FIT.scaled(*CLOSED_LOOP_SCALE)

#: ``swarm.estimator`` -> model (``ideal``: none).
ESTIMATORS = {"px4": PX4_SIH, "px4_fit": PX4_SIH_FIT, "ideal": None}


class EstimatorNoise:
    """The error process of K vehicles (followers ``followers`` of root ``seed``) on a grid of ``h`` seconds."""

    def __init__(self, model: EstimatorError, h: float, seed: int, followers):
        self.model, self.h = model, float(h)
        self.followers = [int(f) for f in followers]
        a, l_, s = model.transition(self.h)
        self._a, self._l = _blocks(a), _blocks(l_)
        self._gens = [follower_generator(seed, STREAM, f) for f in self.followers]
        self._buf = np.empty((len(self._gens), CHUNK, 9))
        self._pos = CHUNK
        self.index = 0  # grid step of the current value
        self.value = _apply(_blocks(s), self._draw())  # (9, K): stationary start

    def _draw(self) -> np.ndarray:
        if self._pos == CHUNK:
            for k, g in enumerate(self._gens):
                self._buf[k] = g.standard_normal((CHUNK, 9))
            self._pos = 0
        n = self._buf[:, self._pos, :].T
        self._pos += 1
        return n

    def at(self, index: int) -> np.ndarray:
        """The error (9, K) ``[p, v, rates]`` at grid step ``index`` (>= the current one), a view: do not modify."""
        if index < self.index:
            raise ValueError(f"estimator error: grid step {index} asked after {self.index}")
        while self.index < index:
            self.value = _apply(self._a, self.value) + _apply(self._l, self._draw())
            self.index += 1
        return self.value


def _blocks(m: np.ndarray) -> tuple[np.ndarray, ...]:
    """A block-diagonal ``transition`` matrix as (3, 1) columns: pp, pv, vp, vv of the axes, and the rates'."""
    i = np.arange(3)
    return tuple(v[:, None] for v in (m[i, i], m[i, 3 + i], m[3 + i, i], m[3 + i, 3 + i], m[6 + i, 6 + i]))


def _apply(b: tuple[np.ndarray, ...], x: np.ndarray) -> np.ndarray:
    """``M x`` for ``b = _blocks(M)`` and ``x`` (9, K), elementwise (no BLAS: every column's result is the same
    bit for bit whatever K, so a follower draws the same error alone or hosted with others)."""
    pp, pv, vp, vv, ww = b
    p, v = x[0:3], x[3:6]
    return np.concatenate([pp * p + pv * v, vp * p + vv * v, ww * x[6:9]])
