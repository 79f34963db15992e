"""Where a lockstep process spends each slot: a cheap per-phase wall-clock accumulator (pure).

Each lockstep loop (simulator, emulator, leader) calls ``mark(phase)`` after each step of its slot; the
time since the previous mark goes to that phase.  ``report()`` gives the mean per slot in ms, printed
when the process ends, so a distributed run says which wait bounds its rate (docs/performance.md).
"""
from __future__ import annotations

import time


class Phases:
    def __init__(self):
        self.total: dict[str, float] = {}
        self.slots = 0
        self._last = time.perf_counter()

    def start(self) -> None:
        self._last = time.perf_counter()

    def mark(self, phase: str) -> None:
        now = time.perf_counter()
        self.total[phase] = self.total.get(phase, 0.0) + (now - self._last)
        self._last = now

    def slot_done(self) -> None:
        self.slots += 1

    def report(self, who: str) -> str:
        if not self.slots:
            return f"{who}: no lockstep slots"
        parts = ", ".join(f"{k} {1e3 * v / self.slots:.3f}" for k, v in self.total.items())
        return f"{who}: per-slot time [ms] over {self.slots} slots: {parts}"
