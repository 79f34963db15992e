"""Fuzz targets for the UDP-facing MAVLink decoders: the follower core, the leader core, the channel emulator.

Each target feeds one input to the real handler and checks what it did against an independent decode of
the same bytes: every datagram is either delivered (well-formed messages) or counted as malformed; every
setpoint for the follower is applied or counted as rejected, and one with a non-finite or out-of-range
field it uses is never applied; whatever the code sends in reply decodes cleanly.
"""
from __future__ import annotations

import math
import random
import socket
import time

import numpy as np

from mavwire import px4
from mavwire.codec import Codec, Msg, mav
from swarm_scenario.load import scenario_from_table
from swarm_sim.host import free_udp_block

from .mavlink_gen import MavlinkInputs

SETPOINT = "SET_POSITION_TARGET_LOCAL_NED"
GCS = (245, 190)
VEHICLE_TYPES = ("COMMAND_LONG", "COMMAND_LONG", "COMMAND_INT", SETPOINT, SETPOINT, SETPOINT, "HEARTBEAT", "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ",
                 "PARAM_SET", "MISSION_REQUEST_LIST", "TIMESYNC")
LEADER_TYPES = ("HEARTBEAT", "COMMAND_ACK", "ODOMETRY", "EXTENDED_SYS_STATE", "SYS_STATUS", "LOCAL_POSITION_NED")
_FIELDS = ("x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz")


def fuzz_scenario(model: str = "paper", followers: int = 1, extra: dict | None = None):
    table = {"run": {"name": "fuzz", "seed": 5, "slots": 1000}, "channel": {"n_t": 3 if model == "paper" else 9},
             "swarm": {"followers": followers, "model": model}}
    for section, values in (extra or {}).items():
        table.setdefault(section, {}).update(values)
    return scenario_from_table(table, "<fuzz>")


def reference_decode(data: bytes) -> tuple[list, int]:
    """The messages of a datagram and how many malformed units the codec counts, by a fresh codec."""
    c = Codec(0, 0)
    msgs = c.decode(data)
    return msgs, c.stats.malformed


def _gcs_messages(target: int) -> list[Msg]:
    """What a ground station (the leader, MAVSDK, QGroundControl) sends a follower."""
    nan = float("nan")

    def cmd(command, *p, name="COMMAND_LONG"):
        p = list(p) + [nan] * (7 - len(p))
        if name == "COMMAND_INT":
            return Msg(name, {"target_system": target, "target_component": 1, "frame": 0, "command": command,
                              "current": 0, "autocontinue": 0, "param1": p[0], "param2": p[1], "param3": p[2],
                              "param4": p[3], "x": 0, "y": 0, "z": p[6]})
        return Msg(name, {"target_system": target, "target_component": 1, "command": command, "confirmation": 0,
                          **{f"param{i + 1}": p[i] for i in range(7)}})

    main, sub = px4.FlightMode.OFFBOARD.value
    sp = {"time_boot_ms": 20, "target_system": target, "target_component": 1, "coordinate_frame": 1,
          "type_mask": 0x0C00, **{f: 0.5 for f in _FIELDS}, "yaw": 0.0, "yaw_rate": 0.0}
    return [
        Msg(SETPOINT, sp), Msg(SETPOINT, {**sp, "type_mask": 0x0DF8}), Msg(SETPOINT, {**sp, "coordinate_frame": 8}),
        cmd(mav.MAV_CMD_DO_SET_MODE, float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub)),
        cmd(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0), cmd(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0),
        cmd(mav.MAV_CMD_NAV_TAKEOFF), cmd(mav.MAV_CMD_NAV_LAND), cmd(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH),
        cmd(mav.MAV_CMD_SET_MESSAGE_INTERVAL, 331.0, 10000.0), cmd(mav.MAV_CMD_REQUEST_MESSAGE, 148.0),
        cmd(mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1.0, name="COMMAND_INT"),
        Msg("HEARTBEAT", {"type": mav.MAV_TYPE_GCS, "autopilot": 8, "base_mode": 0, "custom_mode": 0,
                          "system_status": 4, "mavlink_version": 3}),
        Msg("PARAM_REQUEST_LIST", {"target_system": target, "target_component": 1}),
        Msg("PARAM_REQUEST_READ", {"target_system": target, "target_component": 1, "param_id": b"COM_OF_LOSS_T",
                                   "param_index": -1}),
        Msg("PARAM_SET", {"target_system": target, "target_component": 1, "param_id": b"MIS_TAKEOFF_ALT",
                          "param_value": 5.0, "param_type": 9}),
        Msg("MISSION_REQUEST_LIST", {"target_system": target, "target_component": 1, "mission_type": 0}),
        Msg("TIMESYNC", {"tc1": 0, "ts1": 12345}),
    ]


