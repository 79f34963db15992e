"""``swarm report FOLDER``: what a run's results folder holds, and a summary rebuilt from its rows if it has none.

A folder is in one of these states (:func:`inspect`):

- ``finished``: ``summary.json`` is there; its ``status`` says completed, diverged, interrupted or failed;
- ``running``: no summary, and ``status.json`` names a process that is still alive on this host;
- ``died``: no summary, and the process ``status.json`` names is gone (SIGKILL, a crash, a power cut):
  the CSVs hold the slots up to its last block (:class:`groundstation.record.results.ResultsStream`);
- ``failed``: no summary, ``status.json`` says the run gave up with an error;
- ``unknown``: no summary, and ``status.json`` names a process on another host (cannot be checked here).

Without a summary the rows are read back (a last line cut short is dropped; the three tables are cut to
the slots they all hold) into a :class:`SlotLog` and summarised as the run would have been: error costs and
deltas exactly (slots.csv keeps 17 significant digits), radiated power to the 9 significant digits of
power.csv, theorem-3 values to the 6 of slots.csv, the leader's decision lateness to the 0.1 us of
``lateness_ms``, and losses as counted per slot (power.csv and delta.csv do not say which follower lost a
frame).  Not in the tables, so not in a rebuilt summary: the followers' step lateness of a real-time run,
the policy's virtual queue, the policy design time; its wall time is ``status.json``'s last update minus
the start (late by up to ``run.flush_s``).
"""
from __future__ import annotations

import json
import os
import socket
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from swarm_scenario.validate import ScenarioError

from .metrics import SlotLog
from .results import SLOTS_HEADER, TABLES, _process_start, summary_json

#: ``swarm run``'s exit status for a diverged run (:func:`warn` names it; ``groundstation.cli`` returns it).
EXIT_DIVERGED = 4


@dataclass
class FolderState:
    folder: Path
    state: str  # finished, running, died, failed, unknown
    summary: dict | None  # summary.json, or rebuilt from the rows (None if it could not be)
    slots: int  # complete slots in the CSVs
    status: dict | None = None  # status.json, if any
    rebuilt: bool = False
    notes: list[str] = field(default_factory=list)


def _alive(status: dict) -> bool | None:
    """Is the process status.json names still running?  None: it ran on another host."""
    if status.get("host") != socket.gethostname():
        return None
    pid = status.get("pid")
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    start = _process_start(pid)
    if start is None:  # gone between the two checks, or no /proc
        return os.path.exists(f"/proc/{pid}") or not os.path.isdir("/proc")
    if status.get("pid_start") is not None and start != status["pid_start"]:
        return False  # another process got the PID since
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def read_json(path: Path) -> dict | None:
    """A JSON object file of a results folder, or None if it is not one; a file that is not a regular one (a named
    pipe would block) or too large is a ScenarioError."""
    from swarm_scenario.files import LIMITS, NotReadable, read_limited

    try:
        data = read_limited(path, LIMITS["json"], "a JSON file")
    except NotReadable as exc:
        raise ScenarioError([(str(path), "", str(exc))]) from None
    try:
        out = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        return None
    return out if isinstance(out, dict) else None


def _read_table(path: Path, header: list[str] | None) -> tuple[list[str], np.ndarray]:
    """The complete rows of a CSV file (a last line without its newline is dropped) as floats."""
    from swarm_scenario.files import NotReadable, check_regular

    if not os.path.lexists(path):
        raise ScenarioError([(str(path), "", "missing: not a results folder?")])
    try:
        check_regular(path, "a CSV table")
    except NotReadable as exc:
        raise ScenarioError([(str(path), "", str(exc))]) from None
    text = path.read_bytes().decode("utf-8", errors="replace")
    lines = text.split("\n")
    lines = lines[:-1]  # after the last newline: empty, or a row cut short
    if not lines:
        raise ScenarioError([(str(path), "", "no header line")])
    head = lines[0].split(",")
    if header is not None and head != header:
        raise ScenarioError([(str(path), "", f"header {lines[0]!r} is not {','.join(header)!r}")])
    rows = np.full((len(lines) - 1, len(head)), np.nan)
    for i, line in enumerate(lines[1:]):
        cells = line.split(",")
        try:
            if len(cells) != len(head):
                raise ValueError(f"{len(cells)} fields, {len(head)} expected")
            rows[i] = [float(c) for c in cells]
        except ValueError as exc:
            raise ScenarioError([(str(path), f"line {i + 2}", f"malformed row ({exc})")]) from None
    return head, rows


