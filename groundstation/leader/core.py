"""The leader's per-follower view and its slot logic, sans I/O.

:class:`LeaderCore` decodes what each follower sends (heartbeat, COMMAND_ACK, ODOMETRY, ...), keeps
a :class:`FollowerView` per follower, builds the commands and setpoints it sends, and turns one slot's
observations and CSI into setpoints with the scenario's policy - the same policy objects the in-process
engine runs, fed the same numbers (the state as ODOMETRY carries it, in float32).
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from link import radio
from mavwire import envelope, px4, txvector
from mavwire.codec import Codec, Msg, mav
from mavwire.vehicle_frame import VehicleFrame
from swarm_scenario.schema import Scenario
from swarm_sim.paper_model import PaperModel
from swarm_sim.physics import rotate_to_body

from ..policies import Decision, Observation, make_policy

POSITION_ONLY = 0x0C00 | 0b111111000  # x, y, z used; velocity, acceleration, yaw, yaw rate ignored
ALL_NINE = 0x0C00  # the paper model's nine fields; yaw and yaw rate ignored
NINE_AND_YAW = 0x0800  # flying followers: the nine fields and yaw = 0 (north, as the hover model assumes)
#: time_boot_ms of the keep-alive setpoints streamed before the run (and of a takeback's): never a slot's
#: stamp (t * slot_ms), so neither the emulator nor a follower takes a keep-alive for a slot's setpoint.
KEEPALIVE_STAMP = px4.KEEPALIVE_STAMP
#: ODOMETRY child frames whose velocity is already north-east-down (else it is the body frame's)
_NED_CHILD_FRAMES = (mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_LOCAL_FRD)


@dataclass
class FollowerView:
    """What the leader knows of one follower."""

    sysid: int
    heartbeat_at: float = -math.inf
    custom_mode: int | None = None
    armed: bool = False
    acks: dict = field(default_factory=dict)  # command -> last MAV_RESULT
    odometry_usec: int | None = None
    state: np.ndarray | None = None  # (9,) position, NED velocity, body rates: ODOMETRY, else LPN + ATTITUDE
    landed_state: int | None = None
    home: tuple[float, float, float] | None = None  # lat deg, lon deg, alt m (HOME_POSITION)
    sensors_health: int | None = None  # SYS_STATUS
    sensors_present: int | None = None
    lost: bool = False
    #: where its local frame sits and where its ground is in it (mavwire.vehicle_frame)
    frame: VehicleFrame = field(default_factory=VehicleFrame)
    #: the newest STATUSTEXTs it sent: (now, severity, text), chunks joined
    texts: deque = field(default_factory=lambda: deque(maxlen=20))
    text_count: int = 0  # STATUSTEXTs kept so far
    _chunks: dict = field(default_factory=dict)
    _lpn: tuple | None = None  # (position, velocity) from LOCAL_POSITION_NED, when there is no ODOMETRY
    _rates: np.ndarray | None = None

    @property
    def in_offboard(self) -> bool:
        return self.custom_mode is not None and px4.decode_custom_mode(self.custom_mode)[0] == px4.OFFBOARD


class LeaderCore:
    """Views of M followers plus the message builders and the slot decision."""

    def __init__(self, scenario: Scenario, model: PaperModel, ctx, r0: np.ndarray, signing=None):
        self.sc = scenario
        self.m = scenario.swarm.followers
        c = scenario.leader.connection
        # with a mavwire.signing.Signing: every frame signed, with one monotonic timestamp for all followers
        self.codecs = [Codec(c.sysid, c.compid, signing) for _ in range(self.m)]
        sysids = list(c.sysids) if c.sysids is not None else list(range(1, self.m + 1))
        self.views = [FollowerView(sysid) for sysid in sysids]
        self.index = {sysid: k for k, sysid in enumerate(sysids)}
        #: each vehicle's home in the shared frame (M, 3): positions are shifted by it in and out
        self.offsets = np.zeros((self.m, 3))
        self.flying = scenario.swarm.model != "paper"
        if self.flying:
            rangefinder = scenario.leader.flight.height_reference == "rangefinder"
            for v in self.views:
                v.frame = VehicleFrame(rangefinder=rangefinder)
        #: the safety envelope every slot's setpoint is clamped into (flying followers, from the first slot on)
        self.limits = envelope.Limits.of(scenario.envelope) if self.flying else None
        self.envelope_on = False
        self.clamps = [envelope.ClampCounts() for _ in range(self.m)]
        self.model = model
        self.policy = make_policy(ctx)
        self.r = np.array(r0, dtype=float)
        self.slot = 0
        self.malformed = 0
        self.foreign = 0  # messages from system ids that are not the expected follower

    # -- input ------------------------------------------------------------------------------
    def receive(self, msgs: list, now: float) -> dict[int, list]:
        """Route decoded messages to their followers by system id; returns {follower index: messages}.

        Messages from system ids that are not followers of this scenario, or from components other
        than the autopilot (1), are counted in ``foreign`` and ignored.
        """
        routed: dict[int, list] = {}
        for msg in msgs:
            k = self.index.get(msg.get_srcSystem())
            if k is None or msg.get_srcComponent() != 1:
                self.foreign += 1
                continue
            routed.setdefault(k, []).append(msg)
            self._update(self.views[k], msg, now)
        return routed

    @staticmethod
    def _update(view: FollowerView, msg, now: float) -> None:
        kind = msg.get_type()
        view.frame.observe(msg, now)
        if kind == "STATUSTEXT":
            _statustext(view, msg, now)
        elif kind == "HEARTBEAT":
            view.heartbeat_at = now
            view.custom_mode = msg.custom_mode
            view.armed = bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        elif kind == "COMMAND_ACK":
            view.acks[msg.command] = msg.result
        elif kind == "ODOMETRY":
            q = np.array(msg.q, dtype=float)
            v = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
            # the velocity is in the child frame: PX4 main sends LOCAL_NED (measured, docs/px4-reference.md
            # section 11), older PX4 and MAVLink's default BODY_FRD (rotated by the attitude)
            v_ned = v if msg.child_frame_id in _NED_CHILD_FRAMES else _body_to_ned(q, v)
            view.state = np.array([msg.x, msg.y, msg.z, *v_ned, msg.rollspeed, msg.pitchspeed, msg.yawspeed],
                                  dtype=float)
            view.odometry_usec = msg.time_usec
        elif kind == "EXTENDED_SYS_STATE":
            view.landed_state = msg.landed_state
        elif kind == "HOME_POSITION":
            view.home = (msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1e3)
        elif kind == "SYS_STATUS":
            view.sensors_health = msg.onboard_control_sensors_health
            view.sensors_present = msg.onboard_control_sensors_present
        elif kind == "LOCAL_POSITION_NED":
            view._lpn = (np.array([msg.x, msg.y, msg.z]), np.array([msg.vx, msg.vy, msg.vz]))
            if view.odometry_usec is None and view._rates is not None:  # no ODOMETRY from this vehicle
                view.state = np.concatenate([*view._lpn, view._rates])
        elif kind == "ATTITUDE":
            view._rates = np.array([msg.rollspeed, msg.pitchspeed, msg.yawspeed], dtype=float)
            if view.odometry_usec is None and view._lpn is not None:
                view.state = np.concatenate([*view._lpn, view._rates])

    # -- output -----------------------------------------------------------------------------
    def command(self, k: int, command: int, *params: float) -> bytes:
        p = list(params) + [float("nan")] * (7 - len(params))
        self.views[k].acks.pop(command, None)
        return self.codecs[k].encode(Msg("COMMAND_LONG", {
            "target_system": self.views[k].sysid, "target_component": 1, "command": command, "confirmation": 0,
            **{f"param{i + 1}": p[i] for i in range(7)}}))

    def set_mode(self, k: int, mode: px4.FlightMode) -> bytes:
        main, sub = mode.value
        return self.command(k, mav.MAV_CMD_DO_SET_MODE, float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main),
                            float(sub))

    def setpoint(self, k: int, fields: np.ndarray, stamp_ms: int, type_mask: int = ALL_NINE) -> bytes:
        names = ("x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz")
        return self.codecs[k].encode(Msg("SET_POSITION_TARGET_LOCAL_NED", {
            "time_boot_ms": int(stamp_ms) & 0xFFFFFFFF, "target_system": self.views[k].sysid, "target_component": 1,
            "coordinate_frame": mav.MAV_FRAME_LOCAL_NED, "type_mask": type_mask,
            **{n: float(v) for n, v in zip(names, fields)}, "yaw": 0.0, "yaw_rate": 0.0}))

    def tx_vector(self, k: int, u: np.ndarray, stamp_ms: int) -> bytes:
        """The transmit vector ``u`` (N_t,) beside follower k's setpoint, for the channel emulator to radiate
        (:mod:`mavwire.txvector`); nothing on a direct link (``channel.medium = "direct"``: no emulator)."""
        if self.sc.channel.medium == "direct":
            return b""
        return self.codecs[k].encode_many(txvector.messages(u, stamp_ms, self.views[k].sysid))

    def heartbeat(self, k: int) -> bytes:
        return self.codecs[k].encode(Msg("HEARTBEAT", {
            "type": mav.MAV_TYPE_GCS, "autopilot": mav.MAV_AUTOPILOT_INVALID, "base_mode": 0, "custom_mode": 0,
            "system_status": mav.MAV_STATE_ACTIVE, "mavlink_version": 3}))

    def keepalive(self, k: int) -> bytes:
        """A harmless setpoint for the offboard stream before the run: zero input, or hold position."""
        if self.sc.swarm.model == "paper":
            return self.setpoint(k, np.zeros(9), KEEPALIVE_STAMP)
        view = self.views[k]
        pos = view.state[:3] if view.state is not None else np.zeros(3)
        return self.setpoint(k, np.concatenate([pos, np.zeros(6)]), KEEPALIVE_STAMP, POSITION_ONLY)

    # -- the slot ---------------------------------------------------------------------------
    def observation(self, t: int, hhat: np.ndarray) -> Observation:
        x = np.array([v.state for v in self.views])
        x[:, :3] += self.offsets
        return Observation(t, x, self.r.copy(), hhat)

    def skip(self, t: int) -> None:
        """A slot without a decision (real time, no inputs yet): nothing is sent; the target moves on."""
        self.r = self.model.target_step(self.r)
        self.slot = t + 1

    def decide(self, t: int, hhat: np.ndarray) -> tuple[Decision, dict[int, bytes]]:
        """The policy's decision for slot t and the datagram of each follower with delta = 1: its setpoint
        ``s = Hhat u`` and, beside it, u (:meth:`tx_vector`).  Both in the vehicle's own frame: where vehicles
        have home offsets (flying), the setpoint's position is shifted by the offset, and u by
        ``Hhat^+ [offset; 0]`` (so that still ``Hhat u = s``; N_t >= 9 for flying followers); the returned
        decision's u is that radiated vector (on a direct link, with no radio, the policy's own)."""
        decision = self.policy.decide(self.observation(t, hhat))
        s = radio.wire_setpoint(hhat, decision.u)
        s[:, :3] -= self.offsets  # back to each vehicle's local frame
        if self.offsets.any() and self.sc.channel.medium != "direct":
            shift = np.zeros((self.m, 9))
            shift[:, :3] = self.offsets
            u = np.where(decision.delta[:, None], decision.u - radio.precode(hhat, shift), 0.0)
            decision = Decision(decision.delta, u)
        stamp = int(round(t * self.sc.run.slot_ms))
        mask = ALL_NINE if self.sc.swarm.model == "paper" else NINE_AND_YAW
        if self.envelope_on:
            decision = self._clamp(t, hhat, decision, s, mask)
        frames = {k: self.setpoint(k, s[k], stamp, mask) + self.tx_vector(k, decision.u[k], stamp)
                  for k in range(self.m) if decision.delta[k]}
        self.last_wire = s
        self.r = self.model.target_step(self.r)
        self.slot = t + 1
        return decision, frames


    def _clamp(self, t: int, hhat: np.ndarray, decision: Decision, s: np.ndarray, mask: int) -> Decision:
        """The setpoints of slot t (``s``, local frames, changed in place) inside each vehicle's envelope.

        A clamped setpoint is radiated as clamped (u again from it) and the policy is told that the vehicle holds
        it; a refused one (not finite, or the vehicle's ground unknown) is not sent: delta = 0."""
        delta, u = decision.delta.copy(), decision.u
        for k in np.nonzero(delta)[0]:
            v = self.views[k]
            fields, kinds = envelope.clamp(s[k], mask, self.limits, v.frame.ground_z, v.frame.home_xy())
            self.clamps[k].add(kinds)
            if fields is None:
                delta[k] = False
                continue
            if kinds:
                s[k] = fields
                shared = s[k].copy()
                shared[:3] += self.offsets[k]
                if u is decision.u:
                    u = u.copy()
                u[k] = radio.precode(hhat[k:k + 1], shared[None, :])[0]
                restart = getattr(self.policy, "restart", None)
                if restart is not None:
                    restart(int(k), shared, t)
        if u is decision.u and not (delta != decision.delta).any():
            return decision
        return Decision(delta, np.where(delta[:, None], u, 0.0))


def _statustext(view: FollowerView, msg, now: float) -> None:
    """Keep a vehicle's STATUSTEXT, its chunks (MAVLink 2: same id, chunk_seq 0, 1, ...) joined."""
    text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("utf-8", "replace")
    text = text.rstrip("\x00")
    ident = getattr(msg, "id", 0) or 0
    if ident == 0:  # a message of one chunk
        view.texts.append((now, int(msg.severity), text))
        view.text_count += 1
        return
    parts = view._chunks.setdefault(ident, [])
    parts.append(text)
    if len(text) < 50:  # the last chunk is the short one
        view.texts.append((now, int(msg.severity), "".join(parts)))
        view.text_count += 1
        del view._chunks[ident]
    elif len(view._chunks) > 8:
        view._chunks.pop(next(iter(view._chunks)))


def _body_to_ned(q: np.ndarray, v_body: np.ndarray) -> np.ndarray:
    """``R(q) v``, the inverse of :func:`swarm_sim.physics.rotate_to_body` (``R(q)^T = R(conj q)``)."""
    if q[0] == 1.0 and not q[1:].any():  # exact for the paper model's level attitude
        return v_body
    return rotate_to_body(q * np.array([1.0, -1.0, -1.0, -1.0]), v_body)
