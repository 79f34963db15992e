"""The sans-I/O core of one follower: datagrams and ``now`` in, datagrams and events out.

The core decodes MAVLink (through :class:`~mavwire.codec.Codec`), applies PX4's command, mode and
offboard rules (:mod:`swarm_sim.vehicle_rules`), turns its flight mode into a :class:`Control` for
the physics, reads the physics back as a :class:`Snapshot`, and schedules PX4's telemetry streams
per link.  It never touches a socket or a clock: the host passes ``now`` (simulation seconds since
boot) into every call, so the same core runs free in real time or stepped slot by slot.

Links are names ("api", "gcs"); replies go out on the link a request came in on.

With a :class:`~mavwire.signing.Signing` (MAVLink 2 signing, ``[signing]``), every frame the core sends is
signed and every frame it receives is verified by its codec first: unsigned, wrongly signed, replayed and stale
frames never reach a handler (commands, setpoints, parameters: everything but the few messages PX4 accepts
unsigned) and are counted in ``codec.signing.stats``.
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from mavwire import px4
from mavwire.codec import Codec, Msg, has_message, mav, message_name
from mavwire.signing import Signing
from swarm_scenario.schema import SimConfig, SwarmConfig

from . import telemetry as tm
from .geo import ned_to_geodetic
from .params import ParamTable
from .physics import Control, Snapshot
from .vehicle_rules import ACCEPTED, DENIED, FAILED, UNSUPPORTED, Request, Status, decide, internal

COMPID = 1
FORCE_MAGIC = 21196
MAX_DATAGRAM = 1200
#: Telemetry we can send periodically or on request, by message name.
STREAMS = ("LOCAL_POSITION_NED", "ATTITUDE", "ODOMETRY", "GLOBAL_POSITION_INT", "SYS_STATUS", "EXTENDED_SYS_STATE",
           "GPS_RAW_INT", "BATTERY_STATUS", "HOME_POSITION")
STATE_MESSAGES = ("ODOMETRY", "LOCAL_POSITION_NED", "ATTITUDE")
ON_REQUEST = STREAMS + ("AUTOPILOT_VERSION", "PROTOCOL_VERSION", "HEARTBEAT")
KNOWN_MAIN = {px4.MANUAL, px4.ALTCTL, px4.POSCTL, px4.AUTO, px4.ACRO, px4.OFFBOARD, px4.STABILIZED, 8, 9, 10}
KNOWN_AUTO_SUB = set(range(1, 11))


@dataclass(frozen=True)
class VehicleConfig:
    """Everything one follower needs to know about itself."""

    sysid: int
    model: str  # "paper" or "quadrotor"
    home: tuple[float, float, float]  # lat deg, lon deg, alt m AMSL of this follower's home
    offboard_loss_action: str = "hold"
    rates_hz: dict = field(default_factory=dict)
    links: tuple[str, ...] = ("api", "gcs")
    params: dict = field(default_factory=dict)
    land_speed: float = 0.7

    @classmethod
    def for_follower(cls, m: int, swarm: SwarmConfig, sim: SimConfig) -> "VehicleConfig":
        """Follower m (1-based) of a scenario."""
        home = ned_to_geodetic(0.0, sim.spacing_m * (m - 1), 0.0, sim.home_lat_deg, sim.home_lon_deg, sim.home_alt_m)
        return cls(
            sysid=m, model=swarm.model, home=home,
            offboard_loss_action=sim.offboard_loss_action or ("none" if swarm.model == "paper" else "hold"),
            rates_hz=sim.rates.as_dict(), links=("api", "gcs") if sim.gcs_link else ("api",),
            params={"MIS_TAKEOFF_ALT": sim.takeoff_altitude_m, "COM_OF_LOSS_T": sim.offboard_loss_timeout_s,
                    "COM_DISARM_LAND": sim.disarm_after_land_s, "COM_DISARM_PRFLT": sim.disarm_preflight_s,
                    "MPC_LAND_SPEED": 0.7, "MPC_XY_CRUISE": 5.0},
        )


@dataclass(frozen=True)
class Event:
    """Something that happened to the vehicle, for logs and tests."""

    time: float
    kind: str  # "mode", "armed", "disarmed", "failsafe", "command"
    detail: str


@dataclass
class Setpoint:
    """The last accepted SET_POSITION_TARGET_LOCAL_NED, in local NED, NaN = not set."""

    position: tuple
    velocity: tuple
    acceleration: tuple
    yaw: float
    yaw_rate: float
    raw: tuple  # the nine fields, unset ones as 0 (the paper model's input)


def _nan_if(mask: int, bit: int, value: float) -> float:
    return float("nan") if mask & bit else float(value)


#: Bounds (absolute value) on what a quadrotor follower applies: position m (local NED about home), velocity m/s,
#: acceleration m/s^2, yaw rate rad/s.  Far beyond any multicopter's envelope (PX4 clamps to MPC_XY_VEL_MAX etc.
#: within them); a setpoint past one is rejected and counted, not clamped.  The paper model's nine fields are a
#: linear model's input with no physical range: any finite value is applied.
QUADROTOR_LIMITS = {"position": 1e5, "velocity": 100.0, "acceleration": 100.0, "yaw_rate": 100.0}
_GROUPS = (("position", ("x", "y", "z")), ("velocity", ("vx", "vy", "vz")), ("acceleration", ("afx", "afy", "afz")),
           ("yaw", ("yaw",)), ("yaw_rate", ("yaw_rate",)))
_BITS = {"x": 1, "y": 2, "z": 4, "vx": 8, "vy": 16, "vz": 32, "afx": 64, "afy": 128, "afz": 256, "yaw": 1024,
         "yaw_rate": 2048}


def _setpoint_problem(m, mask: int, body_frame: bool, model: str) -> str | None:
    """The stats key that rejects a setpoint, or None: every field the type_mask uses must be finite (NaN is not
    a way to say "not set": only the mask is) and, for the quadrotor, within :data:`QUADROTOR_LIMITS`."""
    for group, names in _GROUPS:
        if group == "position" and body_frame:  # MAV_FRAME_BODY_NED ignores position (as PX4)
            continue
        limit = QUADROTOR_LIMITS.get(group) if model == "quadrotor" else None
        for name in names:
            if mask & _BITS[name]:
                continue
            v = getattr(m, name)
            if not math.isfinite(v):
                return "setpoint with a non-finite field rejected"
            if limit is not None and abs(v) > limit:
                return f"setpoint with {group} beyond {limit:g} rejected"
    return None


class VehicleCore:
    """One PX4-like follower (see module docstring)."""

    def __init__(self, cfg: VehicleConfig, now: float = 0.0, signing: Signing | None = None):
        self.cfg = cfg
        self.codec = Codec(cfg.sysid, COMPID, signing)
        self.status = Status()
        self.params = ParamTable(cfg.params)
        self.battery = tm.Battery()
        z3 = np.zeros(3)
        self.snapshot = Snapshot(z3, z3, np.array([1.0, 0.0, 0.0, 0.0]), z3, z3)
        self.events: list[Event] = []
        self.stats: Counter = Counter()
        self.setpoint: Setpoint | None = None
        self._last_setpoint = -math.inf
        self.last_setpoint_stamp_ms: int | None = None  # time_boot_ms of the last accepted setpoint
        self._slot_raw: tuple | None = None
        self._hold = (0.0, 0.0, 0.0)
        self._takeoff_alt = 0.0
        self._pending_takeoff_alt: float | None = None
        self._rtl_landing = False
        self._armed_since = 0.0
        self._landed_since: float | None = None
        self._out: dict[str, list[bytes]] = {link: [] for link in cfg.links}
        self._intervals = {link: {n: self._default_interval(n) for n in STREAMS} for link in cfg.links}
        self._due = {link: {n: now for n in STREAMS} for link in cfg.links}
        self._heartbeat_due = {link: now for link in cfg.links}
        self.gcs_heartbeat_at = -math.inf

    # -- input ------------------------------------------------------------------------------
    def receive(self, link: str, data: bytes, now: float) -> int:
        """Handle one datagram that arrived on ``link``; returns how many of its messages came from a trusted
        sender: without signing, the well-formed ones; with signing, those signed with the key; never one with
        our own ids (an echo, or someone posing as us).  The shells let only such a sender re-point a link.

        Never raises on bad input: what does not decode is counted in ``codec.stats.malformed``, what signing
        refuses in ``codec.signing.stats``.
        """
        msgs = self.codec.decode(data)
        trusted = 0
        for msg in msgs:
            if msg.get_srcSystem() == self.cfg.sysid and msg.get_srcComponent() == COMPID:
                self.stats["message with our own id ignored"] += 1  # our own echo, or someone posing as us
                continue
            trusted += self.codec.trusted(msg)
            handler = _HANDLERS.get(msg.get_type())
            if handler is None:
                self.stats[f"unhandled {msg.get_type()}"] += 1
                continue
            handler(self, link, msg, now)
        return trusted

    def _send(self, link: str, msg: Msg) -> None:
        self._out[link].append(self.codec.encode(msg))

    def drain(self) -> list[tuple[str, bytes]]:
        """Datagrams to send since the last call, as (link, bytes), messages packed up to 1200 bytes."""
        out = []
        for link, frames in self._out.items():
            buf = b""
            for f in frames:
                if buf and len(buf) + len(f) > MAX_DATAGRAM:
                    out.append((link, buf))
                    buf = b""
                buf += f
            if buf:
                out.append((link, buf))
            frames.clear()
        return out

    def _event(self, now: float, kind: str, detail: str) -> None:
        self.events.append(Event(now, kind, detail))

    # -- commands -----------------------------------------------------------------------------
    def _on_command_long(self, link, m, now):
        params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        self._command(link, m, m.command, params, now)

    def _on_command_int(self, link, m, now):
        params = (m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z)
        self._command(link, m, m.command, params, now)

    def _command(self, link, m, command: int, p: tuple, now: float) -> None:
        own = self.cfg.sysid
        broadcast_ok = command in (mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, mav.MAV_CMD_REQUEST_PROTOCOL_VERSION)
        system_ok = m.target_system == own or (broadcast_ok and m.target_system == 0)
        if not system_ok or m.target_component not in (COMPID, 0):
            self.stats["command for another target"] += 1
            return
        self.stats["commands"] += 1
        handler = _COMMANDS.get(command)
        result = handler(self, link, p, now) if handler else UNSUPPORTED
        self._send(link, tm.command_ack(command, result, m.get_srcSystem(), m.get_srcComponent()))
        self._event(now, "command", f"{command} -> {result}")

    def _request(self, request: Request, now: float) -> int:
        self._refresh(now)
        result, transition = decide(self.status, request)
        if transition is not None:
            self._apply(transition, request.mode, now)
        return result

    def _cmd_arm(self, link, p, now):
        action = _round(p[0])
        if action not in (0, 1):
            return UNSUPPORTED
        forced = _round(p[1]) == FORCE_MAGIC
        return self._request(Request("arm" if action == 1 else "disarm", forced=forced), now)

    def _cmd_set_mode(self, link, p, now):
        base, main, sub = _round(p[0]), _round(p[1]), _round(p[2])
        if base is None or not base & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED or main is None:
            return DENIED
        sub = sub or 0
        mode = px4.mode_from_main_sub(main, sub)
        known = main in KNOWN_MAIN and (main != px4.AUTO or sub in KNOWN_AUTO_SUB or sub == 0)
        return self._request(Request("set_mode", mode=mode, known_mode=known), now)

    def _cmd_takeoff(self, link, p, now):
        alt_amsl = p[6]  # NAV_TAKEOFF param 7 is the altitude AMSL; NaN: MIS_TAKEOFF_ALT above home
        rel = self.params.values["MIS_TAKEOFF_ALT"]
        if math.isfinite(alt_amsl):
            rel = alt_amsl - self.cfg.home[2]
            if rel <= 0.0:
                return DENIED
        self._pending_takeoff_alt = rel
        try:
            return self._request(Request("set_mode", mode=px4.FlightMode.TAKEOFF), now)
        finally:
            self._pending_takeoff_alt = None

    def _cmd_land(self, link, p, now):
        return self._request(Request("set_mode", mode=px4.FlightMode.LAND), now)

    def _cmd_rtl(self, link, p, now):
        return self._request(Request("set_mode", mode=px4.FlightMode.RTL), now)

    def _cmd_set_interval(self, link, p, now):
        msg_id, interval = _round(p[0]), p[1]
        name = message_name(msg_id) if msg_id is not None else None
        if name not in STREAMS or not math.isfinite(interval):
            return FAILED
        if any(math.isfinite(v) and v != 0 for v in (p[2], p[3], p[6])):
            return FAILED
        if interval < 0:
            self._intervals[link][name] = None
        elif interval == 0:
            self._intervals[link][name] = self._default_interval(name)
        else:
            self._intervals[link][name] = interval / 1e6
        self._due[link][name] = now
        return ACCEPTED

    def _cmd_request_message(self, link, p, now):
        msg_id = _round(p[0])
        name = message_name(msg_id) if msg_id is not None else None
        if name not in ON_REQUEST:
            return DENIED
        self._send(link, self._build(name, now))
        return ACCEPTED

    def _cmd_capabilities(self, link, p, now):
        self._send(link, tm.autopilot_version(self.cfg.sysid))
        return ACCEPTED

    def _cmd_protocol_version(self, link, p, now):
        if not has_message("PROTOCOL_VERSION"):  # not in pymavlink's common dialect: we cannot send it
            return UNSUPPORTED
        self._send(link, tm.protocol_version())
        return ACCEPTED

    def _cmd_home(self, link, p, now):
        self._send(link, tm.home_position(now, self.cfg.home))
        return ACCEPTED

    # -- transitions ------------------------------------------------------------------------
    def _apply(self, transition: str, mode: px4.FlightMode | None, now: float) -> None:
        s = self.status
        if transition == "arm":
            s.armed, s.taken_off, self._armed_since, self._landed_since = True, False, now, None
            self._event(now, "armed", "")
        elif transition == "disarm":
            s.armed = False
            if s.mode in (px4.FlightMode.TAKEOFF, px4.FlightMode.LAND, px4.FlightMode.RTL):
                self._set_mode(px4.FlightMode.HOLD, now)
            self._event(now, "disarmed", "")
        elif transition == "enter_mode":
            s.failsafe = False
            self._set_mode(mode, now)
        elif transition == "enter_hold":
            self._set_mode(px4.FlightMode.HOLD, now)
        elif transition == "failsafe":
            action = self.cfg.offboard_loss_action
            if action == "none":
                return
            s.failsafe = True
            self._set_mode(px4.FlightMode.LAND if action == "land" else px4.FlightMode.HOLD, now)
            self._event(now, "failsafe", f"offboard setpoints lost; {action}")
        else:  # pragma: no cover - table and code out of step
            raise ValueError(f"unknown transition {transition!r}")

    def _set_mode(self, mode: px4.FlightMode, now: float) -> None:
        old = self.status.mode
        self.status.mode = mode
        self._hold = tuple(float(v) for v in self.snapshot.position)
        self._rtl_landing = False
        if mode is px4.FlightMode.TAKEOFF:
            pending = self._pending_takeoff_alt
            self._takeoff_alt = pending if pending is not None else self.params.values["MIS_TAKEOFF_ALT"]
        if old is not mode:
            self._event(now, "mode", f"{old.name} -> {mode.name}")

    # -- setpoints ----------------------------------------------------------------------------
    def _on_setpoint(self, link, m, now):
        if m.target_system not in (0, self.cfg.sysid) or m.target_component not in (0, COMPID):
            self.stats["setpoint for another target"] += 1
            return
        mask = m.type_mask
        body = m.coordinate_frame == mav.MAV_FRAME_BODY_NED
        if not body and m.coordinate_frame != mav.MAV_FRAME_LOCAL_NED:
            self.stats["setpoint in unsupported frame"] += 1
            return
        problem = _setpoint_problem(m, mask, body, self.cfg.model)
        if problem is not None:
            self.stats[problem] += 1
            return
        pos = [_nan_if(mask, 1, m.x), _nan_if(mask, 2, m.y), _nan_if(mask, 4, m.z)]
        vel = [_nan_if(mask, 8, m.vx), _nan_if(mask, 16, m.vy), _nan_if(mask, 32, m.vz)]
        acc = [_nan_if(mask, 64, m.afx), _nan_if(mask, 128, m.afy), _nan_if(mask, 256, m.afz)]
        if body:
            yaw = float(self.snapshot.euler[2])
            c, s_ = math.cos(yaw), math.sin(yaw)
            pos = [float("nan")] * 3
            vel = [c * vel[0] - s_ * vel[1], s_ * vel[0] + c * vel[1], vel[2]] if not any(map(math.isnan, vel)) \
                else [float("nan")] * 3
            acc = [c * acc[0] - s_ * acc[1], s_ * acc[0] + c * acc[1], acc[2]]
        used = pos + vel + acc
        if not all(math.isnan(v) for v in acc) and mask & mav.POSITION_TARGET_TYPEMASK_FORCE_SET:
            self.stats["force setpoint rejected"] += 1
            return
        if all(math.isnan(v) for v in used):
            self.stats["setpoint without position, velocity or acceleration"] += 1
            return
        yaw_sp = _nan_if(mask, 1024, m.yaw)
        yaw_rate_sp = _nan_if(mask, 2048, m.yaw_rate)
        raw = tuple(0.0 if math.isnan(v) else v for v in used)
        self.setpoint = Setpoint(tuple(pos), tuple(vel), tuple(acc), yaw_sp, yaw_rate_sp, raw)
        self._slot_raw = raw
        self._last_setpoint = now
        self.last_setpoint_stamp_ms = m.time_boot_ms
        self.stats["setpoints"] += 1

    # -- other messages -----------------------------------------------------------------------
    def _on_heartbeat(self, link, m, now):
        if m.type == mav.MAV_TYPE_GCS:
            self.gcs_heartbeat_at = now

    def _on_param_request_list(self, link, m, now):
        if self._for_me(m):
            for msg in self.params.all_msgs():
                self._send(link, msg)

    def _on_param_request_read(self, link, m, now):
        if self._for_me(m):
            name = self.params.lookup(m.param_id, m.param_index)
            if name is not None:
                self._send(link, self.params.value_msg(name))

    def _on_param_set(self, link, m, now):
        if self._for_me(m):
            name = self.params.set(m.param_id, m.param_value)
            if name is not None:
                self._send(link, self.params.value_msg(name))
            else:
                self.stats["param set refused"] += 1

    def _on_mission_request_list(self, link, m, now):
        if self._for_me(m):
            self._send(link, Msg("MISSION_COUNT", {"target_system": m.get_srcSystem(),
                                                   "target_component": m.get_srcComponent(), "count": 0,
                                                   "mission_type": m.mission_type}))

    def _on_timesync(self, link, m, now):
        if m.tc1 == 0:
            self._send(link, Msg("TIMESYNC", {"tc1": int(now * 1e9), "ts1": m.ts1}))

    def _for_me(self, m) -> bool:
        return m.target_system in (0, self.cfg.sysid) and m.target_component in (0, COMPID)

    # -- physics ------------------------------------------------------------------------------
    def _refresh(self, now: float) -> None:
        timeout = self.params.values["COM_OF_LOSS_T"]
        self.status.offboard_fresh = (now - self._last_setpoint) <= timeout

    def control(self, now: float) -> Control:
        """What the physics should do next (the navigator: mode -> target)."""
        s = self.status
        if not s.armed:
            return Control(armed=False, controlling=False)
        mode = s.mode
        hold = self._hold
        nan = float("nan")
        if mode is px4.FlightMode.OFFBOARD and self.setpoint is not None:
            sp = self.setpoint
            raw = self._slot_raw if self.cfg.model == "paper" else None
            return Control(True, True, sp.position, sp.velocity, sp.acceleration, sp.yaw, sp.yaw_rate, raw)
        if mode is px4.FlightMode.TAKEOFF:
            return Control(True, True, (hold[0], hold[1], -self._takeoff_alt), yaw=nan)
        if mode is px4.FlightMode.LAND or (mode is px4.FlightMode.RTL and self._rtl_landing):
            if s.landed:
                return Control(True, False)
            xy = (0.0, 0.0) if mode is px4.FlightMode.RTL else hold[:2]
            return Control(True, True, (xy[0], xy[1], nan), (nan, nan, self.cfg.land_speed))
        if mode is px4.FlightMode.RTL:
            return Control(True, True, (0.0, 0.0, hold[2]))
        if s.landed:  # HOLD on the ground: idle
            return Control(True, False)
        return Control(True, True, hold, (0.0, 0.0, 0.0))

    def observe(self, snap: Snapshot, now: float, dt: float) -> None:
        """Take the physics' state after a step of ``dt`` seconds, then run timers and failsafes."""
        self.snapshot = snap
        s = self.status
        if self.cfg.model == "paper":
            s.landed = not s.armed or s.mode is px4.FlightMode.LAND
            self._slot_raw = None  # the paper model's input lasts one step
        else:
            s.landed = bool(snap.landed)
        if s.armed and not s.landed:
            s.taken_off = True
        self.battery.drain(snap.thrust, dt)
        self._refresh(now)
        if s.mode is px4.FlightMode.OFFBOARD and not s.offboard_fresh and not s.failsafe:
            self._apply(internal(s, "offboard_lost"), None, now)
        if s.mode is px4.FlightMode.TAKEOFF and s.armed and -snap.position[2] >= self._takeoff_alt - 0.1:
            self._apply(internal(s, "takeoff_done"), None, now)
        if s.mode is px4.FlightMode.RTL and not self._rtl_landing and math.hypot(*snap.position[:2]) < 1.0:
            self._rtl_landing = True
        self._auto_disarm(now)

    def _auto_disarm(self, now: float) -> None:
        s = self.status
        if not s.armed:
            return
        if s.landed and s.taken_off:
            if self._landed_since is None:
                self._landed_since = now
            if now - self._landed_since >= self.params.values["COM_DISARM_LAND"]:
                self._apply(internal(s, "auto_disarm"), None, now)
        else:
            self._landed_since = None
        preflight = self.params.values["COM_DISARM_PRFLT"]
        if s.armed and not s.taken_off and preflight > 0 and now - self._armed_since >= preflight:
            self._apply(internal(s, "auto_disarm"), None, now)

    # -- telemetry ----------------------------------------------------------------------------
    def _default_interval(self, name: str) -> float | None:
        hz = self.cfg.rates_hz.get(name, 0.0)
        return 1.0 / hz if hz > 0 else None

    def landed_state(self) -> int:
        s = self.status
        if s.landed:
            return mav.MAV_LANDED_STATE_ON_GROUND
        if s.mode is px4.FlightMode.TAKEOFF:
            return mav.MAV_LANDED_STATE_TAKEOFF
        if s.mode is px4.FlightMode.LAND or (s.mode is px4.FlightMode.RTL and self._rtl_landing):
            return mav.MAV_LANDED_STATE_LANDING
        return mav.MAV_LANDED_STATE_IN_AIR

    def _build(self, name: str, now: float) -> Msg:
        snap = self.snapshot
        if name == "HEARTBEAT":
            return tm.heartbeat(self.status)
        if name == "LOCAL_POSITION_NED":
            return tm.local_position_ned(now, snap)
        if name == "ATTITUDE":
            return tm.attitude(now, snap)
        if name == "ODOMETRY":
            return tm.odometry(now, snap)
        if name == "GLOBAL_POSITION_INT":
            return tm.global_position_int(now, snap, self.cfg.home, self.cfg.home[2])
        if name == "GPS_RAW_INT":
            return tm.gps_raw_int(now, snap, self.cfg.home)
        if name == "SYS_STATUS":
            return tm.sys_status(self.battery, snap.thrust, self.codec.stats.malformed, self.battery.remaining > 0.1)
        if name == "EXTENDED_SYS_STATE":
            return tm.extended_sys_state(self.status, self.landed_state())
        if name == "BATTERY_STATUS":
            return tm.battery_status(self.battery, snap.thrust)
        if name == "HOME_POSITION":
            return tm.home_position(now, self.cfg.home)
        if name == "AUTOPILOT_VERSION":
            return tm.autopilot_version(self.cfg.sysid)
        if name == "PROTOCOL_VERSION":
            return tm.protocol_version()
        raise KeyError(name)

    def emit_due(self, now: float, lockstep: bool = False) -> None:
        """Queue the heartbeat (1 Hz) and every stream whose time has come, on every link.

        In lockstep the API link's state messages go out once per slot (:meth:`emit_state`) instead.
        """
        for link in self.cfg.links:
            if now >= self._heartbeat_due[link]:
                self._send(link, tm.heartbeat(self.status))
                self._heartbeat_due[link] = max(self._heartbeat_due[link] + 1.0, now + 0.5)
            for name, interval in self._intervals[link].items():
                if interval is None or now < self._due[link][name]:
                    continue
                if lockstep and link == "api" and name in STATE_MESSAGES:
                    continue
                self._send(link, self._build(name, now))
                nxt = self._due[link][name] + interval
                self._due[link][name] = nxt if nxt > now else now + interval

    def emit_state(self, now: float, link: str = "api") -> None:
        """Queue the state of this step (ODOMETRY, LOCAL_POSITION_NED, ATTITUDE): lockstep slot telemetry."""
        for name in STATE_MESSAGES:
            self._send(link, self._build(name, now))


