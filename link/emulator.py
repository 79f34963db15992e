"""``swarm link``: the channel emulator between the leader and the followers (DESIGN.md section 3).

Two halves joined by Zenoh, so they can run on different hosts (``--side leader|follower|both``; with
``both`` in one process the halves hand datagrams to each other directly):

- **leader side**: for follower m (instance i = m - 1) a UDP socket bound to ``sim.api_local_base + i``
  that sends to ``link.leader_host : sim.api_remote_base + i`` - exactly what PX4 instance i does, so the
  leader cannot tell it from a vehicle.  Datagrams from the leader go to Zenoh ``P/up/<m>``; datagrams
  from ``P/down/<m>`` go to the leader.
- **follower side**: for follower m a UDP socket bound to ``link.follower_remote_base + i`` (where the
  follower's API link sends), talking to the follower's ``link.follower_local_base + i``.  Follower
  datagrams go to ``P/down/<m>`` (ideal by default; ``link.telemetry_loss`` drops some).  Datagrams from
  ``P/up/<m>`` go to the follower, with the channel applied to SET_POSITION_TARGET_LOCAL_NED once the run
  has started: per slot the side draws H_m(t) and the pilot noise, publishes the CSI estimate on
  ``P/csi``, waits for the leader's slot report (which followers it served), and radiates the slot's
  transmit vectors through :class:`~link.slot_radio.SlotRadio` (the leader's u_m, which comes beside its
  setpoint in TUNNEL messages, :mod:`mavwire.txvector`; receiver noise, the loss model); the follower
  receives the setpoint fields replaced by ``H u + v`` (eq. 3).  A setpoint without its transmit vector (a
  ground station that is not ours) is radiated zero-forced, ``Hhat^+ s``, and counted.  The transmit vectors
  are consumed here, never forwarded.  Other messages pass through (``link.command_loss`` drops some).

Counters per follower link: frames in / out each way, setpoints dropped by policy (delta = 0), dropped
by the channel, malformed, datagrams from another address ignored.

Each port hears one peer, the port plan's: on the leader side the leader at ``link.leader_host :
sim.api_remote_base + i``, on the follower side follower m at ``link.follower_host : link.follower_local_base +
i`` (host names resolved when the ports open).  A datagram from any other address - a stray one, or frames that
claim to be the leader's or a follower's - is counted, reported once per address (up to 10 a port) and dropped,
signed run or not: no datagram ever re-points a port (before, the first datagram of anyone did, and one was
enough to make a run lose a follower).  A leader elsewhere is configured, not discovered.

Flying followers (``swarm.model`` not the paper's): the follower side is also the vehicle's companion computer
that turns a received radio vector into a PX4 setpoint, so it keeps every setpoint it delivers inside the
vehicle's safety envelope (``[envelope]``, :mod:`mavwire.envelope`), from what the vehicle itself reports (its
ground and home, :class:`mavwire.vehicle_frame.VehicleFrame`, read from the telemetry that passes through):
received noise cannot send a vehicle into the ground.  Each clamp is counted (``clamped: <limit>``).

With MAVLink signing (``[signing]``) the emulator sits in the trust domain, as a radio modem would: it verifies
every frame from the leader (one replay table per follower: the leader's frames for one follower arrive in
order, those for different followers need not) and drops what is unsigned, wrongly signed, replayed or stale;
other messages pass through as they are (still signed by the leader); the setpoints it perturbs (and the noise
it delivers) it re-signs with its own link id (``signing.emulator_link_id``: the followers keep a separate
replay stream for it).  Follower telemetry is verified too before it is forwarded.
"""
from __future__ import annotations

import selectors
import socket
import sys
import threading
import time
from collections import Counter, defaultdict
from typing import NamedTuple

import numpy as np

from mavwire import envelope, px4, txvector
from mavwire.codec import Codec, Msg, mav
from mavwire.vehicle_frame import VehicleFrame
from mavwire.signing import Signing, SigningStats
from mavwire.signing_roles import for_role
from swarm_scenario.schema import Scenario
from swarm_scenario.draw_source import scenario_draws

from . import fabric, presence
from .phases import Phases
from .realtime_radio import RealtimeRadio
from .slot_radio import FIELDS, SlotRadio