def gcs_seeds(target: int) -> list[bytes]:
    codec = Codec(*GCS)
    msgs = _gcs_messages(target)
    return [codec.encode(m) for m in msgs] + [codec.encode_many(msgs[:4]), codec.encode_many(msgs[3:9])]


def tx_vector_seeds(target: int, n_t: int) -> list[bytes]:
    """What our leader sends through the emulator: a setpoint with its transmit vector beside it (TUNNEL,
    :mod:`mavwire.txvector`), for slots 0 and 1 (20 ms slots)."""
    from mavwire import txvector

    codec = Codec(*GCS)
    sp = _gcs_messages(target)[0]
    out = []
    for stamp in (0, 20):
        msg = Msg(SETPOINT, {**sp.fields, "time_boot_ms": stamp})
        u = np.linspace(-1.0, 1.0, n_t) * (1 + stamp)
        out.append(codec.encode(msg) + codec.encode_many(txvector.messages(u, stamp, target)))
    return out


def _violates(m, model: str) -> bool:
    """The rule of docs/protocol.md, written independently of the vehicle: a used field non-finite, or (quadrotor)
    beyond its bound."""
    from swarm_sim.vehicle import QUADROTOR_LIMITS

    groups = [("position", _FIELDS[:3], (1, 2, 4)), ("velocity", _FIELDS[3:6], (8, 16, 32)),
              ("acceleration", _FIELDS[6:], (64, 128, 256)), ("yaw", ("yaw",), (1024,)),
              ("yaw_rate", ("yaw_rate",), (2048,))]
    for group, names, bits in groups:
        if group == "position" and m.coordinate_frame == mav.MAV_FRAME_BODY_NED:
            continue
        for name, bit in zip(names, bits):
            v = getattr(m, name)
            if m.type_mask & bit:
                continue
            if not math.isfinite(v):
                return True
            if model == "quadrotor" and group in QUADROTOR_LIMITS and abs(v) > QUADROTOR_LIMITS[group]:
                return True
    return False


def _clean(datagrams) -> None:
    for data in datagrams:
        msgs, bad = reference_decode(data)
        assert bad == 0 and msgs, f"the code sent a datagram that does not decode cleanly: {data[:40].hex()}"


#: The key of the signed targets (a fixed test key: the fuzzer plays the ground station that holds it).
FUZZ_KEY = bytes(range(32))


def signature_ok(frame: bytes, key: bytes) -> bool:
    """MAVLink 2 signing, checked independently of mavwire.signing: a signed frame's last 6 bytes are the first 6
    of sha256(key + the frame up to them) (header, payload, CRC, link id, timestamp)."""
    import hashlib

    return len(frame) >= 12 + 2 + 13 and frame[0] == 0xFD and bool(frame[2] & 1) and \
        hashlib.sha256(key + frame[:-6]).digest()[:6] == frame[-6:]


