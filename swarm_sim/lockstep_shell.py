"""Followers in a distributed lockstep run: UDP sockets plus the Zenoh slot clock (a thin shell).

Before the leader's ``start`` the followers live in real time without physics (heartbeats, streams,
commands: the leader brings them into OFFBOARD).  At ``start`` slot 0 begins: the host queues x(0) and
publishes it; then, slot after slot, the shell waits for the emulator's report that slot t was
delivered (``P/clock/link``) and for the setpoints it announced, steps the host one slot, sends that
slot's telemetry, and publishes the true states (``P/states``, float64, for metrics and neighbours)
and ``P/clock/sim``.  Every wait has ``run.lockstep_timeout_s``; a timeout names what is missing and
publishes an abort, and an abort from anyone else ends this process too.  The process holds a liveliness
token per follower it hosts (:mod:`link.presence`), and a wait for a leader or emulator whose token has gone
ends at once, naming it.  A follower the leader declares
lost (``lost`` on ``P/control``, ``run.lockstep_drop_followers``) gets no more setpoints; a neighbour that
needs its state takes the last one from before it was lost.
"""
from __future__ import annotations

import selectors
import socket
import threading
import time

import numpy as np

from link import fabric, presence
from link.phases import Phases
from swarm_scenario.schema import Scenario

from .host import SwarmHost
from .udp_shell import Peer


