"""Durable results: rows streamed as the run goes, atomic summaries, signals and SIGKILL (docs/reliability.md, D1-D7).

Real processes (``swarm run``, ``swarm leader``, ``swarm sim``) on loopback with ephemeral ports, stopped by PID.
"""
from __future__ import annotations

import copy
import csv
import io
import json
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import SMALL, scenario
from groundstation.lab.engine import run
from groundstation.record.summary import make_summary
from groundstation.record.results import ResultsStream, write_results
from groundstation.record.report import inspect, read_log
from net_helpers import ROOT, Proc, pid_alive, swarm, toml_table
from swarm_scenario.load import merge
from swarm_scenario.validate import ScenarioError

TABLES = ("slots.csv", "delta.csv", "power.csv")


# -- the oracle: the end-of-run writer as it was before streaming (np.savetxt) ----------------------------------
def _old_csv(header, columns, formats) -> str:
    buf = io.StringIO()
    buf.write(",".join(header) + "\n")
    np.savetxt(buf, np.column_stack(columns), fmt=formats, delimiter=",")
    return buf.getvalue()


def old_tables(log) -> dict[str, str]:
    n, m = log.completed, log.followers
    slot0 = np.arange(0, n + 1)
    tx = np.concatenate([[0], log.delta[:n].sum(axis=1)])
    lost = np.concatenate([[0], (log.lost[:n] & log.delta[:n]).sum(axis=1)])
    power = np.concatenate([[0.0], log.power[:n].sum(axis=1)])
    th3 = np.concatenate([[np.nan], log.theorem3[:n]])
    late = np.concatenate([[np.nan], log.lateness[:n] * 1e3])
    missed = np.concatenate([[0], log.missed[:n]])
    slots = _old_csv(["slot", "error_cost", "power_w", "transmissions", "lost", "theorem3", "lateness_ms",
                      "deadline_missed"], [slot0, log.cost[: n + 1], power, tx, lost, th3, late, missed],
                     ["%d", "%.17g", "%.17g", "%d", "%d", "%.6g", "%.4f", "%d"])
    slot = np.arange(n)
    followers = [f"f{i + 1}" for i in range(m)]
    delta = _old_csv(["slot", *followers], [slot, *log.delta[:n].T], ["%d"] * (m + 1))
    pw = _old_csv(["slot", *followers], [slot, *log.power[:n].T], ["%d"] + ["%.9g"] * m)
    return {"slots.csv": slots, "delta.csv": delta, "power.csv": pw}


# -- helpers ------------------------------------------------------------------------------------------------
def no_temporaries(folder: Path) -> None:
    left = [p.name for p in folder.iterdir() if p.name.endswith(".tmp")]
    assert not left, f"temporary files left in {folder}: {left}"


def rows(path: Path) -> int:
    """Complete data rows of a CSV file (lines after the header that end with a newline)."""
    return path.read_bytes().count(b"\n") - 1


def assert_consistent(folder: Path, summary: dict) -> None:
    """The tables hold exactly the slots the summary counts, nothing half-written remains."""
    n = summary["slots_completed"]
    assert rows(folder / "slots.csv") == n + 1 and rows(folder / "delta.csv") == n and rows(folder / "power.csv") == n
    for name in TABLES:
        assert (folder / name).read_bytes().endswith(b"\n")
    assert not (folder / "status.json").exists()
    no_temporaries(folder)


SKIP = {"wall_time_s", "policy_design_s", "slots_per_second", "status", "engine", "rebuilt_from_csv",
        "virtual_queue_final", "processes", "stopped_because", "security", "signing"}  # (the launcher's own)


def assert_summary_close(rebuilt, reference, path="summary", skip=SKIP) -> None:
    """Equal to the documented precision: power to 9 digits, theorem-3 values to 6, the rest exactly."""
    if isinstance(reference, dict):
        for key, value in reference.items():
            if key in skip:
                continue
            assert key in rebuilt, f"{path}.{key} missing"
            assert_summary_close(rebuilt[key], value, f"{path}.{key}", skip)
    elif isinstance(reference, list):
        assert len(rebuilt) == len(reference), path
        for i, (a, b) in enumerate(zip(rebuilt, reference)):
            assert_summary_close(a, b, f"{path}[{i}]", skip)
    elif isinstance(reference, float) and not isinstance(reference, bool):
        rel = 1e-5 if ".theorem3." in path else 1e-8
        assert rebuilt == pytest.approx(reference, rel=rel, abs=1e-300), path
    else:
        assert rebuilt == reference, path


