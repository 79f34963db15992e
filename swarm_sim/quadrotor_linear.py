"""Linearisation of the PX4-style quadrotor about hover, and a 9-state (A, B) a leader can use.

The leader's follower state is the paper's 9-vector ``x9 = [p (3), v (3), omega (3)]`` and its
input the nine setpoint fields ``u = [p_sp (3), v_sp (3), a_ff (3)]`` (NED, all set, yaw held at
0), held over a slot of ``slot_s`` seconds (zero-order hold, as PX4 holds the last setpoint).

1. Full order.  The closed loop of :mod:`swarm_sim.quadrotor` (continuous-time limit,
   :func:`~swarm_sim.quadrotor.closed_loop_field`) has n = 25 states in tangent coordinates::

       z = [p (3), v (3), theta (3), omega (3), thrust (1), torque (3), vel_int (3), vel_dot (3), rate_int (3)]

   with the attitude ``q = (sqrt(1 - |theta/2|^2), theta/2)`` about the level, north-facing trim.
   ``a_cont`` (25, 25) and ``b_cont`` (25, 9) are central-difference Jacobians at hover;
   ``a_full, b_full`` the exact ZOH discretisation ``expm([[A, B], [0, 0]] slot_s)``; ``c_out``
   (9, 25) picks x9.  The dynamics are invariant to shifting p and p_sp together, so the model
   holds in absolute coordinates: ``z(t+1) = a_full z(t) + b_full u(t)`` with no offset.

2. Reduced.  ``x9(t+1) ~= a x9(t) + b u(t)`` with a, b (9, 9): the least-squares fit
   .. math:: \\min_{a, b} \\sum_t \\| x_9(t+1) - a x_9(t) - b u(t) \\|^2
   over trajectories of the full-order discrete model under the random setpoint excitation of
   :class:`Excitation` (hidden states evolve freely, so the fit averages their effect the way the
   leader will meet it), subject to exact translation invariance ``a[:, :3] + b[:, :3] = [I; 0; 0]``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from .quadrotor import (ACT, P, Q, RATE_INT, STATE_SIZE, V, VEL_DOT, VEL_INT, W, Constants, QuadrotorBatch,
                        QuadrotorParams, Target, closed_loop_field, prepare)

STATE_NAMES = ("p_N", "p_E", "p_D", "v_N", "v_E", "v_D", "theta_x", "theta_y", "theta_z", "omega_x", "omega_y",
               "omega_z", "thrust", "torque_x", "torque_y", "torque_z", "vel_int_N", "vel_int_E", "vel_int_D",
               "vel_dot_N", "vel_dot_E", "vel_dot_D", "rate_int_x", "rate_int_y", "rate_int_z")
INPUT_NAMES = ("x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz")
N_FULL, N_IN = len(STATE_NAMES), len(INPUT_NAMES)
OUTPUT_INDEX = np.array([0, 1, 2, 3, 4, 5, 9, 10, 11])
GROUPS = ("position [m]", "velocity [m/s]", "body rate [rad/s]")


@dataclass(frozen=True)
class Excitation:
    """Random setpoint sequences used to fit and to score the reduced model (per slot, per axis)."""

    position_std_m: float = 0.5
    """A new position setpoint is the current position plus N(0, std^2) [m]."""
    velocity_std_m_s: float = 0.5
    """Velocity feed-forward ~ N(0, std^2) [m/s]."""
    acceleration_std_m_s2: float = 0.5
    """Acceleration feed-forward ~ N(0, std^2) [m/s^2]."""
    hold_probability: float = 0.5
    """Probability that a slot keeps the previous setpoint (the leader did not transmit)."""
    trajectories: int = 64
    """Independent trajectories, each from the hover trim."""
    slots: int = 200
    """Slots per trajectory."""

    def draw(self, rng: np.random.Generator, position: np.ndarray, previous: np.ndarray | None) -> np.ndarray:
        """Next setpoints (K, 9) given the current positions (K, 3) and the previous setpoints."""
        k = position.shape[0]
        fresh = np.concatenate([position + self.position_std_m * rng.standard_normal((k, 3)),
                                self.velocity_std_m_s * rng.standard_normal((k, 3)),
                                self.acceleration_std_m_s2 * rng.standard_normal((k, 3))], axis=1)
        if previous is None:
            return fresh
        keep = rng.random(k) < self.hold_probability
        return np.where(keep[:, None], previous, fresh)


@dataclass(frozen=True)
class PredictionError:
    """RMS prediction errors of x9 per group (position m, velocity m/s, body rate rad/s), shapes (3,).

    ``one_step`` over all slots; ``horizon`` over every step of open-loop runs of ``horizon_slots``
    slots from the true state.  ``one_step_scale`` is the RMS one-slot change of x9 (the error of
    predicting "no change"), ``horizon_scale`` the RMS deviation from the run's start state.
    """

    one_step: np.ndarray
    horizon: np.ndarray
    one_step_scale: np.ndarray
    horizon_scale: np.ndarray
    horizon_slots: int

    def table(self) -> str:
        """A small text table (for reports)."""
        n = self.horizon_slots
        rows = [f"{g:18s} one-step {o:.2e} (scale {os:.2e})  {n}-step {h:.2e} (scale {hs:.2e})"
                for g, o, os, h, hs in zip(GROUPS, self.one_step, self.one_step_scale, self.horizon,
                                           self.horizon_scale)]
        return "\n".join(rows)


@dataclass(frozen=True)
class Linearization:
    """Hover linearisation of the closed loop (module docstring); shapes in brackets."""

    params: QuadrotorParams
    slot_s: float
    a_cont: np.ndarray  # (25, 25) continuous Jacobian df/dz
    b_cont: np.ndarray  # (25, 9) continuous Jacobian df/du
    a_full: np.ndarray  # (25, 25) ZOH discretisation at slot_s
    b_full: np.ndarray  # (25, 9)
    c_out: np.ndarray  # (9, 25) z -> x9
    a: np.ndarray  # (9, 9) reduced
    b: np.ndarray  # (9, 9) reduced
    fit_error: PredictionError  # reduced vs full-order linear model, on fresh excitation

    def predict(self, x9: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Reduced one-slot prediction ``x9 a^T + u b^T`` for stacks (K, 9)."""
        return x9 @ self.a.T + u @ self.b.T


