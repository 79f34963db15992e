"""The smaller mistakes of issue 12, each written as the user met it (docs/reliability.md, "Bad files" and "Faults").

A failed run's ``swarm report`` exits 1; a killed simulator is named in ``stopped_because``, not the leader that
reported it; a diverged run says so and exits 4; real-time slots that miss their deadline are warned about;
``swarm sim --one-process-each`` keeps the other vehicles when one dies.
"""
from __future__ import annotations

import io
import json
import os
import re
import signal
import time

from conftest import SMALL
from net_helpers import Proc, pid_alive, sim_ports, swarm, toml_table
from swarm_scenario.load import merge


def test_a_failed_runs_report_exits_1_as_its_help_says(tmp_path, capsys):
    """A failed distributed run's folder has a summary.json (status failed): swarm report said 'finished', exit 0."""
    from groundstation.cli import main

    path = tmp_path / "s.toml"
    path.write_text(toml_table({"run": {"slots": 5}}))
    assert main(["run", str(path), "--in-process", "--no-plots", "--quiet", "--out", str(tmp_path / "run")]) == 0
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    for status, code in (("failed", 1), ("completed", 0), ("interrupted", 0), ("diverged", 0)):
        folder = tmp_path / status
        folder.mkdir()
        (folder / "summary.json").write_text(json.dumps({**summary, "status": status}))
        assert main(["report", str(folder)]) == code, status
    (tmp_path / "cut").mkdir()
    (tmp_path / "cut" / "summary.json").write_text(json.dumps({"status": "failed"}))
    assert main(["report", str(tmp_path / "cut")]) == 1
    assert "not a whole run summary" in capsys.readouterr().out


def test_a_diverged_run_warns_and_exits_4(tmp_path, capsys):
    from groundstation.cli import main

    path = tmp_path / "div.toml"
    path.write_text(toml_table({"run": {"slots": 300, "seed": 3}, "swarm": {"a_spectral_radius": 3.0}}))
    assert main(["run", str(path), "--in-process", "--no-plots", "--quiet", "--out", str(tmp_path / "o")]) == 4
    err = capsys.readouterr().err
    assert re.search(r"warning: the run diverged at slot \d+", err), err


def test_deadline_misses_are_warned_about_on_the_console():
    from groundstation.cli import _warn

    out = io.StringIO()
    _warn({"status": "completed", "slots_completed": 50, "timing": {"deadline_misses": 50}}, out)
    assert "50 of 50 slots missed their deadline" in out.getvalue() and "too short" in out.getvalue()
    out = io.StringIO()
    _warn({"status": "completed", "slots_completed": 500, "timing": {"deadline_misses": 2}}, out)
    assert "2 of 500 slots" in out.getvalue() and "too short" not in out.getvalue()
    out = io.StringIO()
    _warn({"status": "completed", "slots_completed": 500, "timing": {"deadline_misses": 0}}, out)
    assert out.getvalue() == ""


def test_a_killed_simulator_is_named_in_stopped_because_not_the_leader(tmp_path):
    """After kill -9 of the simulator (every follower in it), stopped_because said "the leader (pid ...) exited with
    status 3": the leader had only reported it."""
    path = tmp_path / "s.toml"
    path.write_text(toml_table(merge(SMALL, {"run": {"name": "blame", "slots": 100000, "lockstep_timeout_s": 5.0},
                                             "zenoh": {"prefix": "test/blame"}})))
    p = Proc(swarm("run", str(path), "--out", str(tmp_path / "out"), "--no-plots"), tmp_path / "run.log")
    try:
        deadline = time.monotonic() + 90
        while not re.search(r"\] [1-9]\d*/100000 slots", p.output()):
            assert p.alive() and time.monotonic() < deadline, p.output()
            time.sleep(0.05)
        sim = int(re.search(r"sim pid (\d+)", p.output()).group(1))
        os.kill(sim, signal.SIGKILL)
        assert p.p.wait(timeout=60) == 3, p.output()
    finally:
        p.stop()
    why = json.loads((tmp_path / "out" / "summary.json").read_text())["stopped_because"]
    assert why.startswith(f"sim (pid {sim}) was killed by SIGKILL; then the leader"), why
    assert "every follower is lost" in why and "their simulator left the Zenoh fabric" in why, why


def test_one_process_each_keeps_the_other_vehicles_when_one_dies(tmp_path):
    """``swarm sim --one-process-each`` stopped every vehicle when one of its processes died."""
    table = {"run": {"name": "each"}, "swarm": {"followers": 2, "model": "quadrotor"}, "channel": {"n_t": 9},
             "sim": {**sim_ports(2), "gcs_link": False}, "zenoh": {"prefix": "test/each"}}
    path = tmp_path / "s.toml"
    path.write_text(toml_table(table))
    p = Proc(swarm("sim", str(path), "--one-process-each"), tmp_path / "sim.log")
    try:
        deadline = time.monotonic() + 60
        while not re.search(r"started 2 follower processes: 1: pid (\d+), 2: pid (\d+)", p.output()):
            assert p.alive() and time.monotonic() < deadline, p.output()
            time.sleep(0.05)
        m = re.search(r"1: pid (\d+), 2: pid (\d+)", p.output())
        one, two = int(m.group(1)), int(m.group(2))
        time.sleep(1.0)
        os.kill(one, signal.SIGKILL)
        time.sleep(2.0)
        assert p.alive() and pid_alive(two) and not pid_alive(one), p.output()
        assert "follower 1 (pid" in p.output() and "the other followers go on" in p.output()
        code = p.stop()
    finally:
        p.stop()
    assert code == 1 and not pid_alive(two)


def test_the_children_of_one_process_each_die_with_it(tmp_path):
    table = {"run": {"name": "each"}, "swarm": {"followers": 2, "model": "quadrotor"}, "channel": {"n_t": 9},
             "sim": {**sim_ports(2), "gcs_link": False}, "zenoh": {"prefix": "test/each2"}}
    path = tmp_path / "s.toml"
    path.write_text(toml_table(table))
    p = Proc(swarm("sim", str(path), "--one-process-each"), tmp_path / "sim.log")
    try:
        deadline = time.monotonic() + 60
        while not re.search(r"1: pid (\d+), 2: pid (\d+)", p.output()):
            assert p.alive() and time.monotonic() < deadline, p.output()
            time.sleep(0.05)
        pids = [int(x) for x in re.search(r"1: pid (\d+), 2: pid (\d+)", p.output()).groups()]
        os.kill(p.pid, signal.SIGKILL)
        deadline = time.monotonic() + 15
        while any(pid_alive(x) for x in pids) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not any(pid_alive(x) for x in pids), "a vehicle outlived its supervisor"
    finally:
        p.stop()
