"""Parameters and targets of the quadrotor model (PX4 names and defaults; sources in docs/models.md)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

G_STANDARD = 9.80665  # PX4 CONSTANTS_ONE_G, used by the position controller


@dataclass(frozen=True)
class QuadrotorParams:
    """Physical and controller parameters (SI units; PX4 names and defaults, docs/models.md)."""

    mass_kg: float = 2.0
    """Vehicle mass [kg] (x500-like)."""
    inertia_kg_m2: tuple[float, float, float] = (0.0217, 0.0217, 0.040)
    """Diagonal inertia about body x, y, z [kg m^2]."""
    max_thrust_n: float | None = None
    """Total thrust at full throttle [N]; None: ``mass * gravity / MPC_THR_HOVER`` (hover at MPC_THR_HOVER)."""
    drag_n_per_m_s: float = 0.25
    """Linear (isotropic) drag coefficient [N per m/s]."""
    angular_drag_nm_per_rad_s: float = 0.0
    """Linear angular damping of the body rates [N m per rad/s] (SIH's SIH_KDW)."""
    motor_time_constant_s: float = 0.03
    """First-order lag of thrust and torques behind their commands [s]."""
    torque_per_unit_nm: tuple[float, float, float] = (4.905, 4.905, 1.962)
    """Torque from a normalised PX4 torque setpoint of 1 [N m] (x-quad, arm 0.25 m, k_m 0.05 m)."""
    max_torque_nm: tuple[float, float, float] = (3.468, 3.468, 0.981)
    """Saturation of the body torques [N m] (motors swinging +-0.5 of full thrust about hover)."""
    gravity_m_s2: float = 9.81
    """Gravitational acceleration of the plant [m/s^2]."""
    ground_d_m: float = 0.0
    """Ground level as NED down coordinate [m] (0 = home)."""
    substep_s: float = 0.004
    """Integration step and controller sample time [s] (250 Hz)."""
    MPC_XY_P: float = 0.95
    """Horizontal position gain [1/s]."""
    MPC_Z_P: float = 1.0
    """Vertical position gain [1/s]."""
    MPC_XY_VEL_P_ACC: float = 1.8
    """Horizontal velocity P gain [m/s^2 per m/s]."""
    MPC_XY_VEL_I_ACC: float = 0.4
    """Horizontal velocity I gain [m/s^2 per m]."""
    MPC_XY_VEL_D_ACC: float = 0.2
    """Horizontal velocity D gain [m/s^2 per m/s^2]."""
    MPC_Z_VEL_P_ACC: float = 4.0
    """Vertical velocity P gain [m/s^2 per m/s]."""
    MPC_Z_VEL_I_ACC: float = 2.0
    """Vertical velocity I gain [m/s^2 per m]."""
    MPC_Z_VEL_D_ACC: float = 0.0
    """Vertical velocity D gain [m/s^2 per m/s^2]."""
    MPC_XY_VEL_MAX: float = 12.0
    """Horizontal velocity limit [m/s]."""
    MPC_Z_VEL_MAX_UP: float = 3.0
    """Ascent velocity limit [m/s]."""
    MPC_Z_VEL_MAX_DN: float = 1.5
    """Descent velocity limit [m/s]."""
    MPC_TILTMAX_AIR: float = 45.0
    """Tilt limit of the thrust setpoint [deg]."""
    MPC_THR_HOVER: float = 0.5
    """Hover thrust [fraction of max thrust]."""
    MPC_THR_MIN: float = 0.12
    """Minimum collective thrust in flight, also the armed idle [fraction]."""
    MPC_THR_MAX: float = 1.0
    """Maximum collective thrust [fraction]."""
    MPC_THR_XY_MARG: float = 0.3
    """Horizontal thrust margin kept under vertical saturation [fraction]."""
    MPC_VELD_LP: float = 5.0
    """Cut-off of the velocity-derivative low-pass filter [Hz]."""
    MPC_LAND_SPEED: float = 0.7
    """Landing descent speed [m/s] (for callers that command a landing)."""
    MC_ROLL_P: float = 4.0
    """Roll attitude gain [rad/s per rad]."""
    MC_PITCH_P: float = 4.0
    """Pitch attitude gain [rad/s per rad]."""
    MC_YAW_P: float = 2.8
    """Yaw attitude gain [rad/s per rad]."""
    MC_YAW_WEIGHT: float = 0.4
    """Yaw de-prioritisation in the attitude error [0..1]."""
    MC_ROLLRATE_MAX: float = 220.0
    """Roll rate setpoint limit [deg/s]."""
    MC_PITCHRATE_MAX: float = 220.0
    """Pitch rate setpoint limit [deg/s]."""
    MC_YAWRATE_MAX: float = 200.0
    """Yaw rate setpoint limit [deg/s]."""
    MC_ROLLRATE_P: float = 0.15
    """Roll rate P gain [normalised torque per rad/s]."""
    MC_ROLLRATE_I: float = 0.2
    """Roll rate I gain [normalised torque per rad]."""
    MC_ROLLRATE_D: float = 0.003
    """Roll rate D gain [normalised torque per rad/s^2]."""
    MC_RR_INT_LIM: float = 0.3
    """Roll rate integrator limit [normalised torque]."""
    MC_PITCHRATE_P: float = 0.15
    """Pitch rate P gain [normalised torque per rad/s]."""
    MC_PITCHRATE_I: float = 0.2
    """Pitch rate I gain [normalised torque per rad]."""
    MC_PITCHRATE_D: float = 0.003
    """Pitch rate D gain [normalised torque per rad/s^2]."""
    MC_PR_INT_LIM: float = 0.3
    """Pitch rate integrator limit [normalised torque]."""
    MC_YAWRATE_P: float = 0.2
    """Yaw rate P gain [normalised torque per rad/s]."""
    MC_YAWRATE_I: float = 0.1
    """Yaw rate I gain [normalised torque per rad]."""
    MC_YAWRATE_D: float = 0.0
    """Yaw rate D gain [normalised torque per rad/s^2]."""
    MC_YR_INT_LIM: float = 0.3
    """Yaw rate integrator limit [normalised torque]."""
    LNDMC_Z_VEL_MAX: float = 0.25
    """Land detector vertical speed threshold [m/s]."""
    LNDMC_XY_VEL_MAX: float = 1.5
    """Land detector horizontal speed threshold [m/s]."""
    LNDMC_ROT_MAX: float = 20.0
    """Land detector roll/pitch rate threshold [deg/s]."""
    LNDMC_TRIG_TIME: float = 1.0
    """Land detector total trigger time over its three stages [s]."""
    land_height_m: float = 0.1
    """Land detector: height above ground below which the vehicle counts as on the ground [m]."""

    def __post_init__(self):
        positive = ("mass_kg", "motor_time_constant_s", "substep_s", "gravity_m_s2", "MPC_XY_VEL_P_ACC",
                    "MPC_VELD_LP", "LNDMC_TRIG_TIME", "MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN")
        bad = [n for n in positive if not getattr(self, n) > 0]
        bad += [n for n in ("inertia_kg_m2", "torque_per_unit_nm", "max_torque_nm")
                if len(getattr(self, n)) != 3 or min(getattr(self, n)) <= 0]
        if not self.angular_drag_nm_per_rad_s >= 0:
            bad.append("angular_drag_nm_per_rad_s")
        if self.max_thrust_n is not None and not self.max_thrust_n > 0:
            bad.append("max_thrust_n")
        if not 0 < self.MPC_THR_MIN < self.MPC_THR_HOVER < self.MPC_THR_MAX <= 1:
            bad.append("0 < MPC_THR_MIN < MPC_THR_HOVER < MPC_THR_MAX <= 1")
        if not 0 < self.MPC_TILTMAX_AIR < 90:
            bad.append("MPC_TILTMAX_AIR in (0, 90)")
        if bad:
            raise ValueError(f"invalid QuadrotorParams: {', '.join(bad)}")

    @property
    def thrust_max_n(self) -> float:
        """Total thrust at full throttle [N] (``max_thrust_n`` resolved)."""
        if self.max_thrust_n is not None:
            return float(self.max_thrust_n)
        return self.mass_kg * self.gravity_m_s2 / self.MPC_THR_HOVER


#: PX4 SITL's SIH quadrotor x (airframe 10040_sihsim_quadx, SIH's parameter defaults: SIH_MASS 1 kg, SIH_IXX/IYY/IZZ
#: 0.025/0.025/0.03 kg m^2, SIH_T_MAX 5 N and SIH_Q_MAX 0.1 N m per motor, SIH_L_ROLL/L_PITCH 0.2 m, SIH_KDV 1 N s/m,
#: SIH_KDW 0.025 N m s/rad, SIH_T_TAU 0.05 s) under PX4's control allocation (rotors at (+-1, +-1) m, roll and pitch
#: columns normalised to +-1/sqrt 2 per motor, yaw to +-1): a unit normalised roll or pitch torque is
#: 0.2 * 5 * 4 / sqrt 2 = 2.828 N m, yaw 0.1 * 4 = 0.4 N m; saturation with the motors swinging +-0.49 about hover
#: (SIH hovers at 9.81 / 20 = 0.49): 0.2 * 5 * 4 * 0.49 = 1.96 N m, 0.1 * 4 * 0.49 = 0.196 N m.  The hover thrust is
#: exact at MPC_THR_HOVER (max_thrust_n None: 19.6 N, not SIH's 20 N), as after PX4's hover-thrust estimator has
#: converged.  docs/models.md, "Airframes".
SIH_QUADX = dict(mass_kg=1.0, inertia_kg_m2=(0.025, 0.025, 0.03), drag_n_per_m_s=1.0, angular_drag_nm_per_rad_s=0.025,
                 motor_time_constant_s=0.05, torque_per_unit_nm=(2.828, 2.828, 0.4), max_torque_nm=(1.96, 1.96, 0.196))

#: ``swarm.airframe`` -> the parameters (``x500``: the x500-like defaults of :class:`QuadrotorParams`).
AIRFRAMES = ("sih_quadx", "x500")


def airframe(name: str) -> QuadrotorParams:
    """The parameters of a named airframe (:data:`AIRFRAMES`)."""
    if name == "sih_quadx":
        return QuadrotorParams(**SIH_QUADX)
    if name == "x500":
        return QuadrotorParams()
    raise ValueError(f"unknown airframe {name!r}; expected one of {AIRFRAMES}")


@dataclass(frozen=True)
class Target:
    """PX4 trajectory_setpoint for K vehicles; NaN means "not set" (per axis, per field).

    position (K, 3) m, velocity (K, 3) m/s, acceleration (K, 3) m/s^2, all NED; yaw (K,) rad,
    yaw_rate (K,) rad/s.  Per axis: position set -> P control plus velocity (if set) as
    feed-forward; velocity only -> velocity control; acceleration only -> acceleration; a set
    acceleration next to the others is a feed-forward.  yaw NaN -> no heading feedback (PX4 puts
    the current heading in), yaw_rate NaN -> 0.  An axis with nothing set, or x and y not set in
    pairs, makes that vehicle's setpoint invalid and it stops (velocity 0), like PX4's failsafe.
    """

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    yaw: np.ndarray
    yaw_rate: np.ndarray

    def __post_init__(self):
        k = np.shape(self.position)[0] if np.ndim(self.position) == 2 else -1
        for name, shape in (("position", (k, 3)), ("velocity", (k, 3)), ("acceleration", (k, 3)),
                            ("yaw", (k,)), ("yaw_rate", (k,))):
            arr = np.asarray(getattr(self, name), dtype=float)
            if arr.shape != shape:
                raise ValueError(f"Target.{name} has shape {arr.shape}; expected {shape}")
            object.__setattr__(self, name, arr)

    @classmethod
    def unset(cls, count: int) -> "Target":
        """All fields NaN (an invalid setpoint; a starting point to fill in)."""
        n3, n1 = np.full((count, 3), np.nan), np.full(count, np.nan)
        return cls(n3, n3.copy(), n3.copy(), n1, n1.copy())

    @classmethod
    def from_fields(cls, fields: np.ndarray, yaw=np.nan, yaw_rate=np.nan) -> "Target":
        """From the nine setpoint fields (K, 9) ``[x, y, z, vx, vy, vz, afx, afy, afz]``."""
        f = np.asarray(fields, dtype=float)
        k = f.shape[0]
        return cls(f[:, 0:3], f[:, 3:6], f[:, 6:9], np.broadcast_to(yaw, (k,)), np.broadcast_to(yaw_rate, (k,)))