def to_full(z: np.ndarray, params: QuadrotorParams) -> np.ndarray:
    """Tangent states z (K, 25) -> closed-loop states (26, K) of :mod:`swarm_sim.quadrotor`."""
    k = z.shape[0]
    x = np.zeros((STATE_SIZE, k))
    x[P], x[V], x[W] = z[:, 0:3].T, z[:, 3:6].T, z[:, 9:12].T
    half = 0.5 * z[:, 6:9]
    x[Q] = np.concatenate([np.sqrt(1.0 - np.sum(half * half, axis=1))[:, None], half], axis=1).T
    x[ACT] = z[:, 12:16].T
    x[ACT.start] += params.mass_kg * params.gravity_m_s2
    x[VEL_INT], x[VEL_DOT], x[RATE_INT] = z[:, 16:19].T, z[:, 19:22].T, z[:, 22:25].T
    return x


def to_tangent(x: np.ndarray, params: QuadrotorParams) -> np.ndarray:
    """Inverse of :func:`to_full` for states (26, K) near the north-facing trim -> (K, 25)."""
    q = x[Q] * np.sign(x[Q][0])
    act = x[ACT].copy()
    act[0] -= params.mass_kg * params.gravity_m_s2
    return np.concatenate([x[P], x[V], 2.0 * q[1:], x[W], act, x[VEL_INT], x[VEL_DOT], x[RATE_INT]]).T


