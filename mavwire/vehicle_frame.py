"""Where a PX4 vehicle's local NED frame sits, and where its ground is in it (pure: decoded messages in).

PX4's local NED frame (LOCAL_POSITION_NED, ODOMETRY, SET_POSITION_TARGET_LOCAL_NED) is centred on the
estimator's origin (GPS_GLOBAL_ORIGIN), not on home and not on the ground: on PX4 SITL (SIH) a vehicle resting
on the ground reads z = -0.54..-0.62, and HOME_POSITION's altitude moves by about +-1 m every 2 s while it is
disarmed (PX4 keeps resetting home from the GPS altitude).  So neither z = 0 nor the home altitude is the ground.

:class:`VehicleFrame` follows one vehicle's messages and keeps:

- ``origin``: the estimator origin (lat, lon, alt) from GPS_GLOBAL_ORIGIN, when the vehicle sends it (PX4 does
  on request: MAV_CMD_REQUEST_MESSAGE 49);
- ``home_geo`` / ``home_local``: HOME_POSITION's geodetic and local position (the newest);
- ``ground_z``: the local z of the vehicle's ground.  While it rests on the ground, disarmed (EXTENDED_SYS_STATE
  landed state ON_GROUND, HEARTBEAT without the armed flag), it is the median of the local z samples of the last
  ``window_s`` seconds; from arming on it is kept (``source = "landed"``): PX4's land detector reports ON_GROUND
  for a while after the motors lift the vehicle, and those samples are not the ground.  With ``rangefinder`` on, a downward DISTANCE_SENSOR in range while the vehicle is
  nearly level moves it towards ``z + d cos(tilt)`` with time constant ``tau_s`` (``source = "rangefinder"``):
  height above the ground under the vehicle, which also absorbs the estimator's height drift in flight.
  Heard first in flight (a channel emulator restarted under flying vehicles, which never sees them on the
  ground), it starts from HOME_POSITION's z (``source = "home"``): PX4 sets home on the ground at arming and
  keeps it in flight, so that is the ground where the vehicle took off, to the home altitude's error.

``height()`` is the height above that ground (positive up).  Everything is in the vehicle's own local frame.
"""
from __future__ import annotations

import math
from collections import deque

from .codec import mav

#: MAV_SENSOR_ROTATION_PITCH_270: a rangefinder facing down.
FACING_DOWN = 25
#: A rangefinder reading older than this is not used (s).
RANGE_FRESH_S = 0.5
#: Above this tilt a rangefinder reading is not used (rad).
MAX_TILT = math.radians(20.0)
#: How fast the rangefinder moves the ground (s): ``leader.flight.height_reference = "rangefinder"``.
RANGE_TAU_S = 0.3


def range_ground_step(ground_z, measured, dt, tau_s: float = RANGE_TAU_S):
    """The ground after one rangefinder reading ``measured`` (= local z + distance cos(tilt)), ``dt`` seconds after
    the previous one: it moves towards the reading by ``min(dt, tau) / tau``.  Floats or numpy arrays alike (the
    in-process engine applies the same rule to its vehicles: ``swarm_sim.quadrotor_plant``)."""
    return ground_z + (min(max(dt, 0.0), tau_s) / tau_s) * (measured - ground_z)


