"""Metrics of a distributed run, gathered from Zenoh into the results format of the in-process engine.

Per slot t it needs: the leader's delta (``P/clock/leader``), the radio's report (``P/radio``:
radiated power, losses) and the true state of every follower after the slot (``P/states``,
float64, published by the simulators).  It records slots in order as they complete, so what it holds
at any moment is a valid prefix of the run; :meth:`Collector.result` turns it into the same
``RunResult`` (per-slot log and summary) that :func:`groundstation.lab.engine.run` returns.

With a :class:`~groundstation.record.results.ResultsStream` it also writes the slots to the results folder as
they complete (whoever owns the collector finishes the stream).  In real time a slot's row waits for
the leader's timing report of that slot (``P/timing``), at most :data:`TIMING_HOLD` slots; a report that
comes later still lands in the log, and the tables are then rewritten whole at the end.

A follower the leader declares lost (lockstep, ``lost`` on ``P/control``) is recorded from its lost slot
on with its state frozen at the last one recorded (it is not where the leader wants it, and the error
cost says so); ``summary.json`` names it under ``lost_followers`` ({follower: slot}).  A restarted one the
leader takes back (``rejoin``) has its own states again from that slot (``taken_back``: {follower: slot}).
Once the owner stops the run (:meth:`Collector.stopping`) neither is recorded any more: a follower lost then
left because it was told to.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np

from link import fabric
from swarm_scenario.schema import Scenario
from swarm_sim.paper_model import PaperModel

from .record.metrics import SlotLog
from .record.stability import generic_ranks, theorem3_value

#: Real time: how many recorded slots may wait for their timing report before their rows are written anyway.
TIMING_HOLD = 50


@dataclass
class DistributedSetup:
    """Stands in for the engine's Setup where the results writer needs it."""

    scenario: Scenario
    model: PaperModel
    trace_path: str | None


@dataclass
class DistributedResult:
    setup: DistributedSetup
    log: SlotLog
    summary: dict
    wall_time_s: float