def read_log(folder: Path, slots_requested: int | None, divergence_factor: float,
             positions: bool = False) -> SlotLog:
    """The slots the three CSVs all hold, as a SlotLog (see the module docstring for what is exact); without
    ``slots_requested`` (no scenario.toml, no status.json to say it) the log is as long as the rows.  With
    ``positions``, also the followers' positions of positions.csv where the folder has it (rows it lacks stay
    NaN; a folder of an older version has none: ``log.position`` is then None)."""
    _, slots = _read_table(folder / "slots.csv", SLOTS_HEADER)
    dhead, delta = _read_table(folder / "delta.csv", None)
    phead, power = _read_table(folder / "power.csv", None)
    m = len(dhead) - 1
    if m < 1 or dhead[0] != "slot" or phead != dhead:
        raise ScenarioError([(str(folder / "delta.csv"), "", "headers of delta.csv and power.csv do not match")])
    if len(slots) == 0:
        raise ScenarioError([(str(folder / "slots.csv"), "", "no row 0 (the initial state)")])
    if slots_requested is None:  # (not 10^8: a SlotLog that long takes gigabytes)
        slots_requested = max(1, min(len(slots) - 1, len(delta), len(power)))
    n = min(len(slots) - 1, len(delta), len(power), slots_requested)
    for name, table, first in (("slots.csv", slots[: n + 1], 0), ("delta.csv", delta[:n], 0),
                               ("power.csv", power[:n], 0)):
        if not np.array_equal(table[:, 0], np.arange(first, first + len(table))):
            bad = int(np.flatnonzero(table[:, 0] != np.arange(first, first + len(table)))[0])
            raise ScenarioError([(str(folder / name), f"line {bad + 2}", "slot numbers are not consecutive")])
    log = SlotLog(slots_requested, m, float(slots[0, 1]), divergence_factor)
    after = slots[1: n + 1]
    log.cost[1: n + 1] = after[:, 1]
    log.delta[:n] = delta[:n, 1:]
    log.power[:n] = power[:n, 1:]
    log.theorem3[:n] = after[:, 5]
    log.lateness[:n] = after[:, 6] / 1e3
    log.missed[:n] = after[:, 7]
    lost = after[:, 4].astype(int)  # per slot only: mark that many of the slot's transmissions lost
    sent = log.delta[:n].astype(bool)
    log.lost[:n] = sent & (np.cumsum(sent, axis=1) <= lost[:, None])
    log.completed = n
    if n and (not np.isfinite(log.cost[n]) or log.cost[n] > log.threshold):
        log.diverged_at = n
    if positions and (folder / "positions.csv").exists():
        head, table = _read_table(folder / "positions.csv", None)
        if head != ["slot"] + [f"{c}{i + 1}" for i in range(m) for c in "ne"]:
            raise ScenarioError([(str(folder / "positions.csv"), "", f"header is not slot,n1,e1,...,n{m},e{m}")])
        k = min(len(table), n + 1)
        if not np.array_equal(table[:k, 0], np.arange(k)):
            raise ScenarioError([(str(folder / "positions.csv"), "", "slot numbers are not 0, 1, 2, ...")])
        log.position = np.full((slots_requested + 1, m, 2), np.nan)
        log.position[:k] = table[:k, 1:].reshape(k, m, 2)
    return log