def _field(params: QuadrotorParams, z: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Tangent-coordinate vector field dz/dt (K, 25) at states z (K, 25) and inputs u (K, 9)."""
    k = z.shape[0]
    c = Constants(params, k)
    on = np.ones(k, dtype=bool)
    sp = prepare(c, Target.from_fields(u, yaw=0.0), on, on, ~on)
    x = to_full(z, params)
    dx = closed_loop_field(c, x, sp)
    dtheta = 2.0 * dx[Q][1:]  # d/dt (2 vec q) about the identity trim
    return np.concatenate([dx[P], dx[V], dtheta, dx[W], dx[ACT], dx[VEL_INT], dx[VEL_DOT], dx[RATE_INT]]).T


def jacobians(params: QuadrotorParams, step: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Central-difference Jacobians (A (25, 25), B (25, 9)) of the closed loop at hover.

    All 2 (25 + 9) perturbed points are evaluated as one batch.
    """
    n = N_FULL + N_IN
    eye = np.eye(n) * step
    pts = np.concatenate([eye, -eye])
    f = _field(params, pts[:, :N_FULL], pts[:, N_FULL:])
    jac = ((f[:n] - f[n:]) / (2.0 * step)).T  # (25, 34)
    return jac[:, :N_FULL], jac[:, N_FULL:]


def discretize(a: np.ndarray, b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation via the matrix exponential of ``[[A, B], [0, 0]] dt``."""
    n, m = b.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n], aug[:n, n:] = a, b
    e = scipy.linalg.expm(aug * dt)
    return e[:n, :n], e[:n, n:]


def _rollout_linear(a_full, b_full, excitation: Excitation, rng: np.random.Generator):
    """Trajectories of the full-order model: z (T+1, K, 25), u (T, K, 9)."""
    k, t = excitation.trajectories, excitation.slots
    z = np.zeros((t + 1, k, N_FULL))
    u = np.zeros((t, k, N_IN))
    prev = None
    for i in range(t):
        u[i] = prev = excitation.draw(rng, z[i][:, 0:3], prev)
        z[i + 1] = z[i] @ a_full.T + u[i] @ b_full.T
    return z, u


def fit_reduced(x9: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares (a, b) from trajectories x9 (T+1, K, 9), u (T, K, 9), translation-invariant.

    Regressors ``[p - p_sp, v, omega, v_sp, a_ff]`` for the target ``x9(t+1) - E p_sp``
    (E = [I3; 0; 0]) enforce ``a[:, :3] + b[:, :3] = E`` exactly.
    """
    x0, x1, uu = x9[:-1].reshape(-1, 9), x9[1:].reshape(-1, 9), u.reshape(-1, 9)
    reg = np.concatenate([x0[:, :3] - uu[:, :3], x0[:, 3:], uu[:, 3:]], axis=1)  # (N, 15)
    y = x1.copy()
    y[:, :3] -= uu[:, :3]
    theta, *_ = np.linalg.lstsq(reg, y, rcond=None)  # (15, 9)
    theta = theta.T
    a = np.concatenate([theta[:, :3], theta[:, 3:9]], axis=1)
    b = np.concatenate([-theta[:, :3], theta[:, 9:15]], axis=1)
    b[:3, :3] += np.eye(3)
    return a, b


def _errors(x9_true: np.ndarray, u: np.ndarray, one_step_pred, run, horizon: int) -> PredictionError:
    """Score predictions on trajectories x9_true (T+1, K, 9) under inputs u (T, K, 9)."""
    t = u.shape[0]
    d1 = one_step_pred(x9_true[:-1], u) - x9_true[1:]
    inc = x9_true[1:] - x9_true[:-1]
    errs, devs = [], []
    for start in range(0, t - horizon + 1, horizon):
        pred = run(start, horizon)  # (horizon, K, 9) for slots start+1 .. start+horizon
        true = x9_true[start + 1: start + horizon + 1]
        errs.append(pred - true)
        devs.append(true - x9_true[start][None])
    e, d = np.concatenate(errs), np.concatenate(devs)

    def group_rms(a):
        return np.sqrt(np.mean(a.reshape(-1, 3, 3) ** 2, axis=(0, 2)))

    return PredictionError(group_rms(d1), group_rms(e), group_rms(inc), group_rms(d), horizon)


def _reduced_run(lin_a, lin_b, x9_true, u):
    def run(start, horizon):
        x, out = x9_true[start], []
        for i in range(horizon):
            x = x @ lin_a.T + u[start + i] @ lin_b.T
            out.append(x)
        return np.stack(out)
    return run


def linearize_hover(params: QuadrotorParams, slot_s: float, *, excitation: Excitation = Excitation(),
                    rng: np.random.Generator | None = None, horizon: int = 50) -> Linearization:
    """Full-order and reduced hover linearisation for slots of ``slot_s`` seconds.

    ``rng`` drives the fit's excitation (default: a fixed PCG64 seed 0, so the result is
    deterministic); ``fit_error`` scores the reduced model against the full-order one on a second,
    independent set of trajectories.
    """
    if not slot_s > 0:
        raise ValueError(f"slot_s must be > 0, got {slot_s}")
    rng = rng if rng is not None else np.random.Generator(np.random.PCG64(0))
    a_c, b_c = jacobians(params)
    a_d, b_d = discretize(a_c, b_c, slot_s)
    c_out = np.zeros((9, N_FULL))
    c_out[np.arange(9), OUTPUT_INDEX] = 1.0
    z, u = _rollout_linear(a_d, b_d, excitation, rng)
    a, b = fit_reduced(z[..., OUTPUT_INDEX], u)
    zv, uv = _rollout_linear(a_d, b_d, excitation, rng)
    x9v = zv[..., OUTPUT_INDEX]
    err = _errors(x9v, uv, lambda x, uu: x @ a.T + uu @ b.T, _reduced_run(a, b, x9v, uv), horizon)
    return Linearization(params, slot_s, a_c, b_c, a_d, b_d, c_out, a, b, err)


def compare_with_nonlinear(lin: Linearization, *, excitation: Excitation = Excitation(),
                           rng: np.random.Generator | None = None, horizon: int = 50,
                           altitude_m: float = 50.0) -> tuple[PredictionError, PredictionError]:
    """Score the reduced and the full-order linear models against :class:`QuadrotorBatch`.

    ``excitation.trajectories`` vehicles start in the hover trim ``altitude_m`` above the ground
    and fly the excitation's setpoints (drawn from the nonlinear positions) for
    ``excitation.slots`` slots.  Returns ``(reduced, full_order)`` errors.
    """
    rng = rng if rng is not None else np.random.Generator(np.random.PCG64(1))
    prm, k, t = lin.params, excitation.trajectories, excitation.slots
    batch = QuadrotorBatch(prm, k)
    batch.reset(np.ones(k, dtype=bool), position=(0.0, 0.0, -altitude_m), in_flight=True)
    on = np.ones(k, dtype=bool)
    zs, us, prev = [to_tangent(batch.full_state().T, prm)], [], None
    for _ in range(t):
        prev = excitation.draw(rng, batch.position, prev)
        us.append(prev)
        batch.advance(lin.slot_s, Target.from_fields(prev, yaw=0.0), on, on)
        zs.append(to_tangent(batch.full_state().T, prm))
    z, u = np.stack(zs), np.stack(us)
    x9 = z[..., OUTPUT_INDEX]
    reduced = _errors(x9, u, lambda x, uu: x @ lin.a.T + uu @ lin.b.T, _reduced_run(lin.a, lin.b, x9, u), horizon)

    def full_run(start, h):
        zz, out = z[start], []
        for i in range(h):
            zz = zz @ lin.a_full.T + u[start + i] @ lin.b_full.T
            out.append(zz[:, OUTPUT_INDEX])
        return np.stack(out)

    def full_one(x_unused, uu):
        return (z[:-1] @ lin.a_full.T + uu @ lin.b_full.T)[..., OUTPUT_INDEX]

    return reduced, _errors(x9, u, full_one, full_run, horizon)
