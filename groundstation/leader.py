"""``swarm leader``: the ground station as its own process (UDP to the followers, Zenoh for CSI and the clock).

For follower m (PX4 instance i = m - 1) the leader listens where a MAVSDK client would, on
``sim.api_remote_base + i``, and answers the peer it hears (a follower, or the channel emulator's
leader side: it cannot tell them apart).  It

1. discovers every follower by its heartbeat (``leader.connection.discovery_timeout_s``);
2. brings each into OFFBOARD the way PX4 requires: streams setpoints, sends DO_SET_MODE and arm,
   checks both COMMAND_ACKs and that the heartbeat shows OFFBOARD and armed (with retries);
3. publishes ``start`` and then, slot after slot (lockstep): waits for the simulators' slot report and
   every follower's ODOMETRY of the slot, takes the slot's CSI from Zenoh, runs the scenario's policy,
   sends the setpoints of the followers with delta = 1 and publishes its slot report (``P/clock/leader``).

Every datagram to and from follower m goes into ``<tlog-dir>/follower-<m>.tlog`` (pymavlink's tlog
format: 8-byte big-endian microseconds, then the MAVLink frame; ``mavlogdump.py`` reads it).
"""
from __future__ import annotations

import math
import selectors
import socket
import struct
import sys
import threading
import time
from pathlib import Path

import numpy as np

from link import fabric
from mavwire import px4
from mavwire.codec import mav
from swarm_scenario.schema import Scenario
from swarm_sim.paper_model import paper_setup

from .engine import policy_context
from .leader_core import LeaderCore

_TLOG_TIME = struct.Struct(">Q")


class SetupError(RuntimeError):
    """The leader could not bring the followers up (names the follower and the step)."""


class Tlog:
    """One follower's telemetry log in pymavlink's .tlog format."""

    def __init__(self, path: Path):
        self.fh = open(path, "ab", buffering=1 << 16)

    def write(self, msgs) -> None:
        stamp = _TLOG_TIME.pack(int(time.time() * 1e6))
        for m in msgs:
            self.fh.write(stamp + bytes(m.get_msgbuf()))

    def write_raw(self, frames: bytes) -> None:
        """Our own sent datagram: one or more whole MAVLink frames, logged without decoding."""
        self.fh.write(_TLOG_TIME.pack(int(time.time() * 1e6)) + frames)

    def close(self) -> None:
        self.fh.flush()
        self.fh.close()