class VehicleTarget:
    """``VehicleCore.receive`` of one follower (``swarm sim``'s UDP input path), with its physics stepped.

    ``signed``: the follower has the run's key (``[signing]``, unsigned input refused): the seeds are signed by a
    ground station with the key, the mutations break their signatures, and no setpoint may be applied unless its
    frame's signature checks out independently (:func:`signature_ok`)."""

    def __init__(self, model: str, signed: bool = False):
        from mavwire.signing import Signing
        from swarm_sim.host import build_host

        self.model, self.signed = model, signed
        self.name = f"vehicle ({'signed ' if signed else ''}{model})"
        extra = {"signing": {"enabled": True, "key_env": "SWARM_FUZZ_UNUSED"}} if signed else None
        key = FUZZ_KEY if signed else None
        self._build = lambda: build_host(fuzz_scenario(model, extra=extra), [1], key=key)
        self.host = self._build()
        # a ground station that signs with the key on the wall clock (the seeds, fed again, are replays)
        self._gcs = Codec(*GCS, Signing(FUZZ_KEY, 7)) if signed else Codec(*GCS)
        seeds = [self._gcs.encode(m) for m in _gcs_messages(1)] if signed else gcs_seeds(1)
        if signed:  # beside them the same unsigned and signed with another key: both to be refused
            seeds += gcs_seeds(1)[:6] + [Codec(*GCS, Signing(bytes(32), 7)).encode(m) for m in _gcs_messages(1)[:6]]
        self.inputs = MavlinkInputs(seeds, VEHICLE_TYPES, (1, 2), (GCS, (1, 1), (2, 1), (255, 0)))
        self.fed = 0

    def _bringup(self) -> list[bytes]:
        """Setpoint, OFFBOARD, arm: fresh (and, signed, with a current timestamp: not a replay)."""
        if not self.signed:
            return [gcs_seeds(1)[i] for i in (0, 3, 4)]
        msgs = _gcs_messages(1)
        return [self._gcs.encode(msgs[i]) for i in (0, 3, 4)]

    def next_input(self, rng) -> bytes:
        return self.inputs.next(rng)

    def feed(self, data: bytes) -> str:
        host, core = self.host, self.host.cores[0]
        if self.fed % 200 == 0:  # keep it armed in Offboard, so that accepted setpoints are applied
            for d in self._bringup():
                host.receive(0, "api", d, host.now)
        self.fed += 1
        ref, ref_bad = reference_decode(data)
        cs = core.codec.stats
        bad0, msgs0 = cs.malformed, cs.messages_in
        stats0, sp0 = core.stats.copy(), core.setpoint
        host.receive(0, "api", data, host.now)
        if not self.signed:  # (signed: what signing refuses never counts as delivered)
            assert cs.messages_in - msgs0 == len(ref), "messages delivered differ from an independent decode"
        assert cs.malformed - bad0 == ref_bad, "malformed count differs from an independent decode"
        assert ref or ref_bad > 0, "a datagram without a message was not counted malformed"
        self._check_setpoints(ref, stats0, sp0)
        _clean(d for _, _, d in host.outbox())
        if self.fed % 16 == 0:
            host.advance(host.now + 0.02)
            _clean(d for _, _, d in host.outbox())
            x = host.physics.batch.state9() if self.model == "quadrotor" else host.physics.x
            if self.model == "quadrotor":
                assert np.all(np.isfinite(x)), "the quadrotor's state became non-finite"
            elif not np.all(np.isfinite(x)):  # the linear model may legitimately diverge on big finite inputs
                self.host = self._build()
        return "malformed" if ref_bad else "accepted"

    def _check_setpoints(self, ref, stats0, sp0) -> None:
        core = self.host.cores[0]
        sps = [m for m in ref if m.get_type() == SETPOINT and (m.get_srcSystem(), m.get_srcComponent()) != (1, 1)]
        applied = core.stats["setpoints"] - stats0["setpoints"]
        rejected = sum(v - stats0[k] for k, v in core.stats.items() if "setpoint" in k and k != "setpoints")
        if self.signed:  # a setpoint applied must be signed with the key; signing refuses the rest before the core
            sps = [m for m in sps if signature_ok(bytes(m.get_msgbuf()), FUZZ_KEY)]
            assert applied + rejected <= len(sps), f"{len(sps)} setpoints signed with the key, {applied} applied"
        else:
            assert applied + rejected == len(sps), f"{len(sps)} setpoints, {applied} applied, {rejected} rejected"
        assert applied <= len(sps) - sum(_violates(m, self.model) for m in sps), \
            "a setpoint with a non-finite or out-of-range field was applied"
        sp = core.setpoint
        if sp is not sp0 and sp is not None:
            assert all(math.isfinite(v) for v in sp.raw), "an applied setpoint is not finite"


class LeaderTarget:
    """``swarm leader``'s UDP input path: a connection's decoder, then ``LeaderCore.receive`` routing by system id."""

    name = "leader"

    def __init__(self):
        from groundstation.policies.context import policy_context
        from groundstation.leader.core import LeaderCore
        from swarm_sim.host import build_host
        from swarm_sim.paper_model import paper_setup

        sc = fuzz_scenario("paper", followers=2)
        ps = paper_setup(sc, streams=())
        self.core = LeaderCore(sc, ps.model, policy_context(sc, ps.model), ps.r0)
        from mavwire.codec import Codec

        self.decoder = Codec(0, 0)  # one per connection, as LeaderProcess.pump has
        host = build_host(sc, [1, 2])
        seeds = []
        for _ in range(120):  # a real follower's telemetry: heartbeats, streams, state
            host.advance(host.now + 0.02)
            seeds += [d for _, _, d in host.outbox()]
        self.inputs = MavlinkInputs(seeds, LEADER_TYPES, (245, 1, 2), ((1, 1), (2, 1), (1, 0), GCS))
        self.now = 0.0

    def next_input(self, rng) -> bytes:
        return self.inputs.next(rng)

    def feed(self, data: bytes) -> str:
        core = self.core
        ref, ref_bad = reference_decode(data)
        bad0, foreign0 = self.decoder.stats.malformed, core.foreign
        self.now += 0.001
        msgs = self.decoder.decode(data)
        routed = core.receive(msgs, self.now)
        assert len(msgs) == len(ref), "messages delivered differ from an independent decode"
        assert self.decoder.stats.malformed - bad0 == ref_bad, "malformed count differs from an independent decode"
        assert ref or ref_bad > 0, "a datagram without a message was not counted malformed"
        foreign = sum(m.get_srcSystem() not in (1, 2) or m.get_srcComponent() != 1 for m in ref)
        assert core.foreign - foreign0 == foreign, "messages from another system were not counted as foreign"
        assert sum(len(v) for v in routed.values()) == len(ref) - foreign, "a follower's message was not routed"
        for v in core.views:
            assert v.state is None or (v.state.shape == (9,))
        return "malformed" if ref_bad else "accepted"


