"""The sans-I/O core of one follower: datagrams and ``now`` in, datagrams and events out.

The core decodes MAVLink (through :class:`~mavwire.codec.Codec`), applies PX4's command, mode, offboard and
failsafe rules (:mod:`swarm_sim.vehicle_rules`, :mod:`swarm_sim.vehicle_commands`, :mod:`swarm_sim.failsafe`),
turns its flight mode into a :class:`Control` for the physics, reads the physics back as a :class:`Snapshot`, and
schedules PX4's telemetry streams per link.  It never touches a socket or a clock: the host passes ``now``
(simulation seconds since boot) into every call, so the same core runs free in real time or stepped slot by slot.

Links are names ("api", "gcs"); replies go out on the link a request came in on.  What PX4 says in STATUSTEXT
goes to every link where a ground station listens (:mod:`swarm_sim.statustext`, :mod:`swarm_sim.datalink`).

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
from mavwire.codec import Codec, Msg, mav
from mavwire.signing import Signing
from swarm_scenario.schema import DEFAULT_RATES_HZ, SimConfig, SwarmConfig

from . import failsafe
from . import statustext as st
from . import telemetry as tm
from .datalink import DataLink
from .estimator import Estimator
from .geo import ned_to_geodetic
from .mission import Missions
from .params import ParamTable
from .physics import Control, Snapshot
from .vehicle_commands import COMMANDS
from .vehicle_rules import UNSUPPORTED, Request, Status, can_arm, decide, internal
from .vehicle_services import SERVICES
from .vehicle_setpoints import QUADROTOR_LIMITS, Setpoint, parse  # noqa: F401  (QUADROTOR_LIMITS: fuzz targets)

COMPID = 1
MAX_DATAGRAM = 1200
#: Telemetry we can send periodically or on request, by message name.
STREAMS = tuple(DEFAULT_RATES_HZ) + ("TIMESYNC", "PING")
STATE_MESSAGES = ("ODOMETRY", "LOCAL_POSITION_NED", "ATTITUDE")
ON_REQUEST = STREAMS + ("AUTOPILOT_VERSION", "HEARTBEAT", "FLIGHT_INFORMATION")
#: PX4 streams these two on its onboard link (measured: PING 1 Hz to every system, TIMESYNC requests 10 Hz)
EXTRA_RATES_HZ = {"TIMESYNC": 10.0, "PING": 1.0}
#: the GCS link: at most PX4's "normal" mavlink mode's rates for these (src/modules/mavlink/mavlink_main.cpp,
#: configure_streams_to_default; docs/px4-reference.md section 7.2), the others as [sim.rates]
GCS_LINK_MAX_HZ = {"SYS_STATUS": 1.0, "EXTENDED_SYS_STATE": 1.0, "GPS_RAW_INT": 5.0, "VFR_HUD": 4.0,
                   "ALTITUDE": 1.0, "SYSTEM_TIME": 0.0, "TIMESYNC": 0.0, "PING": 0.1}


@dataclass(frozen=True)
class VehicleConfig:
    """Everything one follower needs to know about itself."""

    sysid: int
    model: str  # "paper" or "quadrotor"
    home: tuple[float, float, float]  # lat deg, lon deg, alt m AMSL of this follower's home (its ground)
    offboard_loss_action: str = "px4"
    rates_hz: dict = field(default_factory=dict)
    links: tuple[str, ...] = ("api", "gcs")
    params: dict = field(default_factory=dict)
    estimator: dict = field(default_factory=dict)  # Estimator keyword arguments (sim.origin_below_ground_m, ...)
    odometry_child_frame: str = "body_frd"
    divergence_m: float = 1e6
    mode_ack_twice: bool = True
    seed: int = 0

    @classmethod
    def for_follower(cls, m: int, swarm: SwarmConfig, sim: SimConfig, seed: int = 0) -> "VehicleConfig":
        """Follower m (1-based) of a scenario."""
        home = ned_to_geodetic(0.0, sim.spacing_m * (m - 1), 0.0, sim.home_lat_deg, sim.home_lon_deg, sim.home_alt_m)
        x = sim.px4
        return cls(
            sysid=m, model=swarm.model, home=home,
            offboard_loss_action=sim.offboard_loss_action or ("none" if swarm.model == "paper" else "px4"),
            rates_hz={**sim.rates.as_dict(), **EXTRA_RATES_HZ}, links=("api", "gcs") if sim.gcs_link else ("api",),
            params={"MIS_TAKEOFF_ALT": sim.takeoff_altitude_m, "COM_OF_LOSS_T": sim.offboard_loss_timeout_s,
                    "COM_DISARM_LAND": sim.disarm_after_land_s, "COM_DISARM_PRFLT": sim.disarm_preflight_s,
                    "MPC_LAND_SPEED": 0.7, "MPC_XY_CRUISE": 5.0, "NAV_DLL_ACT": x.NAV_DLL_ACT,
                    "COM_DL_LOSS_T": x.COM_DL_LOSS_T, "COM_OBL_RC_ACT": x.COM_OBL_RC_ACT,
                    "COM_RC_IN_MODE": x.COM_RC_IN_MODE, "COM_FAIL_ACT_T": x.COM_FAIL_ACT_T},
            # the paper model's state is the paper's, not a vehicle above a ground: its frame is exact
            estimator={} if swarm.model == "paper" else {
                "origin_below_ground_m": sim.origin_below_ground_m, "height_error_m": sim.height_error_m,
                "height_error_tau_s": sim.height_error_tau_s, "home_alt_noise_m": sim.home_alt_noise_m,
                "home_reset_s": sim.home_reset_s},
            odometry_child_frame=sim.odometry_child_frame, divergence_m=sim.paper_divergence_m,
            mode_ack_twice=sim.mode_ack_twice, seed=seed,
        )


@dataclass(frozen=True)
class Event:
    """Something that happened to the vehicle, for logs and tests."""

    time: float
    kind: str  # "mode", "armed", "disarmed", "failsafe", "command", "text"
    detail: str


class VehicleCore:
    """One PX4-like follower (see module docstring)."""

    def __init__(self, cfg: VehicleConfig, now: float = 0.0, signing: Signing | None = None):
        self.cfg = cfg
        self.codec = Codec(cfg.sysid, COMPID, signing)
        self.status = Status()
        self.params = ParamTable(cfg.params)
        self.battery = tm.Battery()
        rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, cfg.sysid, 0x5157]))
        self.est = Estimator(cfg.home[2], rng=rng, **cfg.estimator)
        self.log = st.StatusLog(cfg.links)
        self.datalink = DataLink(cfg.links)
        self.missions = Missions()
        self.streams, self.on_request = STREAMS, ON_REQUEST
        z3 = np.zeros(3)
        self.snapshot = Snapshot(z3, z3, np.array([1.0, 0.0, 0.0, 0.0]), z3, z3)
        self.events: list[Event] = []
        self.stats: Counter = Counter()
        self.setpoint: Setpoint | None = None
        self._last_setpoint = -math.inf
        self.last_setpoint_stamp_ms: int | None = None  # time_boot_ms of the last accepted setpoint
        self._slot_raw: tuple | None = None
        self._hold = (0.0, 0.0, 0.0)  # hold position (x, y, z in the estimator's frame)
        self._takeoff_alt = 0.0  # takeoff target altitude (AMSL)
        self._takeoff_z = 0.0  # the same as z of the estimator's frame
        self._takeoff_climb = True
        self.pending_takeoff_alt: float | None = None  # NAV_TAKEOFF's target altitude (AMSL) while it is decided
        self._rtl_landing = False
        self._behaviour = ""  # how a failsafe flies: failsafe.Action.behaviour
        self._datalink_action_at: float | None = None  # when the GCS-loss action follows its Hold
        self._armed_since = 0.0
        self._landed_since: float | None = None
        self._ping_seq = 0
        self.mission_link = cfg.links[0]
        self._broadcast: list[Msg] = []  # to every link at the next emit (PX4's PARAM_VALUE after a change)
        self._out: dict[str, list[bytes]] = {link: [] for link in cfg.links}
        self._intervals = {link: {n: self.default_interval(n, link) for n in STREAMS} for link in cfg.links}
        self._due = {link: {n: now for n in STREAMS} for link in cfg.links}
        self._heartbeat_due = {link: now for link in cfg.links}
        self.sync_params()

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

    def send(self, link: str, msg: Msg) -> None:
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

    def say(self, now: float, severity: int, text: str) -> None:
        """A STATUSTEXT, sent where a ground station listens."""
        self.log.log(now, severity, text)
        self._event(now, "text", text)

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
        handler = COMMANDS.get(command)
        result = handler(self, link, p, now) if handler else UNSUPPORTED
        if result is None:
            self._event(now, "command", f"{command} -> no answer")
            return
        if command == mav.MAV_CMD_DO_SET_MODE and self.cfg.mode_ack_twice:  # PX4 a70a5583: ACCEPTED, then the result
            self.send(link, tm.command_ack(command, mav.MAV_RESULT_ACCEPTED, m.get_srcSystem(), m.get_srcComponent()))
        self.send(link, tm.command_ack(command, result, m.get_srcSystem(), m.get_srcComponent()))
        self._event(now, "command", f"{command} -> {result}")

    def request(self, request: Request, now: float) -> int:
        self._refresh(now)
        result, transition = decide(self.status, request)
        if transition is not None:
            self._apply(transition, request.mode, now)
        return result

    # -- transitions ------------------------------------------------------------------------
    def _apply(self, transition: str, mode: px4.FlightMode | None, now: float) -> None:
        s = self.status
        if transition == "arm":
            s.armed, s.taken_off, self._armed_since, self._landed_since = True, False, now, None
            self.est.set_home_here(self.snapshot.position[2])
            if s.mode is px4.FlightMode.TAKEOFF:  # a takeoff chosen on the ground starts now, from here
                self._plan_takeoff()
            self._event(now, "armed", "")
        elif transition == "disarm":
            self._disarm(now)
        elif transition == "enter_mode":
            self._end_failsafe()
            self._set_mode(mode, now)
        elif transition == "enter_hold":
            self._set_mode(px4.FlightMode.HOLD, now)
        elif transition == "failsafe":
            self._offboard_failsafe(now)
        elif transition == "resume":
            self._end_failsafe()
            self._set_mode(px4.FlightMode.OFFBOARD, now)
            self._event(now, "failsafe", "offboard setpoints back: OFFBOARD again")
        elif transition == "datalink_failsafe":
            self._start_failsafe(failsafe.HOLD, "datalink", now)
            self._datalink_action_at = now + self.params.values["COM_FAIL_ACT_T"]
            self._event(now, "failsafe", "GCS connection lost; Hold, then NAV_DLL_ACT")
        else:  # pragma: no cover - table and code out of step
            raise ValueError(f"unknown transition {transition!r}")

    def _disarm(self, now: float) -> None:
        s = self.status
        s.armed = False
        if s.failsafe and self.cfg.offboard_loss_action == "px4":  # PX4 shows the user's mode again (measured)
            self._end_failsafe()
            self._set_mode(s.intended, now, user=False)
        elif s.mode in (px4.FlightMode.TAKEOFF, px4.FlightMode.LAND, px4.FlightMode.RTL):
            self._set_mode(px4.FlightMode.HOLD, now)
        self._event(now, "disarmed", "")

    def motors_off(self, now: float, why: str) -> None:
        """Flight termination / the Disarm failsafe: motors off wherever the vehicle is (it falls)."""
        self._disarm(now)
        self._event(now, "failsafe", f"motors off: {why}")

    def _start_failsafe(self, action: failsafe.Action, cause: str, now: float) -> None:
        s = self.status
        if action.mode is None:
            self.motors_off(now, cause)
            return
        s.failsafe, s.failsafe_cause, self._behaviour = True, cause, action.behaviour
        self._set_mode(action.mode, now, user=False)

    def _end_failsafe(self) -> None:
        s = self.status
        s.failsafe, s.failsafe_cause, self._behaviour, self._datalink_action_at = False, "", "", None

    def _offboard_failsafe(self, now: float) -> None:
        choice = self.cfg.offboard_loss_action
        if choice == "none":
            return
        if choice == "px4":
            action = failsafe.offboard_loss(self.params.values["COM_OBL_RC_ACT"])
        else:
            action = failsafe.fixed(choice)
        self.say(now, st.CRITICAL, "Failsafe activated\t")
        self._start_failsafe(action, "offboard", now)
        self._event(now, "failsafe", f"offboard setpoints lost; {action.mode.name if action.mode else 'motors off'}")

    def _set_mode(self, mode: px4.FlightMode, now: float, user: bool = True) -> None:
        old = self.status.mode
        self.status.mode = mode
        if user:
            self.status.intended = mode
        p = self.snapshot.position
        self._hold = (float(p[0]), float(p[1]), self.est.z_est(float(p[2])))
        self._rtl_landing = False
        if mode is px4.FlightMode.TAKEOFF:
            pending = self.pending_takeoff_alt
            self._takeoff_alt = pending if pending is not None else \
                self.est.home_alt + self.params.values["MIS_TAKEOFF_ALT"]
            self._plan_takeoff()
        if old is not mode:
            self._event(now, "mode", f"{old.name} -> {mode.name}")

    def _plan_takeoff(self) -> None:
        """Climb from the current position to ``_takeoff_alt`` (AMSL), unless already at or above it."""
        p = self.snapshot.position
        self._hold = (float(p[0]), float(p[1]), self.est.z_est(float(p[2])))
        self._takeoff_z = self.est.origin_alt - self._takeoff_alt
        self._takeoff_climb = self._takeoff_z < self._hold[2] - 0.1

    # -- setpoints ----------------------------------------------------------------------------
    def _on_setpoint(self, link, m, now):
        if m.target_system not in (0, self.cfg.sysid) or m.target_component not in (0, COMPID):
            self.stats["setpoint for another target"] += 1
            return
        sp = parse(m, float(self.snapshot.euler[2]), self.cfg.model)
        if isinstance(sp, str):
            self.stats[sp] += 1
            return
        self.setpoint = sp
        self._slot_raw = sp.raw
        self._last_setpoint = now
        self.last_setpoint_stamp_ms = m.time_boot_ms
        self.stats["setpoints"] += 1

    # -- other messages -----------------------------------------------------------------------
    def _on_heartbeat(self, link, m, now):
        if m.type == mav.MAV_TYPE_GCS:
            if self.datalink.heartbeat(link, now) == "regained":
                self.say(now, st.INFO, "GCS connection regained\t")
            self.status.gcs_lost = False

    def sync_params(self) -> None:
        self.status.gcs_required = self.params.values["NAV_DLL_ACT"] != 0

    def broadcast(self, msg: Msg) -> None:
        """Send ``msg`` on every link at the next telemetry step."""
        self._broadcast.append(msg)

    def for_me(self, m) -> bool:
        return m.target_system in (0, self.cfg.sysid) and m.target_component in (0, COMPID)

    # -- physics ------------------------------------------------------------------------------
    def _refresh(self, now: float) -> None:
        timeout = self.params.values["COM_OF_LOSS_T"]
        self.status.offboard_fresh = (now - self._last_setpoint) <= timeout

    def altitude_estimate(self) -> float:
        return self.est.alt_est(float(self.snapshot.position[2]))

    def control(self, now: float) -> Control:
        """What the physics should do next (the navigator: mode -> target, in the physics' frame)."""
        s = self.status
        if not s.armed:
            return Control(armed=False, controlling=False)
        mode, est = s.mode, self.est
        hx, hy, hz = self._hold
        hold = (hx, hy, est.z_phys(hz))
        nan = float("nan")
        if mode is px4.FlightMode.OFFBOARD and self.setpoint is not None:
            sp = self.setpoint
            if self.cfg.model == "paper":
                return Control(True, True, sp.position, sp.velocity, sp.acceleration, sp.yaw, sp.yaw_rate,
                               self._slot_raw)
            z = sp.position[2]
            pos = (sp.position[0], sp.position[1], est.z_phys(z) if math.isfinite(z) else z)
            return Control(True, True, pos, sp.velocity, sp.acceleration, sp.yaw, sp.yaw_rate, None)
        if mode is px4.FlightMode.TAKEOFF:
            if not self._takeoff_climb:
                return Control(True, False) if s.landed else Control(True, True, hold, (0.0, 0.0, 0.0))
            return Control(True, True, (hx, hy, est.z_phys(self._takeoff_z)), yaw=nan)
        descend = self._behaviour == "descend"
        if mode is px4.FlightMode.LAND or descend or (mode is px4.FlightMode.RTL and self._rtl_landing):
            if s.landed:
                return Control(True, False)
            xy = (0.0, 0.0) if mode is px4.FlightMode.RTL else (hx, hy)
            return Control(True, True, (xy[0], xy[1], nan), (nan, nan, self.params.values["MPC_LAND_SPEED"]))
        if mode is px4.FlightMode.RTL:
            return Control(True, True, (0.0, 0.0, hold[2]))
        if s.landed:  # HOLD (or a mode that cannot fly) on the ground: idle
            return Control(True, False)
        return Control(True, True, hold, (0.0, 0.0, 0.0))

    def observe(self, snap: Snapshot, now: float, dt: float) -> None:
        """Take the physics' state after a step of ``dt`` seconds, then run timers and failsafes."""
        self.snapshot = snap
        s = self.status
        was_landed = s.landed
        if self.cfg.model == "paper":
            s.landed = not s.armed or s.mode is px4.FlightMode.LAND
            self._slot_raw = None  # the paper model's input lasts one step
            self._check_divergence(snap, now)
        else:
            s.landed = bool(snap.landed)
        if s.armed and not s.landed and was_landed and self.cfg.model != "paper":
            self.say(now, st.INFO, "Takeoff detected\t")
        if s.armed and not s.landed:
            s.taken_off = True
        if s.armed and s.taken_off and s.landed and not was_landed and self.cfg.model != "paper":
            self.say(now, st.INFO, "Landing detected\t")
        self.est.step(now, s.landed and not s.armed)
        self.battery.drain(snap.thrust, dt)
        self._refresh(now)
        self._datalink(now)
        if s.mode is px4.FlightMode.OFFBOARD and not s.offboard_fresh and not s.failsafe and s.armed:
            self._apply(internal(s, "offboard_lost"), None, now)
        if s.failsafe and s.failsafe_cause == "offboard" and s.offboard_fresh and s.armed \
                and s.intended is px4.FlightMode.OFFBOARD and self.cfg.offboard_loss_action == "px4":
            self._apply(internal(s, "offboard_back"), None, now)
        if s.mode is px4.FlightMode.TAKEOFF and s.armed and self._takeoff_climb \
                and self.est.z_est(float(snap.position[2])) <= self._takeoff_z + 0.1:
            self._apply(internal(s, "takeoff_done"), None, now)
        if s.mode is px4.FlightMode.RTL and not self._rtl_landing and math.hypot(*snap.position[:2]) < 1.0:
            self._rtl_landing = True
        self._auto_disarm(now)

    def _datalink(self, now: float) -> None:
        s = self.status
        if self.datalink.update(now, self.params.values["COM_DL_LOSS_T"]) == "lost":
            s.gcs_lost = True
            self.say(now, st.INFO, "Connection to ground station lost\t")
            if s.armed and s.gcs_required and s.mode is not px4.FlightMode.LAND and failsafe.datalink_loss(
                    self.params.values["NAV_DLL_ACT"]) is not None:
                self._apply(internal(s, "datalink_lost"), None, now)
        if self._datalink_action_at is not None and now >= self._datalink_action_at and s.failsafe:
            self._datalink_action_at = None
            action = failsafe.datalink_loss(self.params.values["NAV_DLL_ACT"])
            if action is not None:
                self._start_failsafe(action, "datalink", now)

    def _check_divergence(self, snap: Snapshot, now: float) -> None:
        if self.status.diverged:
            return
        x = snap.state9
        if not np.all(np.isfinite(x)) or float(np.max(np.abs(x))) > self.cfg.divergence_m:
            self.status.diverged = True
            size = float(np.max(np.abs(x))) if np.all(np.isfinite(x)) else float("inf")
            self.say(now, st.EMERGENCY, f"swarm sim: paper model diverged (|x| {size:.3g} > {self.cfg.divergence_m:g})")
            self._event(now, "failsafe", "paper model diverged")

    def _auto_disarm(self, now: float) -> None:
        s = self.status
        if not s.armed:
            return
        if s.landed and s.taken_off:
            if self._landed_since is None:
                self._landed_since = now
            if now - self._landed_since >= self.params.values["COM_DISARM_LAND"]:
                self._apply(internal(s, "auto_disarm"), None, now)
                self.say(now, st.INFO, "Disarmed by landing\t")
        else:
            self._landed_since = None
        preflight = self.params.values["COM_DISARM_PRFLT"]
        if s.armed and not s.taken_off and preflight > 0 and now - self._armed_since >= preflight:
            self._apply(internal(s, "auto_disarm"), None, now)
            self.say(now, st.INFO, "Disarmed by auto preflight disarming\t")

    # -- telemetry ----------------------------------------------------------------------------
    def default_interval(self, name: str, link: str = "api") -> float | None:
        hz = self.cfg.rates_hz.get(name, 0.0)
        if link == "gcs":
            hz = min(hz, GCS_LINK_MAX_HZ.get(name, hz))
        return 1.0 / hz if hz > 0 else None

    def interval(self, link: str, name: str) -> float | None:
        return self._intervals[link][name]

    def set_interval(self, link: str, name: str, interval: float | None, now: float) -> None:
        self._intervals[link][name] = interval
        self._due[link][name] = now

    def landed_state(self) -> int:
        s = self.status
        if s.diverged:
            return mav.MAV_LANDED_STATE_UNDEFINED
        if s.landed:
            return mav.MAV_LANDED_STATE_ON_GROUND
        if s.mode is px4.FlightMode.TAKEOFF:
            return mav.MAV_LANDED_STATE_TAKEOFF
        if s.mode is px4.FlightMode.LAND or (s.mode is px4.FlightMode.RTL and self._rtl_landing):
            return mav.MAV_LANDED_STATE_LANDING
        return mav.MAV_LANDED_STATE_IN_AIR

    def _heartbeat(self) -> Msg:
        s = self.status
        return tm.heartbeat(s, offboard_controlling=self.setpoint is not None)  # PX4: flags of the last setpoint

    def build(self, name: str, now: float) -> Msg:
        snap, est, s = self.snapshot, self.est, self.status
        if name == "HEARTBEAT":
            return self._heartbeat()
        if name == "LOCAL_POSITION_NED":
            return tm.local_position_ned(now, snap, est)
        if name == "ATTITUDE":
            return tm.attitude(now, snap)
        if name == "ODOMETRY":
            return tm.odometry(now, snap, est, self.cfg.odometry_child_frame)
        if name == "GLOBAL_POSITION_INT":
            return tm.global_position_int(now, snap, self.cfg.home, est)
        if name == "GPS_RAW_INT":
            return tm.gps_raw_int(now, snap, self.cfg.home)
        if name == "SYS_STATUS":
            armable = self.battery.remaining > 0.1 and not (s.gcs_required and s.gcs_lost)
            return tm.sys_status(self.battery, snap.thrust, self.codec.stats.malformed, armable, s.diverged)
        if name == "EXTENDED_SYS_STATE":
            return tm.extended_sys_state(s, self.landed_state())
        if name == "BATTERY_STATUS":
            return tm.battery_status(self.battery, snap.thrust)
        if name == "HOME_POSITION":
            return tm.home_position(now, self.cfg.home, est)
        if name == "VFR_HUD":
            return tm.vfr_hud(snap, est)
        if name == "ALTITUDE":
            return tm.altitude(now, snap, est)
        if name == "MISSION_CURRENT":
            return self.missions.current_msg()
        if name == "SYSTEM_TIME":
            return tm.system_time(now)
        if name == "DISTANCE_SENSOR":
            return tm.distance_sensor(now, snap)
        if name == "GPS_GLOBAL_ORIGIN":
            return tm.gps_global_origin(now, self.cfg.home, est)
        if name == "FLIGHT_INFORMATION":
            return tm.flight_information(now)
        if name == "TIMESYNC":
            return Msg("TIMESYNC", {"tc1": 0, "ts1": int(now * 1e9)})
        if name == "PING":
            self._ping_seq += 1
            return Msg("PING", {"time_usec": tm._us(now), "seq": self._ping_seq, "target_system": 0,
                                "target_component": 0})
        if name == "AUTOPILOT_VERSION":
            return tm.autopilot_version(self.cfg.sysid)
        raise KeyError(name)

    def emit_due(self, now: float, lockstep: bool = False) -> None:
        """Queue the heartbeat (1 Hz), every stream whose time has come and the STATUSTEXTs, on every link.

        In lockstep the API link's state messages go out once per slot (:meth:`emit_state`) instead.
        """
        for msg in self.missions.due(now):
            self.send(self.mission_link, msg)
        broadcast, self._broadcast = self._broadcast, []
        for link in self.cfg.links:
            for msg in broadcast:
                self.send(link, msg)
            for msg in self.log.deliver(link, now, self.datalink.listening(link, now)):
                self.send(link, msg)
            if now >= self._heartbeat_due[link]:
                self.send(link, self._heartbeat())
                self._heartbeat_due[link] = max(self._heartbeat_due[link] + 1.0, now + 0.5)
            for name, interval in self._intervals[link].items():
                if interval is None or now < self._due[link][name]:
                    continue
                if lockstep and link == "api" and name in STATE_MESSAGES:
                    continue
                self.send(link, self.build(name, now))
                nxt = self._due[link][name] + interval
                self._due[link][name] = nxt if nxt > now else now + interval

    def emit_state(self, now: float, link: str = "api") -> None:
        """Queue the state of this step (ODOMETRY, LOCAL_POSITION_NED, ATTITUDE): lockstep slot telemetry."""
        for name in STATE_MESSAGES:
            self.send(link, self.build(name, now))

    @property
    def can_arm(self) -> bool:
        return can_arm(self.status)


_HANDLERS = {
    "COMMAND_LONG": VehicleCore._on_command_long,
    "COMMAND_INT": VehicleCore._on_command_int,
    "SET_POSITION_TARGET_LOCAL_NED": VehicleCore._on_setpoint,
    "HEARTBEAT": VehicleCore._on_heartbeat,
    **SERVICES,
}
