"""Real-time runs of the paper model: slots of wall clock, each decided on what has arrived by its deadline.
"""
from __future__ import annotations

import math
import time

import numpy as np

from link import fabric


class RealtimeRun:
    """The real-time run mode (a mixin of :class:`~.process.LeaderProcess`)."""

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
