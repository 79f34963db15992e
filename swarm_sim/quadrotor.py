"""A multicopter under PX4-style cascaded control, vectorised over a batch of K vehicles.

Pure core: arrays and time steps in, arrays out (no I/O, clock, global state or randomness).
Frames: world NED, body FRD, attitude quaternion ``q = (w, x, y, z)`` rotating body -> NED (the
columns of ``R(q)`` are the body axes in NED).  Internally the state of the batch is one
``(STATE_SIZE, K)`` array (rows contiguous, which is what makes numpy fast on small K)::

    rows  0:3  p [m]          3:6  v [m/s]        6:10  q            10:13 omega [rad/s] (FRD)
    row  13    thrust [N]    14:17 torque [N m] (both after the motor lag)
    rows 17:20 vel_int [m/s^2]   20:23 velocity-derivative filter [m/s^2]   23:26 rate_int [norm.]

Cascade (docs/models.md, "Quadrotor model"; the PX4 sources are cited there): position P ->
velocity PID (PositionControl.cpp) -> acceleration -> thrust vector with hover thrust, tilt
limit, vertical priority and anti-windup -> attitude P on the tilt-first quaternion error with
yaw weight (AttitudeControl.cpp) -> rate PID with integrator limits (RateControl.cpp) ->
normalised torque x ``torque_per_unit_nm`` -> first-order motor lag -> rigid body with linear
drag and a ground contact at D = ``ground_d_m``.

Time: like PX4's loops, the controller is sampled once per substep (``substep_s``, default 250
Hz) and its commands are held over the substep; the motor lag is integrated exactly and the rigid
body to second order.  :func:`closed_loop_field` is the continuous-time limit of the same law
(used by ``quadrotor_linear``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .quadrotor_params import G_STANDARD, QuadrotorParams, Target

__all__ = ["QuadrotorBatch", "QuadrotorParams", "Target"]

STATE_SIZE = 26
P, V, Q, W = slice(0, 3), slice(3, 6), slice(6, 10), slice(10, 13)
THRUST, TORQUE, ACT = 13, slice(14, 17), slice(13, 17)
VEL_INT, VEL_DOT, RATE_INT = slice(17, 20), slice(20, 23), slice(23, 26)


class Constants:
    """Gains and limits of :class:`QuadrotorParams` laid out as (3, K) arrays for K vehicles."""

    def __init__(self, p: QuadrotorParams, count: int):
        def rows(*v):
            return np.repeat(np.array(v, dtype=float)[:, None], count, axis=1)

        yaw_w = min(max(p.MC_YAW_WEIGHT, 0.0), 1.0)
        self.p, self.count = p, count
        self.kp = rows(p.MPC_XY_P, p.MPC_XY_P, p.MPC_Z_P)
        self.kv = rows(p.MPC_XY_VEL_P_ACC, p.MPC_XY_VEL_P_ACC, p.MPC_Z_VEL_P_ACC)
        self.ki = rows(p.MPC_XY_VEL_I_ACC, p.MPC_XY_VEL_I_ACC, p.MPC_Z_VEL_I_ACC)
        self.kd = rows(p.MPC_XY_VEL_D_ACC, p.MPC_XY_VEL_D_ACC, p.MPC_Z_VEL_D_ACC)
        self.att_p = rows(p.MC_ROLL_P, p.MC_PITCH_P, p.MC_YAW_P / yaw_w if yaw_w > 1e-4 else p.MC_YAW_P)
        self.rate_max = np.radians(rows(p.MC_ROLLRATE_MAX, p.MC_PITCHRATE_MAX, p.MC_YAWRATE_MAX))
        self.rate_p = rows(p.MC_ROLLRATE_P, p.MC_PITCHRATE_P, p.MC_YAWRATE_P)
        self.rate_i = rows(p.MC_ROLLRATE_I, p.MC_PITCHRATE_I, p.MC_YAWRATE_I)
        self.rate_d = rows(p.MC_ROLLRATE_D, p.MC_PITCHRATE_D, p.MC_YAWRATE_D)
        self.rate_int_lim = rows(p.MC_RR_INT_LIM, p.MC_PR_INT_LIM, p.MC_YR_INT_LIM)
        self.inertia = rows(*p.inertia_kg_m2)
        self.angular_drag = p.angular_drag_nm_per_rad_s
        self.inv_inertia = 1.0 / self.inertia
        self.torque_unit = rows(*p.torque_per_unit_nm)
        self.torque_max = rows(*p.max_torque_nm)
        self.thrust_max = p.thrust_max_n
        tilt = math.radians(p.MPC_TILTMAX_AIR)
        self.cos_tilt, self.sin_tilt = math.cos(tilt), math.sin(tilt)
        self.tan2_tilt_g2 = (math.tan(tilt) * G_STANDARD) ** 2
        self.veld_w = 2 * math.pi * p.MPC_VELD_LP
        self.weight = p.mass_kg * p.gravity_m_s2
        self.vxy2 = p.MPC_XY_VEL_MAX ** 2
        self.vz_up, self.vz_dn = np.float64(-p.MPC_Z_VEL_MAX_UP), np.float64(p.MPC_Z_VEL_MAX_DN)
        self.kappa_scale = p.MPC_THR_HOVER / G_STANDARD ** 2
        self.thr_max2 = p.MPC_THR_MAX ** 2
        self.kappa_min = -p.MPC_THR_MIN / G_STANDARD  # kappa below this: tz = kappa g < -MPC_THR_MIN
        self.arw_over_g = 2.0 / p.MPC_XY_VEL_P_ACC / G_STANDARD
        self.half_yaw_weight = 0.5 * yaw_w
        self.neg_rate_max, self.neg_torque_max = -self.rate_max, -self.torque_max
        self.neg_rate_int_lim = -self.rate_int_lim
        self.i_factor_scale = 1.0 / math.radians(400.0) ** 2


@dataclass
class Setpoints:
    """A :class:`Target` prepared for the controller: zero-filled (3, K) rows plus masks."""

    vel: np.ndarray  # (3, K) velocity setpoint / feed-forward, 0 where not set
    vel_base: np.ndarray  # (3, K) vel + kp * pos: the velocity setpoint is vel_base - kp * p
    acc: np.ndarray  # (3, K) acceleration setpoint / feed-forward, 0 where not set
    kp: np.ndarray  # (3, K) position gain where the position is set, else 0
    vel_mask: np.ndarray  # (3, K) 1 where the axis is velocity-controlled (position or velocity set)
    kv: np.ndarray  # (3, K) velocity P gain where velocity-controlled, else 0
    kd: np.ndarray  # (3, K) velocity D gain where velocity-controlled, else 0
    ki: np.ndarray  # (3, K) velocity I gain where velocity-controlled and flying, else 0
    rate_i: np.ndarray  # (3, K) rate I gain where flying and not landed, else 0
    cos_yaw: np.ndarray  # (K,) cos of the yaw setpoint (meaningless where not set)
    sin_yaw: np.ndarray  # (K,)
    yaw_set: np.ndarray  # (K,) bool
    yaw_rate: np.ndarray  # (1, K) rad/s, 0 where not set
    fly: np.ndarray  # (K,) bool: the cascade drives the motors
    idle_thrust: np.ndarray  # (K,) N, thrust command where not flying (idle when armed, else 0)
    all_yaw_set: bool = True
    all_fly: bool = True
    any_yaw_rate: bool = False


def prepare(c: Constants, target: Target, fly: np.ndarray, armed: np.ndarray, landed: np.ndarray) -> Setpoints:
    """Zero-filled setpoints and masks from ``target`` (invalid setpoints become "stop": velocity 0)."""
    pos, vel, acc = target.position.T, target.velocity.T, target.acceleration.T
    mp, mv, ma = np.isfinite(pos), np.isfinite(vel), np.isfinite(acc)
    valid = (mp | mv | ma).all(axis=0) & (mp[0] == mp[1]) & (mv[0] == mv[1]) & (ma[0] == ma[1])
    yaw, yaw_rate = target.yaw, target.yaw_rate
    if not valid.all():
        bad = ~valid
        mp, mv, ma = mp & valid, mv | bad, ma & valid
        vel = np.where(bad, 0.0, vel)
        yaw, yaw_rate = np.where(bad, np.nan, yaw), np.where(bad, np.nan, yaw_rate)
    vmask = (mp | mv).astype(float)
    yaw_set = np.isfinite(yaw)
    yaw_rate = np.where(np.isfinite(yaw_rate), yaw_rate, 0.0)
    y0 = np.where(yaw_set, yaw, 0.0)
    on = fly.astype(float)
    kp, vel = c.kp * mp, np.where(mv, vel, 0.0)
    return Setpoints(
        vel=vel, vel_base=vel + kp * np.where(mp, pos, 0.0), acc=np.where(ma, acc, 0.0), kp=kp,
        vel_mask=vmask, kv=c.kv * vmask, kd=c.kd * vmask, ki=c.ki * vmask * on, rate_i=c.rate_i * (on * ~landed),
        cos_yaw=np.cos(y0), sin_yaw=np.sin(y0), yaw_set=yaw_set, yaw_rate=yaw_rate[None, :],
        fly=fly, idle_thrust=np.where(armed, c.p.MPC_THR_MIN * c.thrust_max, 0.0),
        all_yaw_set=bool(yaw_set.all()), all_fly=bool(fly.all()), any_yaw_rate=bool(yaw_rate.any()))


def _quadratic_map(terms: list[dict[tuple[int, int], float]], n: int, m: int) -> np.ndarray:
    """Constant matrix M with ``out = M @ (a b^T).reshape(n * m)`` for bilinear ``out``."""
    out = np.zeros((len(terms), n * m))
    for row, t in enumerate(terms):
        for (i, j), coef in t.items():
            out[row, i * m + j] += coef
    return out


# R(q) row-major (9,) from q q^T, q = (w, x, y, z)
_ROT = _quadratic_map([
    {(0, 0): 1, (1, 1): 1, (2, 2): -1, (3, 3): -1}, {(1, 2): 2, (0, 3): -2}, {(1, 3): 2, (0, 2): 2},
    {(1, 2): 2, (0, 3): 2}, {(0, 0): 1, (1, 1): -1, (2, 2): 1, (3, 3): -1}, {(2, 3): 2, (0, 1): -2},
    {(1, 3): 2, (0, 2): -2}, {(2, 3): 2, (0, 1): 2}, {(0, 0): 1, (1, 1): -1, (2, 2): -1, (3, 3): 1}], 4, 4)
# 0.5 q (x) (0, omega) from q omega^T
_QDOT = 0.5 * _quadratic_map([
    {(1, 0): -1, (2, 1): -1, (3, 2): -1}, {(0, 0): 1, (2, 2): 1, (3, 1): -1},
    {(0, 1): 1, (3, 0): 1, (1, 2): -1}, {(0, 2): 1, (1, 1): 1, (2, 0): -1}], 4, 3)
# a x b from a b^T
_CROSS = _quadratic_map([{(1, 2): 1, (2, 1): -1}, {(2, 0): 1, (0, 2): -1}, {(0, 1): 1, (1, 0): -1}], 3, 3)


def rotation(q: np.ndarray) -> np.ndarray:
    """R(q) as (3, 3, K) for quaternions (4, K) w-x-y-z (unit), body -> NED."""
    k = q.shape[1]
    return (_ROT @ (q[:, None, :] * q[None, :, :]).reshape(16, k)).reshape(3, 3, k)


def _constrain_xy(v0: np.ndarray, v1: np.ndarray, vmax: float) -> np.ndarray:
    """PX4 ControlMath::constrainXY on (2, K): limit |v0 + v1| to vmax, keeping v0 first."""
    s = v0 + v1
    ns, n0, n1 = (np.sqrt(np.sum(a * a, axis=0)) for a in (s, v0, v1))
    with np.errstate(divide="ignore", invalid="ignore"):
        u0, u1 = v0 / n0, v1 / n1
        m = np.sum(u1 * v0, axis=0)
        general = v0 + u1 * (-m + np.sqrt(np.maximum(m * m - (n0 * n0 - vmax * vmax), 0.0)))
    same = np.sqrt(np.sum((v1 - v0) ** 2, axis=0)) < 1e-3
    return np.select([ns <= vmax, n0 >= vmax, same, n0 < 1e-3], [s, u0 * vmax, u0 * vmax, u1 * vmax], general)


def control(c: Constants, x: np.ndarray, sp: Setpoints, r: np.ndarray, ang_acc: np.ndarray,
            est: np.ndarray | None = None):
    """One evaluation of the whole cascade at state ``x`` (26, K) with ``r = R(q)`` (3, 3, K).

    ``ang_acc`` (3, K) is the measured angular acceleration (rate D term); ``est`` (9, K), if given, the
    estimator's error ``[position, velocity, body rates]``, which the position, velocity and rate loops see
    on top of the state.  Returns the thrust command (K,) [N], torque command (3, K) [N m] and the rates of
    the velocity and rate integrators (3, K).
    """
    prm, g1, hover = c.p, G_STANDARD, c.p.MPC_THR_HOVER
    p_hat, v_hat, w_hat = (x[P], x[V], x[W]) if est is None else (x[P] + est[0:3], x[V] + est[3:6], x[W] + est[6:9])
    # --- PositionControl::_positionControl
    vel_sp = sp.vel_base - sp.kp * p_hat
    vx, vy, vz = vel_sp
    if (vx * vx + vy * vy).max() > c.vxy2:
        vel_sp[:2] = _constrain_xy(vel_sp[:2] - sp.vel[:2], sp.vel[:2], prm.MPC_XY_VEL_MAX)
    np.minimum(np.maximum(vz, c.vz_up, out=vz), c.vz_dn, out=vz)
    # --- _velocityControl + _accelerationControl
    err = vel_sp - v_hat
    acc = sp.kv * err
    acc += sp.vel_mask * x[VEL_INT]
    acc -= sp.kd * x[VEL_DOT]
    acc += sp.acc
    ax, ay, az = acc
    h2 = ax * ax + ay * ay
    kappa = (az - g1) * c.kappa_scale  # unlimited thrust setpoint = kappa * (-ax, -ay, g)
    t2 = kappa * kappa * (h2 + g1 * g1)
    # no tilt limit, no thrust limit and no vertical anti-windup active (|tz| > MPC_THR_MIN, |t| < MPC_THR_MAX)
    simple = kappa.max() < c.kappa_min and h2.max() <= c.tan2_tilt_g2 and t2.max() < c.thr_max2
    if simple:
        tx, ty, tz = -kappa * ax, -kappa * ay, kappa * g1
    else:
        tx, ty, tz, t2, tz_raw = _limited_thrust(c, ax, ay, az, h2)
        ez = err[2]  # vertical anti-windup, on the thrust before the vertical-priority saturation (as PX4)
        stop = ((tz_raw >= -prm.MPC_THR_MIN) & (ez >= 0)) | ((tz_raw <= -prm.MPC_THR_MAX) & (ez <= 0))
        err[2] = np.where(stop, 0.0, ez)
    # horizontal tracking anti-windup, only while the produced acceleration falls short of acc_sp
    if simple:  # produced acceleration = (ax, ay) (g - az) / g, az < g
        f = np.maximum(az, 0.0)
        f *= c.arw_over_g
        err[:2] -= f * acc[:2]
    else:
        px, py = tx * (g1 / hover), ty * (g1 / hover)
        short = h2 > px * px + py * py
        arw = 2.0 / prm.MPC_XY_VEL_P_ACC
        err[0] -= np.where(short, arw * (ax - px), 0.0)
        err[1] -= np.where(short, arw * (ay - py), 0.0)
    err *= sp.ki
    # --- thrustToAttitude + AttitudeControl::update (legacy law, MC_REF_FF = 0)
    tn = np.sqrt(t2)
    vecs = np.empty((2, 3, x.shape[1]))
    zx, zy, zz = vecs[1]
    inv = -1.0 / tn
    np.multiply(tx, inv, out=zx)  # desired body z in NED
    np.multiply(ty, inv, out=zy)
    np.multiply(tz, inv, out=zz)
    cy, sy = sp.cos_yaw, sp.sin_yaw
    if not sp.all_yaw_set:  # PX4: yaw setpoint NaN -> the current heading
        hh = np.sqrt(r[0, 0] * r[0, 0] + r[1, 0] * r[1, 0])
        cy, sy = np.where(sp.yaw_set, cy, r[0, 0] / hh), np.where(sp.yaw_set, sy, r[1, 0] / hh)
    np.multiply(cy, zz, out=vecs[0, 0])  # desired body x, unnormalised: y_C x body_z
    np.multiply(sy, zz, out=vecs[0, 1])
    vecs[0, 2] = -sy * zy - cy * zx
    (cx_, cy_, cz_), (b0, b1, b2) = np.einsum("vik,ijk->vjk", vecs, r)  # R^T x_d, R^T z_d
    a0 = b2 + 1.0
    kk = cz_ / a0
    half = np.arctan2(cy_ - kk * b1, cx_ - kk * b0)  # yaw error left after the tilt correction
    half *= c.half_yaw_weight
    c0, s3 = np.cos(half), np.sin(half)
    na = np.sqrt(2.0 / a0)  # 2 / |(1 + b2, -b1, b0)| for a unit b
    rate_sp = np.empty_like(vecs[1])  # 2 imag(q_tilt (x) q_yaw), q_tilt = (1 + b2, -b1, b0, 0)
    np.multiply(b0 * s3 - b1 * c0, na, out=rate_sp[0])
    np.multiply(b0 * c0 + b1 * s3, na, out=rate_sp[1])
    np.multiply(a0 * s3, na, out=rate_sp[2])
    rate_sp *= c.att_p
    if sp.any_yaw_rate:
        rate_sp += sp.yaw_rate * r[2]  # yaw-rate feed-forward about the NED z axis
    np.minimum(np.maximum(rate_sp, c.neg_rate_max, out=rate_sp), c.rate_max, out=rate_sp)
    # --- RateControl::update
    rate_sp -= w_hat  # the rate error from here on
    u = c.rate_p * rate_sp
    u += x[RATE_INT]
    u -= c.rate_d * ang_acc
    u *= c.torque_unit
    tq_cmd = np.minimum(np.maximum(u, c.neg_torque_max), c.torque_max)
    if (tq_cmd != u).any():  # saturated: integrate only towards unsaturation
        rate_sp = np.where(u > c.torque_max, np.minimum(rate_sp, 0.0),
                           np.where(u < c.neg_torque_max, np.maximum(rate_sp, 0.0), rate_sp))
    i_factor = rate_sp * rate_sp
    i_factor *= c.i_factor_scale
    np.maximum(1.0 - i_factor, 0.0, out=i_factor)
    i_factor *= rate_sp
    i_factor *= sp.rate_i
    thrust_cmd = tn * c.thrust_max
    if not sp.all_fly:
        thrust_cmd = np.where(sp.fly, thrust_cmd, sp.idle_thrust)
        tq_cmd *= sp.fly
    return thrust_cmd, tq_cmd, err, i_factor


def _limited_thrust(c: Constants, ax, ay, az, h2):
    """The thrust setpoint through limitTilt, the minimum collective and the vertical priority.

    Returns ``tx, ty, tz, |t|^2`` and ``tz`` before the vertical-priority saturation.
    """
    prm, g1, hover = c.p, G_STANDARD, c.p.MPC_THR_HOVER
    norm = np.sqrt(h2 + g1 * g1)
    bx, by, bz = -ax / norm, -ay / norm, g1 / norm
    over = bz < c.cos_tilt
    if over.any():  # ControlMath::limitTilt
        hh = np.maximum(np.sqrt(bx * bx + by * by), 1e-12)
        bx, by = np.where(over, bx / hh * c.sin_tilt, bx), np.where(over, by / hh * c.sin_tilt, by)
        bz = np.where(over, c.cos_tilt, bz)
    coll = np.minimum((az * (hover / g1) - hover) / bz, -prm.MPC_THR_MIN)
    tx, ty, tz = bx * coll, by * coll, bz * coll
    tz_raw = tz
    t2 = tx * tx + ty * ty + tz * tz
    if t2.max() > c.thr_max2:  # vertical priority, keeping a horizontal margin
        xy = np.sqrt(tx * tx + ty * ty)
        tz = np.maximum(tz, -np.sqrt(c.thr_max2 - np.minimum(xy, prm.MPC_THR_XY_MARG) ** 2))
        xy_max = np.sqrt(np.maximum(c.thr_max2 - tz * tz, 0.0))
        s = np.where(xy > xy_max, xy_max / np.maximum(xy, 1e-12), 1.0)
        tx, ty = tx * s, ty * s
        t2 = tx * tx + ty * ty + tz * tz
    return tx, ty, tz, t2, tz_raw


def angular_acceleration(c: Constants, x: np.ndarray, torque: np.ndarray) -> np.ndarray:
    """``J^-1 (torque - omega x J omega - k_w omega)`` (3, K), ``k_w`` the angular drag."""
    w = x[W]
    gyro = _CROSS @ (w[:, None, :] * (w * c.inertia)[None, :, :]).reshape(9, w.shape[1])
    if c.angular_drag:
        gyro += c.angular_drag * w
    return (torque - gyro) * c.inv_inertia


def closed_loop_field(c: Constants, x: np.ndarray, sp: Setpoints) -> np.ndarray:
    """Continuous-time limit of the closed loop: ``dx/dt`` (26, K), in flight (no ground)."""
    r = rotation(x[Q])
    ang_acc = angular_acceleration(c, x, x[TORQUE])
    thrust_cmd, tq_cmd, vi_rate, ri_rate = control(c, x, sp, r, ang_acc)
    prm = c.p
    acc = (-x[THRUST] / prm.mass_kg) * r[:, 2] - (prm.drag_n_per_m_s / prm.mass_kg) * x[V]
    acc[2] += prm.gravity_m_s2
    k = x.shape[1]
    dx = np.empty_like(x)
    dx[P], dx[V], dx[W] = x[V], acc, ang_acc
    dx[Q] = _QDOT @ (x[Q][:, None, :] * x[W][None, :, :]).reshape(12, k)
    dx[THRUST] = (thrust_cmd - x[THRUST]) / prm.motor_time_constant_s
    dx[TORQUE] = (tq_cmd - x[TORQUE]) / prm.motor_time_constant_s
    dx[VEL_INT], dx[RATE_INT] = vi_rate, ri_rate
    dx[VEL_DOT] = (acc - x[VEL_DOT]) * c.veld_w
    return dx


def step(c: Constants, x: np.ndarray, sp: Setpoints, h: float, free: np.ndarray | None,
         est: np.ndarray | None = None) -> None:
    """Advance ``x`` (26, K) in place by one substep ``h`` [s]; ``free`` (K,) is 0 where held by the ground;
    ``est`` (9, K) the estimator error the controller sees during the substep (None: the true state)."""
    prm, k = c.p, x.shape[1]
    r = rotation(x[Q])
    ang_acc = angular_acceleration(c, x, x[TORQUE])
    if free is not None:
        ang_acc *= free
    thrust_cmd, tq_cmd, vi_rate, ri_rate = control(c, x, sp, r, ang_acc, est)
    # motor lag, exact for commands held over the substep; `mean` is the average over the substep
    tau = prm.motor_time_constant_s
    e = math.exp(-h / tau)
    f = tau / h * (1.0 - e)
    cmd = np.empty((4, k))
    cmd[0], cmd[1:] = thrust_cmd, tq_cmd
    d = x[ACT] - cmd
    thrust_mean = thrust_cmd + f * d[0]
    alpha = ang_acc + ((f - 1.0) * c.inv_inertia) * d[1:]  # with the mean torque
    d *= e
    d += cmd
    x[ACT] = d
    if free is not None:
        alpha *= free
    # rotation: rates with the mean torque, attitude with the mid-step rate
    w0 = x[W]
    wm = w0 + (0.5 * h) * alpha
    q = _QDOT @ (x[Q][:, None, :] * wm[None, :, :]).reshape(12, k)
    q *= h
    q += x[Q]
    x[Q] = q  # normalised once per advance
    w0 += h * alpha
    # translation: thrust along the mid-step body z axis, gravity, drag (semi-implicit)
    acc = r[:, 0] * wm[1]
    acc -= r[:, 1] * wm[0]
    acc *= 0.5 * h
    acc += r[:, 2]
    acc *= thrust_mean * (-1.0 / prm.mass_kg)
    acc[2] += prm.gravity_m_s2
    v0 = x[V].copy()
    acc *= h
    acc += v0
    acc *= 1.0 / (1.0 + h * prm.drag_n_per_m_s / prm.mass_kg)
    if free is not None:
        acc *= free
    x[V] = acc
    x[P] += (0.5 * h) * (v0 + acc)
    # controller states (PX4 integrates them with forward Euler); the derivative filter exactly
    x[VEL_INT] += h * vi_rate
    np.minimum(np.maximum(x[19], -G_STANDARD, out=x[19]), G_STANDARD, out=x[19])
    ri = x[RATE_INT]
    ri += h * ri_rate
    np.minimum(np.maximum(ri, c.neg_rate_int_lim, out=ri), c.rate_int_lim, out=ri)
    a_mean = (acc - v0) * (1.0 / h)
    vd = x[VEL_DOT]  # a_mean + exp(-h w) (vel_dot - a_mean)
    vd -= a_mean
    vd *= math.exp(-h * c.veld_w)
    vd += a_mean


@dataclass(frozen=True)
class Estimate:
    """What the vehicles' estimators report (and their controllers act on): (K, 3) arrays, NED / FRD."""

    position: np.ndarray
    velocity: np.ndarray
    body_rates: np.ndarray


