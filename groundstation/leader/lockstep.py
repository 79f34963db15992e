"""Lockstep runs: the leader waits, slot after slot, for every simulator's step, ODOMETRY and the emulator's CSI,
decides, publishes its slot report and sends; followers that stop reporting are lost (and taken back when their
simulator returns).
"""
from __future__ import annotations

import math
import time

import numpy as np

from link import fabric

from . import flight as leader_flight
from .flight import SetupError


class LockstepRun:
    """The lockstep run mode (a mixin of :class:`~.process.LeaderProcess`)."""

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