SETPOINT = "SET_POSITION_TARGET_LOCAL_NED"


class Pending(NamedTuple):
    """A setpoint waiting for its slot (lockstep) and the transmit vector that came beside it (None: none did)."""

    msg: object
    u: np.ndarray | None


class UdpPort:
    """A bound UDP socket that hears and answers one peer, the port plan's (a name is resolved here); what comes
    from elsewhere is counted per address in ``ignored``."""

    def __init__(self, bind: tuple[str, int], peer: tuple[str, int]):
        self.peer = (socket.gethostbyname(peer[0]), peer[1])
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        self.sock.bind(bind)
        self.sock.setblocking(False)
        self.ignored: Counter = Counter()

    def send(self, data: bytes) -> bool:
        try:
            self.sock.sendto(data, self.peer)
            return True
        except OSError:
            return False

    def close(self) -> None:
        self.sock.close()


class Emulator:
    """Both halves (or one) of the channel emulator for the followers of a scenario."""

    def __init__(self, scenario: Scenario, session, side: str = "both", key: bytes | None = None):
        self.sc = scenario
        self.session = session
        self.side = side
        self.m = scenario.swarm.followers
        self.prefix = scenario.zenoh.prefix
        self.counters: dict[int, Counter] = defaultdict(Counter)
        self.board = fabric.SlotBoard()
        self._rng = np.random.default_rng(scenario.run.seed ^ 0x5EED)  # for the optional non-setpoint losses
        self._stop = threading.Event()
        self._sel = selectors.DefaultSelector()
        self._ports: dict[tuple[str, int], UdpPort] = {}
        self._pubs: dict[str, object] = {}
        self._subs: list = []
        self._codecs: dict[tuple[int, int], Codec] = {}
        # one decoder per follower: datagrams of different followers arrive on different Zenoh threads (and, with
        # signing, the leader's frames for one follower are in order, those for different followers need not be)
        self.key = key
        self._decoders = {k + 1: Codec(0, 0, self._verifier()) for k in range(self.m)}
        self._tx_signing: Signing | None = None if key is None else for_role(scenario.signing, key, "emulator")
        # with signing: the leader side's own check (when the halves run apart) and the follower telemetry's
        self._leader_checks = {k + 1: Codec(0, 0, self._verifier()) for k in range(self.m)} if key else {}
        self._telemetry_checks = {k + 1: Codec(0, 0, self._verifier()) for k in range(self.m)} if key else {}
        self.udp_thread: threading.Thread | None = None
        self._slot = 0  # lockstep: the slot the radio is on (setpoints stamped for other slots are dropped)
        self.started = False
        self.realtime: RealtimeRadio | None = None
        self.phases = Phases()  # lockstep: where each slot's time goes
        self.run_slots = scenario.run.slots
        #: lockstep: (slot, m) -> the leader's setpoint message and the transmit vector beside it (or None)
        self._pending: dict[tuple[int, int], Pending] = {}
        self._lost: dict[int, int | None] = {}  # lockstep: follower m the leader lost -> the slot it rejoins at
        self._lock = threading.Lock()
        #: flying followers: each vehicle's frame (ground, home) from its telemetry, and the envelope
        self.flying = scenario.swarm.model != "paper"
        self.limits = envelope.Limits.of(scenario.envelope) if self.flying else None
        rangefinder = scenario.leader.flight.height_reference == "rangefinder"
        self.frames = {k + 1: VehicleFrame(rangefinder=rangefinder) for k in range(self.m)} if self.flying else {}
        self._telemetry = {k + 1: Codec(0, 0) for k in range(self.m)} if self.flying else {}
        ids = scenario.leader.connection.sysids
        self._sysid = {k + 1: (ids[k] if ids is not None else k + 1) for k in range(self.m)}  # follower m's system id

    def observe_vehicle(self, m: int, data: bytes) -> None:
        """Follower m's telemetry passing through (flying followers): what the companion knows of its vehicle."""
        frame = self.frames.get(m)
        if frame is None:
            return
        now = time.monotonic()
        for msg in self._telemetry[m].decode(data):
            if msg.get_srcSystem() == self._sysid[m] and msg.get_srcComponent() == 1:
                frame.observe(msg, now)

    def _verifier(self) -> Signing | None:
        return None if self.key is None else for_role(self.sc.signing, self.key, "emulator")

    def _trusted(self, codec: Codec, data: bytes) -> int:
        """With signing: how many frames of a datagram are signed with the key (a datagram without one is dropped)."""
        return sum(codec.trusted(m) for m in codec.decode(data))

    def signing_stats(self, m: int) -> dict[str, SigningStats]:
        """Follower m's signing counters: frames from the leader, telemetry from the follower."""
        if self.side == "leader":  # the frames are checked here, before they cross the fabric
            return {"from leader": self._leader_checks[m].signing.stats}
        return {"from leader": self._decoders[m].signing.stats, "from follower": self._telemetry_checks[m].signing.stats}

    # -- setup ------------------------------------------------------------------------------
    def open(self) -> None:
        sim, link = self.sc.sim, self.sc.link
        p = self.prefix
        for k in range(self.m):
            mm = k + 1
            if self.side in ("leader", "both"):
                port = UdpPort((sim.bind, sim.api_local_base + k), (link.leader_host, sim.api_remote_base + k))
                self._register(("leader", mm), port)
            if self.side in ("follower", "both"):
                port = UdpPort((sim.bind, link.follower_remote_base + k),
                               (link.follower_host, link.follower_local_base + k))
                self._register(("follower", mm), port)
            if self.side == "leader":  # the other half is elsewhere: cross the fabric
                self._pubs[f"up/{mm}"] = fabric.reliable_publisher(self.session, f"{p}/up/{mm}")
                self._subs.append(fabric.subscribe(
                    self.session, f"{p}/down/{mm}", lambda s, mm=mm: self._to_leader(mm, s.payload.to_bytes())))
            elif self.side == "follower":
                self._pubs[f"down/{mm}"] = fabric.reliable_publisher(self.session, f"{p}/down/{mm}")
                self._subs.append(fabric.subscribe(
                    self.session, f"{p}/up/{mm}", lambda s, mm=mm: self._to_follower(mm, s.payload.to_bytes())))
        if self.side in ("follower", "both"):
            for key in ("csi", "radio", "clock/link"):
                self._pubs[key] = fabric.reliable_publisher(self.session, f"{p}/{key}")
            self._pubs["csi_error"] = fabric.view_publisher(self.session, f"{p}/csi_error")  # (swarm view's)
            self._subs.append(fabric.subscribe(self.session, f"{p}/clock/leader", self._on_leader_clock))
        self._pubs["control"] = fabric.reliable_publisher(self.session, f"{p}/control")
        self._subs.append(fabric.subscribe(self.session, f"{p}/control", self._on_control))
        self.presence = presence.Presence(p, self.m, self.board.notify)  # (a dead leader is not waited for)
        self._subs += [presence.watch(self.session, self.presence),
                       presence.declare(self.session, p, "link", self.side)]

    def _register(self, key, port: UdpPort) -> None:
        self._ports[key] = port
        self._sel.register(port.sock, selectors.EVENT_READ, key)

    def close(self) -> None:
        """Stop and join the UDP thread first, then undeclare and close: nothing reads a closed socket."""
        self._stop.set()
        if self.udp_thread is not None:
            self.udp_thread.join()
            self.udp_thread = None
        fabric.undeclare(self._subs, self._pubs.values())
        self._subs, self._pubs = [], {}
        for port in self._ports.values():
            self._sel.unregister(port.sock)
            port.close()
        self._ports.clear()

    def start_udp(self) -> None:
        """Read the UDP ports on a thread of their own until :meth:`close`."""
        self.udp_thread = threading.Thread(target=self.serve_udp_forever, name="link-udp", daemon=True)
        self.udp_thread.start()

    # -- UDP side ---------------------------------------------------------------------------
    def pump_udp(self, timeout: float = 0.05) -> None:
        """Read every datagram that is waiting on the emulator's sockets (one select)."""
        for key, _ in self._sel.select(timeout):
            port = self._ports.get(key.data)
            if port is None:
                continue
            for _ in range(256):  # (then the next port, and the stop flag: a flood must not hold the thread)
                try:
                    data, addr = port.sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    break
                side, m = key.data
                if addr != port.peer:
                    self._ignore(port, side, m, addr)
                    continue
                if side == "leader":
                    self.counters[m]["leader frames in"] += 1
                    if self.side == "both":  # both halves here: hand over directly
                        trusted = self._to_follower(m, data)
                    else:
                        trusted = self._trusted(self._leader_checks[m], data) if self.key else 1
                        if trusted:
                            self._pubs[f"up/{m}"].put(data)
                        else:
                            self.counters[m]["untrusted datagrams dropped"] += 1
                else:
                    self.counters[m]["follower frames in"] += 1
                    if self.key is not None:
                        if not self._trusted(self._telemetry_checks[m], data):
                            self.counters[m]["untrusted telemetry dropped"] += 1
                            continue
                    self.observe_vehicle(m, data)
                    if self._drop(self.sc.link.telemetry_loss):
                        self.counters[m]["telemetry dropped"] += 1
                        continue
                    if self.side == "both":
                        self._to_leader(m, data)
                    else:
                        self._pubs[f"down/{m}"].put(data)

    def _ignore(self, port: UdpPort, side: str, m: int, addr) -> None:
        port.ignored[addr] += 1
        self.counters[m][f"{side}-side datagrams from another address ignored"] += 1
        if port.ignored[addr] == 1 and len(port.ignored) <= 10:
            print(f"link: ignored a datagram to the {side}-side port of follower {m} from {addr[0]}:{addr[1]} (it "
                  f"hears {port.peer[0]}:{port.peer[1]} only)", flush=True)

    def serve_udp_forever(self) -> None:
        while not self._stop.is_set():
            self.pump_udp()

    def _drop(self, p: float) -> bool:
        return p > 0 and self._rng.random() < p

    # -- Zenoh side -------------------------------------------------------------------------
    def _to_leader(self, m: int, data: bytes) -> None:
        port = self._ports.get(("leader", m))
        if port is not None and port.send(data):
            self.counters[m]["leader frames out"] += 1

    def _to_follower(self, m: int, data: bytes) -> int:
        """A datagram from the leader for follower m: setpoints of a running slot go to the radio, the rest on to
        the follower as it is.  Returns how many of its messages came from a trusted sender (see
        :meth:`mavwire.codec.Codec.trusted`); with signing, only those are forwarded at all."""
        port = self._ports[("follower", m)]
        decoder = self._decoders[m]
        before = decoder.stats.malformed
        msgs = decoder.decode(data)
        if decoder.stats.malformed > before:
            self.counters[m]["malformed"] += decoder.stats.malformed - before
        passthrough = b""
        trusted = sum(decoder.trusted(msg) for msg in msgs)
        vectors = self._tx_vectors(m, decoder, msgs)
        for msg in msgs:
            if txvector.is_tx_vector(msg):  # the radio's (consumed here), never the follower's
                continue
            if msg.get_type() == SETPOINT and self.started:
                u = vectors.get(msg.time_boot_ms)
                if self.realtime is not None:
                    self.realtime.frame(m, msg, u)
                    continue
                slot = int(round(msg.time_boot_ms / self.sc.run.slot_ms))
                if self._taking_back(m, slot, msg.time_boot_ms):  # (lockstep: a lost follower being taken back)
                    self.counters[m]["takeback setpoints passed"] += 1
                    passthrough += bytes(msg.get_msgbuf())
                    continue
                with self._lock:
                    if self._slot <= slot <= self._slot + 1:
                        self._pending[(slot, m)] = Pending(msg, u)
                    else:  # a stale or far-future stamp: never the leader's setpoint for this slot
                        self.counters[m]["setpoints for another slot dropped"] += 1
                        continue
                self.board.notify()
                continue
            if msg.get_type() != SETPOINT and self._drop(self.sc.link.command_loss):
                self.counters[m]["commands dropped"] += 1
                continue
            passthrough += bytes(msg.get_msgbuf())
        if passthrough and port.send(passthrough):
            self.counters[m]["follower frames out"] += 1
        return trusted

    def _tx_vectors(self, m: int, decoder: Codec, msgs: list) -> dict[int, np.ndarray]:
        """The transmit vectors beside the setpoints of one datagram from the leader, {time_boot_ms: u}
        (:mod:`mavwire.txvector`): only those every part of which is trusted (with signing: signed with the key);
        an inconsistent one is counted and left out (its setpoint is then zero-forced)."""
        parts = [msg for msg in msgs if txvector.is_tx_vector(msg)]
        if not parts:
            return {}
        if not all(decoder.trusted(msg) for msg in parts):
            self.counters[m]["untrusted transmit vectors dropped"] += 1
            return {}
        try:
            return txvector.vector(parts, self.sc.channel.n_t)
        except txvector.TxVectorError:
            self.counters[m]["malformed transmit vectors"] += 1
            return {}

    def _on_control(self, sample) -> None:
        try:
            msg = fabric.decode_control(sample.payload.to_bytes())
        except ValueError:
            self.board.malformed += 1
            return
        if msg["kind"] == "start":
            self.run_slots = int(msg.get("slots", self.run_slots))
            self.board.put("start", 0, msg)
        elif msg["kind"] == "abort":
            with self._lock:
                lost = {m for m, back in self._lost.items() if back is None}
            if not fabric.from_lost_followers(msg, lost):
                self.board.abort(msg)
        elif msg["kind"] == "done":
            self.board.put("done", 0, msg)
        elif msg["kind"] == "lost" and 1 <= msg["follower"] <= self.m:
            with self._lock:
                self._lost[msg["follower"]] = None  # (None: not taken back yet)
        elif msg["kind"] == "rejoin" and msg["follower"] in self._lost:
            with self._lock:
                self._lost[msg["follower"]] = msg["slot"]

    def _taking_back(self, m: int, slot: int, stamp: int) -> bool:
        """Lockstep: the leader's setpoints to a follower it lost are its takeback (the offboard stream, with
        no slot): they go to the follower as they are, not through the radio, until the slot it rejoins at;
        from that slot on its setpoints are the radio's again."""
        with self._lock:
            if m not in self._lost:
                return False
            back = self._lost[m]
            return back is None or stamp == px4.KEEPALIVE_STAMP or slot < back

    def _on_leader_clock(self, sample) -> None:
        try:
            slot, delta = fabric.decode_flags(sample.payload.to_bytes(), self.m)
        except ValueError:
            self.board.malformed += 1
            return
        self.board.put("leader", slot, delta.astype(bool))

    # -- the radio, slot by slot (follower side) ----------------------------------------------
    def _codec_for(self, sysid: int, compid: int) -> Codec:
        """The encoder of the frames the radio delivers, with the original sender's ids (and, with signing, the
        emulator's own link id and timestamps)."""
        c = self._codecs.get((sysid, compid))
        if c is None:
            c = self._codecs[(sysid, compid)] = Codec(sysid, compid, self._tx_signing)
        return c

    def _frame(self, m: int, slot: int, uhat: np.ndarray, original) -> bytes | None:
        """The frame follower m receives in ``slot``: ``original``'s fields replaced by ``uhat`` (noise alone
        when None); for flying followers clamped into the vehicle's envelope, or None if refused."""
        if self.flying and original is not None:
            f = self.frames[m]
            clamped, kinds = envelope.clamp(uhat, original.type_mask, self.limits, f.ground_z, f.home_xy())
            for kind in kinds:
                self.counters[m][f"clamped: {kind}"] += 1
            if clamped is None:
                return None
            uhat = clamped
        if original is not None:
            fields = {f: getattr(original, f) for f in original.get_fieldnames()}
            codec = self._codec_for(original.get_srcSystem(), original.get_srcComponent())
        else:  # noise with no transmission (eq. 3 as printed): the receiver still outputs v
            fields = {"time_boot_ms": int(round(slot * self.sc.run.slot_ms)), "target_system": m,
                      "target_component": 1, "coordinate_frame": mav.MAV_FRAME_LOCAL_NED, "type_mask": 0x0C00,
                      "yaw": 0.0, "yaw_rate": 0.0}
            c = self.sc.leader.connection
            codec = self._codec_for(c.sysid, c.compid)
        fields.update({f: float(v) for f, v in zip(FIELDS, uhat)})
        return codec.encode(Msg(SETPOINT, fields))

    def run_lockstep(self) -> None:
        """Follower side: wait for start, then radiate every slot the leader reports, in order."""
        sc, m_count = self.sc, self.m
        timeout = sc.run.lockstep_timeout_s
        self.board.wait_until(lambda: self.board.get("start", 0) is not None, timeout=max(timeout, 600.0),
                              what="start from the leader", slot=0)
        self.started = True
        draws = scenario_draws(sc, streams=("fading", "pilot_noise", "channel_noise", "loss_uniform"))
        radio = SlotRadio(sc.channel, m_count, hold=sc.swarm.model != "paper")
        who = {"leader": "slot report from the leader"}
        ph = self.phases
        ph.start()
        sent: list[tuple[str, bytes]] = []  # this slot's CSI and the last slot's reports (Board.RESEND_S)
        for t in range(self.run_slots):
            with self._lock:
                self._slot = t
                for key in [k for k in self._pending if k[0] < t]:
                    del self._pending[key]
                for mm in [mm for mm, back in self._lost.items() if back is not None and t >= back]:
                    del self._lost[mm]  # taken back: its setpoints are the radio's again
            d = {n: draws.take(n, t) for n in ("fading", "pilot_noise", "channel_noise", "loss_uniform")}
            hhat = radio.begin(d["fading"], d["pilot_noise"], d["channel_noise"], d["loss_uniform"])
            sent = [("csi", fabric.encode_csi(t, hhat))] + sent  # what a late peer may still need
            self._pubs["csi"].put(sent[0][1])
            self._pubs["csi_error"].put(fabric.encode_values(t, radio.csi_error_norms()))
            ph.mark("draw + CSI")
            delta = self.board.wait(["leader"], t, sc.run.lockstep_report_timeout_s, lambda k: who[k],
                                    resend=lambda: [self._pubs[k].put(v) for k, v in sent],
                                    gone=lambda: self.presence.why_gone("leader"))["leader"]
            ph.mark("wait leader report")
            need = [m for m in range(m_count) if delta[m]]
            self.board.wait_until(lambda: all((t, m + 1) in self._pending for m in need), timeout,
                                  "setpoint from the leader for follower(s) " + ", ".join(
                                      str(m + 1) for m in need if (t, m + 1) not in self._pending), t,
                                  gone=lambda: self.presence.why_gone("leader"))
            ph.mark("wait setpoints")
            with self._lock:
                frames = {m: self._pending.pop((t, m + 1)) for m in need}
            out = radio.deliver_u(self._radiated(radio, frames, delta), delta)
            sent = [("clock/link", fabric.encode_flags(t, out.sent))]
            self._pubs["clock/link"].put(sent[0][1])  # before the frames: see the leader
            for m in range(m_count):
                c = self.counters[m + 1]
                if not delta[m]:
                    c["dropped by policy"] += 1
                elif out.lost[m]:
                    c["dropped by channel"] += 1
                original = frames[m].msg if m in frames else None
                data = self._frame(m + 1, t, out.uhat[m], original) if out.sent[m] else None
                if data is not None and self._ports[("follower", m + 1)].send(data):
                    c["follower frames out"] += 1
            sent.append(("radio", fabric.encode_radio(t, out.power, out.lost)))
            self._pubs["radio"].put(sent[-1][1])
            ph.mark("radiate + forward")
            ph.slot_done()
            self.board.prune(t - 2)

    def _radiated(self, radio: SlotRadio, frames: dict, delta: np.ndarray) -> np.ndarray:
        """Lockstep: the vector each served follower radiates this slot (M, N_t): the leader's transmit vector
        (eq. 3), or, for a setpoint that came without one, the zero-forcing reconstruction of its fields."""
        u = np.zeros((self.m, self.sc.channel.n_t))
        bare = {m: p.msg for m, p in frames.items() if p.u is None}
        for m, p in frames.items():
            if p.u is not None:
                u[m] = p.u
        if bare:
            s = np.zeros((self.m, 9))
            for m, msg in bare.items():
                s[m] = [getattr(msg, f) for f in FIELDS]
                self.counters[m + 1]["setpoints zero-forced (no transmit vector)"] += 1
            rows = list(bare)
            u[rows] = radio.zero_forced(s)[rows]
        return np.where(np.asarray(delta, dtype=bool)[:, None], u, 0.0)

    def run_realtime(self) -> None:
        """Follower side, real time: slots of wall clock from the leader's start time ``t0``."""
        self.board.wait_until(lambda: self.board.get("start", 0) is not None, 600.0, "start from the leader", 0)
        msg = self.board.get("start", 0)
        rt = RealtimeRadio(self, float(msg["t0"]))
        self.realtime = rt
        self.started = True
        rt.run(self.run_slots)

    def abort(self, reason: str) -> None:
        self._pubs["control"].put(fabric.encode_control("abort", who="link", reason=reason))

    def report(self, out=sys.stdout) -> None:
        """Counters per follower; with signing also its counters (and one ``signing-stats`` JSON line per follower
        and direction, which ``swarm run`` gathers into summary.json)."""
        import json

        if self.phases.slots:
            print(self.phases.report("link"), file=out)
        for m in sorted(self.counters):
            c = self.counters[m]
            print(f"link {m}: " + ", ".join(f"{k} {v}" for k, v in sorted(c.items())), file=out)
        ignored = sum(v for c in self.counters.values() for k, v in c.items() if "from another address" in k)
        if ignored:  # (swarm run gathers it into summary.json security.claims_ignored)
            print("claims-stats " + json.dumps({"role": "link", "ignored": ignored}), file=out)
        if self.key is not None:
            for m in range(1, self.m + 1):
                for way, st in self.signing_stats(m).items():
                    print(f"link {m} signing {way}: {st.line()}", file=out)
                    print("signing-stats " + json.dumps({"role": f"link {m} {way}", **st.as_dict()}), file=out)
            st = self._tx_signing.stats
            print("signing-stats " + json.dumps({"role": "link re-signed", **st.as_dict()}), file=out)
        out.flush()


