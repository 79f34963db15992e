"""Run fuzz targets: seeded inputs, a per-input time limit, and a report per target.

A crash is any exception out of a target's handler; a violation is a failed invariant (an
``AssertionError`` from the target's checks, e.g. a datagram not counted as malformed); a hang is an
input that took longer than the limit (interrupted by ``SIGALRM``).  The first few failing inputs are kept
(hex) so that they can be replayed.
"""
from __future__ import annotations

import signal
import time
import traceback
import warnings
from dataclasses import dataclass, field

import numpy as np


class Hang(Exception):
    """An input ran past the time limit."""


@dataclass
class Report:
    name: str
    inputs: int = 0
    accepted: int = 0
    malformed: int = 0
    crashes: int = 0
    violations: int = 0
    hangs: int = 0
    max_s: float = 0.0
    seconds: float = 0.0
    examples: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.crashes == 0 and self.violations == 0 and self.hangs == 0

    def line(self) -> str:
        return (f"{self.name:22s} {self.inputs:9d} {self.accepted:9d} {self.malformed:9d} {self.crashes:7d} "
                f"{self.violations:10d} {self.hangs:5d} {self.max_s * 1e3:9.2f} {self.seconds:8.1f}")


HEADER = (f"{'target':22s} {'inputs':>9s} {'accepted':>9s} {'malformed':>9s} {'crashes':>7s} {'violations':>10s} "
          f"{'hangs':>5s} {'max ms':>9s} {'total s':>8s}")


def _alarm(signum, frame):
    raise Hang()


def run_target(target, inputs: int, seed: int, hang_s: float = 2.0, keep: int = 5) -> Report:
    """Feed ``inputs`` inputs to ``target`` from ``np.random.default_rng([seed, <target name>])``."""
    rng = np.random.default_rng([seed, sum(map(ord, target.name))])
    rep = Report(target.name)
    old = signal.signal(signal.SIGALRM, _alarm)
    start = time.perf_counter()
    try:
        with warnings.catch_warnings():  # a diverging linear model overflows: numpy's warnings are noise here
            warnings.simplefilter("ignore", RuntimeWarning)
            for i in range(inputs):
                _one(target, i, target.next_input(rng), rep, hang_s, keep)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
        rep.seconds = time.perf_counter() - start
    return rep


def _one(target, i: int, data: bytes, rep: Report, hang_s: float, keep: int) -> None:
    t0 = time.perf_counter()
    signal.setitimer(signal.ITIMER_REAL, hang_s)
    try:
        outcome = target.feed(data)
    except Hang:
        rep.hangs += 1
        return _keep(rep, keep, i, data, "hang")
    except AssertionError as exc:
        rep.violations += 1
        return _keep(rep, keep, i, data, f"violation: {exc}")
    except Exception:  # noqa: BLE001 - what the fuzzer is for
        rep.crashes += 1
        return _keep(rep, keep, i, data, traceback.format_exc(limit=4))
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        rep.max_s = max(rep.max_s, time.perf_counter() - t0)
        rep.inputs += 1
    if outcome == "accepted":
        rep.accepted += 1
    else:
        rep.malformed += 1


def _keep(rep: Report, keep: int, i: int, data: bytes, what: str) -> None:
    if len(rep.examples) < keep:
        rep.examples.append({"input": i, "hex": data.hex(), "what": what})
