"""The distributed stack: leader, channel emulator and followers as separate processes (real sockets, Zenoh)."""
from __future__ import annotations

import csv
import json
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import SMALL, scenario
from groundstation.lab.engine import run
from net_helpers import Proc, assert_no_orphans, pid_alive, swarm, toml_table
from test_durable_results import assert_consistent, old_tables
from swarm_scenario.load import merge

RUN = merge(SMALL, {"run": {"name": "dist", "slots": 80, "seed": 11, "lockstep_timeout_s": 5.0},
                    "zenoh": {"prefix": "test/dist"}})


def write_scenario(tmp_path, extra=None) -> Path:
    table = merge(RUN, extra or {})
    path = tmp_path / "dist.toml"
    path.write_text(toml_table(table))
    return path


def launch(tmp_path, path, *args, name="run") -> Proc:
    return Proc(swarm("run", str(path), "--out", str(tmp_path / "out"), "--no-plots", *args), tmp_path / f"{name}.log")


def read_out(tmp_path):
    out = tmp_path / "out"
    summary = json.loads((out / "summary.json").read_text())
    cost = np.array([float(r["error_cost"]) for r in csv.DictReader((out / "slots.csv").open())])
    delta = np.loadtxt(out / "delta.csv", delimiter=",", skiprows=1, ndmin=2)[:, 1:]
    return summary, cost, delta


def wait_slots(p: Proc, n: int, timeout: float = 90.0) -> None:
    """Wait until the launcher's progress bar shows at least ``n`` slots done."""
    import re

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        done = [int(x) for x in re.findall(r"\] (\d+)/\d+ slots", p.output())]
        if done and max(done) >= n:
            return
        assert p.alive(), p.output()
        time.sleep(0.1)
    raise AssertionError(f"fewer than {n} slots after {timeout} s:\n{p.output()}")


def launched_pids(p: Proc) -> dict[str, int]:
    pids = {}
    line = next((ln for ln in p.output().splitlines() if " processes (" in ln), "")
    for part in line.split("(", 1)[-1].split(","):
        words = part.split()
        if len(words) >= 3 and words[1] == "pid":
            pids[words[0]] = int(words[2].rstrip(")"))
    return pids


def child_pids(summary) -> list[int]:
    return [p["pid"] for p in summary["processes"].values()]


#: the semantic lockstep run writes its tables in blocks of 7 slots, from Zenoh callbacks (durable results, D1)
SEMANTIC_FLUSH = {"run": {"flush_slots": 7}}


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory):
    """``lockstep_run(policy)``: the folder of an 80-slot distributed run of :data:`RUN` with that policy, run
    once per module.  The semantic one, RUN's own scenario, streams its tables in blocks of 7 slots
    (run.flush_slots, which changes no result: test_a_distributed_run_streams_the_tables_the_engine_writes_at_the_end
    checks that on it) and gives test_tlogs_read_with_pymavlink its tlogs."""
    runs: dict[str, Path] = {}

    def get(policy: str) -> Path:
        if policy not in runs:
            folder = tmp_path_factory.mktemp(f"lockstep-{policy}")
            path = write_scenario(folder, {"leader": {"policy": policy}, **SEMANTIC_FLUSH} if policy == "semantic"
                                  else {"leader": {"policy": policy}})
            p = launch(folder, path)
            try:
                assert p.p.wait(timeout=180) == 0, p.output()
            finally:
                p.stop()
            runs[policy] = folder
        return runs[policy]

    return get


@pytest.mark.parametrize("policy", ["semantic", "paper", "triggered_lqr"])
def test_distributed_lockstep_equals_the_in_process_engine(lockstep_run, policy):
    tmp_path = lockstep_run(policy)
    summary, cost, delta = read_out(tmp_path)
    engine = run(scenario({"leader": {"policy": policy}}, base=RUN))
    assert summary["status"] == "completed" and summary["slots_completed"] == 80
    np.testing.assert_array_equal(delta, engine.log.delta)  # the same delta for every follower and slot
    np.testing.assert_array_equal(cost, engine.log.cost)  # bit for bit: the engine models the float32 wire
    assert summary["average_error_cost"] == engine.summary["average_error_cost"]
    assert summary["power"]["average_w"] == pytest.approx(engine.summary["power"]["average_w"], rel=1e-12)
    # eq. (3) across processes: the emulator radiates the leader's u (TUNNEL beside the setpoint) and charges
    # ||u||^2, as the engine does; triggered_lqr is CSI-blind, N_t = 12 > 9 with pilot CSI: the zero-forcing
    # reconstruction Hhat^+ Hhat u would differ from u at O(1) (tests/test_radio_eq3.py)
    power = np.loadtxt(tmp_path / "out" / "power.csv", delimiter=",", skiprows=1, ndmin=2)[:, 1:]
    np.testing.assert_allclose(power, engine.log.power, rtol=1e-8, atol=0)  # (power.csv: 9 significant digits)
    assert not any(pid_alive(pid) for pid in child_pids(summary)), "a child process outlived the run"
    tlogs = sorted((tmp_path / "out" / "tlogs").glob("*.tlog"))
    assert len(tlogs) == 4