def rebuild_summary(folder: Path, log: SlotLog, status: str, info: dict) -> dict:
    """A run summary from the rows (``make_summary``) with the folder's scenario.toml."""
    from datetime import datetime

    from swarm_scenario.load import load_scenario
    from swarm_sim.paper_model import paper_setup

    from .summary import make_summary

    sc = load_scenario(str(folder / "scenario.toml"))
    ps = paper_setup(sc, str(folder / "scenario.toml"), streams=())
    wall = 0.0
    try:
        wall = (datetime.fromisoformat(info["updated_at"]) - datetime.fromisoformat(info["started_at"])).total_seconds()
    except (KeyError, TypeError, ValueError):
        pass
    summary = make_summary(sc, ps.model, log, status, wall, 0.0, None, ps.trace_path,
                           engine=info.get("engine", "unknown"))
    summary["rebuilt_from_csv"] = True
    return summary


def inspect(folder: str | os.PathLike) -> FolderState:
    """The state of a run's results folder (module docstring), with its summary or one rebuilt from the rows."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ScenarioError([(str(folder), "", "not a folder")])
    summary_path, status_path = folder / "summary.json", folder / "status.json"
    if os.path.lexists(summary_path):
        summary = read_json(summary_path)
        if summary is None:
            raise ScenarioError([(str(summary_path), "", "not a JSON object: a summary.json cut short or not a run's")])
        try:
            slots = int(summary.get("slots_completed", 0))
        except (TypeError, ValueError):
            slots = 0
        return FolderState(folder, "finished", summary, slots)
    if not (folder / "slots.csv").exists():
        raise ScenarioError([(str(folder), "", "no summary.json, status.json or slots.csv: not a run's results "
                                               "folder (a sweep's folder needs its sweep file: swarm report SWEEP "
                                               "FOLDER)")])
    info: dict = {}
    if os.path.lexists(status_path):
        info = read_json(status_path) or {}
    if info.get("status") == "failed":
        state = "failed"
    elif info.get("status") == "running":
        alive = _alive(info)
        state = "unknown" if alive is None else "running" if alive else "died"
    else:
        state = "died"  # rows and no marker at all
    slots_requested = int(info.get("slots_requested", 0)) or None
    divergence = 1e60
    notes = []
    try:
        from swarm_scenario.load import load_scenario

        sc = load_scenario(str(folder / "scenario.toml"))
        slots_requested, divergence = sc.run.slots, sc.run.divergence_factor
    except (ScenarioError, OSError) as exc:
        notes.append(f"scenario.toml unreadable ({exc}); no summary rebuilt")
    log = read_log(folder, slots_requested, divergence)
    out = FolderState(folder, state, None, log.completed, info or None, notes=notes)
    if not notes:
        try:
            out.summary = rebuild_summary(folder, log, {"died": "died", "failed": "failed"}.get(state, "running"),
                                          info)
            out.rebuilt = True
        except (ScenarioError, OSError, ValueError) as exc:
            out.notes.append(f"no summary rebuilt: {exc}")
    if not notes and log.completed < (info.get("slots_completed") or 0):
        out.notes.append(f"status.json says {info['slots_completed']} slots were written, the tables hold "
                         f"{log.completed}")
    return out


def headline(st: FolderState) -> str:
    """One line: what the folder holds."""
    info = st.status or {}
    who = f"pid {info['pid']}" if "pid" in info else "the process"
    if st.state == "finished":
        status = st.summary.get("status", "?")
        if status == "completed":
            return f"completed: {st.slots} slots"
        why = st.summary.get("stopped_because")
        return f"partial ({status}): {st.slots} of {st.summary.get('slots_requested', '?')} slots" + (
            f" - {why}" if why else "")
    if st.state == "running":
        return f"running: {st.slots} slots on disk so far ({who}, last written {info.get('updated_at', '?')})"
    if st.state == "failed":
        return f"incomplete: the run failed after {st.slots} slots ({info.get('error', 'no reason given')})"
    if st.state == "unknown":
        return (f"incomplete: {st.slots} slots on disk; the run was going on host {info.get('host')} "
                f"({who}), which cannot be checked from here")
    if not info:
        return f"incomplete: no summary.json and no status.json; {st.slots} slots in the tables"
    return f"incomplete: process died after {st.slots} slots ({who}, {info.get('engine', '?')} run, last block " \
           f"written {info.get('updated_at', '?')})"


def write_rebuilt(st: FolderState) -> Path:
    """Save a rebuilt summary as the folder's summary.json (a died or failed run) and drop status.json."""
    from swarm_scenario.files import atomic_write

    if st.state in ("finished", "running", "unknown"):
        raise ScenarioError([(str(st.folder), "", f"not written: the folder is {st.state}"
                              + (" (it has a summary.json)" if st.state == "finished" else ""))])
    if st.summary is None:
        raise ScenarioError([(str(st.folder), "", "no summary could be rebuilt: " + "; ".join(st.notes))])
    summary = dict(st.summary, stopped_because=headline(st))
    atomic_write(st.folder / "summary.json", summary_json(summary))
    (st.folder / "status.json").unlink(missing_ok=True)
    return st.folder / "summary.json"


