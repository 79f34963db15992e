"""The telemetry a follower sends, built as plain :class:`~mavwire.codec.Msg` data from its state.

Field conventions follow PX4's streams (docs/protocol.md): times are simulation time since boot;
local positions are NED in the estimator's frame (:mod:`swarm_sim.estimator`: about the follower's home at its
ground unless ``sim.origin_below_ground_m`` / ``sim.height_error_m`` say otherwise); ODOMETRY carries the whole
9-dim state (position, velocity, body rates) with frame LOCAL_NED and child frame ``sim.odometry_child_frame``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mavwire import px4
from mavwire.codec import Msg, mav

from .estimator import Estimator
from .geo import ned_to_geodetic
from .physics import Snapshot, rotate_to_body
from .vehicle_rules import Status, can_arm

#: SYS_STATUS sensor bits exactly as PX4 SITL a70a5583 (SIH) reports them on the ground, ready to arm (measured:
#: present 0x0300402F, enabled 0x0301402F, health 0x1320C83F); MAVSDK reads GPS (0x20) for its position health and
#: MAV_SYS_STATUS_PREARM_CHECK for is_armable.
SENSORS_PRESENT, SENSORS_ENABLED, SENSORS_HEALTH = 0x0300402F, 0x0301402F, 0x1320C83F
#: health bits a diverged paper model clears: GPS, XY position control, AHRS, pre-arm check
DIVERGED_CLEARS = (mav.MAV_SYS_STATUS_SENSOR_GPS | mav.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                   | mav.MAV_SYS_STATUS_AHRS | mav.MAV_SYS_STATUS_PREARM_CHECK)

#: PX4's capabilities bits as PX4 SITL a70a5583 reports them (measured 59647: MISSION_FLOAT, PARAM_FLOAT,
#: MISSION_INT, COMMAND_INT, PARAM_ENCODE_BYTEWISE, FTP, SET_ATTITUDE_TARGET, SET_POSITION_TARGET_LOCAL_NED,
#: FLIGHT_TERMINATION, MAVLINK2, MISSION_FENCE, MISSION_RALLY), less SET_ATTITUDE_TARGET: attitude and thrust
#: setpoints are not simulated (docs/px4-reference.md, "Differences").
CAPABILITIES = (mav.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE | mav.MAV_PROTOCOL_CAPABILITY_FTP
                | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mav.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION | mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mav.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | mav.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY)

#: flight_sw_version as PX4 encodes it (0xMMmmPPTT): v1.15.0, release.
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255

NAN_COV = [float("nan")] + [0.0] * 20


@dataclass
class Battery:
    """A 4S LiPo drained by thrust: capacity, charge used, and what SYS_STATUS / BATTERY_STATUS report."""

    capacity_mah: float = 5000.0
    hover_current_a: float = 15.0
    used_mah: float = 0.0

    def drain(self, thrust: float, dt: float, hover_thrust: float = 0.5) -> None:
        current = self.current_a(thrust, hover_thrust)
        self.used_mah = min(self.capacity_mah, self.used_mah + current * dt / 3.6)

    def current_a(self, thrust: float, hover_thrust: float = 0.5) -> float:
        return 0.5 + self.hover_current_a * max(thrust, 0.0) / hover_thrust

    @property
    def remaining(self) -> float:
        return max(0.0, 1.0 - self.used_mah / self.capacity_mah)

    @property
    def voltage_v(self) -> float:
        return 4 * (3.5 + 0.7 * self.remaining)


def heartbeat(status: Status, offboard_controlling: bool = True) -> Msg:
    """PX4's HEARTBEAT: system_status ACTIVE armed (CRITICAL in a failsafe), STANDBY disarmed and ready to arm,
    UNINIT disarmed in a mode it cannot arm in (measured on PX4 SITL a70a5583: LAND, RTL, MISSION, OFFBOARD without
    setpoints, the manual modes), EMERGENCY for a diverged model (ours)."""
    if status.diverged:
        system_status = mav.MAV_STATE_EMERGENCY
    elif status.armed:
        system_status = mav.MAV_STATE_CRITICAL if status.failsafe else mav.MAV_STATE_ACTIVE
    else:
        system_status = mav.MAV_STATE_STANDBY if can_arm(status) else mav.MAV_STATE_UNINIT
    return Msg("HEARTBEAT", {
        "type": mav.MAV_TYPE_QUADROTOR, "autopilot": mav.MAV_AUTOPILOT_PX4,
        "base_mode": px4.base_mode(status.mode, status.armed, offboard_controlling),
        "custom_mode": status.mode.custom_mode, "system_status": system_status, "mavlink_version": 3,
    })


def local_position_ned(now: float, s: Snapshot, est: Estimator) -> Msg:
    p, v = s.position, s.velocity
    return Msg("LOCAL_POSITION_NED", {"time_boot_ms": _ms(now), "x": p[0], "y": p[1], "z": est.z_est(p[2]),
                                      "vx": v[0], "vy": v[1], "vz": v[2]})


def attitude(now: float, s: Snapshot) -> Msg:
    e, w = s.euler, s.body_rates
    return Msg("ATTITUDE", {"time_boot_ms": _ms(now), "roll": e[0], "pitch": e[1], "yaw": e[2],
                            "rollspeed": w[0], "pitchspeed": w[1], "yawspeed": w[2]})


def odometry(now: float, s: Snapshot, est: Estimator, child_frame: str = "body_frd") -> Msg:
    """ODOMETRY: position in the estimator's local frame; velocity in the child frame, LOCAL_NED as PX4 a70a5583
    sends it (measured) or BODY_FRD."""
    p, w = s.position, s.body_rates
    if child_frame == "local_ned":
        child, v = mav.MAV_FRAME_LOCAL_NED, s.velocity
    else:
        child, v = mav.MAV_FRAME_BODY_FRD, rotate_to_body(s.quaternion, s.velocity)
    return Msg("ODOMETRY", {
        "time_usec": _us(now), "frame_id": mav.MAV_FRAME_LOCAL_NED, "child_frame_id": child,
        "x": p[0], "y": p[1], "z": est.z_est(p[2]), "q": [float(v_) for v_ in s.quaternion],
        "vx": v[0], "vy": v[1], "vz": v[2], "rollspeed": w[0], "pitchspeed": w[1], "yawspeed": w[2],
        "pose_covariance": NAN_COV, "velocity_covariance": NAN_COV, "reset_counter": 0,
        "estimator_type": mav.MAV_ESTIMATOR_TYPE_AUTOPILOT, "quality": 100,
    })


def global_position_int(now: float, s: Snapshot, home: tuple[float, float, float], est: Estimator) -> Msg:
    lat, lon, _ = ned_to_geodetic(float(s.position[0]), float(s.position[1]), 0.0, *home)
    alt = est.alt_est(s.position[2])
    v = s.velocity
    hdg = int(round(math.degrees(s.euler[2]) % 360.0 * 100)) % 36000 if math.isfinite(s.euler[2]) else 65535
    return Msg("GLOBAL_POSITION_INT", {
        "time_boot_ms": _ms(now), "lat": _clip32(lat * 1e7), "lon": _clip32(lon * 1e7),
        "alt": _clip32(alt * 1000), "relative_alt": _clip32((alt - est.home_alt) * 1000),
        "vx": _clip16(v[0] * 100), "vy": _clip16(v[1] * 100), "vz": _clip16(v[2] * 100), "hdg": hdg,
    })


def gps_raw_int(now: float, s: Snapshot, home: tuple[float, float, float]) -> Msg:
    lat, lon, alt = ned_to_geodetic(*(float(v) for v in s.position), *home)
    speed = float(np.hypot(s.velocity[0], s.velocity[1]))
    heading = math.degrees(math.atan2(s.velocity[1], s.velocity[0])) if math.isfinite(speed) else float("nan")
    cog = int(round(heading % 360.0 * 100)) % 36000 if math.isfinite(heading) else 65535
    return Msg("GPS_RAW_INT", {
        "time_usec": _us(now), "fix_type": mav.GPS_FIX_TYPE_3D_FIX, "lat": _clip32(lat * 1e7),
        "lon": _clip32(lon * 1e7), "alt": _clip32(alt * 1000), "eph": 100, "epv": 100,
        "vel": _clip(speed * 100, 65534) if speed >= 0 or not math.isfinite(speed) else 0, "cog": cog,
        "satellites_visible": 16,
    })


def vfr_hud(s: Snapshot, est: Estimator) -> Msg:
    """VFR_HUD as PX4 fills it for a multicopter: no airspeed (NaN), throttle in percent, AMSL altitude."""
    v = s.velocity
    speed = float(np.hypot(v[0], v[1]))
    heading = int(round(math.degrees(s.euler[2]))) % 360 if math.isfinite(s.euler[2]) else 0
    return Msg("VFR_HUD", {"airspeed": float("nan"), "groundspeed": speed, "heading": heading,
                           "throttle": int(round(100 * min(max(s.thrust, 0.0), 1.0))),
                           "alt": est.alt_est(s.position[2]), "climb": -float(v[2])})


def altitude(now: float, s: Snapshot, est: Estimator) -> Msg:
    """ALTITUDE: AMSL and local from the estimate, relative to home; terrain and bottom clearance from the true
    height above the ground (PX4 SIH's distance sensor)."""
    amsl = est.alt_est(s.position[2])
    height = -float(s.truth[2])
    return Msg("ALTITUDE", {"time_usec": _us(now), "altitude_monotonic": amsl, "altitude_amsl": amsl,
                            "altitude_local": -est.z_est(s.position[2]), "altitude_relative": amsl - est.home_alt,
                            "altitude_terrain": height, "bottom_clearance": height})


#: SIH's rangefinder (SIH_DISTSNSR_MIN / _MAX: 0 and 100 m; MAVLink in cm), facing down; beyond its range PX4 sends
#: UINT16_MAX cm (``src/modules/simulation/simulator_sih/sih.cpp``: ``-_lpos(2) / _q.dcm_z()(2)``, no noise)
RANGE_MAX_CM = 10000
RANGE_OUT_CM = 65535


def distance_sensor(now: float, s: Snapshot) -> Msg:
    """DISTANCE_SENSOR as PX4 SIH sends it: the true height over the cosine of the tilt (the distance along the body's
    down axis to flat ground at the home's altitude), in cm, orientation PITCH_270 (down), type LASER, quality and
    covariance unknown (0).  Measured on PX4 SITL: 10 Hz on the API link; 0 on the ground; against SIH's ground
    truth in flight (a calibration flight's ULog, 8416 samples above 0.5 m) +0.005 m, std 0.013 m."""
    _, x, y, _ = (float(c) for c in s.quaternion)
    cos_tilt = 1.0 - 2.0 * (x * x + y * y)  # body z against NED down (the DCM's (3, 3))
    height = -float(s.truth[2])
    d_cm = height / cos_tilt * 100.0 if cos_tilt > 0.0 and math.isfinite(height) else math.inf
    cm = RANGE_OUT_CM if not d_cm <= RANGE_MAX_CM else max(0, int(round(d_cm)))
    return Msg("DISTANCE_SENSOR", {"time_boot_ms": _ms(now), "min_distance": 0, "max_distance": RANGE_MAX_CM,
                                   "current_distance": cm, "type": 0, "id": 0, "orientation": 25, "covariance": 0})


def system_time(now: float) -> Msg:
    """SYSTEM_TIME: time since boot; no UTC time (0: unknown, the simulator has no clock of the world)."""
    return Msg("SYSTEM_TIME", {"time_unix_usec": 0, "time_boot_ms": _ms(now)})


def gps_global_origin(now: float, home: tuple[float, float, float], est: Estimator) -> Msg:
    lat, lon, _ = home
    return Msg("GPS_GLOBAL_ORIGIN", {"latitude": int(round(lat * 1e7)), "longitude": int(round(lon * 1e7)),
                                     "altitude": int(round(est.origin_alt * 1000)), "time_usec": _us(now)})


def flight_information(now: float) -> Msg:
    return Msg("FLIGHT_INFORMATION", {"time_boot_ms": _ms(now), "arming_time_utc": 0, "takeoff_time_utc": 0,
                                      "flight_uuid": 0, "landing_time": 0})


def message_interval(message_id: int, interval_s: float | None) -> Msg:
    """MESSAGE_INTERVAL: -1 for a stream that is off."""
    return Msg("MESSAGE_INTERVAL", {"message_id": message_id,
                                    "interval_us": -1 if interval_s is None else int(round(interval_s * 1e6))})


def sys_status(battery: Battery, thrust: float, errors_comm: int, armable: bool, diverged: bool = False) -> Msg:
    health = SENSORS_HEALTH if armable else SENSORS_HEALTH & ~mav.MAV_SYS_STATUS_PREARM_CHECK
    if diverged:
        health &= ~DIVERGED_CLEARS
    return Msg("SYS_STATUS", {
        "onboard_control_sensors_present": SENSORS_PRESENT, "onboard_control_sensors_enabled": SENSORS_ENABLED,
        "onboard_control_sensors_health": health, "load": 200,
        "voltage_battery": int(battery.voltage_v * 1000), "current_battery": int(battery.current_a(thrust) * 100),
        "battery_remaining": int(round(battery.remaining * 100)), "drop_rate_comm": 0,
        "errors_comm": min(errors_comm, 65535), "errors_count1": 0, "errors_count2": 0, "errors_count3": 0,
        "errors_count4": 0,
    })


def battery_status(battery: Battery, thrust: float) -> Msg:
    cell = int(battery.voltage_v / 4 * 1000)
    return Msg("BATTERY_STATUS", {
        "id": 0, "battery_function": mav.MAV_BATTERY_FUNCTION_ALL, "type": mav.MAV_BATTERY_TYPE_LIPO,
        "temperature": 32767, "voltages": [cell] * 4 + [65535] * 6, "current_battery": int(battery.current_a(thrust) * 100),
        "current_consumed": int(battery.used_mah), "energy_consumed": -1,
        "battery_remaining": int(round(battery.remaining * 100)),
    })


def extended_sys_state(status: Status, landed_state: int) -> Msg:
    return Msg("EXTENDED_SYS_STATE", {"vtol_state": mav.MAV_VTOL_STATE_UNDEFINED, "landed_state": landed_state})


def home_position(now: float, home: tuple[float, float, float], est: Estimator) -> Msg:
    lat, lon, _ = home
    return Msg("HOME_POSITION", {
        "latitude": int(round(lat * 1e7)), "longitude": int(round(lon * 1e7)), "altitude": int(round(est.home_alt * 1000)),
        "x": 0.0, "y": 0.0, "z": est.home_z, "q": [1.0, 0.0, 0.0, 0.0], "approach_x": 0.0, "approach_y": 0.0,
        "approach_z": 0.0, "time_usec": _us(now),
    })


def autopilot_version(sysid: int) -> Msg:
    return Msg("AUTOPILOT_VERSION", {
        "capabilities": CAPABILITIES, "flight_sw_version": FLIGHT_SW_VERSION, "middleware_sw_version": FLIGHT_SW_VERSION,
        "os_sw_version": 0, "board_version": 0, "flight_custom_version": list(b"swarmsim"),
        "middleware_custom_version": [0] * 8, "os_custom_version": [0] * 8, "vendor_id": 0, "product_id": 0,
        "uid": 0x5357_0000_0000_0000 + sysid, "uid2": [0] * 18,
    })


def protocol_version() -> Msg:
    return Msg("PROTOCOL_VERSION", {"version": 200, "min_version": 100, "max_version": 200,
                                    "spec_version_hash": [0] * 8, "library_version_hash": [0] * 8})


def command_ack(command: int, result: int, target_system: int, target_component: int) -> Msg:
    return Msg("COMMAND_ACK", {"command": command, "result": result, "progress": 0, "result_param2": 0,
                               "target_system": target_system, "target_component": target_component})


def _ms(now: float) -> int:
    return int(now * 1000) & 0xFFFFFFFF


def _us(now: float) -> int:
    return int(now * 1e6)


def _clip16(v: float) -> int:
    return _clip(v, 32767)


def _clip32(v: float) -> int:
    """An int32 field: rounded and saturated (a diverging paper-model state must still encode)."""
    return _clip(v, 2_147_483_647)


def _clip(v: float, limit: int) -> int:
    if not math.isfinite(v):
        return limit if (math.isnan(v) or v > 0) else -limit
    return int(max(-limit, min(limit, round(v))))