def test_tlogs_read_with_pymavlink(lockstep_run):
    """The tlogs of the semantic run above (80 slots): every slot's ODOMETRY and setpoint is in them."""
    from pymavlink import mavutil

    tmp_path, slots = lockstep_run("semantic"), RUN["run"]["slots"]
    log = mavutil.mavlink_connection(str(tmp_path / "out" / "tlogs" / "follower-2.tlog"))
    kinds = {}
    while True:
        m = log.recv_match()
        if m is None:
            break
        kinds[m.get_type()] = kinds.get(m.get_type(), 0) + 1
    assert kinds.get("ODOMETRY", 0) >= slots + 1 and kinds.get("SET_POSITION_TARGET_LOCAL_NED", 0) >= slots, kinds
    assert kinds.get("COMMAND_ACK", 0) >= 2 and kinds.get("HEARTBEAT", 0) >= 1


def test_a_distributed_run_streams_the_tables_the_engine_writes_at_the_end(lockstep_run):
    """(From tests/test_durable_results.py, D1, on the semantic run above.)  Lockstep across processes equals the
    engine bit for bit, so its streamed tables (blocks of 7 slots, written from Zenoh callbacks) are the old
    end-of-run writer's tables of the engine's log, byte for byte."""
    out = lockstep_run("semantic") / "out"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["engine"] == "distributed"
    assert_consistent(out, summary)
    ref = run(scenario(SEMANTIC_FLUSH, base=RUN))
    for name, text in old_tables(ref.log).items():
        assert (out / name).read_text() == text, name
    from groundstation.record.results import slot_tables

    assert (out / "positions.csv").read_text() == slot_tables(ref.log)["positions.csv"]  # (swarm view's formation)


def test_replaying_a_trace_distributed_matches_the_engine(tmp_path):
    from groundstation.lab.engine import save_trace

    trace = tmp_path / "t.npz"
    rec = run(scenario({"run": {"slots": 40}}, base=RUN), record=True)
    save_trace(rec, trace)
    path = write_scenario(tmp_path, {"run": {"slots": 40, "seed": 999}, "replay": {"trace": str(trace)}})
    p = launch(tmp_path, path)
    assert p.p.wait(timeout=120) == 0, p.output()
    summary, cost, delta = read_out(tmp_path)
    np.testing.assert_array_equal(cost, rec.log.cost)
    np.testing.assert_array_equal(delta, rec.log.delta)


@pytest.mark.parametrize("victim", ["sim", "link", "leader"])
def test_kill_minus_nine_ends_the_run_with_a_partial_result_and_no_orphans(tmp_path, victim):
    # (run.lockstep_drop_followers off: a dead simulator stops the run; on, see test_lockstep_faults.py)
    path = write_scenario(tmp_path, {"run": {"slots": 100000, "lockstep_timeout_s": 3.0,
                                             "lockstep_drop_followers": False}})
    p = launch(tmp_path, path)
    out = tmp_path / "out"
    wait_slots(p, 20)
    pids = launched_pids(p)
    os.kill(pids[victim], signal.SIGKILL)
    code = p.p.wait(timeout=60)
    text = p.output()
    assert code != 0
    assert "run stopped" in text and victim in text.split("run stopped", 1)[1], text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed" and 0 < summary["slots_completed"] < 100000
    rows = list(csv.DictReader((out / "slots.csv").open()))
    assert len(rows) == summary["slots_completed"] + 1
    assert_no_orphans(pids.values(), grace=0.5)


def test_a_stalled_participant_is_named_and_the_run_stops(tmp_path):
    path = write_scenario(tmp_path, {"run": {"slots": 100000, "lockstep_timeout_s": 2.0,
                                             "lockstep_drop_followers": False}})
    p = launch(tmp_path, path)
    wait_slots(p, 20)
    sim_pid = launched_pids(p)["sim"]
    os.kill(sim_pid, signal.SIGSTOP)  # alive but stuck
    try:
        code = p.p.wait(timeout=60)
    finally:
        try:
            os.kill(sim_pid, signal.SIGCONT)
        except ProcessLookupError:
            pass
    text = p.output() + (tmp_path / "out" / "logs" / "leader.log").read_text()
    assert code != 0
    assert "simulator step of follower(s)" in text or "ODOMETRY of follower(s)" in text, text
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["status"] == "failed" and summary["slots_completed"] > 0
    time.sleep(0.5)
    assert not pid_alive(sim_pid)


def test_ctrl_c_stops_everything_and_keeps_the_slots_so_far(tmp_path):
    path = write_scenario(tmp_path, {"run": {"slots": 100000}})
    p = launch(tmp_path, path)
    out = tmp_path / "out"
    wait_slots(p, 20)
    pids = launched_pids(p)
    os.killpg(p.pid, signal.SIGINT)  # Ctrl-C reaches the launcher's whole process group
    code = p.p.wait(timeout=60)
    assert code == 130, p.output()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["slots_completed"] >= 20
    time.sleep(0.5)
    assert not any(pid_alive(pid) for pid in pids.values())