def summary_from_rows(folder: Path) -> dict:
    """What the rows of a folder say, summarised with the engine's own make_summary."""
    from swarm_sim.paper_model import paper_setup

    from swarm_scenario.load import load_scenario

    sc = load_scenario(str(folder / "scenario.toml"))
    log = read_log(folder, sc.run.slots, sc.run.divergence_factor)
    ps = paper_setup(sc, str(folder / "scenario.toml"), streams=())
    return make_summary(sc, ps.model, log, "x", 1.0, 0.0, None, ps.trace_path)


def assert_summary_is_what_the_rows_say(folder: Path, summary: dict) -> None:
    """The summary's main figures recomputed from the CSV rows by hand, not by SlotLog.summary (an independent
    oracle: a wrong average, rate or denominator in the summary code shows here).  Power is written to 9 digits."""
    def table(name):
        with (folder / name).open() as fh:
            got = list(csv.reader(fh))
        return got[0], np.array(got[1:], dtype=float)

    _, slots = table("slots.csv")  # slot, error_cost, power_w, transmissions, lost, ...
    head, delta = table("delta.csv")
    _, power = table("power.csv")
    n = len(delta)
    assert summary["slots_completed"] == n == len(slots) - 1 == len(power)
    assert summary["initial_error_cost"] == slots[0, 1]
    assert summary["average_error_cost"] == pytest.approx(slots[1:, 1].mean(), rel=1e-12)
    assert summary["final_error_cost"] == slots[-1, 1]
    assert summary["transmission_rate"] == pytest.approx(list(delta[:, 1:].mean(axis=0)), rel=1e-12)
    assert summary["transmission_rate_mean"] == pytest.approx(delta[:, 1:].mean(), rel=1e-12)
    assert np.array_equal(slots[1:, 3], delta[:, 1:].sum(axis=1))
    sent = slots[1:, 3].sum()
    assert summary["lost_fraction_of_transmissions"] == pytest.approx(slots[1:, 4].sum() / sent if sent else 0.0)
    pw = summary["power"]
    assert pw["per_follower_average_w"] == pytest.approx(list(power[:, 1:].mean(axis=0)), rel=1e-8)
    assert pw["average_w"] == pytest.approx(slots[1:, 2].mean(), rel=1e-8)
    assert pw["peak_w"] == pytest.approx(slots[1:, 2].max(), rel=1e-8)


def write_scenario(tmp_path: Path, extra: dict, name: str = "durable.toml") -> Path:
    table = merge(copy.deepcopy(SMALL), {"run": {"name": "durable", "lockstep_timeout_s": 5.0},
                                         "zenoh": {"prefix": "test/durable"}})
    path = tmp_path / name
    path.write_text(toml_table(merge(table, extra)))
    return path


def wait_for(what, timeout: float, proc: Proc | None = None, every: float = 0.05):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got = what()
        if got:
            return got
        if proc is not None:
            assert proc.alive(), proc.output()
        time.sleep(every)
    raise AssertionError(f"timed out after {timeout} s" + (f":\n{proc.output()}" if proc else ""))