class LeaderProcess:
    """Sockets, Zenoh and the run loop around a :class:`LeaderCore`."""

    def __init__(self, scenario: Scenario, session, tlog_dir: Path | None, out=sys.stdout):
        self.sc = scenario
        self.session = session
        self.out = out
        self.m = scenario.swarm.followers
        ps = paper_setup(scenario, streams=())
        self.setup = ps
        self.core = LeaderCore(scenario, ps.model, policy_context(scenario, ps.model), ps.r0)
        self.board = fabric.SlotBoard()
        self.lock = threading.RLock()
        self._stop = threading.Event()
        self._sel = selectors.DefaultSelector()
        self._socks: list[socket.socket] = []
        self._peers: list[tuple[str, int] | None] = [None] * self.m
        self._tlogs = [Tlog(tlog_dir / f"follower-{k + 1}.tlog") for k in range(self.m)] if tlog_dir else None
        self._pubs = {}
        self._subs = []
        self.decisions: list[np.ndarray] = []

    # -- setup ------------------------------------------------------------------------------
    def open(self) -> None:
        sim, c = self.sc.sim, self.sc.leader.connection
        for k in range(self.m):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
            s.bind((c.bind, sim.api_remote_base + k))
            s.setblocking(False)
            self._socks.append(s)
            self._sel.register(s, selectors.EVENT_READ, k)
        p = self.sc.zenoh.prefix
        for key in ("clock/leader", "control", "timing"):
            self._pubs[key] = fabric.reliable_publisher(self.session, f"{p}/{key}")
        self._subs += [fabric.subscribe(self.session, f"{p}/csi", self._on_csi),
                       fabric.subscribe(self.session, f"{p}/clock/sim", self._on_sim_clock),
                       fabric.subscribe(self.session, f"{p}/control", self._on_control)]

    def close(self) -> None:
        self._stop.set()
        for sub in self._subs:
            sub.undeclare()
        for pub in self._pubs.values():
            pub.undeclare()
        for s in self._socks:
            self._sel.unregister(s)
            s.close()
        if self._tlogs:
            for t in self._tlogs:
                t.close()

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
            self.board.abort(msg)

    def pump(self, timeout: float) -> None:
        now = time.monotonic()
        for key, _ in self._sel.select(timeout):
            k = key.data
            while True:
                try:
                    data, addr = self._socks[k].recvfrom(65535)
                except (BlockingIOError, InterruptedError, OSError):
                    break
                with self.lock:
                    msgs = self.core.receive(k, data, now)
                if msgs:
                    self._peers[k] = self._peers[k] or addr
                    if self._tlogs:
                        self._tlogs[k].write(msgs)
        self.board.notify()

    def serve_udp(self) -> None:
        while not self._stop.is_set():
            self.pump(0.05)

    def send(self, k: int, data: bytes) -> None:
        peer = self._peers[k]
        if peer is None:
            return
        try:
            self._socks[k].sendto(data, peer)
        except OSError:
            return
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
            raise SetupError(f"no heartbeat from follower(s) {missing} within {c.discovery_timeout_s:g} s")
        print(f"leader: {self.m} followers discovered", file=self.out, flush=True)

    def _stream(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            with self.lock:
                frames = [self.core.keepalive(k) for k in range(self.m)]
            for k, f in enumerate(frames):
                self.send(k, f)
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
                        frame = build(k)
                    self.send(k, frame)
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
                frame = self.core.keepalive(k)
            self.send(k, frame)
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
        self._pubs["control"].put(fabric.encode_control("start", slots=slots))
        threshold = sc.run.divergence_factor * max(float(np.sum((self.setup.x0 - self.setup.r0) ** 2)), 1.0)
        every = max(1, slots // 20)
        for t in range(slots):
            stamps = self._wait_sim(t, timeout)
            self._wait_odometry(t, stamps, timeout)
            hhat = self.board.wait(["csi"], t, timeout, lambda k: "the emulator's CSI")["csi"]
            with self.lock:
                if t > 0:
                    x = self.core.observation(t, hhat).x
                    cost = float(np.sum((x - self.core.r) ** 2))
                    if not math.isfinite(cost) or cost > threshold:
                        return "diverged"
                decision, frames = self.core.decide(t, hhat)
            # the slot report first: it travels by Zenoh, the setpoints by UDP, and the emulator needs both
            self._pubs["clock/leader"].put(fabric.encode_flags(t, decision.delta))
            for k, f in frames.items():
                self.send(k, f)
            self.decisions.append(decision.delta.copy())
            self.board.prune(t - 2)
            if (t + 1) % every == 0 or t + 1 == slots:
                print(f"progress {t + 1}/{slots}", file=self.out, flush=True)
        self._wait_sim(slots, timeout)  # the state after the last slot is out
        return "completed"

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
        self._pubs["control"].put(fabric.encode_control("start", slots=slots, t0=t0))
        every = max(1, slots // 20)
        threshold = sc.run.divergence_factor * max(float(np.sum((self.setup.x0 - self.setup.r0) ** 2)), 1.0)
        self.stale = 0
        hhat = None
        for t in range(slots):
            start = t0 + t * slot_s
            wait = start - time.time()
            if wait > 0:
                time.sleep(wait)
            if self.board.aborted is not None:
                raise fabric.Aborted(self.board.aborted)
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

    def _wait_sim(self, t: int, timeout: float) -> dict:
        def covered():
            stamps = self.board.get("sim", t)
            return stamps is not None and len(stamps) == self.m

        try:
            self.board.wait_until(covered, timeout, "simulator", t)
        except fabric.Missing:
            stamps = self.board.get("sim", t) or {}
            missing = [k + 1 for k in range(self.m) if k not in stamps]
            raise fabric.Missing([f"simulator step of follower(s) {missing}"], t, timeout) from None
        return self.board.get("sim", t)

    def _wait_odometry(self, t: int, stamps: dict, timeout: float) -> None:
        views = self.core.views

        def ready():
            return all(views[k].odometry_usec == stamps[k] for k in range(self.m))

        try:
            self.board.wait_until(ready, timeout, "odometry", t)
        except fabric.Missing:
            missing = [k + 1 for k in range(self.m) if views[k].odometry_usec != stamps[k]]
            raise fabric.Missing([f"ODOMETRY of follower(s) {missing}"], t, timeout) from None

    def abort(self, reason: str) -> None:
        self._pubs["control"].put(fabric.encode_control("abort", who="leader", reason=reason))

    def done(self) -> None:
        self._pubs["control"].put(fabric.encode_control("done"))


def main(args, scenario: Scenario) -> int:
    """``swarm leader``: bring the followers up, run the slots, stop; results via ``--out``."""
    import signal

    from .collector import Collector
    from .results import write_results

    out_dir = Path(args.out) if args.out else None
    tlog_dir = Path(args.tlog_dir) if args.tlog_dir else (out_dir / "tlogs" if out_dir else None)
    if tlog_dir:
        tlog_dir.mkdir(parents=True, exist_ok=True)
    session = fabric.open_session(scenario.zenoh)
    leader = LeaderProcess(scenario, session, tlog_dir)
    collector = None
    if out_dir is not None:
        ps = leader.setup
        collector = Collector(scenario, session, ps.model, ps.x0, ps.r0, ps.trace_path)
    try:
        leader.open()
    except OSError as exc:
        leader.close()
        session.close()
        print(f"error: cannot bind the leader's UDP ports ({exc})", file=sys.stderr)
        return 2
    interrupted = threading.Event()

    def on_signal(*_):
        interrupted.set()
        leader.board.abort({"who": "leader", "reason": "interrupted by a signal"})

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    udp = threading.Thread(target=leader.serve_udp, daemon=True)
    udp.start()
    status, code = "completed", 0
    try:
        leader.discover()
        leader.bring_up()
        if scenario.run.clock == "lockstep":
            status = leader.run_lockstep(scenario.run.slots)
        else:
            status = leader.run_realtime(scenario.run.slots)
            print(f"leader: {leader.stale} slots decided on stale inputs", file=leader.out, flush=True)
        leader.done()
    except (SetupError, fabric.Missing) as exc:
        print(f"leader: {exc}", file=sys.stderr, flush=True)
        leader.abort(str(exc))
        status, code = "failed", 3
    except fabric.Aborted as exc:
        if interrupted.is_set():
            leader.abort("interrupted by a signal")
            status, code = "interrupted", 130
        else:
            print(f"leader: {exc}", file=sys.stderr, flush=True)
            status, code = "failed", 3
    finally:
        if collector is not None:
            collector.wait_for(len(leader.decisions), 2.0)
            result = collector.result(status)
            collector.close()
            write_results(out_dir, result, plots=not getattr(args, "no_plots", False))
            print(f"results: {out_dir}", flush=True)
        leader.close()
        session.close()
    return code
