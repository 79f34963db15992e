"""``swarm leader``: the ground station as its own process (UDP to the followers, Zenoh for CSI and the clock).

For follower m (PX4 instance i = m - 1) the leader listens where a MAVSDK client would, on
``sim.api_remote_base + i``, and answers the vehicle where it speaks from (a follower, or the channel emulator's
leader side: it cannot tell them apart), bound to that address: another address claiming the vehicle is counted,
logged and ignored (:mod:`groundstation.connections`).  It

1. discovers every follower by its heartbeat (``leader.connection.discovery_timeout_s``);
2. brings each into OFFBOARD the way PX4 requires: streams setpoints, sends DO_SET_MODE and arm,
   checks both COMMAND_ACKs and that the heartbeat shows OFFBOARD and armed (with retries);
3. publishes ``start`` and then, slot after slot (lockstep): waits for the simulators' slot report and
   every follower's ODOMETRY of the slot, takes the slot's CSI from Zenoh, runs the scenario's policy,
   sends the setpoints of the followers with delta = 1 and publishes its slot report (``P/clock/leader``).
   A follower whose simulator left the fabric (its liveliness token went: :mod:`link.presence`) or that it
   waited ``run.lockstep_timeout_s`` for is lost from that slot on (``run.lockstep_drop_followers``):
   delta = 0 for it, a ``lost`` message on ``P/control``, and the run goes on with the others (off: the run
   stops naming it).  An emulator that left stops the run at once, naming it.  A lost follower whose
   simulator is started again is taken back (:meth:`LeaderProcess._take_back`).

With ``[signing]`` on, the leader signs everything it sends (link id ``signing.leader_link_id``) and verifies
what it reads: telemetry without a valid signature (only RADIO_STATUS may come unsigned, as in QGroundControl)
never reaches the views and is counted; only a signed frame lets a vehicle's address be learnt.  A run where
nothing verifies (another key somewhere) fails at discovery with the counters in the message.

Every datagram to and from follower m goes into ``<tlog-dir>/follower-<m>.tlog`` (pymavlink's tlog
format: 8-byte big-endian microseconds, then the MAVLink frame; ``mavlogdump.py`` reads it).
"""
from __future__ import annotations

import json
import math
import selectors
import struct
import sys
import threading
import time
from pathlib import Path

import numpy as np

from link import fabric, presence
from link.phases import Phases
from mavwire import px4
from mavwire.codec import mav
from swarm_scenario.schema import Scenario
from swarm_sim.paper_model import paper_setup

from mavwire.codec import Codec
from mavwire.signing import Signing, for_role

from mavwire.peer import CONFLICT, MOVED, address_text

from .connections import Connection, Routes, default_urls, open_all, plan_peers
from .engine import policy_context
from . import leader_flight
from .leader_core import KEEPALIVE_STAMP, POSITION_ONLY, LeaderCore
from .leader_flight import SetupError

_TLOG_TIME = struct.Struct(">Q")


def split_frames(data: bytes) -> list[bytes]:
    """Whole MAVLink 1/2 frames of a datagram we built (lengths from the headers; a signed v2 frame is 13 longer)."""
    out, i = [], 0
    while i < len(data):
        magic = data[i]
        if magic == 0xFD and i + 3 <= len(data):
            n = 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
        elif magic == 0xFE and i + 2 <= len(data):
            n = 8 + data[i + 1]
        else:
            out.append(data[i:])
            break
        out.append(data[i:i + n])
        i += n
    return out


class Tlog:
    """One follower's telemetry log in pymavlink's .tlog format."""

    def __init__(self, path: Path):
        self.fh = open(path, "ab", buffering=1 << 16)

    def write(self, msgs) -> None:
        stamp = _TLOG_TIME.pack(int(time.time() * 1e6))
        for m in msgs:
            self.fh.write(stamp + bytes(m.get_msgbuf()))

    def write_raw(self, frames: bytes) -> None:
        """Our own sent datagram: one or more whole MAVLink frames, logged without decoding, each with its stamp
        (pymavlink reads one frame per stamp)."""
        stamp = _TLOG_TIME.pack(int(time.time() * 1e6))
        for frame in split_frames(frames):
            self.fh.write(stamp + frame)

    def close(self) -> None:
        self.fh.flush()
        self.fh.close()


