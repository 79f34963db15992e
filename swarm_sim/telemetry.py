"""The telemetry a follower sends, built as plain :class:`~mavwire.codec.Msg` data from its state.

Field conventions follow PX4's streams (docs/protocol.md): times are simulation time since boot;
local positions are NED about the follower's home; ODOMETRY carries the whole 9-dim state
(position, velocity in the body frame as PX4 sends it, body rates) with frame LOCAL_NED and child
frame BODY_FRD.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mavwire import px4
from mavwire.codec import Msg, mav

from .geo import ned_to_geodetic
from .physics import Snapshot, rotate_to_body
from .vehicle_rules import Status

#: Sensors our simulated autopilot has (all simulated perfectly, so all healthy).
SENSORS = (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
           | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | mav.MAV_SYS_STATUS_SENSOR_GPS
           | mav.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | mav.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
           | mav.MAV_SYS_STATUS_SENSOR_YAW_POSITION | mav.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
           | mav.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
           | mav.MAV_SYS_STATUS_SENSOR_BATTERY | mav.MAV_SYS_STATUS_PREARM_CHECK)

#: PX4's capabilities bits (mavlink_main.cpp send_autopilot_capabilities).
CAPABILITIES = (mav.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mav.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED | mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2)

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


def heartbeat(status: Status) -> Msg:
    if status.armed:
        system_status = mav.MAV_STATE_CRITICAL if status.failsafe else mav.MAV_STATE_ACTIVE
    else:
        system_status = mav.MAV_STATE_STANDBY
    return Msg("HEARTBEAT", {
        "type": mav.MAV_TYPE_QUADROTOR, "autopilot": mav.MAV_AUTOPILOT_PX4,
        "base_mode": px4.base_mode(status.mode, status.armed), "custom_mode": status.mode.custom_mode,
        "system_status": system_status, "mavlink_version": 3,
    })


def local_position_ned(now: float, s: Snapshot) -> Msg:
    p, v = s.position, s.velocity
    return Msg("LOCAL_POSITION_NED", {"time_boot_ms": _ms(now), "x": p[0], "y": p[1], "z": p[2],
                                      "vx": v[0], "vy": v[1], "vz": v[2]})


def attitude(now: float, s: Snapshot) -> Msg:
    e, w = s.euler, s.body_rates
    return Msg("ATTITUDE", {"time_boot_ms": _ms(now), "roll": e[0], "pitch": e[1], "yaw": e[2],
                            "rollspeed": w[0], "pitchspeed": w[1], "yawspeed": w[2]})


def odometry(now: float, s: Snapshot) -> Msg:
    p, w = s.position, s.body_rates
    vb = rotate_to_body(s.quaternion, s.velocity)
    return Msg("ODOMETRY", {
        "time_usec": _us(now), "frame_id": mav.MAV_FRAME_LOCAL_NED, "child_frame_id": mav.MAV_FRAME_BODY_FRD,
        "x": p[0], "y": p[1], "z": p[2], "q": [float(v) for v in s.quaternion],
        "vx": vb[0], "vy": vb[1], "vz": vb[2], "rollspeed": w[0], "pitchspeed": w[1], "yawspeed": w[2],
        "pose_covariance": NAN_COV, "velocity_covariance": NAN_COV, "reset_counter": 0,
        "estimator_type": mav.MAV_ESTIMATOR_TYPE_AUTOPILOT, "quality": 100,
    })


def global_position_int(now: float, s: Snapshot, home: tuple[float, float, float], home_alt: float) -> Msg:
    lat, lon, alt = ned_to_geodetic(*s.position, *home)
    v = s.velocity
    hdg = int(round(math.degrees(s.euler[2]) % 360.0 * 100)) % 36000 if math.isfinite(s.euler[2]) else 65535
    return Msg("GLOBAL_POSITION_INT", {
        "time_boot_ms": _ms(now), "lat": _clip32(lat * 1e7), "lon": _clip32(lon * 1e7),
        "alt": _clip32(alt * 1000), "relative_alt": _clip32((alt - home_alt) * 1000),
        "vx": _clip16(v[0] * 100), "vy": _clip16(v[1] * 100), "vz": _clip16(v[2] * 100), "hdg": hdg,
    })


def gps_raw_int(now: float, s: Snapshot, home: tuple[float, float, float]) -> Msg:
    lat, lon, alt = ned_to_geodetic(*s.position, *home)
    speed = float(np.hypot(s.velocity[0], s.velocity[1]))
    heading = math.degrees(math.atan2(s.velocity[1], s.velocity[0])) if math.isfinite(speed) else float("nan")
    cog = int(round(heading % 360.0 * 100)) % 36000 if math.isfinite(heading) else 65535
    return Msg("GPS_RAW_INT", {
        "time_usec": _us(now), "fix_type": mav.GPS_FIX_TYPE_3D_FIX, "lat": _clip32(lat * 1e7),
        "lon": _clip32(lon * 1e7), "alt": _clip32(alt * 1000), "eph": 100, "epv": 100,
        "vel": _clip(speed * 100, 65534) if speed >= 0 or not math.isfinite(speed) else 0, "cog": cog,
        "satellites_visible": 16,
    })


def sys_status(battery: Battery, thrust: float, errors_comm: int, armable: bool) -> Msg:
    health = SENSORS if armable else SENSORS & ~mav.MAV_SYS_STATUS_PREARM_CHECK
    return Msg("SYS_STATUS", {
        "onboard_control_sensors_present": SENSORS, "onboard_control_sensors_enabled": SENSORS,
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


def home_position(now: float, home: tuple[float, float, float]) -> Msg:
    lat, lon, alt = home
    return Msg("HOME_POSITION", {
        "latitude": int(round(lat * 1e7)), "longitude": int(round(lon * 1e7)), "altitude": int(round(alt * 1000)),
        "x": 0.0, "y": 0.0, "z": 0.0, "q": [1.0, 0.0, 0.0, 0.0], "approach_x": 0.0, "approach_y": 0.0,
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