def _round(v: float) -> int | None:
    return int(round(v)) if isinstance(v, (int, float)) and math.isfinite(v) else None


_HANDLERS = {
    "COMMAND_LONG": VehicleCore._on_command_long,
    "COMMAND_INT": VehicleCore._on_command_int,
    "SET_POSITION_TARGET_LOCAL_NED": VehicleCore._on_setpoint,
    "HEARTBEAT": VehicleCore._on_heartbeat,
    "PARAM_REQUEST_LIST": VehicleCore._on_param_request_list,
    "PARAM_REQUEST_READ": VehicleCore._on_param_request_read,
    "PARAM_SET": VehicleCore._on_param_set,
    "MISSION_REQUEST_LIST": VehicleCore._on_mission_request_list,
    "TIMESYNC": VehicleCore._on_timesync,
}

_COMMANDS = {
    mav.MAV_CMD_COMPONENT_ARM_DISARM: VehicleCore._cmd_arm,
    mav.MAV_CMD_DO_SET_MODE: VehicleCore._cmd_set_mode,
    mav.MAV_CMD_NAV_TAKEOFF: VehicleCore._cmd_takeoff,
    mav.MAV_CMD_NAV_LAND: VehicleCore._cmd_land,
    mav.MAV_CMD_NAV_RETURN_TO_LAUNCH: VehicleCore._cmd_rtl,
    mav.MAV_CMD_SET_MESSAGE_INTERVAL: VehicleCore._cmd_set_interval,
    mav.MAV_CMD_REQUEST_MESSAGE: VehicleCore._cmd_request_message,
    mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: VehicleCore._cmd_capabilities,
    mav.MAV_CMD_REQUEST_PROTOCOL_VERSION: VehicleCore._cmd_protocol_version,
    mav.MAV_CMD_GET_HOME_POSITION: VehicleCore._cmd_home,
}