class LockstepSim:
    """A host of followers driven by the Zenoh slot clock."""

    def __init__(self, scenario: Scenario, host: SwarmHost, followers: list[int], session, neighbours=None):
        self.sc = scenario
        self.host = host
        self.followers = followers
        self.session = session
        self.neighbours = neighbours
        self.m = scenario.swarm.followers
        self.prefix = scenario.zenoh.prefix
        self.board = fabric.SlotBoard()
        self.phases = Phases()  # where each lockstep slot's time goes
        self.lock = threading.RLock()
        self._stop = threading.Event()
        self._sel = selectors.DefaultSelector()
        self._socks: dict[tuple[int, str], socket.socket] = {}
        self.peers: dict[tuple[int, str], Peer] = {}
        self._t0 = time.monotonic()
        self._pubs = {}
        self._subs = []
        self.lost: set[int] = set()  # followers (1-based) the leader has gone on without (and not taken back)
        #: the slots have begun: what arrives is stamped with the slot clock (host.now), not the wall clock
        #: (the board's start entry is pruned with slot 0's, so it cannot tell)
        self.begun = False
        self.hosted = np.zeros(self.m, dtype=np.uint8)
        self.hosted[[m - 1 for m in followers]] = 1

    def now(self) -> float:
        return time.monotonic() - self._t0

    def open(self) -> None:
        sim = self.sc.sim
        for k, m in enumerate(self.followers):
            i = m - 1
            for link in self.host.cores[k].cfg.links:
                local = sim.api_local_base + i if link == "api" else sim.gcs_local_base + i
                remote = (sim.host, sim.api_remote_base + i if link == "api" else sim.gcs_remote_port)
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
                s.bind((sim.bind, local))
                s.setblocking(False)
                self._socks[(k, link)] = s
                self.peers[(k, link)] = Peer(remote)
                self._sel.register(s, selectors.EVENT_READ, (k, link))
        p = self.prefix
        self._pubs["clock/sim"] = fabric.reliable_publisher(self.session, f"{p}/clock/sim")
        self._pubs["timing/sim"] = fabric.reliable_publisher(self.session, f"{p}/timing/sim")
        self._pubs["control"] = fabric.reliable_publisher(self.session, f"{p}/control")
        if self.neighbours is None:
            self._pubs["states"] = fabric.reliable_publisher(self.session, f"{p}/states")
        self._subs.append(fabric.subscribe(self.session, f"{p}/clock/link", self._on_link_clock))
        self._subs.append(fabric.subscribe(self.session, f"{p}/control", self._on_control))
        self.presence = presence.Presence(p, self.m, self.board.notify)  # (a dead leader or emulator: stop at once)
        self._subs.append(presence.watch(self.session, self.presence))
        self._subs += [presence.declare(self.session, p, "sim", m) for m in self.followers]

    def close(self) -> None:
        self._stop.set()
        fabric.undeclare(self._subs, self._pubs.values())
        for s in self._socks.values():
            self._sel.unregister(s)
            s.close()
        self._socks.clear()

    # -- Zenoh ------------------------------------------------------------------------------
    def _on_link_clock(self, sample) -> None:
        try:
            slot, frames = fabric.decode_flags(sample.payload.to_bytes(), self.m)
        except ValueError:
            self.board.malformed += 1
            return
        self.board.put("link", slot, frames.astype(bool))

    def _on_control(self, sample) -> None:
        try:
            msg = fabric.decode_control(sample.payload.to_bytes())
        except ValueError:
            self.board.malformed += 1
            return
        if msg["kind"] == "abort":
            if not fabric.from_lost_followers(msg, self.lost):
                self.board.abort(msg)
        elif msg["kind"] == "lost":  # the leader goes on without a follower: a neighbour's state freezes
            self.lost.add(msg["follower"])
            if self.neighbours is not None and msg["follower"] <= self.m:
                self.neighbours.lose(msg["follower"] - 1, msg["slot"])
            if self.begun and set(self.followers) <= self.lost:  # this process's: it is out of the run
                self.board.abort({"kind": "lost", "who": "leader", "reason": f"the leader went on without follower(s)"
                                  f" {self.followers} from slot {msg['slot']} ({msg.get('reason', '')}); start this"
                                  " process again to be taken back"})
        elif msg["kind"] == "rejoin":  # a restarted follower taken back: this process, or a neighbour
            self.lost.discard(msg["follower"])
            if msg["follower"] in self.followers and self.board.get("rejoin", 0) is None:
                self.board.put("rejoin", 0, msg)
            elif self.neighbours is not None and msg["follower"] <= self.m:
                self.neighbours.rejoin(msg["follower"] - 1, msg["slot"])
        else:
            self.board.put(msg["kind"], 0, msg)

    # -- UDP --------------------------------------------------------------------------------
    def pump(self, timeout: float) -> None:
        for key, _ in self._sel.select(timeout):
            k, link = key.data
            s = self._socks.get((k, link))
            while s is not None:
                try:
                    data, addr = s.recvfrom(65535)
                except (BlockingIOError, InterruptedError, OSError):
                    break
                with self.lock:
                    now = self.host.now if self.begun or self._begun() else self.now()  # (the slot clock)
                    good = self.host.receive(k, link, data, now)
                if good:
                    self.peers[(k, link)].heard(addr, self.now())
        self.board.notify()

    def flush(self) -> None:
        with self.lock:
            out = self.host.outbox()
        for k, link, data in out:
            try:
                self._socks[(k, link)].sendto(data, self.peers[(k, link)].address)
            except (OSError, KeyError):
                pass

    def serve_udp(self) -> None:
        while not self._stop.is_set():
            self.pump(0.05)

    # -- the run ----------------------------------------------------------------------------
    def _begun(self) -> bool:
        return self.board.get("start", 0) is not None or self.board.get("rejoin", 0) is not None

    def prerun(self, tick: float = 0.01) -> None:
        """Real time without physics until the leader says start, or (a restarted process, the run going on
        without its followers) takes them back with ``rejoin``."""
        while not self._begun():
            if self.board.aborted is not None:
                raise fabric.Aborted(self.board.aborted)
            if self.board.get("done", 0) is not None:  # (restarted too late: the run ended without it)
                raise fabric.Aborted({"who": "leader", "reason": "the run ended before it took this process back"})
            with self.lock:
                self.host.idle(self.now())
            self.flush()
            time.sleep(tick)

    def publish_slot(self, slot: int) -> None:
        x = getattr(self.host.physics, "x", None)
        if x is None:
            x = self.host.physics.batch.state9()
        if self.neighbours is not None:
            self.neighbours.publish(slot, x)
        else:
            self._pubs["states"].put(fabric.encode_states(slot, self.followers, x))
        usec = int(self.host.slot_time(slot) * 1e6)
        self._pubs["clock/sim"].put(fabric.encode_sim_done(slot, usec, self.hosted))

    def run(self) -> None:
        """The lockstep slots: from 0 at the start, or from the slot a ``rejoin`` names (a restarted process:
        its followers start again from their initial state, as a rebooted vehicle would)."""
        timeout = self.sc.run.lockstep_timeout_s
        begin = self.board.get("start", 0) or self.board.get("rejoin", 0)
        first = int(begin["slot"]) if begin["kind"] == "rejoin" else 0
        slots = int(begin.get("slots", self.sc.run.slots))
        with self.lock:
            self.host.start_lockstep(self.now(), first)
            self.begun = True
        self.publish_slot(first)
        self.flush()
        slot_ms = self.sc.run.slot_ms
        ph = self.phases
        ph.start()
        for t in range(first, slots):
            frames = self.board.wait(["link"], t, self.sc.run.lockstep_report_timeout_s,
                                     lambda k: "slot report from the emulator",
                                     resend=lambda: self.publish_slot(t),  # (Board.RESEND_S)
                                     gone=lambda: self.presence.why_gone("leader", "link"))["link"]
            ph.mark("wait emulator report")
            need = [k for k, m in enumerate(self.followers) if frames[m - 1]]
            stamp = int(round(t * slot_ms))

            def arrived() -> bool:
                return all(self.host.cores[k].last_setpoint_stamp_ms == stamp for k in need)

            self.board.wait_until(arrived, timeout, "setpoint from the emulator for follower(s) " + ", ".join(
                str(self.followers[k]) for k in need if self.host.cores[k].last_setpoint_stamp_ms != stamp), t,
                gone=lambda: self.presence.why_gone("link"))
            ph.mark("wait setpoints")
            with self.lock:
                self.host.step_slot()
            ph.mark("step")
            self.publish_slot(t + 1)  # the clock report before the telemetry: the leader needs both
            self.flush()
            ph.mark("publish + telemetry")
            ph.slot_done()
            self.board.prune(t - 2)

    def run_realtime(self) -> list[float]:
        """Real time from the leader's start time: physics on the wall clock, each slot's state at its end.

        Returns the lateness of every slot step (seconds after its scheduled wall-clock time).
        """
        msg = self.board.get("start", 0)
        slots = int(msg.get("slots", self.sc.run.slots))
        t0 = float(msg["t0"])
        tick = self.sc.sim.realtime_tick_ms / 1000.0
        slot_s = self.sc.run.slot_ms / 1000.0
        delay = t0 - time.time()
        if delay > 0:
            time.sleep(delay)
        with self.lock:
            base = self.host.now
            self.host.start_lockstep(base)
        self.publish_slot(0)
        self.flush()
        lateness = []
        done = 0
        while done < slots:
            if self.board.aborted is not None:
                raise fabric.Aborted(self.board.aborted)
            wall = time.time()
            due = min(slots, int((wall - t0) / slot_s))  # slot boundaries passed
            with self.lock:
                if self.host.discrete:
                    self.host.advance(base + due * slot_s)
                else:
                    self.host.advance(base + (wall - t0))
            while done < due:
                done += 1
                lateness.append(wall - (t0 + done * slot_s))
                self._pubs["timing/sim"].put(fabric.encode_timing(done - 1, lateness[-1], lateness[-1] > slot_s))
                with self.lock:
                    for core in self.host.cores:
                        core.emit_state(base + done * slot_s)
                self.publish_slot(done)
            self.flush()
            nxt = t0 + (done + 1) * slot_s
            time.sleep(max(0.0, min(tick, nxt - time.time())))
        return lateness

    def dropped(self, grace: float) -> str | None:
        """Why this process is out of the run (the leader lost all its followers), waiting up to ``grace`` for
        a ``lost`` still on its way (a process resumed after a stall finds its waits run out before it has
        read what came meanwhile); None if it is not."""
        try:
            self.board.wait_until(lambda: False, grace, "lost", 0)  # (ends early, Aborted, once one comes)
        except (fabric.Missing, fabric.Aborted):
            pass
        msg = self.board.aborted
        return msg["reason"] if msg is not None and msg.get("kind") == "lost" else None

    def abort(self, reason: str) -> None:
        if set(self.followers) <= self.lost:  # out of the run already: stop nobody (fabric.from_lost_followers)
            return
        self._pubs["control"].put(fabric.encode_control("abort", who="sim", reason=reason, followers=self.followers))
