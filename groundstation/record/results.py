"""The results folder of a run: per-slot CSVs, ``summary.json``, the resolved scenario, plots.

Layout::

    scenario.toml   the scenario as run (all defaults filled in), replayable with `swarm run`
    slots.csv       slot, error_cost, power_w, transmissions, lost, theorem3, lateness_ms,
                    deadline_missed (one row per slot; row 0 is the initial state, before any
                    slot; the last two only in distributed real-time runs)
    delta.csv       slot, then delta of each follower (0/1), one row per slot
    power.csv       slot, then each follower's radiated power ||u_m||^2 in W
    positions.csv   slot, then each follower's north and east (n1, e1, n2, e2, ...) after the slot, row 0 the
                    start (as slots.csv); written by runs that know their followers' states (swarm run, both
                    engines; what `swarm view FOLDER` draws the formation from)
    status.json     only while the run is going: {"status": "running", "slots_completed": N (rows on
                    disk when it was written), pid, host, ...}, or "failed" with an error if the
                    process gave up
    summary.json    the run summary (written last; its ``status`` says completed, diverged,
                    interrupted or failed)
    *.png           error cost vs slot, delta raster, transmit power

Durable results (:class:`ResultsStream`, docs/reliability.md): a run writes ``scenario.toml`` and the
CSV headers when it starts, appends the rows of its slots a block at a time as they complete (every
``run.flush_slots`` slots or ``run.flush_s`` seconds, whichever comes first; one ``write`` per file
per block, so the rows on disk end at a block boundary) and rewrites ``status.json`` (atomically)
after a block, at most every ``run.flush_s`` seconds (its ``slots_completed`` may lag the rows by that).  At the end it writes the last rows, the plots and ``summary.json``, then removes
``status.json``: the final tables are byte for byte what :func:`write_results` writes at the end of
the same run.  A process killed outright (SIGKILL, a crash) leaves the rows up to its last block and a
``status.json`` that still says running; ``swarm report FOLDER`` tells that apart from a run still
going and rebuilds the summary from the rows (:mod:`groundstation.record.report`).

``scenario.toml``, ``summary.json`` and ``status.json`` are written atomically (a temporary file in
the folder, then ``os.replace``); so are the CSVs by :func:`write_results`.
"""
from __future__ import annotations

import contextlib
import json
import os
import socket
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from swarm_scenario.files import atomic_write
from swarm_scenario.load import dump_toml, to_table

from .metrics import SlotLog


def finite(value):
    """``value`` with every non-finite float (a diverged run's power, say) replaced by None: JSON has no NaN."""
    if isinstance(value, float):
        return value if value == value and value not in (float("inf"), float("-inf")) else None
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite(v) for v in value]
    return value


def summary_json(summary: dict) -> str:
    """summary.json's text: strict JSON (a non-finite number is null)."""
    return json.dumps(finite(summary), indent=2, sort_keys=True, allow_nan=False) + "\n"


def default_folder(root: str | os.PathLike, name: str) -> Path:
    """``root/<name>-<UTC timestamp>``, made unique if it exists."""
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    base = Path(root) / f"{name}-{stamp}"
    out, k = base, 1
    while out.exists():
        k += 1
        out = Path(f"{base}-{k}")
    return out


SLOTS_HEADER = ["slot", "error_cost", "power_w", "transmissions", "lost", "theorem3", "lateness_ms",
                "deadline_missed"]
SLOTS_FORMATS = ["%d", "%.17g", "%.17g", "%d", "%d", "%.6g", "%.4f", "%d"]
TABLES = ("slots.csv", "delta.csv", "power.csv")
POSITIONS = "positions.csv"


def tables(log: SlotLog) -> tuple[str, ...]:
    """The per-slot CSV files of a log: :data:`TABLES`, and positions.csv where the log keeps positions."""
    return TABLES + ((POSITIONS,) if log.position is not None else ())


def _rows(columns: list[np.ndarray], formats: list[str], chunk: int = 4096) -> str:
    """Rows of a table, each ``format % row`` exactly as ``np.savetxt`` writes it (a row's text depends on
    that row only), formatted ``chunk`` rows per ``%`` operation (about 4 times faster than np.savetxt)."""
    table = np.column_stack(columns) if columns else np.empty((0, 0))
    if table.size == 0:
        return ""
    line = ",".join(formats) + "\n"
    return "".join((line * len(block)) % tuple(block.ravel().tolist())
                   for block in (table[i: i + chunk] for i in range(0, len(table), chunk)))


