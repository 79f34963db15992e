"""The leader process's shared core: its state, sockets and Zenoh, what comes in (telemetry, CSI, the clocks,
control), the connections' threads (reading, GCS heartbeats), sending, the exit lines and the run's end.

Every run mode (:mod:`.lockstep`, :mod:`.realtime`, :mod:`.vehicles`) and the bring-up (:mod:`.bringup`) work on
this state; :class:`groundstation.leader.process.LeaderProcess` puts them together.
"""
from __future__ import annotations

import json
import selectors
import sys
import threading
import time
from pathlib import Path

import numpy as np

from link import fabric, presence
from link.phases import Phases
from mavwire.codec import Codec, mav
from mavwire.peer import CONFLICT, MOVED, address_text
from mavwire.signing import Signing
from mavwire.signing_roles import for_role
from swarm_scenario.schema import Scenario
from swarm_sim.paper_model import paper_setup

from ..connections import Connection, Routes, default_urls, open_all, plan_peers
from ..policies.context import policy_context
from . import flight as leader_flight
from .core import LeaderCore
from .tlog import Tlog


class LeaderBase:
    """Sockets, Zenoh and the state of the leader process around a :class:`~.core.LeaderCore`."""

    # -- setup ------------------------------------------------------------------------------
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
        self._pubs["vehicles"] = fabric.view_publisher(self.session, f"{p}/vehicles")  # (swarm view's)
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

    # -- the connections' threads, and sending -------------------------------------------------
    def serve_udp(self) -> None:
        while not self._stop.is_set():
            self.pump(0.05)

    def serve_heartbeats(self, period: float = 1.0) -> None:
        """A GCS HEARTBEAT (MAV_TYPE_GCS) on every link, once a second, from open to close, as QGroundControl
        and MAVSDK send: PX4 flags its GCS link lost without one (and with NAV_DLL_ACT > 0 refuses to arm:
        "No connection to the GCS"), and runs its data-link-loss action in flight."""
        while not self._stop.is_set():
            self.heartbeat_once()
            self.publish_vehicles()
            self._beat_now.wait(period)  # (woken early when a vehicle is first heard: it gets one at once)
            self._beat_now.clear()

    def publish_vehicles(self) -> None:
        """Each vehicle's PX4 mode and armed state as its heartbeats say, on ``P/vehicles`` for ``swarm view``
        (best effort: nothing else reads it)."""
        pub = self._pubs.get("vehicles")
        if pub is None:
            return
        from .flight import mode_name

        with self.lock:
            states = {v.sysid: (mode_name(v.custom_mode), v.armed) for v in self.core.views}
        pub.put(fabric.encode_vehicles(states))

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

    # -- exit lines -------------------------------------------------------------------------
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

    # -- what every run mode shares, and the run's end -------------------------------------
    def _sleep_until(self, start: float) -> None:
        """Sleep until wall-clock time ``start`` (a real-time slot's beginning); raise if the run was aborted."""
        wait = start - time.time()
        if wait > 0:
            time.sleep(wait)
        if self.board.aborted is not None:
            raise fabric.Aborted(self.board.aborted)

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