def main(args, scenario: Scenario) -> int:
    """``swarm link``: run the emulator until the run is done, aborted, or Ctrl-C."""
    import signal

    from swarm_scenario.signing_key import load_key

    key = load_key(scenario.signing, args.scenario)  # before any session or socket: a missing key is a clear error
    session = fabric.open_session(scenario.zenoh)
    emu = Emulator(scenario, session, side=args.side, key=key)
    try:
        emu.open()
    except OSError as exc:
        emu.close()
        session.close()
        print(f"error: cannot bind the emulator's UDP ports ({exc})", file=sys.stderr)
        return 2
    print(f"link: {scenario.swarm.followers} followers, side {args.side}, clock {scenario.run.clock}, "
          f"zenoh prefix {scenario.zenoh.prefix}, signing {'on' if key is not None else 'off'}", flush=True)
    stop = fabric.SignalFlag()
    on_signal = stop.handler(lambda: emu.board.abort({"who": "link", "reason": "signal"}))
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    emu.start_udp()
    code = 0
    # after the last slot the leader may still land vehicles through us (docs/px4.md): wait for its done
    linger = 30.0 + (scenario.leader.flight.exit_timeout_s if scenario.swarm.model != "paper" else 0.0)
    try:
        if args.side in ("follower", "both") and scenario.run.clock == "lockstep":
            emu.run_lockstep()
            emu.board.wait_until(lambda: emu.board.get("done", 0) is not None or stop.is_set(), timeout=30.0,
                                 what="done from the leader", slot=emu.run_slots)
        elif args.side in ("follower", "both"):
            emu.run_realtime()
            emu.board.wait_until(lambda: emu.board.get("done", 0) is not None or stop.is_set(), timeout=linger,
                                 what="done from the leader", slot=emu.run_slots)
        else:
            while not stop.is_set() and emu.board.aborted is None and emu.board.get("done", 0) is None:
                time.sleep(0.1)
    except fabric.Aborted as exc:
        if exc.msg.get("who") != "link":
            print(f"link: {exc}", file=sys.stderr)
            code = 3
    except fabric.Missing as exc:
        print(f"link: {exc}", file=sys.stderr)
        emu.abort(str(exc))
        code = 3
    finally:
        emu.close()
        emu.report()
        session.close()
    return code