def table_headers(log: SlotLog) -> dict[str, str]:
    """The header line of each per-slot CSV file."""
    followers = ",".join(f"f{i + 1}" for i in range(log.followers))
    heads = {"slots.csv": ",".join(SLOTS_HEADER) + "\n", "delta.csv": f"slot,{followers}\n",
             "power.csv": f"slot,{followers}\n"}
    if log.position is not None:
        heads[POSITIONS] = "slot," + ",".join(f"n{i + 1},e{i + 1}" for i in range(log.followers)) + "\n"
    return heads


def table_rows(log: SlotLog, a: int, b: int, *, initial: bool = False) -> dict[str, str]:
    """The rows of slots ``a .. b-1`` in each CSV file (with ``initial``, slots.csv's row 0 first).

    Row k >= 1 of slots.csv is the state after slot k - 1; delta.csv and power.csv have one row per slot.
    """
    m = log.followers
    delta, power = log.delta[a:b], log.power[a:b]
    tx = delta.sum(axis=1)
    lost = (log.lost[a:b] & delta).sum(axis=1)
    total = power.sum(axis=1)
    cols = [np.arange(a + 1, b + 1), log.cost[a + 1: b + 1], total, tx, lost, log.theorem3[a:b],
            log.lateness[a:b] * 1e3, log.missed[a:b]]
    if initial:
        first = [0, log.cost[0], 0.0, 0, 0, np.nan, np.nan, 0]
        cols = [np.concatenate([[v], c]) for v, c in zip(first, cols)]
    slot = np.arange(a, b)
    out = {"slots.csv": _rows(cols, SLOTS_FORMATS),
           "delta.csv": _rows([slot, *delta.T], ["%d"] * (m + 1)),
           "power.csv": _rows([slot, *power.T], ["%d"] + ["%.9g"] * m)}
    if log.position is not None:
        first = 0 if initial else a + 1
        ne = log.position[first: b + 1].reshape(-1, 2 * m)
        out[POSITIONS] = _rows([np.arange(first, b + 1), *ne.T], ["%d"] + ["%.9g"] * (2 * m))
    return out


def slot_tables(log: SlotLog) -> dict[str, str]:
    """The three per-slot CSV files as text."""
    heads, rows = table_headers(log), table_rows(log, 0, log.completed, initial=True)
    return {name: heads[name] + rows[name] for name in tables(log)}


def write_results(folder: str | os.PathLike, result, *, plots: bool = True) -> Path:
    """Write a run's results folder (see module docstring); returns its path."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    atomic_write(folder / "scenario.toml", dump_toml(to_table(result.setup.scenario)))
    for name, text in slot_tables(result.log).items():
        atomic_write(folder / name, text)
    if plots:
        from .plots import plot_run

        plot_run(result.log, result.summary, folder)
    atomic_write(folder / "summary.json", summary_json(result.summary))
    return folder


def _process_start(pid: int) -> int | None:
    """The start time of a process (clock ticks since boot, Linux), to tell it from a later one with its PID."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return int(fh.read().rsplit(")", 1)[1].split()[19])
    except (OSError, ValueError, IndexError):
        return None


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