class VehicleFrame:
    """One vehicle's local-frame origin, home and ground, from its telemetry."""

    def __init__(self, window_s: float = 3.0, rangefinder: bool = False, tau_s: float = RANGE_TAU_S):
        self.window_s = window_s
        self.rangefinder = rangefinder
        self.tau_s = tau_s
        self.origin: tuple[float, float, float] | None = None
        self.home_geo: tuple[float, float, float] | None = None
        self.home_local: tuple[float, float, float] | None = None
        self.landed_state: int | None = None
        self.armed: bool | None = None
        self.z: float | None = None  # newest local z
        self.z_at: float = -math.inf
        self.tilt: float = 0.0
        self.ground_z: float | None = None
        self.source: str | None = None
        self.range_updates = 0
        self._samples: deque[tuple[float, float]] = deque()
        self._range: tuple[float, float] | None = None  # (time, distance m)
        self._range_at: float = -math.inf  # when the ground last moved by the rangefinder

    # -- input ------------------------------------------------------------------------------------------
    def observe(self, msg, now: float) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            self.armed = bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        elif kind in ("LOCAL_POSITION_NED", "ODOMETRY"):
            z = float(msg.z)
            if math.isfinite(z):
                self._z(z, now)
            if kind == "ODOMETRY":
                q = msg.q
                if all(math.isfinite(c) for c in q):
                    # tilt of the body z axis from the vertical: cos(tilt) = 1 - 2 (qx^2 + qy^2)
                    c = max(-1.0, min(1.0, 1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2])))
                    self.tilt = math.acos(c)
        elif kind == "ATTITUDE":
            if math.isfinite(msg.roll) and math.isfinite(msg.pitch):
                c = math.cos(msg.roll) * math.cos(msg.pitch)
                self.tilt = math.acos(max(-1.0, min(1.0, c)))
        elif kind == "EXTENDED_SYS_STATE":
            self.landed_state = msg.landed_state
        elif kind == "HOME_POSITION":
            self.home_geo = (msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1e3)
            self.home_local = (float(msg.x), float(msg.y), float(msg.z))
            if self.ground_z is None and self.armed and not self.on_ground and math.isfinite(self.home_local[2]):
                self.ground_z, self.source = self.home_local[2], "home"
        elif kind == "GPS_GLOBAL_ORIGIN":
            self.origin = (msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1e3)
        elif kind == "DISTANCE_SENSOR":
            if msg.orientation == FACING_DOWN and msg.min_distance < msg.current_distance < msg.max_distance:
                self._range = (now, msg.current_distance / 100.0)
                self._from_range(now)

    def _z(self, z: float, now: float) -> None:
        self.z, self.z_at = z, now
        if self.on_ground and self.armed is False:
            self._samples.append((now, z))
            while self._samples and self._samples[0][0] < now - self.window_s:
                self._samples.popleft()
            zs = sorted(s for _, s in self._samples)
            self.ground_z = zs[len(zs) // 2]
            self.source = "landed"
        else:
            self._samples.clear()

    def _from_range(self, now: float) -> None:
        """One rangefinder reading: the ground moves towards it by (time since the last reading) / tau."""
        if not self.rangefinder or self.on_ground or self.ground_z is None or self.z is None or self._range is None:
            return
        at, d = self._range
        if now - at > RANGE_FRESH_S or now - self.z_at > RANGE_FRESH_S or self.tilt > MAX_TILT:
            return
        measured = self.z + d * math.cos(self.tilt)
        dt = now - self._range_at if math.isfinite(self._range_at) else 0.0
        self._range_at = now
        self.ground_z = range_ground_step(self.ground_z, measured, dt, self.tau_s)
        self.source = "rangefinder"
        self.range_updates += 1

    # -- what it knows ------------------------------------------------------------------------------------
    @property
    def on_ground(self) -> bool:
        return self.landed_state == mav.MAV_LANDED_STATE_ON_GROUND

    def ground_samples_s(self) -> float:
        """How many seconds of on-ground samples the ground estimate rests on (0 once airborne)."""
        if len(self._samples) < 2:
            return 0.0
        return self._samples[-1][0] - self._samples[0][0]

    def height(self, z: float | None = None) -> float | None:
        """Height above the ground of local z (default: the newest), positive up; None if the ground is unknown."""
        z = self.z if z is None else z
        if z is None or self.ground_z is None:
            return None
        return self.ground_z - z

    def home_xy(self) -> tuple[float, float]:
        """Home's local north, east (the local origin if no HOME_POSITION came)."""
        return (self.home_local[0], self.home_local[1]) if self.home_local is not None else (0.0, 0.0)

    def origin_geo(self) -> tuple[float, float] | None:
        """(lat, lon) of the local frame's horizontal origin: GPS_GLOBAL_ORIGIN, else HOME_POSITION's geodetic
        position moved back by its local north/east (the same point where the two agree)."""
        if self.origin is not None:
            return self.origin[0], self.origin[1]
        if self.home_geo is None or self.home_local is None:
            return None
        lat, lon, _ = self.home_geo
        n, e, _ = self.home_local
        r = 6_371_008.8
        return lat - math.degrees(n / r), lon - math.degrees(e / (r * math.cos(math.radians(lat))))