@pytest.fixture(scope="module")
def realtime_run(tmp_path_factory):
    """One real-time distributed run of 400 slots for two tests (its timing report; its rows on disk while it goes,
    blocks of 10 slots or 0.5 s), watched every 0.25 s while it runs: (folder, exit code, output, the row counts
    seen on disk while running, what was wrong with any look at the files then)."""
    tmp_path = tmp_path_factory.mktemp("realtime")
    path = write_scenario(tmp_path, {"run": {"clock": "realtime", "slots": 400, "flush_slots": 10, "flush_s": 0.5}})
    out = tmp_path / "out"
    p = Proc(swarm("run", str(path), "--out", str(out), "--no-plots", "--quiet"), tmp_path / "run.log")
    seen, wrong = [], []
    try:
        deadline = time.monotonic() + 120
        while p.alive() and time.monotonic() < deadline:
            if (out / "summary.json").exists():
                break
            if (out / "status.json").exists() and (out / "slots.csv").exists():
                data = (out / "slots.csv").read_bytes()
                status = json.loads((out / "status.json").read_text())  # never half-written
                if not (out / "summary.json").exists():
                    n = data.count(b"\n") - 2  # slots whose rows are on disk (header, row 0)
                    if not (status["status"] == "running" and status["engine"] == "distributed"
                            and status["pid"] == p.pid):
                        wrong.append(("status", status))
                    if not data.endswith(b"\n"):  # a block is one write: rows end at a row boundary
                        wrong.append(("not at a row boundary", data[-200:]))
                    if not status["slots_completed"] <= n:
                        wrong.append(("more slots in status.json than rows on disk", status["slots_completed"], n))
                    seen.append(n)
            time.sleep(0.25)
        code = p.p.wait(timeout=120)
        text = p.output()
    finally:
        p.stop()
    return tmp_path, code, text, seen, wrong


def test_realtime_clock_runs_and_reports_its_timing(realtime_run):
    tmp_path, code, text, _, _ = realtime_run
    assert code == 0, text
    summary, cost, delta = read_out(tmp_path)
    assert summary["status"] == "completed" and summary["slots_completed"] == 400
    timing = summary["timing"]
    assert timing["clock"] == "realtime" and "slot_step_lateness_ms_p99" in timing
    rows = list(csv.DictReader((tmp_path / "out" / "slots.csv").open()))[1:]
    assert rows[5]["lateness_ms"] not in ("", "nan")
    # the counts and percentiles are those of the per-slot rows: a decision is missed iff it went out later than
    # one slot (20 ms) after its slot began (rows keep 4 decimals of a ms, so a miss within 1e-4 ms is either)
    late = np.array([float(r["lateness_ms"]) for r in rows if r["lateness_ms"] not in ("", "nan")])
    missed = np.array([int(r["deadline_missed"]) for r in rows])
    assert timing["deadline_misses"] == missed.sum()
    assert (late > 20.0 + 1e-4).sum() <= missed.sum() <= (late > 20.0 - 1e-4).sum()
    assert timing["leader_decision_lateness_ms_p50"] == pytest.approx(np.percentile(late, 50), abs=1e-4)
    assert timing["leader_decision_lateness_ms_max"] == pytest.approx(late.max(), abs=1e-4)


def test_rows_on_disk_grow_during_a_realtime_distributed_run(realtime_run):
    """(From tests/test_durable_results.py, D2, on the run above.)"""
    tmp_path, code, text, seen, wrong = realtime_run
    out = tmp_path / "out"
    assert code == 0, text
    assert not wrong, wrong
    growing = sorted(set(n for n in seen if 0 < n < 400))
    print(f"rows on disk while running: {growing}")
    assert len(growing) >= 5, seen  # measured: 31 distinct sizes (6 to 390 slots) over the 8 s run
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["slots_completed"] == 400
    assert_consistent(out, summary)
    lateness = [r["lateness_ms"] for r in csv.DictReader((out / "slots.csv").open())][1:]
    assert sum(v in ("", "nan") for v in lateness) <= 2, "rows went out without their timing"


def test_one_process_per_follower_couples_the_ring_over_zenoh_exactly(tmp_path):
    """Each follower in its own process: x_{m+1} comes over Zenoh, and the run still equals the engine."""
    path = write_scenario(tmp_path, {"run": {"slots": 40}})
    p = launch(tmp_path, path, "--one-process-each")
    assert p.p.wait(timeout=180) == 0, p.output()
    summary, cost, delta = read_out(tmp_path)
    assert len([n for n in summary["processes"] if n.startswith("sim-")]) == 4
    engine = run(scenario({"run": {"slots": 40}}, base=RUN))
    np.testing.assert_array_equal(cost, engine.log.cost)
    np.testing.assert_array_equal(delta, engine.log.delta)