class ResultsStream:
    """The per-slot tables of a run written to its results folder as the run goes (module docstring).

    The run calls :meth:`begin` with its :class:`SlotLog`, :meth:`advance` after every slot it records
    (cheap: it writes only when a block is due), and :meth:`finish` with its result at the end.  Whoever
    owns the log calls it, from one thread at a time.  ``advance(upto)`` writes only the first ``upto``
    slots (rows not final yet are held back); a row changed after it was written is reported with
    :meth:`amend` and the tables are then rewritten whole at the end.
    """

    def __init__(self, folder: str | os.PathLike, scenario, *, engine: str):
        self.folder = Path(folder)
        self.scenario = scenario
        self.engine = engine
        run = scenario.run
        self.flush_slots, self.flush_s, self.fsync = run.flush_slots, run.flush_s, run.flush_fsync
        self.log: SlotLog | None = None
        self.written = 0  # slots whose rows are on disk
        self.blocks = 0
        self.amended = False
        self._fds: dict[str, int] = {}
        self._size: dict[str, int] = {}
        self._due = 0.0
        self._status_due = 0.0
        self._started = datetime.now(timezone.utc)

    # -- the run ------------------------------------------------------------------------------
    def begin(self, log: SlotLog) -> None:
        """Start the folder: scenario.toml, the CSV headers (and row 0), status.json "running"."""
        if self.log is not None:
            raise RuntimeError("this results stream has begun already")
        self.folder.mkdir(parents=True, exist_ok=True)
        for stale in ("summary.json", "status.json"):  # a previous run's, in a reused --out folder
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.folder / stale)
        atomic_write(self.folder / "scenario.toml", dump_toml(to_table(self.scenario)))
        heads, row0 = table_headers(log), table_rows(log, 0, 0, initial=True)
        for name in tables(log):
            text = (heads[name] + row0[name]).encode()
            atomic_write(self.folder / name, text)  # the header is whole or absent
            self._fds[name] = os.open(self.folder / name, os.O_WRONLY | os.O_APPEND)
            self._size[name] = len(text)
        self.log = log
        self._due = time.monotonic() + self.flush_s
        self._write_status("running")

    def advance(self, upto: int | None = None) -> None:
        """After a slot is recorded: write a block if ``flush_slots`` slots or ``flush_s`` seconds are due."""
        n = self.log.completed if upto is None else upto
        pending = n - self.written
        if pending >= self.flush_slots or (pending > 0 and time.monotonic() >= self._due):
            self.flush(n)

    def flush(self, upto: int | None = None) -> None:
        """Append the rows of slots ``written .. upto-1`` (default: every recorded slot), one write per file."""
        log = self.log
        n = log.completed if upto is None else min(upto, log.completed)
        self._due = time.monotonic() + self.flush_s
        if n <= self.written or not self._fds:
            return
        data = {name: text.encode() for name, text in table_rows(log, self.written, n).items()}
        size, written = dict(self._size), self.written
        try:
            for name in self._fds:
                _write_all(self._fds[name], data[name])
            if self.fsync:
                for fd in self._fds.values():
                    os.fsync(fd)
            self._size = {name: size[name] + len(data[name]) for name in self._fds}
            self.written = n
        except BaseException:  # (Ctrl-C in the middle of a block): back to the last block boundary
            for name, fd in self._fds.items():
                os.ftruncate(fd, size[name])
            self._size, self.written = size, written
            raise
        self.blocks += 1
        if time.monotonic() >= self._status_due:  # (a rename costs about a block's formatting: not every block)
            self._write_status("running")

    def amend(self, slot: int) -> None:
        """Slot ``slot``'s row changed after it was recorded (e.g. its timing came late)."""
        if slot < self.written:
            self.amended = True

    def fail(self, reason: str) -> None:
        """The run gave up with an error: write what is recorded and say so in status.json."""
        if self.log is None:
            return
        with contextlib.suppress(Exception):
            self.flush()
        self._close()
        self._write_status("failed", error=reason)

    # -- the end ------------------------------------------------------------------------------
    def finish(self, result, *, plots: bool = True) -> Path:
        """The last rows, the plots, summary.json; returns the folder.  Same files as :func:`write_results`."""
        if self.log is None or result.log is not self.log:  # never begun (the run did not start)
            self._close()
            write_results(self.folder, result, plots=plots)
        else:
            self.flush()
            if self._fds:
                for fd in self._fds.values():
                    os.fsync(fd)
            self._close()
            if self.amended:
                for name, text in slot_tables(self.log).items():
                    atomic_write(self.folder / name, text)
            atomic_write(self.folder / "scenario.toml", dump_toml(to_table(result.setup.scenario)))
            if plots:
                from .plots import plot_run

                plot_run(result.log, result.summary, self.folder)
            atomic_write(self.folder / "summary.json", summary_json(result.summary))
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.folder / "status.json")
        return self.folder

    def _close(self) -> None:
        for fd in self._fds.values():
            with contextlib.suppress(OSError):
                os.close(fd)
        self._fds.clear()

    def _write_status(self, status: str, **extra) -> None:
        self._status_due = time.monotonic() + self.flush_s
        pid = os.getpid()
        body = {
            "status": status,
            "slots_completed": self.written,
            "slots_requested": self.log.slots,
            "followers": self.log.followers,
            "engine": self.engine,
            "pid": pid,
            "pid_start": _process_start(pid),
            "host": socket.gethostname(),
            "started_at": self._started.isoformat(timespec="milliseconds"),
            "updated_at": datetime.now(timezone.utc).isoformat(timespec="milliseconds"),
            "flush_slots": self.flush_slots,
            "flush_s": self.flush_s,
            **extra,
        }
        atomic_write(self.folder / "status.json", json.dumps(body, indent=2) + "\n", fsync=self.fsync)