__all__ = ["FolderState", "inspect", "headline", "read_log", "rebuild_summary", "write_rebuilt", "TABLES"]


# -- the console text of a run's summary (summary.json: summary.make_summary) -------------------------------
def number(v, fmt: str = ".4g") -> str:
    """A summary number (summary.json has null where a diverged run left NaN)."""
    return "n/a" if v is None else format(v, fmt)


def print_summary(s: dict, out=None) -> None:
    out = out or sys.stdout
    print(f"scenario {s['scenario']}  policy {s['policy']}  seed {s['seed']}  M {s['followers']}  N_t {s['n_t']}",
          file=out)
    if s["status"] == "diverged":
        d = s["divergence"]
        g = d["growth_db_per_slot"]
        print(f"  DIVERGED at slot {d['at_slot']} (error cost > {d['threshold']:.3g})"
              + (f", growing {g:+.3f} dB/slot" if g is not None else ""), file=out)
    else:
        avg = s["average_error_cost"]
        print(f"  {s['status']}: {s['slots_completed']} slots, average error cost "
              + (f"{avg:.6g}" if avg is not None else "n/a"), file=out)
    p = s["power"]
    print(f"  transmission rate {number(s['transmission_rate_mean'], '.3f')}, average power {number(p['average_w'])} W"
          + (f" ({p['average_dbw']:.2f} dBW)" if p["average_dbw"] is not None else "")
          + f", peak {number(p['peak_w'])} W", file=out)
    t3 = s["theorem3"]
    if t3["value_max"] is not None:
        print(f"  Theorem 3 value in [{t3['value_min']:.3g}, {t3['value_max']:.3g}] vs 1/alpha = "
              f"{t3['inverse_alpha']:.3g}: condition held in {t3['slots_condition_held']} slots"
              + (" (it cannot for M >= 2: docs/paper-notes.md)" if s["followers"] >= 2 else ""), file=out)


def warn(s: dict, out=None) -> None:
    """What the console summary must not let pass quietly: a diverged run, real-time slots that missed their
    deadline (stderr)."""
    out = out or sys.stderr
    if s.get("status") == "diverged":
        d = s.get("divergence") or {}
        print(f"warning: the run diverged at slot {d.get('at_slot')} (error cost above {number(d.get('threshold'), '.3g')}):"
              f" it stopped there (exit status {EXIT_DIVERGED})", file=out)
    timing = s.get("timing") or {}
    missed, n = int(timing.get("deadline_misses") or 0), int(s.get("slots_completed") or 0)
    if missed:
        print(f"warning: {missed} of {n} slots missed their deadline (the leader's decision went out after the slot"
              " ended)" + ("; run.slot_ms is too short for this machine" if missed * 10 > n else ""), file=out)
