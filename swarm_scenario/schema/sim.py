"""``[sim]``: the simulated vehicles (ports, telemetry rates, PX4 parameters)."""
from __future__ import annotations

from dataclasses import dataclass, field

from ..validate import spec


#: Telemetry streams a follower sends, with their default rates on the API link (Hz).
DEFAULT_RATES_HZ = {
    "LOCAL_POSITION_NED": 30.0, "ATTITUDE": 30.0, "ODOMETRY": 30.0, "GLOBAL_POSITION_INT": 10.0,
    "SYS_STATUS": 5.0, "EXTENDED_SYS_STATE": 5.0, "GPS_RAW_INT": 8.0, "BATTERY_STATUS": 0.5, "HOME_POSITION": 0.5,
    "VFR_HUD": 10.0, "ALTITUDE": 10.0, "MISSION_CURRENT": 1.0, "SYSTEM_TIME": 1.0, "GPS_GLOBAL_ORIGIN": 0.0,
    "DISTANCE_SENSOR": 10.0,
}


@dataclass(frozen=True)
class StreamRates:
    """``[sim.rates]``: telemetry rates per message (Hz; 0 switches a stream off).  HEARTBEAT is always 1 Hz.

    Defaults are PX4's on its API (onboard) link, measured on PX4 SITL a70a5583, except ATTITUDE (PX4: 100 Hz)
    and GLOBAL_POSITION_INT (PX4: 50 Hz), kept lower for the simulator's CPU per follower; PX4's other onboard
    streams (ATTITUDE_QUATERNION, HIGHRES_IMU, ...) are not simulated (docs/px4-reference.md, "Differences")."""

    LOCAL_POSITION_NED: float = field(default=30.0, metadata=spec("LOCAL_POSITION_NED rate.", unit="Hz", ge=0.0, le=1000.0))
    ATTITUDE: float = field(default=30.0, metadata=spec("ATTITUDE rate.", unit="Hz", ge=0.0, le=1000.0))
    ODOMETRY: float = field(default=30.0, metadata=spec("ODOMETRY rate (the full 9-dim state).", unit="Hz", ge=0.0,
                                                        le=1000.0))
    GLOBAL_POSITION_INT: float = field(default=10.0, metadata=spec("GLOBAL_POSITION_INT rate.", unit="Hz", ge=0.0,
                                                                   le=1000.0))
    SYS_STATUS: float = field(default=5.0, metadata=spec("SYS_STATUS rate.", unit="Hz", ge=0.0, le=1000.0))
    EXTENDED_SYS_STATE: float = field(default=5.0, metadata=spec("EXTENDED_SYS_STATE rate.", unit="Hz", ge=0.0,
                                                                 le=1000.0))
    GPS_RAW_INT: float = field(default=8.0, metadata=spec("GPS_RAW_INT rate.", unit="Hz", ge=0.0, le=1000.0))
    BATTERY_STATUS: float = field(default=0.5, metadata=spec("BATTERY_STATUS rate.", unit="Hz", ge=0.0, le=1000.0))
    HOME_POSITION: float = field(default=0.5, metadata=spec("HOME_POSITION rate.", unit="Hz", ge=0.0, le=1000.0))
    VFR_HUD: float = field(default=10.0, metadata=spec("VFR_HUD rate.", unit="Hz", ge=0.0, le=1000.0))
    ALTITUDE: float = field(default=10.0, metadata=spec("ALTITUDE rate.", unit="Hz", ge=0.0, le=1000.0))
    MISSION_CURRENT: float = field(default=1.0, metadata=spec("MISSION_CURRENT rate.", unit="Hz", ge=0.0, le=1000.0))
    SYSTEM_TIME: float = field(default=1.0, metadata=spec("SYSTEM_TIME rate.", unit="Hz", ge=0.0, le=1000.0))
    GPS_GLOBAL_ORIGIN: float = field(default=0.0, metadata=spec(
        "GPS_GLOBAL_ORIGIN rate (PX4: on request only).", unit="Hz", ge=0.0, le=1000.0))
    DISTANCE_SENSOR: float = field(default=10.0, metadata=spec(
        "DISTANCE_SENSOR rate: SIH's downward rangefinder (the true height over the tilt's cosine, in cm).",
        unit="Hz", ge=0.0, le=1000.0))

    def as_dict(self) -> dict[str, float]:
        return {k: getattr(self, k) for k in DEFAULT_RATES_HZ}