class Collector:
    """Assembles the per-slot metrics of a distributed run (see module docstring)."""

    def __init__(self, scenario: Scenario, session, model: PaperModel, x0: np.ndarray, r0: np.ndarray,
                 trace_path: str | None = None, stream=None):
        self.sc = scenario
        self.model = model
        self.m = scenario.swarm.followers
        self.trace_path = trace_path
        self.log = SlotLog(scenario.run.slots, self.m, float(np.sum((x0 - r0) ** 2)), scenario.run.divergence_factor,
                           positions=True)
        self.log.place(0, np.asarray(x0, dtype=float))
        self.ranks = generic_ranks(model.b, scenario.channel.n_t)
        self._r = np.array(r0, dtype=float)
        self._lock = threading.Lock()
        self._delta: dict[int, np.ndarray] = {}
        self._radio: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._states: dict[int, dict[int, np.ndarray]] = {}
        self._last = np.array(x0, dtype=float)  # each follower's last recorded state
        self.lost: dict[int, int] = {}  # follower (0-based) -> the slot the leader (first) lost it at
        self.taken_back: dict[int, int] = {}  # follower (0-based) -> the slot the leader (first) took it back at
        self._out: dict[int, list[list]] = {}  # follower -> [[lost at, back at or None], ...]
        self.stopped = False  # diverged: nothing more is recorded
        self._stopping = False  # the owner is stopping the run: losses and takebacks are not recorded (stopping())
        self.malformed = 0
        self.started_at = time.perf_counter()
        self.stream = stream
        self._realtime = scenario.run.clock == "realtime"
        if stream is not None:
            stream.begin(self.log)
        self.record_times: list[float] = []
        self._timing: dict[int, tuple[float, bool]] = {}
        p = scenario.zenoh.prefix
        self._subs = [
            fabric.subscribe(session, f"{p}/clock/leader", self._on_delta),
            fabric.subscribe(session, f"{p}/radio", self._on_radio),
            fabric.subscribe(session, f"{p}/states", self._on_state),
            fabric.subscribe(session, f"{p}/timing", self._on_timing),
            fabric.subscribe(session, f"{p}/timing/sim", self._on_step_timing),
            fabric.subscribe(session, f"{p}/control", self._on_control),
        ]

    def close(self) -> None:
        fabric.undeclare(self._subs)

    def stopping(self) -> None:
        """The owner stops the run (an interrupt, or a failure): call it before telling the processes to abort.

        From then on a ``lost`` (or ``rejoin``) is not recorded: a follower the leader declares lost now is one
        whose simulator obeyed the abort before the leader heard it (under load: the leader saw the process's
        tokens go, with part of a slot's ODOMETRY in), not a loss of the run; ``summary.json`` named such
        followers ``lost_followers`` at a slot the run never recorded.  Slots still coming in are recorded."""
        with self._lock:
            self._stopping = True

    def finish(self, result: "DistributedResult", plots: bool = True):
        """Complete the results folder of the stream (after :meth:`close`); returns its path."""
        with self._lock:
            return self.stream.finish(result, plots=plots)

    @property
    def completed(self) -> int:
        return self.log.completed

    def _on_delta(self, sample) -> None:
        try:
            slot, delta = fabric.decode_flags(sample.payload.to_bytes(), self.m)
            self._check_slot(slot, self.log.slots - 1)
        except ValueError:
            self.malformed += 1
            return
        with self._lock:
            if slot < self.log.completed:  # a report sent again (link.fabric.Board.RESEND_S): recorded already
                return
            self._delta[slot] = delta.astype(bool)
            self._advance()

    def _on_radio(self, sample) -> None:
        try:
            slot, power, lost = fabric.decode_radio(sample.payload.to_bytes(), self.m)
            self._check_slot(slot, self.log.slots - 1)
        except ValueError:
            self.malformed += 1
            return
        with self._lock:
            if slot < self.log.completed:  # sent again: recorded already
                return
            self._radio[slot] = (power, lost)
            self._advance()

    def _on_timing(self, sample) -> None:
        try:
            slot, late, missed = fabric.decode_timing(sample.payload.to_bytes())
            self._check_slot(slot, self.log.slots - 1)
        except ValueError:
            self.malformed += 1
            return
        with self._lock:
            if slot < self.log.completed:  # already recorded: fill in
                self.log.lateness[slot], self.log.missed[slot] = late, missed
                if self.stream is not None:
                    self.stream.amend(slot)
            else:
                self._timing[slot] = (late, missed)

    def _on_step_timing(self, sample) -> None:
        try:
            slot, late, _ = fabric.decode_timing(sample.payload.to_bytes())
            self._check_slot(slot, self.log.slots - 1)
        except ValueError:
            self.malformed += 1
            return
        self.log.step_lateness[slot] = late

    def _on_state(self, sample) -> None:
        try:
            slot, followers, x = fabric.decode_states(sample.payload.to_bytes())
            if any(not 1 <= m <= self.m for m in followers):
                raise ValueError("follower out of range")
            self._check_slot(slot, self.log.slots)
        except ValueError:
            self.malformed += 1
            return
        with self._lock:
            if slot <= self.log.completed and slot > 0:  # sent again: recorded already (state of slot t is t + 1)
                return
            got = self._states.setdefault(slot, {})
            for m, xm in zip(followers, x):
                got[m - 1] = xm
            self._advance()

    def _on_control(self, sample) -> None:
        try:
            msg = fabric.decode_control(sample.payload.to_bytes())
            if msg["kind"] not in ("lost", "rejoin"):
                return
            if not 1 <= msg["follower"] <= self.m:
                raise ValueError("follower out of range")
            self._check_slot(msg["slot"], self.log.slots)
        except ValueError:
            self.malformed += 1
            return
        with self._lock:
            if self._stopping:
                return
            k, slot = msg["follower"] - 1, msg["slot"]
            spans = self._out.setdefault(k, [])
            if msg["kind"] == "lost":
                self.lost.setdefault(k, slot)
                if not spans or spans[-1][1] is not None and slot >= spans[-1][1]:
                    spans.append([slot, None])
            elif spans and spans[-1][1] is None and slot > spans[-1][0]:  # taken back from ``slot`` on
                spans[-1][1] = slot
                self.taken_back.setdefault(k, slot)
            self._advance()

    def _frozen(self, m: int, slot: int) -> bool:
        """Follower m has no state of its own at ``slot``: lost, and not taken back yet."""
        return any(a <= slot and (b is None or slot < b) for a, b in self._out.get(m, ()))

    @staticmethod
    def _check_slot(slot: int, last: int) -> None:
        """A slot outside the run is malformed (and would otherwise be kept forever)."""
        if not 0 <= slot <= last:
            raise ValueError(f"slot {slot} outside the run (0..{last})")

    def _advance(self) -> None:
        """Record every slot whose three parts are all here, in order (caller holds the lock)."""
        while not self.stopped and self.log.completed < self.log.slots:
            t = self.log.completed
            states = self._states.get(t + 1, {})
            frozen = [m for m in self._out if self._frozen(m, t + 1)]  # lost: no state of its own then
            if t not in self._delta or t not in self._radio or any(
                    m not in states for m in range(self.m) if m not in frozen):
                break  # (not return: the stream below writes what is due; a standalone leader has no tick())
            x = np.array([self._last[m] if m in frozen else states[m] for m in range(self.m)])
            self._last = x
            self._r = self.model.target_step(self._r)
            err = x - self._r
            power, lost = self._radio.pop(t)
            delta = self._delta.pop(t)
            self._states.pop(t, None)
            timing = self._timing.pop(t, None)
            if timing is not None:
                self.log.lateness[t], self.log.missed[t] = timing
            self.log.place(t + 1, x)
            if not self.log.record(t, float(np.sum(err * err)), delta, lost, power, theorem3_value(delta, self.ranks)):
                self.stopped = True
            self.record_times.append(time.perf_counter())
        if self.stream is not None:
            self.stream.advance(self._final())

    def _final(self) -> int:
        """How many recorded slots have their rows final (caller holds the lock)."""
        n = self.log.completed
        if not self._realtime:
            return n
        a = self.stream.written
        waiting = np.flatnonzero(np.isnan(self.log.lateness[a:n]))
        return max(a + int(waiting[0]) if waiting.size else n, n - TIMING_HOLD)

    def tick(self) -> None:
        """Write what is due even when no slot completes (the owner calls this now and then)."""
        if self.stream is not None:
            with self._lock:
                self.stream.advance(self._final())

    def wait_for(self, slots: int, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.log.completed >= slots or self.stopped:
                return True
            time.sleep(0.01)
        return False

    def result(self, status: str, engine: str = "distributed") -> DistributedResult:
        from .record.summary import make_summary

        with self._lock:
            wall = time.perf_counter() - self.started_at
            summary = make_summary(self.sc, self.model, self.log, status, wall, 0.0, None, self.trace_path, engine)
            if self.lost:
                summary["lost_followers"] = {str(k + 1): s for k, s in sorted(self.lost.items())}
            if self.taken_back:
                summary["taken_back"] = {str(k + 1): s for k, s in sorted(self.taken_back.items())}
            rt = self.record_times
            if len(rt) > 20:  # the run's own pace, without start-up: slots 10 .. last
                summary["slots_per_second"] = (len(rt) - 11) / (rt[-1] - rt[10])
        return DistributedResult(DistributedSetup(self.sc, self.model, self.trace_path), self.log, summary, wall)