def report(folder: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(swarm("report", str(folder), *args), cwd=ROOT, capture_output=True, text=True, timeout=120)


# -- D1: the streamed tables are the end-of-run writer's, byte for byte -------------------------------------
PRINTED = {"run": {"seed": 3, "slots": 300}, "swarm": {"a_spectral_radius": 3.0}}  # diverges


@pytest.mark.parametrize("flush_slots", [1, 7, 100, 1_000_000])
@pytest.mark.parametrize("how", ["completed", "interrupted", "diverged"])
def test_streamed_tables_are_byte_identical_to_the_end_of_run_writer(tmp_path, flush_slots, how):
    import threading

    extra = {"run": {"slots": 250, "flush_slots": flush_slots}}
    if how == "diverged":
        extra = merge(PRINTED, {"run": {"flush_slots": flush_slots}})
    sc = scenario(extra)
    stop = threading.Event()
    progress = (lambda done: stop.set() if done >= 130 else None) if how == "interrupted" else None
    stream = ResultsStream(tmp_path / "s", sc, engine="in-process")
    res = run(sc, stream=stream, stop=stop, progress=progress, progress_every=10)
    assert res.summary["status"] == how
    assert 0 < res.log.completed <= 250
    stream.finish(res, plots=False)
    ref = run(sc, stop=None, progress=None)  # the same run again, written at the end the old way
    if how == "interrupted":
        assert res.log.completed == 130
    else:
        assert ref.log.completed == res.log.completed
    for name, text in old_tables(res.log).items():
        assert (tmp_path / "s" / name).read_text() == text, name
    write_results(tmp_path / "e", res, plots=False)  # and the present end-of-run writer: the same files
    for name in (*TABLES, "positions.csv", "summary.json", "scenario.toml"):
        assert (tmp_path / "s" / name).read_bytes() == (tmp_path / "e" / name).read_bytes(), name
    summary = json.loads((tmp_path / "s" / "summary.json").read_text())
    assert summary["status"] == how
    assert_consistent(tmp_path / "s", summary)
    if how != "diverged":  # a diverged run has no average (its figures are checked in test_engine)
        assert_summary_is_what_the_rows_say(tmp_path / "s", summary)


# a distributed run's streamed tables, byte for byte the engine's: tests/test_distributed.py::
# test_a_distributed_run_streams_the_tables_the_engine_writes_at_the_end, on the 80-slot semantic lockstep run there


def test_rows_held_back_and_rows_amended_still_give_the_same_tables(tmp_path):
    """The distributed real-time path: rows wait for their timing (advance(upto)), a late one is amended."""
    sc = scenario({"run": {"slots": 60, "flush_slots": 5}})
    res = run(sc)
    log = res.log
    late = np.linspace(0.001, 0.02, 60)
    stream = ResultsStream(tmp_path / "s", sc, engine="distributed")
    shadow = type(log)(log.slots, log.followers, float(log.cost[0]), sc.run.divergence_factor)
    stream.begin(shadow)
    for t in range(60):  # record slot by slot; timing of slot t arrives with slot t + 3
        shadow.record(t, float(log.cost[t + 1]), log.delta[t], log.lost[t], log.power[t], float(log.theorem3[t]))
        if t >= 3:
            shadow.lateness[t - 3], shadow.missed[t - 3] = late[t - 3], late[t - 3] > 0.015
        stream.advance(max(0, t - 2))
        on_disk = rows(tmp_path / "s" / "slots.csv") - 1
        assert on_disk == stream.written <= max(0, t - 2)
    shadow.lateness[20] = 0.5  # a report that changes a row already on disk
    stream.amend(20)
    for t in range(57, 60):
        shadow.lateness[t], shadow.missed[t] = late[t], late[t] > 0.015
    res.log = shadow
    stream.finish(res, plots=False)
    for name, text in old_tables(shadow).items():
        assert (tmp_path / "s" / name).read_text() == text, name
    assert "500.0000" in (tmp_path / "s" / "slots.csv").read_text().splitlines()[22]  # (header, row 0, then slot t at t + 2)


# -- D2: rows on disk grow while a run goes -----------------------------------------------------------------
# tests/test_distributed.py::test_rows_on_disk_grow_during_a_realtime_distributed_run, on the real-time run whose
# timing test_realtime_clock_runs_and_reports_its_timing checks there (one run for both)


# -- D3: SIGTERM = SIGINT: an interrupted, consistent result ------------------------------------------------
@pytest.mark.parametrize("mode", ["in-process", "distributed"])
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_sigterm_and_sigint_leave_an_interrupted_consistent_result(tmp_path, mode, sig):
    path = write_scenario(tmp_path, {"run": {"slots": 10_000_000, "flush_slots": 50}})
    out = tmp_path / "out"
    args = ["--in-process"] if mode == "in-process" else []
    p = Proc(swarm("run", str(path), *args, "--out", str(out), "--no-plots", "--quiet"), tmp_path / "run.log")
    try:
        wait_for(lambda: (out / "slots.csv").exists() and rows(out / "slots.csv") > 200, 90, p)
        pids = {}
        if mode == "distributed":
            line = next(ln for ln in p.output().splitlines() if " processes (" in ln)
            words = (part.split() for part in line.split("(", 1)[1].split(","))
            pids = {w[0]: int(w[2].rstrip(")")) for w in words if len(w) >= 3 and w[1] == "pid"}
            assert set(pids) == {"sim", "link", "leader"}, line
        os.kill(p.pid, sig)  # to the process only, not its group: it must stop its children itself
        code = p.p.wait(timeout=60)
    finally:
        p.stop()
    assert code == 130, p.output()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted" and 200 <= summary["slots_completed"] < 10_000_000
    assert_consistent(out, summary)
    # no follower was lost: one the leader declares lost while the launcher stops the run (its simulator obeyed the
    # abort before the leader heard it) is not recorded (Collector.stopping)
    assert "lost_followers" not in summary, summary["lost_followers"]
    assert_summary_close(summary_from_rows(out), summary)
    assert_summary_is_what_the_rows_say(out, summary)
    st = inspect(out)
    assert st.state == "finished" and st.summary["status"] == "interrupted"
    time.sleep(0.3)
    assert not any(pid_alive(pid) for pid in pids.values()), "children left running"


def test_sigterm_stops_a_sweep_as_ctrl_c_does(tmp_path):
    sweep = tmp_path / "sweep.toml"
    table = merge(copy.deepcopy(SMALL), {"run": {"slots": 20000}, "sweep": {
        "parameter": "swarm.followers", "values": [2, 3, 4, 5, 6, 7], "policies": ["semantic", "paper"], "seeds": 1}})
    sweep.write_text(toml_table(table))
    out = tmp_path / "sw"
    p = Proc(swarm("sweep", str(sweep), "--jobs", "1", "--quiet", "--out", str(out)), tmp_path / "sweep.log")
    try:
        wait_for(lambda: (out / "sweep.csv").exists() and rows(out / "sweep.csv") >= 1, 120, p)
        os.kill(p.pid, signal.SIGTERM)
        code = p.p.wait(timeout=60)
    finally:
        p.stop()
    assert code == 130, p.output()
    status = json.loads((out / "status.json").read_text())
    assert status["complete"] is False and 1 <= status["runs_done"] < 12
    got = list(csv.DictReader((out / "sweep.csv").open()))
    assert len(got) == status["runs_done"] and all(r["status"] != "interrupted" for r in got)  # finished rows only
    assert "PARTIAL" in (out / "report.md").read_text()
    no_temporaries(out)


# -- D4: SIGKILL: rows up to the last block, status.json, `swarm report` says died and rebuilds -------------
def test_sigkill_leaves_the_rows_of_every_block_and_report_rebuilds_the_summary(tmp_path):
    path = write_scenario(tmp_path, {"run": {"slots": 10_000_000, "flush_slots": 64, "flush_s": 3600.0}})
    out = tmp_path / "out"
    p = Proc(swarm("run", str(path), "--in-process", "--out", str(out), "--no-plots", "--quiet"), tmp_path / "run.log")
    try:
        wait_for(lambda: (out / "slots.csv").exists() and rows(out / "slots.csv") > 64 * 20, 90, p)
        os.kill(p.pid, signal.SIGKILL)
        p.p.wait(timeout=30)
    finally:
        p.stop()
    assert not (out / "summary.json").exists()
    status = json.loads((out / "status.json").read_text())
    assert status["status"] == "running" and status["pid"] == p.pid
    n = rows(out / "slots.csv") - 1
    assert n % 64 == 0 and n >= status["slots_completed"]  # whole blocks, at least what status.json saw
    assert rows(out / "delta.csv") == n and rows(out / "power.csv") == n
    no_temporaries(out)

    st = inspect(out)
    assert st.state == "died" and st.slots == n and st.rebuilt
    # the rebuilt summary is the engine's summary of the same first n slots (the same seed: the same slots)
    ref = run(scenario({"run": {"name": "durable", "slots": n, "lockstep_timeout_s": 5.0},
                        "zenoh": {"prefix": "test/durable"}}))
    assert ref.log.completed == n
    assert_summary_close(st.summary, ref.summary, skip=SKIP | {"slots_requested"})
    assert_summary_is_what_the_rows_say(out, st.summary)
    assert st.summary["status"] == "died" and st.summary["slots_requested"] == 10_000_000

    r = report(out)
    assert r.returncode == 1 and "process died after" in r.stdout and f"{n} slots" in r.stdout, r.stdout + r.stderr
    r = report(out, "--json")
    assert json.loads(r.stdout)["state"] == "died"
    r = report(out, "--write")
    assert r.returncode == 1 and (out / "summary.json").exists() and not (out / "status.json").exists(), r.stderr
    saved = json.loads((out / "summary.json").read_text())
    assert saved["status"] == "died" and saved["rebuilt_from_csv"] and "process died" in saved["stopped_because"]
    no_temporaries(out)
    r = report(out)
    assert r.returncode == 0 and "partial (died)" in r.stdout, r.stdout


def test_report_on_a_running_run_and_on_folders_that_are_not_runs(tmp_path):
    path = write_scenario(tmp_path, {"run": {"slots": 10_000_000}})
    out = tmp_path / "out"
    p = Proc(swarm("run", str(path), "--in-process", "--out", str(out), "--no-plots", "--quiet"), tmp_path / "run.log")
    try:
        wait_for(lambda: (out / "status.json").exists() and rows(out / "slots.csv") > 200, 90, p)
        r = report(out)
        assert r.returncode == 0 and r.stdout.split(": ", 1)[1].startswith("running"), r.stdout
        with pytest.raises(ScenarioError, match="not written: the folder is running"):
            from groundstation.record.report import write_rebuilt

            write_rebuilt(inspect(out))
    finally:
        p.stop()  # SIGTERM: ends as interrupted
    assert json.loads((out / "summary.json").read_text())["status"] == "interrupted"
    (tmp_path / "empty").mkdir()
    r = report(tmp_path / "empty")
    assert r.returncode == 2 and "not a run's results folder" in r.stderr and "Traceback" not in r.stderr
    cut = tmp_path / "cut"  # a row cut short (a write torn by a crash of the machine) is dropped
    cut.mkdir()
    for name in ("scenario.toml", *TABLES):
        (cut / name).write_bytes((out / name).read_bytes())
    with open(cut / "slots.csv", "ab") as fh:
        fh.write(b"999999999,1.5,")
    assert inspect(cut).slots == rows(out / "slots.csv") - 1


# -- D5: a bad flush setting is named -----------------------------------------------------------------------
@pytest.mark.parametrize("key, value, reason", [("flush_slots", 0, ">= 1"), ("flush_s", 0.0, "> 0"),
                                                 ("flush_fsync", "yes", "expected true or false")])
def test_bad_flush_settings_are_rejected_naming_the_key(key, value, reason):
    with pytest.raises(ScenarioError) as err:
        scenario({"run": {key: value}})
    assert f"run.{key}" in str(err.value) and reason in str(err.value)


def test_an_atomic_write_that_fails_leaves_the_old_file_and_no_temporary(tmp_path):
    from swarm_scenario.files import atomic_open

    target = tmp_path / "summary.json"
    target.write_text('{"old": true}\n')
    with pytest.raises(RuntimeError):
        with atomic_open(target) as fh:
            fh.write(b'{"new": ')
            raise RuntimeError("died half way")
    assert json.loads(target.read_text()) == {"old": True}
    no_temporaries(tmp_path)


# -- a flying `swarm leader` streams too; killed, its rows stay (D2, D4) -----------------------------------
# tests/test_px4_leader.py::test_a_flying_leader_streams_its_rows_and_a_killed_one_keeps_them, on the flight whose
# killed leader test_when_the_leader_is_killed_the_vehicles_fail_safe_as_px4_does watches the vehicles of (one flight
# for both)