@dataclass(frozen=True)
class Px4Params:
    """``[sim.px4]``: PX4 parameters the followers boot with, by PX4's names (as ``PX4_PARAM_<NAME>`` does for PX4
    SITL); a client changes them at run time with PARAM_SET.  Defaults are PX4's (the SIH airframe's
    ``COM_RC_IN_MODE = 1``); where each takes effect: docs/protocol.md, "Failsafes"."""

    NAV_DLL_ACT: int = field(default=0, metadata=spec(
        "GCS connection loss action: 0 off, 1 Hold, 2 Return, 3 Land, 5 Terminate, 6 Disarm. Not 0: arming is"
        " refused while no GCS HEARTBEAT (MAV_TYPE_GCS) has been heard for COM_DL_LOSS_T.", ge=0, le=6))
    COM_DL_LOSS_T: int = field(default=10, metadata=spec(
        "GCS connection loss timeout: the link counts as lost this long after the last GCS HEARTBEAT (plus PX4's"
        " 2.5 s heartbeat timeout).", unit="s", ge=5, le=300))
    COM_OBL_RC_ACT: int = field(default=0, metadata=spec(
        "Offboard loss action (no RC is ever simulated): 0 Position, 1 Altitude, 2 Stabilized (that mode without"
        " sticks, as PX4 SITL flies it: 0 and 1 descend at MPC_LAND_SPEED and land, 2 holds), 3 Return, 4 Land,"
        " 5 Hold, 6 Terminate, 7 Disarm.", ge=0, le=7))
    COM_RC_IN_MODE: int = field(default=1, metadata=spec(
        "Manual control input (PX4 SIH's 1: MAVLink joystick); kept for clients that read it, no manual input"
        " is simulated.", ge=0, le=8))
    COM_FAIL_ACT_T: float = field(default=5.0, metadata=spec(
        "Hold this long before the GCS-loss failsafe action.", unit="s", ge=0.0, le=25.0))


