"""A whole scenario file (:class:`Scenario`) and its checks across sections."""
from __future__ import annotations

from dataclasses import dataclass, field

from ..validate import spec
from .units import MAX_FOLLOWER_SLOTS, MAX_CSI_ENTRIES
from .run import RunConfig
from .swarm import SwarmConfig
from .channel import ChannelConfig
from .leader import EnvelopeConfig, LeaderConfig
from .sim import SimConfig
from .fabric import LinkConfig, ZenohConfig, SigningConfig, ReplayConfig


@dataclass(frozen=True)
class Scenario:
    """A whole scenario file."""

    run: RunConfig = field(default_factory=RunConfig, metadata=spec("[run]"))
    swarm: SwarmConfig = field(default_factory=SwarmConfig, metadata=spec("[swarm]"))
    channel: ChannelConfig = field(default_factory=ChannelConfig, metadata=spec("[channel]"))
    leader: LeaderConfig = field(default_factory=LeaderConfig, metadata=spec("[leader]"))
    sim: SimConfig = field(default_factory=SimConfig, metadata=spec("[sim]"))
    link: LinkConfig = field(default_factory=LinkConfig, metadata=spec("[link]"))
    zenoh: ZenohConfig = field(default_factory=ZenohConfig, metadata=spec("[zenoh]"))
    replay: ReplayConfig = field(default_factory=ReplayConfig, metadata=spec("[replay]"))
    signing: SigningConfig = field(default_factory=SigningConfig, metadata=spec("[signing]"))
    envelope: EnvelopeConfig = field(default_factory=EnvelopeConfig, metadata=spec("[envelope]"))

    def _check(self):
        ids = self.leader.connection.sysids
        if ids is not None:
            if len(ids) != self.swarm.followers:
                yield "leader.connection.sysids", f"has {len(ids)} entries but swarm.followers = {self.swarm.followers}"
            elif len(set(ids)) != len(ids):
                yield "leader.connection.sysids", "lists a system id twice"
            elif self.leader.connection.sysid in ids:
                yield "leader.connection.sysids", f"contains the leader's own system id {self.leader.connection.sysid}"
        if self.swarm.model != "paper":
            if self.channel.n_t < 9:
                yield "channel.n_t", f"is {self.channel.n_t}, but flying followers need all nine setpoint fields" \
                                     " (position, velocity, acceleration) delivered: n_t >= 9"
            if self.leader.policy in ("paper", "semantic_riccati", "csi_lqr"):
                yield "leader.policy", f"{self.leader.policy!r} assumes G = target_gain * I and zero input in silence;" \
                                       " flying followers hold their setpoint and track a moving target"
            alt, env = self.leader.flight.takeoff_altitude_m, self.envelope
            alt = 2.5 if alt is None else alt  # (leader_flight.takeoff_altitude's default for flying followers)
            if alt > 0 and not env.min_height_m <= alt <= env.max_height_m:
                yield "leader.flight.takeoff_altitude_m", f"is {alt:g} m, outside the envelope's heights" \
                                                          f" [{env.min_height_m:g}, {env.max_height_m:g}] m"
            if self.leader.policy == "semantic" and self.leader.power.peak_dbw is not None:
                yield "leader.power.peak_dbw", "per-slot caps are not supported by the hold-aware semantic policy" \
                                               " of flying followers (use average_dbw)"
        links = self.signing.follower_link_id
        if isinstance(links, tuple) and len(links) != self.swarm.followers:
            yield "signing.follower_link_id", f"has {len(links)} entries but swarm.followers = {self.swarm.followers}"
        b = self.leader.baselines
        if isinstance(b.sigma, tuple) and len(b.sigma) != self.swarm.followers:
            yield ("leader.baselines.sigma",
                   f"has {len(b.sigma)} entries but swarm.followers = {self.swarm.followers}")
        cells = self.run.slots * self.swarm.followers
        if cells > MAX_FOLLOWER_SLOTS:
            yield "run.slots", f"x swarm.followers = {cells} follower-slots, more than the {MAX_FOLLOWER_SLOTS} a run's" \
                               " per-slot tables hold (10 bytes each): split the run"
        if self.swarm.followers * self.channel.n_t > MAX_CSI_ENTRIES // 9:
            yield "channel.n_t", f"x swarm.followers = {self.swarm.followers * self.channel.n_t}: one slot's CSI (M x 9 x" \
                                 f" N_t numbers) would hold more than {MAX_CSI_ENTRIES} (72 MB a slot, on Zenoh too)"
        if self.leader.policy == "paper" and self.leader.paper.form == "dense" and self.swarm.followers > 200:
            yield "leader.paper.form", f"'dense' builds 9M x 9M matrices (O(M^4)); with M = {self.swarm.followers} use" \
                                       " 'reduced' (the same values, O(M)), or at most 200 followers"
        if self.run.clock == "realtime" and self.run.slot_ms < self.sim.realtime_tick_ms:
            yield "run.slot_ms", f"is {self.run.slot_ms:g} ms, shorter than the simulators' tick sim.realtime_tick_ms =" \
                                 f" {self.sim.realtime_tick_ms:g} ms: in real time no slot could be stepped on time"