class QuadrotorBatch:
    """K multicopters under PX4-style control (module docstring); read-outs are (K, ...) arrays.

    ``estimator`` (a :class:`~swarm_sim.estimator_error.EstimatorError`, e.g. ``PX4_SIH``): the controllers and
    :meth:`estimate` see the state plus that error, drawn for followers ``followers`` (default 0..K-1) of root
    ``seed`` on the substep grid (``swarm_sim.estimator_error``); None: they see the true state (an ideal estimator).
    """

    def __init__(self, params: QuadrotorParams, count: int, estimator=None, seed: int = 0, followers=None):
        if count < 1:
            raise ValueError(f"count must be >= 1, got {count}")
        self.params, self.count = params, int(count)
        self._noise = None
        self._t = 0.0  # simulation time since the batch was made [s]: the estimator error's clock
        if estimator is not None:
            from .estimator_error import EstimatorNoise

            followers = list(range(self.count)) if followers is None else list(followers)
            if len(followers) != self.count:
                raise ValueError(f"{len(followers)} follower numbers for {self.count} vehicles")
            self._noise = EstimatorNoise(estimator, params.substep_s, seed, followers)
        self._c = Constants(params, self.count)
        self._x = np.zeros((STATE_SIZE, self.count))
        self._contact = np.zeros(self.count, dtype=bool)
        self._timer = np.zeros((3, self.count))  # land detector: ground contact, maybe landed, landed
        self._stage = np.zeros((3, self.count), dtype=bool)
        self.reset(np.ones(self.count, dtype=bool))

    def reset(self, index_or_mask, position=(0.0, 0.0, 0.0), yaw: float = 0.0, *, in_flight: bool = False,
              velocity=(0.0, 0.0, 0.0), body_rates=(0.0, 0.0, 0.0)) -> None:
        """Put the selected vehicles at ``position`` (NED, m), level, heading ``yaw`` (rad).

        Default: at rest, motors off, controllers reset; "landed" if ``position`` is at the ground
        (else it falls once advanced).  ``in_flight=True`` starts instead in the hover trim
        (thrust = weight, not landed) with ``velocity`` (NED, m/s) and ``body_rates`` (FRD, rad/s).
        """
        idx = np.arange(self.count)[index_or_mask]
        if not in_flight and (np.any(velocity) or np.any(body_rates)):
            raise ValueError("velocity and body_rates need in_flight=True")
        col = np.zeros(STATE_SIZE)
        col[P], col[Q] = position, (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        if in_flight:
            col[V], col[W], col[THRUST] = velocity, body_rates, self._c.weight
        self._x[:, idx] = col[:, None]
        landed = not in_flight and col[2] >= self.params.ground_d_m - self.params.land_height_m
        self._stage[:, idx] = landed
        self._timer[:, idx] = self.params.LNDMC_TRIG_TIME if landed else 0.0
        self._update_contact()

    def advance(self, dt: float, target: Target, armed: np.ndarray, controlling: np.ndarray) -> None:
        """Integrate ``dt`` seconds with ``target`` held, in substeps of ``params.substep_s``.

        ``armed`` (K,) False: motors off, integrators reset.  Armed but not ``controlling``: motors
        at idle (MPC_THR_MIN), integrators reset.  While landed, the cascade runs only for a target
        that asks to take off (as PX4 offboard: z above the vehicle, vz < 0 or az < 0), else idle.
        """
        if dt < 0:
            raise ValueError(f"dt must be >= 0, got {dt}")
        if dt == 0:
            return
        prm, c, x = self.params, self._c, self._x
        armed, controlling = np.asarray(armed, dtype=bool), np.asarray(controlling, dtype=bool)
        with np.errstate(invalid="ignore"):
            takeoff = (target.position[:, 2] < x[2]) | (target.velocity[:, 2] < 0) | (target.acceleration[:, 2] < 0)
        fly = armed & controlling & (~self._stage[2] | takeoff)
        if not fly.all():
            x[VEL_INT, ~fly], x[RATE_INT, ~fly] = 0.0, 0.0
        sp = prepare(c, target, fly, armed, self._stage[1] | self._stage[2])
        n = max(1, math.ceil(dt / prm.substep_s - 1e-9))
        for i in range(n):
            h = prm.substep_s if i < n - 1 else dt - prm.substep_s * (n - 1)
            step(c, x, sp, h, (~self._contact).astype(float) if self._contact.any() else None, self._error())
            self._t += h
            if self._contact.any() or x[2].max() > prm.ground_d_m - 0.05:
                self._update_contact()
        x[Q] /= np.sqrt(np.sum(x[Q] * x[Q], axis=0))
        self._land_detector(dt, armed)

    def _update_contact(self) -> None:
        """Ground: no penetration; held level and still while the thrust is below the weight."""
        prm, x = self.params, self._x
        below = x[2] > prm.ground_d_m
        x[2, below] = prm.ground_d_m
        x[5, below] = np.minimum(x[5, below], 0.0)
        qw, qx, qy, qz = x[Q]
        lift = x[THRUST] * (qw * qw - qx * qx - qy * qy + qz * qz)
        contact = (x[2] >= prm.ground_d_m - 1e-4) & (x[5] >= 0) & (lift <= self._c.weight)
        if contact.any():
            yaw = np.arctan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))[contact]
            x[3:6, contact], x[10:13, contact] = 0.0, 0.0
            x[6:10, contact] = np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)])
        self._contact = contact

    def _land_detector(self, dt: float, armed: np.ndarray) -> None:
        """MulticopterLandDetector-like: three stages, each held for LNDMC_TRIG_TIME / 3."""
        prm, x, st, tm = self.params, self._x, self._stage, self._timer
        if armed.all() and x[2].max() < prm.ground_d_m - prm.land_height_m:  # all flying: fast path
            tm[:], st[:] = 0.0, False
            return
        thr = x[THRUST] / self._c.thrust_max
        span = prm.MPC_THR_HOVER - prm.MPC_THR_MIN
        widen = np.where(st[1], 2.5, 1.0)
        hold = prm.LNDMC_TRIG_TIME / 3.0 - 1e-9
        ground = ~armed | ((thr <= prm.MPC_THR_MIN + 0.3 * span) & (x[2] >= prm.ground_d_m - prm.land_height_m)
                           & (np.abs(x[5]) <= prm.LNDMC_Z_VEL_MAX * widen)
                           & (np.hypot(x[3], x[4]) <= prm.LNDMC_XY_VEL_MAX))
        tm[0] = np.where(ground, tm[0] + dt, 0.0)
        st[0] = tm[0] >= hold
        maybe = ~armed | ((thr <= prm.MPC_THR_MIN + 0.1 * span) & st[0]
                          & (np.hypot(x[10], x[11]) <= math.radians(prm.LNDMC_ROT_MAX) * widen))
        tm[1] = np.where(maybe, tm[1] + dt, 0.0)
        st[1] = tm[1] >= hold
        tm[2] = np.where(st[1], tm[2] + dt, 0.0)
        st[2] = tm[2] >= hold

    def _error(self) -> np.ndarray | None:
        """The estimator error (9, K) now (its value on the grid step the current time falls in), or None."""
        if self._noise is None:
            return None
        return self._noise.at(int(math.floor(self._t / self._noise.h + 1e-6)))

    # ------------------------------------------------------------------ read-outs (copies)
    def estimator_error(self) -> np.ndarray:
        """(K, 9) what the estimators get wrong now, ``[position, velocity, body rates]`` (zeros if ideal)."""
        e = self._error()
        return np.zeros((self.count, 9)) if e is None else e.T.copy()

    def estimate(self) -> Estimate:
        """What the estimators report now: the state plus the estimator error (the state itself without one)."""
        e = self._error()
        x = self._x
        if e is None:
            return Estimate(x[P].T.copy(), x[V].T.copy(), x[W].T.copy())
        return Estimate((x[P] + e[0:3]).T.copy(), (x[V] + e[3:6]).T.copy(), (x[W] + e[6:9]).T.copy())

    @property
    def position(self) -> np.ndarray:
        """(K, 3) NED position [m]."""
        return self._x[P].T.copy()

    @property
    def velocity(self) -> np.ndarray:
        """(K, 3) NED velocity [m/s]."""
        return self._x[V].T.copy()

    @property
    def quaternion(self) -> np.ndarray:
        """(K, 4) attitude w, x, y, z, body -> NED."""
        return self._x[Q].T.copy()

    @property
    def body_rates(self) -> np.ndarray:
        """(K, 3) body rates FRD [rad/s]."""
        return self._x[W].T.copy()

    @property
    def thrust_fraction(self) -> np.ndarray:
        """(K,) actual collective thrust as a fraction of ``params.thrust_max_n``."""
        return self._x[THRUST] / self._c.thrust_max

    @property
    def acceleration(self) -> np.ndarray:
        """(K, 3) NED kinematic acceleration dv/dt [m/s^2] (not the accelerometer's specific force)."""
        prm, x = self.params, self._x
        a = (-x[THRUST] / prm.mass_kg) * rotation(x[Q])[:, 2] - (prm.drag_n_per_m_s / prm.mass_kg) * x[V]
        a[2] += prm.gravity_m_s2
        return (a * ~self._contact).T

    @property
    def landed(self) -> np.ndarray:
        """(K,) land detector output (docs/models.md, "Land detector")."""
        return self._stage[2].copy()

    @property
    def ground_contact(self) -> np.ndarray:
        """(K,) held by the ground at this instant."""
        return self._contact.copy()

    def state9(self) -> np.ndarray:
        """(K, 9) the paper's state ``[p_N, p_E, p_D, v_N, v_E, v_D, rollrate, pitchrate, yawrate]``."""
        return np.concatenate([self._x[P], self._x[V], self._x[W]]).T

    def euler(self) -> np.ndarray:
        """(K, 3) roll, pitch, yaw [rad] (ZYX Tait-Bryan, as PX4's Eulerf)."""
        w, x, y, z = self._x[Q]
        roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
        yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        return np.stack([roll, pitch, yaw], axis=1)

    def full_state(self) -> np.ndarray:
        """(K, 26) the whole closed-loop state (row layout in the module docstring), a copy."""
        return self._x.T.copy()