class LeaderProcess:
    """Sockets, Zenoh and the run loop around a :class:`LeaderCore`."""

    def __init__(self, scenario: Scenario, session, tlog_dir: Path | None, out=sys.stdout,
                 urls: list[str] | None = None, key: bytes | None = None):
        self.sc = scenario
        self.session = session
        self.out = out
        self.m = scenario.swarm.followers
        ps = paper_setup(scenario, streams=())
        self.setup = ps
        #: signs what the leader sends and verifies what it reads (None: signing off)
        self.signing: Signing | None = None if key is None else for_role(scenario.signing, key, "leader")
        self.core = LeaderCore(scenario, ps.model, policy_context(scenario, ps.model, r0=ps.r0), ps.r0,
                               self.signing)
        self.board = fabric.SlotBoard()
        self.lock = threading.RLock()
        #: held from building a frame to sending it where the two are not in one hold of ``lock`` (the heartbeat
        #: thread takes both): with signing, frames must leave in the order their timestamps were taken
        self.tx = threading.Lock()
        self._stop = threading.Event()
        self._beat_now = threading.Event()
        self._sel = selectors.DefaultSelector()
        self.urls = urls or default_urls(scenario)
        self._plan = not urls  # the default URLs: the port plan says where each vehicle speaks from
        self.conns: list[Connection] = []
        self._decoders: list[Codec] = []
        self.routes = Routes()  # where each vehicle is heard and answered (connection, address)
        self._tlogs = [Tlog(tlog_dir / f"follower-{k + 1}.tlog") for k in range(self.m)] if tlog_dir else None
        self._tlog_lock = threading.Lock()  # the UDP thread and the slot loop both log; close() ends both
        self.udp_thread: threading.Thread | None = None
        self.beat_thread: threading.Thread | None = None
        self._heard = [False] * self.m  # a trusted frame of follower k arrived (it gets heartbeats)
        self.conflicts = [0] * self.m  # follower k: datagrams claiming it from an address it is not bound to
        self._pubs = {}
        self._subs = []
        self.decisions: list[np.ndarray] = []
        self.vehicle_log = None  # the slot log of a run with flying vehicles (run_vehicles)
        self.phases = Phases()  # lockstep: where each slot's time goes
        self.stream = None  # with flying vehicles and --out: the results folder written as the run goes
        #: lockstep (``run.lockstep_drop_followers``): follower k (0-based) -> the slot from which it is lost
        self.lost: dict[int, int] = {}
        self.taken_back: dict[int, int] = {}  # follower k -> the slot a restarted follower (first) rejoined at
        self._lost_mono: dict[int, float] = {}  # follower k -> when (time.monotonic) it was lost
        self._taking_back: dict[int, leader_flight.Recovery] = {}  # lost followers being brought up again
        self._back_at: dict[int, int] = {}  # follower k -> the slot it rejoins at (announced)
        self._rejoins: dict[int, bytes] = {}  # the rejoin messages published again until they are taken
        self._last_report: bytes | None = None  # lockstep: the last slot report, published again while waiting
        self._run_slots = scenario.run.slots
        #: who is on the fabric (lockstep: a follower or emulator whose process has gone is not waited for)
        self.presence = presence.Presence(scenario.zenoh.prefix, self.m, self.board.notify)
        self.heartbeats = 0  # GCS heartbeats sent
        self._told = [0] * self.m  # STATUSTEXTs of each vehicle already relayed

    # -- setup ------------------------------------------------------------------------------
    def open(self) -> None:
        self.conns = open_all(self.urls)
        for i, conn in enumerate(self.conns):
            self._decoders.append(Codec(0, 0, self.signing))
            self._sel.register(conn, selectors.EVENT_READ, i)
        plan = plan_peers(self.sc) if self._plan else None
        if plan is not None:  # one port per follower, on loopback: each vehicle where PX4 instance k sends from
            for k in range(self.m):
                self.routes.expect(self.core.views[k].sysid, k, plan[k], time.monotonic())
        if self.session is None:
            return
        p = self.sc.zenoh.prefix
        for key in ("clock/leader", "control", "timing"):
            self._pubs[key] = fabric.reliable_publisher(self.session, f"{p}/{key}")
        self._subs += [fabric.subscribe(self.session, f"{p}/csi", self._on_csi),
                       fabric.subscribe(self.session, f"{p}/clock/sim", self._on_sim_clock),
                       fabric.subscribe(self.session, f"{p}/control", self._on_control),
                       presence.watch(self.session, self.presence), presence.declare(self.session, p, "leader")]

    def close(self) -> None:
        """Stop and join the UDP thread, then undeclare, close the connections and the tlogs (in that order:
        nothing reads a closed socket or writes a closed tlog)."""
        self._stop.set()
        self._beat_now.set()
        for attr in ("udp_thread", "beat_thread"):
            thread = getattr(self, attr)
            if thread is not None:
                thread.join()
                setattr(self, attr, None)
        fabric.undeclare(self._subs, self._pubs.values())
        self._subs = []
        for conn in self.conns:
            self._sel.unregister(conn)
            conn.close()
        self.conns = []
        if self._tlogs:
            with self._tlog_lock:
                for t in self._tlogs:
                    t.close()
                self._tlogs = None

    # -- input ------------------------------------------------------------------------------
    def _on_csi(self, sample) -> None:
        try:
            slot, hhat = fabric.decode_csi(sample.payload.to_bytes(), self.m, self.sc.channel.n_t)
        except ValueError:
            self.board.malformed += 1
            return
        self.board.put("csi", slot, hhat)

    def _on_sim_clock(self, sample) -> None:
        try:
            slot, usec, hosted = fabric.decode_sim_done(sample.payload.to_bytes(), self.m)
        except ValueError:
            self.board.malformed += 1
            return
        def merge(stamps):
            stamps = dict(stamps or {})
            stamps.update({int(k): usec for k in np.nonzero(hosted)[0]})
            return stamps

        self.board.update("sim", slot, merge)

    def _on_control(self, sample) -> None:
        try:
            msg = fabric.decode_control(sample.payload.to_bytes())
        except ValueError:
            self.board.malformed += 1
            return
        if msg["kind"] == "abort" and msg.get("who") != "leader":
            if fabric.from_lost_followers(msg, {k + 1 for k in self.lost}):
                return
            self.board.abort(msg)

    def pump(self, timeout: float) -> None:
        now = time.monotonic()
        for key, _ in self._sel.select(timeout):
            conn, decoder = self.conns[key.data], self._decoders[key.data]
            try:
                chunks = conn.read()
            except ConnectionError as exc:
                self.board.abort({"who": "leader", "reason": str(exc)})
                continue
            for data, addr in chunks:
                before = decoder.stats.malformed
                msgs = decoder.decode_stream(data) if conn.ep.stream else decoder.decode(data)
                msgs = self._admitted(key.data, decoder, msgs, addr, now, decoder.stats.malformed == before)
                with self.lock:
                    routed = self.core.receive(msgs, now)
                for k, got in routed.items():
                    with self._tlog_lock:
                        if self._tlogs:
                            self._tlogs[k].write(got)
                    if not self._heard[k] and any(decoder.trusted(m) for m in got):  # (not a radio's unsigned
                        self._heard[k] = True                                         # RADIO_STATUS alone)
                        self._beat_now.set()
                    if any(m.get_type() == "STATUSTEXT" for m in got):
                        self._relay_texts(k)
        self.board.notify()

    def _relay_texts(self, k: int) -> None:
        """Print what vehicle k said (STATUSTEXT, warning or worse), once each: PX4's reasons for a refusal."""
        v = self.core.views[k]
        with self.lock:
            fresh = list(v.texts)[max(0, len(v.texts) - (v.text_count - self._told[k])):]
            self._told[k] = v.text_count
        for _, severity, text in fresh:
            if severity <= mav.MAV_SEVERITY_WARNING:
                print(f"leader: vehicle {v.sysid} says: {text}", file=self.out, flush=True)

    def _admitted(self, i: int, decoder: Codec, msgs: list, addr, now: float, clean: bool) -> list:
        """The messages that came on connection ``i`` from ``addr`` from vehicles bound there (``self.routes``): the
        others - a conflicting claim on a vehicle's system id - are counted, reported once per address, dropped.  A
        claim is valid when the datagram is ``clean`` (every byte a frame; a stream's chunk always is) and holds a
        frame of that vehicle's autopilot (component 1), all of its frames trusted (signing)."""
        groups: dict[int, list] = {}
        for msg in msgs:
            groups.setdefault(msg.get_srcSystem(), []).append(msg)
        out = []
        for sysid, group in groups.items():
            k = self.core.index.get(sysid)
            if k is None:  # not a follower: LeaderCore counts it as foreign
                out += group
                continue
            valid = (clean or addr is None) and any(m.get_srcComponent() == 1 for m in group) and \
                all(decoder.trusted(m) for m in group)
            was = self.routes.route(sysid)
            verdict = self.routes.claim(sysid, i, addr, now, valid)
            if verdict == CONFLICT:
                self.conflicts[k] += 1
                binding = self.routes.bindings.get(sysid)
                if binding is None or (binding.first_conflict((i, addr)) and len(binding.conflicts) <= 10):
                    print(f"leader: ignored a datagram claiming vehicle {sysid} from {self._where(i, addr)} ("
                          + (f"it is heard at {self._where(*binding.address)}" if binding else "not a valid claim")
                          + ")", file=self.out, flush=True)
                continue
            if verdict == MOVED and was is not None:
                print(f"leader: vehicle {sysid} is now heard at {self._where(i, addr)} (was {self._where(*was)})",
                      file=self.out, flush=True)
            out += group
        return out

    def _where(self, i: int, addr) -> str:
        return ("" if addr is None else f"{address_text(addr)} on ") + self.conns[i].ep.url

    def serve_udp(self) -> None:
        while not self._stop.is_set():
            self.pump(0.05)

    def serve_heartbeats(self, period: float = 1.0) -> None:
        """A GCS HEARTBEAT (MAV_TYPE_GCS) on every link, once a second, from open to close, as QGroundControl
        and MAVSDK send: PX4 flags its GCS link lost without one (and with NAV_DLL_ACT > 0 refuses to arm:
        "No connection to the GCS"), and runs its data-link-loss action in flight."""
        while not self._stop.is_set():
            self.heartbeat_once()
            self._beat_now.wait(period)  # (woken early when a vehicle is first heard: it gets one at once)
            self._beat_now.clear()

    def heartbeat_once(self) -> None:
        """One heartbeat to every vehicle heard (each where :attr:`routes` binds it), and one on each connection
        that has a fixed remote (udpout, tcp, serial) where no vehicle has been heard yet.

        Built and sent under ``tx`` and the leader's lock, in that order, as the slot loop takes them: with signing,
        a frame must leave in the order its timestamp was taken, or the receiver drops the older one as replayed
        (a heartbeat signed between a slot's setpoints being built and sent got there first: the emulator dropped
        those setpoints as replayed and the lockstep run stalled)."""
        with self.tx, self.lock:
            done = set()  # (connection, address): vehicles behind one radio or one address get one between them
            for k in range(self.m):
                route = self.routes.route(self.core.views[k].sysid) if self._heard[k] else None
                if route is None:
                    continue
                where = (route[0], None if self.conns[route[0]].ep.stream else route[1])
                if where in done:
                    continue
                done.add(where)
                self.send(k, self.core.heartbeat(k))
                self.heartbeats += 1
            used = {conn for conn, _ in done}
            for i, conn in enumerate(self.conns):
                if i not in used and (conn.default_peer is not None or conn.ep.stream):
                    if conn.send(self.core.heartbeat(0)):
                        self.heartbeats += 1

    def start_udp(self) -> None:
        """Read the connections, and send the GCS heartbeats, on threads of their own until :meth:`close`."""
        self.udp_thread = threading.Thread(target=self.serve_udp, name="leader-udp", daemon=True)
        self.udp_thread.start()
        self.beat_thread = threading.Thread(target=self.serve_heartbeats, name="leader-heartbeat", daemon=True)
        self.beat_thread.start()

    def send(self, k: int, data: bytes) -> None:
        route = self.routes.route(self.core.views[k].sysid)
        if route is None or not self.conns[route[0]].send(data, route[1]):
            return
        with self._tlog_lock:
            if self._tlogs:
                self._tlogs[k].write_raw(data)

    # -- bring-up ---------------------------------------------------------------------------
    def _wait(self, predicate, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                if predicate():
                    return True
            if self.board.aborted is not None:
                raise fabric.Aborted(self.board.aborted)
            time.sleep(0.01)
        return False

    def discover(self) -> None:
        c = self.sc.leader.connection
        views = self.core.views
        if not self._wait(lambda: all(math.isfinite(v.heartbeat_at) for v in views), c.discovery_timeout_s):
            missing = [v.sysid for v in views if not math.isfinite(v.heartbeat_at)]
            raise SetupError(f"no heartbeat from follower(s) {missing} within {c.discovery_timeout_s:g} s"
                             + self._signing_hint())
        print(f"leader: {self.m} followers discovered", file=self.out, flush=True)

    def _signing_hint(self) -> str:
        """What signing refused so far, for an error message ("" without signing)."""
        if self.signing is None:
            return ""
        st = self.signing.stats
        hint = f"; signing: {st.good} frames verified, {st.rejected} rejected ({st.bad_signature} bad signature, " \
               f"{st.unsigned_rejected} unsigned, {st.replayed} replayed, {st.stale} stale)"
        if st.bad_signature:
            hint += " - signed with another key: do all processes have the scenario's key?"
        elif st.unsigned_rejected:
            hint += " - the followers do not sign: is [signing] enabled for them?"
        return hint

    def report_claims(self) -> None:
        """The exit line of the conflicting claims ignored, if any (and one ``claims-stats`` JSON line for swarm run)."""
        if any(self.conflicts):
            print("leader: datagrams claiming a vehicle from another address, ignored: " + ", ".join(
                f"vehicle {self.core.views[k].sysid} {n}" for k, n in enumerate(self.conflicts) if n), file=self.out)
            print("claims-stats " + json.dumps({"role": "leader", "ignored": sum(self.conflicts)}), file=self.out,
                  flush=True)

    def report_signing(self) -> None:
        """The exit line of the signing counters, and one ``signing-stats`` JSON line for ``swarm run``."""
        import json

        if self.signing is None:
            return
        print(f"leader signing: {self.signing.stats.line()}", file=self.out)
        print("signing-stats " + json.dumps({"role": "leader", **self.signing.stats.as_dict()}), file=self.out,
              flush=True)

    def _stream(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            with self.lock:
                for k in range(self.m):
                    self.send(k, self.core.keepalive(k))
            time.sleep(0.05)

    def _command_all(self, build, command: int, what: str, done) -> None:
        """Send a command to every follower until each ACKs ACCEPTED, then wait for ``done(view)``.

        A follower without an ACK gets the command again after ``command_timeout_s``; the heartbeat
        that confirms the change may take a heartbeat period (1 s) longer.
        """
        c = self.sc.leader.connection
        acked: set[int] = set()
        for attempt in range(c.command_retries + 1):
            for k in range(self.m):
                if k not in acked:
                    with self.lock:
                        self.send(k, build(k))
            deadline = time.monotonic() + c.command_timeout_s
            while time.monotonic() < deadline and len(acked) < self.m:
                with self.lock:
                    acked |= {k for k in range(self.m) if self.core.views[k].acks.get(command) == mav.MAV_RESULT_ACCEPTED}
                self._keep_streaming()
            if len(acked) == self.m:
                break
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            with self.lock:
                pending = [k for k in range(self.m) if k not in acked or not done(self.core.views[k])]
            if not pending:
                return
            self._keep_streaming()
        results = {k + 1: self.core.views[k].acks.get(command) for k in pending}
        raise SetupError(f"{what} failed for follower(s) {sorted(results)} (last ACK results {results})")

    def _keep_streaming(self) -> None:
        """One round of keep-alive setpoints (the offboard stream must not stop), then a short sleep."""
        for k in range(self.m):
            with self.lock:
                self.send(k, self.core.keepalive(k))
        time.sleep(0.05)

    def bring_up(self) -> None:
        """Stream, OFFBOARD, arm, verified by ACK and heartbeat (PX4's order)."""
        self._stream(self.sc.leader.connection.stream_before_offboard_s)
        self._command_all(lambda k: self.core.set_mode(k, px4.FlightMode.OFFBOARD), mav.MAV_CMD_DO_SET_MODE,
                          "OFFBOARD", lambda v: v.in_offboard)
        self._command_all(lambda k: self.core.command(k, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0),
                          mav.MAV_CMD_COMPONENT_ARM_DISARM, "arming", lambda v: v.armed and v.in_offboard)
        print(f"leader: {self.m} followers armed in OFFBOARD", file=self.out, flush=True)

    # -- the run ----------------------------------------------------------------------------
    def run_lockstep(self, slots: int) -> str:
        """Returns the run's status: completed or diverged."""
        sc = self.sc
        timeout = sc.run.lockstep_timeout_s
        time.sleep(0.2)  # let the last keep-alive setpoints drain before the radio starts
        self._announce_start(fabric.encode_control("start", slots=slots), timeout)
        threshold = sc.run.divergence_factor * max(float(np.sum((self.setup.x0 - self.setup.r0) ** 2)), 1.0)
        every = max(1, slots // 20)
        ph = self.phases
        ph.start()
        self._last_report, self._run_slots = None, slots
        for t in range(slots):
            self._take_back(t)
            waited = time.monotonic()
            stamps = self._wait_sim(t, timeout)
            ph.mark("wait simulators")
            # one budget for both waits (with a floor for ODOMETRY, which follows the step within
            # milliseconds), so the slot report goes out well before the others' report timeout
            # (run.lockstep_report_timeout_s) when a follower is dropped
            self._wait_odometry(t, stamps, max(waited + timeout - time.monotonic(), timeout / 4), timeout)
            ph.mark("wait ODOMETRY")
            hhat = self.board.wait(["csi"], t, timeout, lambda k: "CSI from the emulator", resend=self._resend,
                                   gone=lambda: self.presence.why_gone("link"))["csi"]
            ph.mark("wait CSI")
            with self.tx:
                with self.lock:
                    if t > 0:
                        x = self.core.observation(t, hhat).x
                        cost = float(np.sum((x - self.core.r) ** 2))
                        if not math.isfinite(cost) or cost > threshold:
                            return "diverged"
                    decision, frames = self.core.decide(t, hhat)
                delta = decision.delta.copy()
                delta[list(self.lost)] = False  # a lost follower gets nothing: nobody waits for its setpoint
                ph.mark("decide")
                # the slot report first: it travels by Zenoh, the setpoints by UDP, and the emulator needs both
                self._last_report = fabric.encode_flags(t, delta)
                self._pubs["clock/leader"].put(self._last_report)
                for k, f in frames.items():
                    if delta[k]:
                        self.send(k, f)
            ph.mark("send")
            ph.slot_done()
            self.decisions.append(delta)
            self.board.prune(t - 2)
            if (t + 1) % every == 0 or t + 1 == slots:
                print(f"progress {t + 1}/{slots}", file=self.out, flush=True)
        self._wait_sim(slots, timeout)  # the state after the last slot is out
        return "completed"

    def _resend(self) -> None:
        if self._last_report is not None:
            self._pubs["clock/leader"].put(self._last_report)
        for msg in self._rejoins.values():  # (until the follower's first slot report is in)
            self._pubs["control"].put(msg)

    def _take_back(self, t: int) -> None:
        """Lockstep: take back a lost follower whose simulator is on the fabric again (restarted).

        Once the new process's own heartbeat is heard, the leader streams it hold setpoints, then OFFBOARD
        and arm (:class:`leader_flight.Recovery`, paced by the wall clock, 20 Hz, while the other followers'
        slots go on; the emulator passes this stream through, as before a run's start).  When it is armed in
        OFFBOARD the leader publishes ``rejoin`` (follower, slot t + 2, the run's length): the process starts
        its slots there from its initial state (it rebooted), every other process counts its states again
        from that slot, and from that slot the leader waits for it and decides for it again."""
        for k in [k for k, back in self._back_at.items() if t >= back]:
            del self.lost[k], self._back_at[k]
            self.taken_back.setdefault(k, t)
            print(f"leader: follower {k + 1} taken back at slot {t}; the run goes on with {len(self._alive())} "
                  "followers", file=self.out, flush=True)
        now = time.monotonic()
        for k in [k for k in self.lost if k not in self._back_at]:
            who = ("sim", k + 1)
            if who not in self.presence.here or self.presence.since.get(who, -math.inf) <= self._lost_mono[k]:
                continue  # not back on the fabric since it was lost
            if self.core.views[k].heartbeat_at <= self.presence.since[who]:
                continue  # the view still shows the dead process: wait for the new one's own heartbeat
            rec = self._taking_back.get(k)
            if rec is None:
                stream_s = self.sc.leader.connection.stream_before_offboard_s
                rec = self._taking_back[k] = leader_flight.Recovery(k, 0.0, stream_s)
                print(f"leader: follower {k + 1} is back on the fabric (slot {t}); taking it back", file=self.out,
                      flush=True)
            if now - rec.last_sent < 0.05:
                continue
            rec.last_sent = now
            with self.lock:
                frames, ready = rec.step(self.core, now)
                for f in frames:
                    self.send(k, f)
            if ready and t + 2 < self._run_slots:  # (too near the end: it stays out)
                del self._taking_back[k]
                self._back_at[k] = t + 2
                msg = fabric.encode_control("rejoin", follower=k + 1, slot=t + 2, slots=self._run_slots)
                self._rejoins[k] = msg
                self._pubs["control"].put(msg)

    def _announce_start(self, msg: bytes, timeout: float) -> None:
        """Publish the run's start until every participant shows it started (slot 0's simulator steps and
        CSI are in), every 0.5 s for at most ``timeout``.  One publication is not enough: a process whose Zenoh
        subscription is not matched yet when it goes out never sees it (seen under load with password
        authentication: the emulator waited for a start that had come and gone).  The same start again changes
        nothing for a process that has it."""
        deadline = time.monotonic() + timeout

        def started():
            stamps = self.board.get("sim", 0) or {}
            return self.board.get("csi", 0) is not None and all(k in stamps for k in self._alive())

        while True:
            self._pubs["control"].put(msg)
            try:
                self.board.wait_until(started, min(0.5, max(0.0, deadline - time.monotonic())), "start", 0)
                return
            except fabric.Missing:
                if time.monotonic() >= deadline:
                    return  # the slot's own waits name who is missing

    def run_realtime(self, slots: int) -> str:
        """Slots of wall clock from ``t0``: at each slot's start act on what has arrived by then.

        The leader waits for slot t's states and CSI until ``sim.realtime_tick_ms`` before the slot ends;
        what is missing then is taken from the newest data it has (counted as stale).  A decision sent
        after its slot ended is a deadline miss: its setpoints land in the next slot.
        """
        sc = self.sc
        slot_s = sc.run.slot_ms / 1000.0
        margin = min(sc.sim.realtime_tick_ms / 1000.0, slot_s / 2)
        time.sleep(0.2)  # let the last keep-alive setpoints drain
        t0 = time.time() + 0.5
        announce = fabric.encode_control("start", slots=slots, t0=t0)
        self._pubs["control"].put(announce)
        every = max(1, slots // 20)
        threshold = sc.run.divergence_factor * max(float(np.sum((self.setup.x0 - self.setup.r0) ** 2)), 1.0)
        self.stale = 0
        hhat = None
        per_second = max(1, round(1.0 / slot_s))
        for t in range(slots):
            start = t0 + t * slot_s
            self._sleep_until(start)
            if t % per_second == 0 and t < 10 * per_second:  # for a process that missed it (_announce_start)
                self._pubs["control"].put(announce)
            views = self.core.views

            def ready():
                stamps = self.board.get("sim", t)
                return (stamps is not None and len(stamps) == self.m and self.board.get("csi", t) is not None
                        and all(views[k].odometry_usec == stamps[k] for k in range(self.m)))

            try:
                self.board.wait_until(ready, max(0.0, start + slot_s - margin - time.time()), "inputs", t)
            except fabric.Missing:
                self.stale += 1
            hhat = self.board.get("csi", t, hhat)
            with self.tx:
                with self.lock:
                    if hhat is None or any(v.state is None for v in views):  # nothing to act on: a silent slot
                        delta, frames = np.zeros(self.m, dtype=bool), {}
                        self.core.skip(t)
                    else:
                        x = self.core.observation(t, hhat).x
                        cost = float(np.sum((x - self.core.r) ** 2))
                        if t > 0 and (not math.isfinite(cost) or cost > threshold):
                            return "diverged"
                        decision, frames = self.core.decide(t, hhat)
                        delta = decision.delta
                self._pubs["clock/leader"].put(fabric.encode_flags(t, delta))
                for k, f in frames.items():
                    self.send(k, f)
            sent = time.time()
            self._pubs["timing"].put(fabric.encode_timing(t, sent - start, sent > start + slot_s))
            self.decisions.append(delta.copy())
            self.board.prune(t - 3)
            if (t + 1) % every == 0 or t + 1 == slots:
                print(f"progress {t + 1}/{slots}", file=self.out, flush=True)
        time.sleep(max(0.0, t0 + slots * slot_s - time.time()) + slot_s)
        return "completed"

    def run_vehicles(self, slots: int):
        """Vehicles that fly on their own clock (PX4 SITL, hardware, ``swarm sim`` quadrotors): returns (status, log).

        Slots are wall-clock time from the first one; each slot the leader reads the newest telemetry of
        every vehicle (in the shared frame), takes the slot's CSI (``channel.medium = "mimo"``: from the
        emulator in front of the vehicles, which it starts with ``start``; ``"direct"``: H = I), decides,
        clamps each setpoint into the vehicle's envelope (``[envelope]``) and sends.  It measures the run
        itself: the error cost of the states it observes (seen one slot later), its deltas (keep-alives
        included) and the radiated power ``||u||^2`` of each transmission; and it watches each vehicle
        (:class:`~groundstation.flight_watch.FlightWatch`: on the ground, below the floor, off its target).
        A vehicle whose heartbeat stops for ``leader.flight.heartbeat_timeout_s`` is marked lost and gets
        nothing until it is heard again; a vehicle seen out of OFFBOARD is counted (``offboard_lost``).
        """
        from .flight_watch import FlightWatch
        from .metrics import SlotLog
        from .stability import generic_ranks, theorem3_value

        sc = self.sc
        slot_s = sc.run.slot_ms / 1000.0
        mimo = sc.channel.medium != "direct"
        margin = min(sc.sim.realtime_tick_ms / 1000.0, slot_s / 2)
        hb_timeout = sc.leader.flight.heartbeat_timeout_s
        views = self.core.views
        zeros = np.zeros((self.m, 9, sc.channel.n_t))
        shared = leader_flight.use_shared_frame(sc)
        with self.lock:
            self.core.offsets = leader_flight.frame_offsets(self)
            self.core.r = self.core.r.copy()
            x0 = self.core.observation(0, zeros).x
            self.core.envelope_on = True  # from the first slot on, no setpoint leaves the envelope
        log = SlotLog(slots, self.m, float(np.sum((x0 - self.core.r) ** 2)), sc.run.divergence_factor)
        self.vehicle_log = log  # kept when the run ends early (Ctrl-C, a lost link): the slots so far
        flight = sc.leader.flight
        self.watch = watch = FlightWatch([v.sysid for v in views], slot_s, sc.envelope.min_height_m,
                                         flight.off_target_m, flight.off_target_s, slots)
        held = getattr(self, "held", None)  # the takeoff setpoints: what each vehicle holds at the first slot
        self.commanded = np.array([np.nan if held is None or v.frame.height(held[k][2]) is None
                                   else v.frame.height(held[k][2]) for k, v in enumerate(views)])
        self.px4_time = {"first_slot": [None] * self.m, "last_slot": [None] * self.m}
        stream = self.stream
        if stream is not None:
            stream.begin(log)
        ranks = generic_ranks(self.core.model.b, sc.channel.n_t)
        hhat = None if mimo else np.broadcast_to(np.eye(9), (self.m, 9, 9)).copy()
        every = max(1, slots // 20)
        self.offboard_lost = np.zeros(self.m, dtype=int)
        self.recovering: dict[int, leader_flight.Recovery] = {}
        self.catching_up: set[int] = set()  # taken back, not yet near its target
        self.recovered = 0
        self.stale = 0
        t0 = time.time() + (0.5 if mimo else 0.0)
        all_lost = no_csi = None  # since when every vehicle is lost; the first slot without CSI
        announced = time.monotonic()
        if mimo:
            self._pubs["control"].put(fabric.encode_control("start", slots=slots, t0=t0))
        self._hold_until(t0)
        pending = None  # (slot, delta, power, lateness): recorded when the next slot's state is seen
        for t in range(slots + 1):
            start = t0 + t * slot_s
            self._sleep_until(start)
            now = time.monotonic()
            with self.lock:
                self._check_vehicles(now, hb_timeout)
                if shared:  # (the rangefinder moves a vehicle's ground in flight)
                    for k, v in enumerate(views):
                        if v.frame.ground_z is not None:
                            self.core.offsets[k, 2] = -v.frame.ground_z
                obs = self.core.observation(t, zeros)
                if t < slots:
                    self._watch(watch, t, obs)
            cost = float(np.sum((obs.x - self.core.r) ** 2))
            if pending is not None:
                pt, pdelta, ppower, plate = pending
                if not log.record(pt, cost, pdelta, np.zeros(self.m, dtype=bool), ppower,
                                  theorem3_value(pdelta, ranks)):
                    return "diverged", log
                log.lateness[pt] = plate
                log.missed[pt] = plate > slot_s
                if stream is not None:
                    stream.advance()
            if t == slots:
                break
            if all(v.lost for v in views):
                all_lost = now if all_lost is None else all_lost
                if now - all_lost > flight.all_lost_timeout_s:
                    raise SetupError(f"every vehicle has been lost for {flight.all_lost_timeout_s:g} s")
            else:
                all_lost = None
            if mimo:
                if now - announced >= 1.0:  # again every second: an emulator restarted mid-run joins in
                    self._pubs["control"].put(fabric.encode_control("start", slots=slots, t0=t0))
                    announced = now
                try:
                    self.board.wait_until(lambda: self.board.get("csi", t) is not None,
                                          max(0.0, start + slot_s - margin - time.time()), "CSI", t)
                    if no_csi is not None:
                        print(f"leader: CSI from the channel emulator again at slot {t} (none for {t - no_csi}"
                              " slots)", file=self.out, flush=True)
                        no_csi = None
                except fabric.Missing:
                    self.stale += 1
                    no_csi = t if no_csi is None else no_csi
                    if t - no_csi == 20:
                        print(f"leader: no CSI from the channel emulator since slot {no_csi}", file=self.out,
                              flush=True)
                hhat = self.board.get("csi", t, hhat)
                if hhat is None:
                    hhat = np.broadcast_to(np.eye(9, sc.channel.n_t), (self.m, 9, sc.channel.n_t)).copy()
            with self.tx:
                with self.lock:
                    decision, frames = self.core.decide(t, hhat)
                    alive = np.array([not v.lost and k not in self.recovering for k, v in enumerate(views)])
                    recovery_frames = self._recover(now, t)
                delta = decision.delta & alive
                for k, f in frames.items():
                    if delta[k]:
                        self.send(k, f)
                        h = views[k].frame.height(self.core.last_wire[k][2])
                        self.commanded[k] = np.nan if h is None else h
                for k, fs in recovery_frames.items():
                    for f in fs:
                        self.send(k, f)
                    self.commanded[k] = np.nan
            if mimo:
                self._pubs["clock/leader"].put(fabric.encode_flags(t, delta))
                self.board.prune(t - 3)
            late = time.time() - start
            power = np.where(delta, np.sum(decision.u * decision.u, axis=1), 0.0)
            pending = (t, delta.copy(), power, late)
            self.decisions.append(delta.copy())
            if (t + 1) % every == 0 or t + 1 == slots:
                print(f"progress {t + 1}/{slots}", file=self.out, flush=True)
        return "completed", log

    def _watch(self, watch, t: int, obs) -> None:
        """Slot t's look at every vehicle in the run (under the lock): on the ground, height, off target; and
        the PX4 clock (ODOMETRY time_usec) of the first and the last slot, to find the run in a vehicle's ULog."""
        views = self.core.views
        active = np.array([not v.lost and k not in self.recovering for k, v in enumerate(views)])
        on_ground = np.array([v.landed_state == mav.MAV_LANDED_STATE_ON_GROUND for v in views])
        height = np.array([np.nan if v.frame.height() is None else v.frame.height() for v in views])
        error = np.linalg.norm(obs.x[:, :3] - self.core.r[:, :3], axis=1)
        for k in list(self.catching_up):  # taken back: it flies to its target first (not off target until there)
            if error[k] < self.sc.leader.flight.off_target_m:
                self.catching_up.discard(k)
            else:
                error[k] = 0.0
        clock = np.array([np.nan if v.odometry_usec is None else float(v.odometry_usec) for v in views])
        ground = np.array([np.nan if v.frame.ground_z is None else v.frame.ground_z for v in views])
        watch.slot(t, active, on_ground, height, -self.core.r[:, 2], error, self.commanded, clock, ground)
        for k, v in enumerate(views):
            if v.odometry_usec is not None:
                if self.px4_time["first_slot"][k] is None:
                    self.px4_time["first_slot"][k] = int(v.odometry_usec)
                self.px4_time["last_slot"][k] = int(v.odometry_usec)

    def _sleep_until(self, start: float) -> None:
        """Sleep until wall-clock time ``start`` (a real-time slot's beginning); raise if the run was aborted."""
        wait = start - time.time()
        if wait > 0:
            time.sleep(wait)
        if self.board.aborted is not None:
            raise fabric.Aborted(self.board.aborted)

    def _hold_until(self, t0: float) -> None:
        """Until the first slot, keep the offboard stream going: each vehicle's takeoff setpoint (or hold
        where it is), every 0.1 s, so that the gap before the policy's first decision does not count
        against PX4's offboard-loss timeout."""
        held = getattr(self, "held", None)
        while time.time() < t0 - 0.01:
            with self.lock:
                for k in range(self.m):
                    self.send(k, self.core.setpoint(k, held[k], KEEPALIVE_STAMP, POSITION_ONLY) if held is not None
                              else self.core.keepalive(k))
            time.sleep(max(0.0, min(0.1, t0 - 0.01 - time.time())))

    def _check_vehicles(self, now: float, hb_timeout: float) -> None:
        """Mark vehicles lost / back by their heartbeat, count slots a vehicle is seen out of OFFBOARD, and
        (``leader.flight.recover``) start taking back a vehicle that is heard but not flying in OFFBOARD."""
        flight = self.sc.leader.flight
        for k, v in enumerate(self.core.views):
            if not v.lost and now - v.heartbeat_at > hb_timeout:
                v.lost = True
                self.recovering.pop(k, None)
                print(f"leader: vehicle {v.sysid} lost (no heartbeat for {hb_timeout:g} s)", file=self.out, flush=True)
            elif v.lost and now - v.heartbeat_at < hb_timeout:
                v.lost = False
                print(f"leader: vehicle {v.sysid} heard again", file=self.out, flush=True)
            if not v.lost and not v.in_offboard:
                if self.offboard_lost[k] == 0:
                    print(f"leader: vehicle {v.sysid} is out of OFFBOARD", file=self.out, flush=True)
                self.offboard_lost[k] += 1
            if flight.recover and not v.lost and not (v.in_offboard and v.armed) and k not in self.recovering:
                print(f"leader: taking vehicle {v.sysid} back (mode {leader_flight.mode_name(v.custom_mode)}, "
                      f"{'armed' if v.armed else 'disarmed'})", file=self.out, flush=True)
                self.recovering[k] = leader_flight.Recovery(k, leader_flight.takeoff_altitude(self.sc),
                                                            self.sc.leader.connection.stream_before_offboard_s)

    def _recover(self, now: float, t: int) -> dict[int, list[bytes]]:
        """One slot of every vehicle being taken back; a vehicle that is ready rejoins the policy."""
        out = {}
        for k, rec in list(self.recovering.items()):
            frames, ready = rec.step(self.core, now)
            out[k] = frames
            if ready:
                del self.recovering[k]
                self.recovered += 1
                self.catching_up.add(k)
                held = rec.goal.copy()
                held[:3] += self.core.offsets[k]  # the policy's frame
                restart = getattr(self.core.policy, "restart", None)
                if restart is not None:
                    restart(k, held, t)
                print(f"leader: vehicle {self.core.views[k].sysid} taken back at slot {t}", file=self.out,
                      flush=True)
        return out

    def vehicle_result(self, status: str, log, report: dict | None, wall: float):
        """The results of a run with flying vehicles (what the leader measured itself)."""
        from .collector import DistributedResult, DistributedSetup
        from .engine import make_summary
        from .metrics import SlotLog

        sc = self.sc
        if log is None:  # the run never started: an empty log
            log = SlotLog(sc.run.slots, self.m, 0.0, sc.run.divergence_factor)
        summary = make_summary(sc, self.core.model, log, status, wall, 0.0, None, None, engine="vehicles")
        policy = self.core.policy
        watch = getattr(self, "watch", None)
        watched = watch.per_vehicle() if watch is not None else [{} for _ in range(self.m)]
        done = int(log.completed) if hasattr(log, "completed") else 0
        per_vehicle = {}
        for k, v in enumerate(self.core.views):
            f = v.frame
            per_vehicle[str(v.sysid)] = {
                **watched[k],
                "transmissions": int(log.delta[:done, k].sum()) if done else 0,
                "clamps": self.core.clamps[k].as_dict(),
                "ground_local_z_m": f.ground_z, "ground_source": f.source,
                "frame_origin": "GPS_GLOBAL_ORIGIN" if f.origin is not None else
                                ("HOME_POSITION" if f.home_geo is not None else None),
                "offset_m": [float(x) for x in self.core.offsets[k]],
            }
        summary["vehicles"] = {
            "sysids": [v.sysid for v in self.core.views],
            "faults": list(getattr(self, "faults", [])),
            "offboard_lost_slots": [int(n) for n in getattr(self, "offboard_lost", np.zeros(self.m, dtype=int))],
            "keepalives": int(getattr(policy, "keepalives", 0)),
            "taken_back": int(getattr(self, "recovered", 0)),
            "stale_slots": int(getattr(self, "stale", 0)),
            "gcs_heartbeats_sent": self.heartbeats,
            "px4_time_usec": getattr(self, "px4_time", None),
            "per_vehicle": per_vehicle,
            "final": {str(k): v for k, v in (report or {}).items()},
        }
        return DistributedResult(DistributedSetup(sc, self.core.model, None), log, summary, wall)

    def flight_faults(self, action: str, report: dict | None) -> list[str]:
        """What went wrong with the vehicles, whatever the last slot says: the watch's stretches (on the ground,
        below the floor, off target) and, after a landing, a vehicle that is not down and disarmed."""
        watch = getattr(self, "watch", None)
        faults = []
        if watch is not None:
            watch.finish()
            faults += watch.faults()
        for sysid, r in (report or {}).items():
            if r.get("lost"):
                faults.append(f"vehicle {sysid} was lost at the end of the run")
            elif action == "land" and not (r.get("on_ground") and not r.get("armed")):
                faults.append(f"vehicle {sysid} did not land: landed state {r.get('landed_state')}, "
                              f"{'armed' if r.get('armed') else 'disarmed'}")
        self.faults = faults
        return faults

    def _alive(self) -> list[int]:
        """The followers (0-based) the lockstep run still waits for."""
        return [k for k in range(self.m) if k not in self.lost]

    def _sim_gone(self, k: int) -> bool:
        return self.presence.gone("sim", k + 1)

    def _wait_sim(self, t: int, timeout: float) -> dict:
        def covered():  # (a follower whose simulator has left the fabric will not report: not waited for)
            stamps = self.board.get("sim", t) or {}
            return all(k in stamps or self._sim_gone(k) for k in self._alive())

        try:
            self.board.wait_until(covered, timeout, "simulator", t, resend=self._resend)
        except fabric.Missing:
            pass
        stamps = self.board.get("sim", t) or {}
        self._lose([k for k in self._alive() if k not in stamps], t, "simulator step", timeout)
        for k in [k for k in self._rejoins if k in stamps]:  # its first slot report: it has the rejoin
            del self._rejoins[k]
        return self.board.get("sim", t) or {}

    def _wait_odometry(self, t: int, stamps: dict, wait: float, timeout: float) -> None:
        """Wait up to ``wait`` for the ODOMETRY of slot t of every follower still in the run (what is left of
        the slot's ``timeout``, which the messages name)."""
        views = self.core.views

        def ready():
            return all(views[k].odometry_usec == stamps[k] or self._sim_gone(k) for k in self._alive())

        try:
            self.board.wait_until(ready, wait, "odometry", t)
        except fabric.Missing:
            pass
        self._lose([k for k in self._alive() if views[k].odometry_usec != stamps[k]], t, "ODOMETRY", timeout)

    def _lose(self, missing: list[int], t: int, what: str, timeout: float) -> None:
        """Followers whose ``what`` of slot t did not come, because their simulator left the fabric or within
        ``timeout``: lost from t on (``run.lockstep_drop_followers``), or the run stops (fabric.Missing).

        A lost follower gets delta = 0 from slot t (so the emulator never waits for its setpoint), nobody
        waits for it any more, and every process hears it (``lost`` on ``P/control``: the collector and the
        neighbours freeze its state).  Losing the last followers stops the run (SetupError)."""
        if not missing:
            return
        if len(missing) == len(self._alive()) and all(self._sim_gone(k) for k in missing):
            try:  # every simulator went at once: did they stop because the emulator went first?
                self.board.wait_until(lambda: self.presence.gone("link"), 0.5, "the emulator's token", t)
            except fabric.Missing:
                pass
        emulator = self.presence.why_gone("link")
        if emulator is not None:  # (the followers stop when the emulator goes: not theirs to blame)
            raise fabric.Missing([f"{what} of follower(s) {[k + 1 for k in missing]}"], t, timeout, emulator)
        gone = [k for k in missing if self._sim_gone(k)]
        late = [k for k in missing if k not in gone]
        why = {k: "its simulator left the Zenoh fabric" if k in gone else f"no {what} within {timeout:g} s"
               for k in missing}
        left = ("their" if len(gone) > 1 else "its") + " simulator left the Zenoh fabric"
        exc = fabric.Missing([f"{what} of follower(s) {[k + 1 for k in missing]}"], t, timeout, None if late else left)
        if not self.sc.run.lockstep_drop_followers:
            raise exc
        if len(missing) == len(self._alive()):
            raise SetupError(f"every follower is lost: {exc}")
        for k in missing:
            self.lost[k] = t
            self._lost_mono[k] = time.monotonic()
            self._rejoins.pop(k, None)
            self._pubs["control"].put(fabric.encode_control("lost", follower=k + 1, slot=t, reason=why[k]))
            print(f"leader: follower {k + 1} lost at slot {t} ({why[k]}); the run goes on with "
                  f"{len(self._alive())} followers, without it", file=self.out, flush=True)

    def abort(self, reason: str) -> None:
        self._pubs["control"].put(fabric.encode_control("abort", who="leader", reason=reason))

    def done(self, linger: float = 3.0) -> None:
        """Publish the run's end until the simulators and the emulator have left the fabric (each exits on it,
        its token going), every 0.5 s for at most ``linger``: one sample can miss a process, as the start can
        (seen: a simulator that never heard the done, stopped by the launcher after its grace)."""
        msg = fabric.encode_control("done")
        deadline = time.monotonic() + linger

        def all_left():
            return not any(role in ("sim", "link") for role, _ in self.presence.present())

        while True:
            self._pubs["control"].put(msg)
            try:
                self.board.wait_until(all_left, min(0.5, max(0.0, deadline - time.monotonic())), "done", 0)
                return
            except fabric.Aborted:
                return
            except fabric.Missing:
                if time.monotonic() >= deadline:
                    return


def main(args, scenario: Scenario) -> int:
    """``swarm leader``: bring the followers up, run the slots, stop; results via ``--out``.

    Followers of the paper model run on the slot clock of the simulators (Zenoh); followers that fly
    run on their own clock: preflight, takeoff, :meth:`LeaderProcess.run_vehicles`, and the exit action
    (land / hold) whatever ends the run.  Zenoh is opened only when something speaks it: the
    simulators' clock, or the emulator's CSI (``channel.medium = "mimo"``).
    """
    import signal

    from swarm_scenario.signing_key import load_key

    from .collector import Collector
    from .results import ResultsStream

    key = load_key(scenario.signing, args.scenario)  # before anything opens: a missing key is a clear error
    flying = leader_flight.flies(scenario)
    out_dir = Path(args.out) if args.out else None
    tlog_dir = Path(args.tlog_dir) if args.tlog_dir else (out_dir / "tlogs" if out_dir else None)
    if tlog_dir:
        tlog_dir.mkdir(parents=True, exist_ok=True)
    urls = list(args.connect) if getattr(args, "connect", None) else None
    if urls:
        from .connections import parse_url

        for url in urls:
            parse_url(url)  # a bad URL is a ScenarioError naming it, before anything opens
    session = fabric.open_session(scenario.zenoh) if (not flying or scenario.channel.medium != "direct") else None
    leader = LeaderProcess(scenario, session, tlog_dir, urls=urls, key=key)
    try:
        leader.open()
    except OSError as exc:
        leader.close()
        if session is not None:
            session.close()
        print(f"error: cannot open the leader's MAVLink connections ({exc})", file=sys.stderr)
        return 2
    collector = None
    if out_dir is not None and not flying:  # the results folder fills as slots complete
        ps = leader.setup
        collector = Collector(scenario, session, ps.model, ps.x0, ps.r0, ps.trace_path,
                              stream=ResultsStream(out_dir, scenario, engine="distributed"))
    elif out_dir is not None:
        leader.stream = ResultsStream(out_dir, scenario, engine="vehicles")
    interrupted = fabric.SignalFlag()
    on_signal = interrupted.handler(lambda: leader.board.abort({"who": "leader", "reason": "interrupted by a signal"}))
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    leader.start_udp()
    status, code, log, started, report = "completed", 0, None, time.perf_counter(), None
    farewell = ("done", None)  # what the other processes hear at the end: done, or abort with a reason
    failure = None  # why the run stopped early (summary.json "stopped_because", as swarm run writes it)
    try:
        leader.discover()
        if flying and scenario.channel.medium != "direct":
            leader_flight.require_emulator(leader, scenario.leader.connection.discovery_timeout_s)
        if flying and scenario.leader.flight.preflight:
            leader_flight.preflight(leader, scenario.leader.connection.discovery_timeout_s)
        leader.bring_up()
        altitude = leader_flight.takeoff_altitude(scenario)
        if flying and altitude > 0:
            leader_flight.takeoff(leader, altitude, scenario.leader.flight.takeoff_timeout_s)
        started = time.perf_counter()
        if flying:
            status, log = leader.run_vehicles(scenario.run.slots)
        elif scenario.run.clock == "lockstep":
            status = leader.run_lockstep(scenario.run.slots)
            print(leader.phases.report("leader"), file=leader.out, flush=True)
        else:
            status = leader.run_realtime(scenario.run.slots)
        if scenario.run.clock == "realtime" or flying:
            print(f"leader: {leader.stale} slots decided on stale inputs", file=leader.out, flush=True)
    except (SetupError, fabric.Missing) as exc:
        print(f"leader: {exc}", file=sys.stderr, flush=True)
        farewell = ("abort", str(exc))
        status, code, failure = "failed", 3, str(exc)
    except fabric.Aborted as exc:
        if interrupted.is_set():
            farewell = ("abort", "interrupted by a signal")
            status, code = "interrupted", 130
        else:
            print(f"leader: {exc}", file=sys.stderr, flush=True)
            farewell = (None, None)  # someone else aborted: everyone knows
            status, code, failure = "failed", 3, str(exc)
    finally:
        if flying:  # before the farewell: an emulator in front of the vehicles forwards the landing
            action = leader_flight.exit_action(scenario)
            print(f"leader: run {status}; exit action: {action}", file=leader.out, flush=True)
            report = leader_flight.leave(leader, action, scenario.leader.flight.exit_timeout_s)
            if status in ("completed", "interrupted"):
                for fault in leader.flight_faults(action, report):
                    print(f"leader: FAULT: {fault}", file=sys.stderr, flush=True)
                if status == "completed" and leader.faults:
                    print(f"leader: the run completed its slots, but with {len(leader.faults)} vehicle fault(s)"
                          " (summary.json vehicles.faults)", file=sys.stderr, flush=True)
                    code = 4
        if session is not None and farewell[0] == "done":
            leader.done()
        elif session is not None and farewell[0] == "abort":
            leader.abort(farewell[1])
        if collector is not None:
            collector.wait_for(len(leader.decisions), 2.0)
            result = collector.result(status)
            if failure is not None:
                result.summary["stopped_because"] = failure
            collector.close()
            collector.finish(result, plots=not getattr(args, "no_plots", False))
            print(f"results: {out_dir}", flush=True)
        elif out_dir is not None and flying:
            result = leader.vehicle_result(status, log or leader.vehicle_log, report, time.perf_counter() - started)
            if failure is not None:
                result.summary["stopped_because"] = failure
            leader.stream.finish(result, plots=not getattr(args, "no_plots", False))
            if getattr(leader, "watch", None) is not None:
                from swarm_scenario.files import atomic_write

                atomic_write(out_dir / "vehicles.csv", leader.watch.csv())
            print(f"results: {out_dir}", flush=True)
        leader.close()
        if failure is not None:  # (swarm run's summary.json stopped_because)
            print("stopped-because " + json.dumps(failure), file=leader.out, flush=True)
        leader.report_claims()
        leader.report_signing()
        if session is not None:
            session.close()
    return code