@dataclass(frozen=True)
class SimConfig:
    """``[sim]``: the SITL followers (swarm sim): ports, home, PX4 parameters, telemetry.

    Follower m is MAVLink system m, component 1, PX4 SITL instance i = m - 1.  Its API (offboard)
    link sends to ``host:api_remote_base + i`` and listens on ``api_local_base + i``; its GCS link
    sends to ``host:gcs_remote_port`` and listens on ``gcs_local_base + i`` (PX4's defaults).
    Unlike PX4, instances past 9 keep their own ports; colliding ports are rejected when the
    followers are loaded (``swarm sim``; see :meth:`port_problems`), not by in-process runs, which
    open no ports.
    """

    host: str = field(default="127.0.0.1", metadata=spec("Address the followers send their links to."))
    bind: str = field(default="127.0.0.1", metadata=spec("Address the followers listen on."))
    api_remote_base: int = field(default=14540, metadata=spec("API/offboard link: instance i sends to this + i.",
                                                              ge=1, le=65535))
    api_local_base: int = field(default=14580, metadata=spec("API/offboard link: instance i listens on this + i.",
                                                             ge=1, le=65535))
    gcs_remote_port: int = field(default=14550, metadata=spec("GCS link: every instance sends here (QGroundControl).",
                                                              ge=1, le=65535))
    gcs_local_base: int = field(default=18570, metadata=spec("GCS link: instance i listens on this + i.", ge=1,
                                                             le=65535))
    gcs_link: bool = field(default=True, metadata=spec("Open the GCS link at all."))
    home_lat_deg: float = field(default=47.397742, metadata=spec("Latitude of the shared origin (PX4 SITL's default).",
                                                                 unit="deg", ge=-90.0, le=90.0))
    home_lon_deg: float = field(default=8.545594, metadata=spec("Longitude of the shared origin.", unit="deg",
                                                                ge=-180.0, le=180.0))
    home_alt_m: float = field(default=488.0, metadata=spec("Altitude (AMSL) of the shared origin.", unit="m",
                                                           ge=-500.0, le=9000.0))
    spacing_m: float = field(default=2.0, metadata=spec(
        "Follower m's home is spacing_m * (m - 1) east of the origin; its local NED frame is centred on its home.",
        unit="m", ge=0.0, le=10000.0))
    offboard_loss_timeout_s: float = field(default=1.0, metadata=spec(
        "COM_OF_LOSS_T: setpoints older than this count as lost.", unit="s", gt=0.0, le=60.0))
    offboard_loss_action: str | None = field(default=None, metadata=spec(
        "Failsafe when offboard setpoints are lost: 'px4' (what PX4 does: sim.px4.COM_OBL_RC_ACT), or, not as"
        " PX4, always 'hold', always 'land', or 'none' (no failsafe). Unset: 'px4' for the quadrotor; 'none' for"
        " the paper model, whose silence (delta = 0) is an input, not a lost link.",
        choices=("px4", "hold", "land", "none")))
    disarm_after_land_s: float = field(default=2.0, metadata=spec("COM_DISARM_LAND: auto-disarm delay after landing.",
                                                                  unit="s", ge=0.0, le=600.0))
    disarm_preflight_s: float = field(default=10.0, metadata=spec(
        "COM_DISARM_PRFLT: auto-disarm if armed this long without taking off (0: never).", unit="s", ge=0.0,
        le=3600.0))
    takeoff_altitude_m: float = field(default=2.5, metadata=spec("MIS_TAKEOFF_ALT: takeoff altitude above home.",
                                                                 unit="m", gt=0.0, le=1000.0))
    realtime_tick_ms: float = field(default=4.0, metadata=spec(
        "Real-time mode: how often the simulator wakes to integrate physics and send due telemetry.", unit="ms",
        gt=0.0, le=1000.0))
    origin_below_ground_m: float = field(default=0.35, metadata=spec(
        "The estimator's origin (GPS_GLOBAL_ORIGIN, the centre of the local NED frame) lies this far below the"
        " follower's ground, so a vehicle on the ground reports local z = -this (PX4 SIH: 0.35 m, measured);"
        " 0: the local frame is centred on home at the ground. Flying followers only (the paper model's frame"
        " is exact).", unit="m", ge=-100.0, le=100.0))
    height_error_m: float = field(default=0.0, metadata=spec(
        "Standard deviation of the estimator's height error (a first-order Gauss-Markov process with time"
        " constant height_error_tau_s): local z and the altitudes the follower reports carry it, and the"
        " follower flies its estimate, so its true height is off by it (PX4 SIH: about 0.1 m, measured);"
        " 0: exact.", unit="m", ge=0.0, le=10.0))
    height_error_tau_s: float = field(default=10.0, metadata=spec(
        "Time constant of the height error.", unit="s", gt=0.0, le=3600.0))
    home_alt_noise_m: float = field(default=0.6, metadata=spec(
        "HOME_POSITION's altitude is re-set from a GNSS altitude with this standard deviation, every"
        " home_reset_s while landed and disarmed and once at arming (its z moves with it; the ground does"
        " not). PX4 SIH: about 0.6 m, measured; 0: home fixed.", unit="m", ge=0.0, le=100.0))
    home_reset_s: float = field(default=1.0, metadata=spec(
        "Mean interval between those home re-sets (exponentially distributed).", unit="s", gt=0.0, le=3600.0))
    odometry_child_frame: str = field(default="local_ned", metadata=spec(
        "ODOMETRY's child frame, in which its velocity is expressed: 'local_ned' (what PX4 a70a5583 sends,"
        " measured) or 'body_frd' (velocity in the body frame).", choices=("local_ned", "body_frd")))
    mode_ack_twice: bool = field(default=True, metadata=spec(
        "Answer DO_SET_MODE with two COMMAND_ACKs, ACCEPTED and then the result, as PX4 a70a5583 does (measured:"
        " also when the mode is then refused); false: the result only."))
    paper_divergence_m: float = field(default=1e6, metadata=spec(
        "Paper model: a follower whose state leaves this bound (or stops being finite) is diverged: it says so"
        " (STATUSTEXT, SYS_STATUS health, HEARTBEAT system_status EMERGENCY), refuses to arm and stops"
        " reporting itself landed.", gt=0.0))
    px4: Px4Params = field(default_factory=Px4Params, metadata=spec("[sim.px4]"))
    rates: StreamRates = field(default_factory=StreamRates, metadata=spec("[sim.rates]"))

    def ports(self, followers: int) -> dict[str, list[int]]:
        """Every port the followers use, by role."""
        out = {
            "api_local": [self.api_local_base + i for i in range(followers)],
            "api_remote": [self.api_remote_base + i for i in range(followers)],
        }
        if self.gcs_link:
            out["gcs_local"] = [self.gcs_local_base + i for i in range(followers)]
            out["gcs_remote"] = [self.gcs_remote_port]
        return out

    def port_problems(self, followers: int) -> list[tuple[str, str]]:
        """Collisions between ports, as (key, reason) pairs."""
        ports = self.ports(followers)
        problems = []
        for role, values in ports.items():
            if max(values) > 65535:
                key = {"api_local": "api_local_base", "api_remote": "api_remote_base",
                       "gcs_local": "gcs_local_base"}.get(role, "gcs_remote_port")
                problems.append((key, f"{followers} followers need ports up to {max(values)}, above 65535"))
        owner: dict[int, str] = {}
        for role, values in ports.items():
            for i, port in enumerate(values):
                label = f"{role} of instance {i}" if role != "gcs_remote" else "the GCS port"
                if port in owner and not (role == "gcs_remote"):
                    key = {"api_local": "api_local_base", "api_remote": "api_remote_base",
                           "gcs_local": "gcs_local_base"}[role]
                    problems.append((key, f"port {port} is both the {owner[port]} and the {label}; with {followers}"
                                          f" followers keep the bases at least {followers} apart (for example"
                                          f" api_remote_base = 20000, api_local_base = 21000, gcs_local_base ="
                                          f" 22000)"))
                    return problems
                if role == "gcs_remote" and port in owner:
                    problems.append(("gcs_remote_port", f"port {port} is also the {owner[port]}"))
                    return problems
                owner[port] = label
        return problems
