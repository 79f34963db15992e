"""The leader's per-follower view and its slot logic, sans I/O.

:class:`LeaderCore` decodes what each follower sends (heartbeat, COMMAND_ACK, ODOMETRY, ...), keeps
a :class:`FollowerView` per follower, builds the commands and setpoints it sends, and turns one slot's
observations and CSI into setpoints with the scenario's policy - the same policy objects the in-process
engine runs, fed the same numbers (the state as ODOMETRY carries it, in float32).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from link import radio
from mavwire import px4
from mavwire.codec import Codec, Msg, mav
from swarm_scenario.schema import Scenario
from swarm_sim.paper_model import PaperModel
from swarm_sim.physics import rotate_to_body

from .policies import Decision, Observation, make_policy

POSITION_ONLY = 0x0C00 | 0b111111000  # x, y, z used; velocity, acceleration, yaw, yaw rate ignored
ALL_NINE = 0x0C00  # the paper model's nine fields; yaw and yaw rate ignored
#: time_boot_ms of the keep-alive setpoints streamed before the run: never a slot's stamp (t * slot_ms),
#: so neither the emulator nor a follower takes a keep-alive for slot 0's setpoint.
KEEPALIVE_STAMP = 0xFFFFFFFF


@dataclass
class FollowerView:
    """What the leader knows of one follower."""

    sysid: int
    heartbeat_at: float = -math.inf
    custom_mode: int | None = None
    armed: bool = False
    acks: dict = field(default_factory=dict)  # command -> last MAV_RESULT
    odometry_usec: int | None = None
    state: np.ndarray | None = None  # (9,) from the last ODOMETRY: position, NED velocity, body rates
    landed_state: int | None = None

    @property
    def in_offboard(self) -> bool:
        return self.custom_mode is not None and px4.decode_custom_mode(self.custom_mode)[0] == px4.OFFBOARD


class LeaderCore:
    """Views of M followers plus the message builders and the slot decision."""

    def __init__(self, scenario: Scenario, model: PaperModel, ctx, r0: np.ndarray):
        self.sc = scenario
        self.m = scenario.swarm.followers
        c = scenario.leader.connection
        self.codecs = [Codec(c.sysid, c.compid) for _ in range(self.m)]
        self.views = [FollowerView(k + 1) for k in range(self.m)]
        self.model = model
        self.policy = make_policy(ctx)
        self.r = np.array(r0, dtype=float)
        self.slot = 0
        self.malformed = 0
        self.foreign = 0  # messages from system ids that are not the expected follower

    # -- input ------------------------------------------------------------------------------
    def receive(self, k: int, data: bytes, now: float) -> list:
        """Decode a datagram from follower k's link; returns the messages (for the tlog)."""
        codec = self.codecs[k]
        before = codec.stats.malformed
        msgs = codec.decode(data)
        self.malformed += codec.stats.malformed - before
        view = self.views[k]
        for msg in msgs:
            if msg.get_srcSystem() != view.sysid or msg.get_srcComponent() != 1:
                self.foreign += 1
                continue
            kind = msg.get_type()
            if kind == "HEARTBEAT":
                view.heartbeat_at = now
                view.custom_mode = msg.custom_mode
                view.armed = bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
            elif kind == "COMMAND_ACK":
                view.acks[msg.command] = msg.result
            elif kind == "ODOMETRY":
                q = np.array(msg.q, dtype=float)
                v_body = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
                v_ned = _body_to_ned(q, v_body)
                view.state = np.array([msg.x, msg.y, msg.z, *v_ned, msg.rollspeed, msg.pitchspeed, msg.yawspeed],
                                      dtype=float)
                view.odometry_usec = msg.time_usec
            elif kind == "EXTENDED_SYS_STATE":
                view.landed_state = msg.landed_state
        return msgs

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
        return Observation(t, x, self.r.copy(), hhat)

    def skip(self, t: int) -> None:
        """A slot without a decision (real time, no inputs yet): nothing is sent; the target moves on."""
        self.r = self.model.target_step(self.r)
        self.slot = t + 1

    def decide(self, t: int, hhat: np.ndarray) -> tuple[Decision, dict[int, bytes]]:
        """The policy's decision for slot t and the setpoint datagram of each follower with delta = 1."""
        decision = self.policy.decide(self.observation(t, hhat))
        s = radio.wire_setpoint(hhat, decision.u)
        stamp = int(round(t * self.sc.run.slot_ms))
        frames = {k: self.setpoint(k, s[k], stamp) for k in range(self.m) if decision.delta[k]}
        self.r = self.model.target_step(self.r)
        self.slot = t + 1
        return decision, frames


def _body_to_ned(q: np.ndarray, v_body: np.ndarray) -> np.ndarray:
    """``R(q) v``, the inverse of :func:`swarm_sim.physics.rotate_to_body` (``R(q)^T = R(conj q)``)."""
    if q[0] == 1.0 and not q[1:].any():  # exact for the paper model's level attitude
        return v_body
    return rotate_to_body(q * np.array([1.0, -1.0, -1.0, -1.0]), v_body)