class EmulatorTarget:
    """The channel emulator's leader-side input (``swarm link``): a real UDP datagram to its leader-side port,
    read by ``pump_udp`` and handled by ``_to_follower`` (the same handler serves ``P/up/<m>`` when the halves
    run apart), before the run, in a lockstep run and in a real-time run."""

    name = "emulator"
    MODES = ("idle", "lockstep", "realtime")

    def __init__(self, session):
        from link.emulator import Emulator

        m = 2
        prng = random.Random()  # ports and prefix only: the inputs do not depend on them
        bases = [free_udp_block(range(m), prng, tries=200) for _ in range(4)]
        self.sc = fuzz_scenario("paper", followers=m, extra={
            "sim": {"api_local_base": bases[0], "api_remote_base": bases[1]},
            "link": {"follower_remote_base": bases[2], "follower_local_base": bases[3]},
            "zenoh": {"prefix": f"fuzz/emu{prng.randrange(1 << 30)}"}})
        self.emu = Emulator(self.sc, session, side="both")
        self.emu.open()
        self.sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sender.bind(("127.0.0.1", bases[1]))  # where the leader is: the port's peer (strangers: fuzz.live)
        self.sinks = []
        for k in range(m):  # where the followers would listen: what the emulator forwards is checked
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", bases[3] + k))
            s.setblocking(False)
            self.sinks.append(s)
        self.to_emulator = ("127.0.0.1", bases[0])  # follower 1's leader-side port
        self.inputs = MavlinkInputs(gcs_seeds(1) + gcs_seeds(2) + tx_vector_seeds(1, self.sc.channel.n_t),
                                    VEHICLE_TYPES, (1, 2), (GCS, (1, 1)))
        self.fed = 0
        self.mode_every = 1000  # inputs per mode (0: keep the mode set with set_mode)

    def close(self) -> None:
        self.emu.close()
        self.sender.close()
        for s in self.sinks:
            s.close()

    def next_input(self, rng) -> bytes:
        return self.inputs.next(rng)

    def set_mode(self, mode: str) -> None:
        from link.emulator import RealtimeRadio
        from swarm_sim.paper_model import paper_setup

        emu = self.emu
        emu.started = mode != "idle"
        emu.realtime = None
        if mode == "lockstep":
            emu._slot = self.fed // 3000 % 4  # not always slot 0
        elif mode == "realtime":
            rt = RealtimeRadio(emu, time.time())
            draws = paper_setup(self.sc, streams=("fading", "pilot_noise", "channel_noise", "loss_uniform")).draws
            rt.radio.begin_realtime(*[draws.take(n, 0) for n in ("fading", "pilot_noise", "channel_noise",
                                                                  "loss_uniform")])
            rt.slot = 0
            emu.realtime = rt

    def feed(self, data: bytes) -> str:
        emu = self.emu
        if self.mode_every and self.fed % self.mode_every == 0:
            self.set_mode(self.MODES[self.fed // self.mode_every % 3])
        self.fed += 1
        c = emu.counters[1]
        ref, ref_bad = reference_decode(data)
        frames0, bad0 = c["leader frames in"], c["malformed"]
        self.sender.sendto(data, self.to_emulator)
        deadline = time.monotonic() + 1.0
        while c["leader frames in"] == frames0 and time.monotonic() < deadline:
            emu.pump_udp(timeout=0.01)
        assert c["leader frames in"] == frames0 + 1, "the datagram did not reach the emulator"
        assert c["malformed"] - bad0 == ref_bad, "malformed count differs from an independent decode"
        assert ref or ref_bad > 0, "a datagram without a message was not counted malformed"
        assert len(emu._pending) <= 2 * emu.m, "setpoints for other slots pile up"
        for s in self.sinks:
            while True:
                try:
                    out = s.recv(65535)
                except BlockingIOError:
                    break
                _clean([out])
        return "malformed" if ref_bad else "accepted"
