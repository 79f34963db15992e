"""Lockstep without a dead follower (``run.lockstep_drop_followers``): real processes, kill -9, loopback."""
from __future__ import annotations

import json
import os
import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from test_distributed import launch, launched_pids, read_out, wait_slots, write_scenario
from net_helpers import Proc, assert_no_orphans, sim_ports, swarm, zenoh_mesh

SLOTS = 300
TIMEOUT_S = 2.0
SLOT_MS = 20.0


def lost_line(text: str, follower: int):
    return re.search(rf"leader: follower {follower} lost at slot (\d+) \(([^)]*)\)", text)


def last_lockstep_odometry_slot(tlog, slot_ms: float) -> int:
    """The last slot of a follower's ODOMETRY in the leader's tlog: in lockstep its time_usec steps by exactly one
    slot from slot 0 (before the start, in real time, it does not)."""
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tlog))
    usec = []
    while (m := log.recv_match(type="ODOMETRY")) is not None:
        usec.append(m.time_usec)
    steps = np.diff(usec)
    n = 0
    while n < len(steps) and steps[len(steps) - 1 - n] == round(slot_ms * 1000):
        n += 1
    assert n > 0, "no lockstep ODOMETRY"
    return n


@pytest.mark.parametrize("fault", ["kill", "stall"])
def test_a_follower_killed_or_stalled_mid_run_is_dropped_and_the_others_run_to_the_end(tmp_path, fault):
    """kill -9: its liveliness token goes with its TCP links, and the leader drops it at once, long before the
    lockstep timeout (30 s here).  SIGSTOP: the token stays for a Zenoh lease (10 s), so the 2 s timeout drops
    it; the test then lets the process go on (SIGCONT): it learns it is out of the run and exits by itself,
    and its old waits running out stop nobody."""
    timeout = 30.0 if fault == "kill" else TIMEOUT_S
    path = write_scenario(tmp_path, {"run": {"slots": SLOTS, "slot_ms": SLOT_MS, "lockstep_timeout_s": timeout,
                                             "lockstep_drop_followers": True}})
    p = launch(tmp_path, path, "--one-process-each")
    leader_log = tmp_path / "out" / "logs" / "leader.log"
    try:
        wait_slots(p, 60)
        pids = launched_pids(p)
        assert set(pids) == {"sim-1", "sim-2", "sim-3", "sim-4", "link", "leader"}, pids
        done_at_kill = max(int(x) for x in re.findall(r"\] (\d+)/\d+ slots", p.output()))
        os.kill(pids["sim-2"], signal.SIGKILL if fault == "kill" else signal.SIGSTOP)
        killed = time.monotonic()
        while lost_line(leader_log.read_text(errors="replace"), 2) is None:
            assert time.monotonic() - killed < 30, leader_log.read_text(errors="replace")
            time.sleep(0.02)
        detected_s = time.monotonic() - killed
        if fault == "stall":
            os.kill(pids["sim-2"], signal.SIGCONT)
        code = p.p.wait(timeout=180)
    finally:
        p.stop()
    text = p.log.read_text(errors="replace")
    log = leader_log.read_text(errors="replace")
    assert code == 0, text + log
    summary, cost, delta = read_out(tmp_path)
    assert summary["status"] == "completed" and summary["slots_completed"] == SLOTS
    lost_at = summary["lost_followers"]["2"]
    assert set(summary["lost_followers"]) == {"2"}
    m = lost_line(log, 2)
    why = "its simulator left the Zenoh fabric" if fault == "kill" else "within 2 s"
    assert int(m.group(1)) == lost_at and why in m.group(2), log
    # the loss is the first slot follower 2 did not make: the one after its last ODOMETRY the leader heard, or
    # that slot itself when the kill fell between the simulator's ODOMETRY (UDP) and its step report (Zenoh)
    # (seen once in a fresh-clone run: ODOMETRY of slot 88 heard, lost at 88)
    last = last_lockstep_odometry_slot(tmp_path / "out" / "tlogs" / "follower-2.tlog", SLOT_MS)
    if fault == "kill":
        assert last <= lost_at <= last + 1, (last, lost_at)
    else:  # resumed, it may step a slot or two more on reports it had before it reads that it is lost (seen: 67, 66)
        assert lost_at <= last + 1, (last, lost_at)
    # and shortly after the kill (the progress bar lags the run by a few slots)
    assert done_at_kill <= lost_at <= done_at_kill + 30, (done_at_kill, lost_at)
    if fault == "kill":  # issue 6: within 3 heartbeat periods (3 s), whatever the lockstep timeout
        assert detected_s < 3.0, detected_s
    else:
        assert TIMEOUT_S - 0.5 < detected_s < 3 * TIMEOUT_S, detected_s
    after = delta[lost_at:]
    assert not after[:, 1].any(), "follower 2 was sent setpoints after it was lost"
    for k in (0, 2, 3):
        assert after[:, k].any(), f"follower {k + 1} got nothing after follower 2 was lost"
    assert np.all(np.isfinite(cost))
    if fault == "kill":
        assert summary["processes"]["sim-2"]["exit"] == -signal.SIGKILL
    else:  # resumed, it said why it stopped, and published no abort (nobody stopped: the run completed)
        assert summary["processes"]["sim-2"]["exit"] == 3
        sim2 = (tmp_path / "out" / "logs" / "sim-2.log").read_text(errors="replace")
        assert "the leader went on without follower(s) [2]" in sim2, sim2
    assert all(summary["processes"][n]["exit"] == 0 for n in ("sim-1", "sim-3", "sim-4", "link", "leader"))
    assert_no_orphans(pids.values(), grace=5.0)  # (a loaded machine: give the last exits a moment)
    print(f"measured ({fault}): signalled after {done_at_kill} recorded slots, last ODOMETRY of slot {last}, lost at "
          f"slot {lost_at}, in the leader's log {detected_s:.2f} s after the signal; {summary['wall_time_s']:.1f} s "
          f"in all")


def test_with_the_option_off_a_dead_follower_stops_the_run_naming_it(tmp_path):
    path = write_scenario(tmp_path, {"run": {"slots": 100000, "lockstep_timeout_s": TIMEOUT_S,
                                             "lockstep_drop_followers": False}})
    p = launch(tmp_path, path, "--one-process-each")
    try:
        wait_slots(p, 20)
        pids = launched_pids(p)
        os.kill(pids["sim-2"], signal.SIGKILL)
        code = p.p.wait(timeout=60)
    finally:
        p.stop()
    text = p.log.read_text(errors="replace")
    assert code != 0
    assert "run stopped: sim-2" in text, text
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["status"] == "failed" and 0 < summary["slots_completed"] < 100000
    assert "lost_followers" not in summary
    assert_no_orphans(pids.values(), grace=5.0)  # (a loaded machine: give the last exits a moment)


def test_when_every_follower_is_lost_the_run_stops_with_a_clear_error(tmp_path):
    """All followers in one process: killing it leaves none, and the leader says so."""
    path = write_scenario(tmp_path, {"run": {"slots": 100000, "lockstep_timeout_s": TIMEOUT_S,
                                             "lockstep_drop_followers": True}})
    p = launch(tmp_path, path)
    try:
        wait_slots(p, 20)
        pids = launched_pids(p)
        os.kill(pids["sim"], signal.SIGKILL)
        code = p.p.wait(timeout=60)
    finally:
        p.stop()
    text = p.log.read_text(errors="replace")
    log = (tmp_path / "out" / "logs" / "leader.log").read_text(errors="replace")
    assert code != 0
    assert "run stopped" in text, text
    last = re.search(r"leader: every follower is lost: slot (\d+): no (simulator step|ODOMETRY) of follower\(s\) "
                     r"\[([\d, ]+)\] \((its|their) simulator left the Zenoh fabric\)", log)
    assert last, log
    # they went together; or, when the kill fell after the process's step report and amid its ODOMETRY sends
    # (one UDP datagram per follower), those whose ODOMETRY was missing went one slot before the others
    alone = {int(k): int(t) for k, t in re.findall(r"leader: follower (\d+) lost at slot (\d+)", log)}
    together = {int(k) for k in last.group(3).split(", ")}
    assert alone.keys() | together == {1, 2, 3, 4} and not alone.keys() & together, log
    assert all(int(last.group(1)) - 1 <= t <= int(last.group(1)) for t in alone.values()), log
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["status"] == "failed" and 0 < summary["slots_completed"] < 100000
    # (followers that went one slot before the others are lost followers of the summary too)
    assert summary["stopped_because"] and ("lost_followers" not in summary or alone)
    assert_no_orphans(pids.values(), grace=5.0)  # (a loaded machine: give the last exits a moment)


@pytest.mark.parametrize("victim", ["leader", "link"])
def test_without_a_launcher_a_dead_leader_or_emulator_stops_the_others_at_once(tmp_path, victim):
    """Leader, emulator and simulator started one by one, as on separate hosts: no launcher watches their PIDs.
    kill -9 of the leader or the emulator: the processes left see its liveliness token go and stop at once,
    naming it, long before the lockstep timeout (30 s); the results folder keeps the slots so far."""
    lead, foll = sim_ports(4), sim_ports(4)
    _, (leader_zenoh, link_zenoh, sim_zenoh) = zenoh_mesh(3)  # (docs/deploy.md's recipe)
    path = write_scenario(tmp_path, {"run": {"slots": 2000, "lockstep_timeout_s": 30.0},
                                     "sim": {"api_remote_base": lead["api_remote_base"],
                                             "api_local_base": lead["api_local_base"], "gcs_link": False},
                                     "link": {"follower_remote_base": foll["api_remote_base"],
                                              "follower_local_base": foll["api_local_base"]},
                                     "zenoh": {"prefix": f"test/alone-{os.getpid()}-{victim}"}})
    out = tmp_path / "out"
    procs = {"leader": Proc(swarm("leader", str(path), "--out", str(out), "--no-plots",
                                  *leader_zenoh), tmp_path / "leader.log"),
             "link": Proc(swarm("link", str(path), *link_zenoh), tmp_path / "link.log"),
             "sim": Proc(swarm("sim", str(path), "--distributed", "--quiet",
                               "--set", f"sim.api_remote_base={foll['api_remote_base']}",
                               "--set", f"sim.api_local_base={foll['api_local_base']}", *sim_zenoh), tmp_path / "sim.log")}
    try:
        deadline = time.monotonic() + 120
        def rows_on_disk() -> int:  # (header, row 0: then one row per completed slot)
            csv_path = out / "slots.csv"
            return len(csv_path.read_text().splitlines()) - 2 if csv_path.exists() else 0

        # "progress 200/2000" is printed once slot 199 is decided; the slot is complete once the state after it is
        # in, which a kill at once can prevent (seen: 199 completed): wait for 200 completed slots on disk too
        while "progress 200/2000" not in procs["leader"].output() or rows_on_disk() < 200:
            assert time.monotonic() < deadline and all(p.alive() for p in procs.values()), \
                "\n".join(f"--- {n}\n{p.output()}" for n, p in procs.items())
            time.sleep(0.05)
        os.kill(procs[victim].pid, signal.SIGKILL)
        killed = time.monotonic()
        left = {n: p for n, p in procs.items() if n != victim}
        ended = {}
        while len(ended) < len(left) and time.monotonic() - killed < 25:
            for n, p in left.items():
                if n not in ended and not p.alive():
                    ended[n] = time.monotonic() - killed
            time.sleep(0.02)
        logs = "\n".join(f"--- {n}\n{p.output()}" for n, p in procs.items())
        assert set(ended) == set(left), (ended, logs)  # every one stopped by itself, none waited its 30 s
        said = f"{'the leader' if victim == 'leader' else 'the channel emulator'} left the Zenoh fabric"
        for n, p in left.items():
            assert p.p.returncode != 0 and said in p.output(), (n, logs)
    finally:
        for p in procs.values():
            p.stop()
    if victim == "link":  # the leader wrote the partial result and says why it stopped
        summary = json.loads((out / "summary.json").read_text())
        assert summary["status"] == "failed" and 200 <= summary["slots_completed"] < 2000, summary
        assert said in summary["stopped_because"], summary
    else:  # the leader died, and the rows it had streamed stay (docs/reliability.md D2, D4)
        rows = (out / "slots.csv").read_text().splitlines()
        assert len(rows) - 2 >= 100, len(rows)  # (header, row 0)
    print(f"measured: kill -9 of the {victim}; the others exited after " +
          ", ".join(f"{n} {s:.2f} s" for n, s in sorted(ended.items())))


def test_a_killed_follower_restarted_mid_run_is_taken_back(tmp_path):
    """kill -9 of follower 2's simulator, then the same command started again: the leader sees its token come
    back and its new heartbeat, streams it, puts it in OFFBOARD and arms it, and publishes ``rejoin``; from
    that slot follower 2 is decided for and served again, from its initial state (it rebooted), and the run
    ends completed with both the loss and the takeback in the summary."""
    from net_helpers import Proc

    # enough that a fast machine is still running when the takeback comes (seen at slot 1151; here, 2 cores at load
    # 9, at slot 360, 6.2 s after the restart, 38 slots/s): every slot after it only runs the run to its end
    slots = 2000
    path = write_scenario(tmp_path, {"run": {"slots": slots, "slot_ms": SLOT_MS, "lockstep_timeout_s": 30.0}})
    p = launch(tmp_path, path, "--one-process-each")
    leader_log = tmp_path / "out" / "logs" / "leader.log"
    again = None
    try:
        wait_slots(p, 60)
        pids = launched_pids(p)
        cmdline = Path(f"/proc/{pids['sim-2']}/cmdline").read_bytes().split(b"\0")[:-1]
        os.kill(pids["sim-2"], signal.SIGKILL)
        deadline = time.monotonic() + 30
        while lost_line(leader_log.read_text(errors="replace"), 2) is None:
            assert time.monotonic() < deadline, leader_log.read_text(errors="replace")
            time.sleep(0.02)
        again = Proc([a.decode() for a in cmdline], tmp_path / "sim-2-again.log")
        restarted, seen_s = time.monotonic(), None
        while "follower 2 taken back at slot" not in (text := leader_log.read_text(errors="replace")):
            assert time.monotonic() - restarted < 60 and p.alive(), text
            if seen_s is None and "follower 2 is back on the fabric" in text:
                seen_s = time.monotonic() - restarted
            time.sleep(0.02)
        back_s = time.monotonic() - restarted
        code = p.p.wait(timeout=180)
        again_code = again.p.wait(timeout=30)
    finally:
        p.stop()
        if again is not None:
            again.stop()
    log = leader_log.read_text(errors="replace")
    assert code == 0, p.log.read_text(errors="replace") + log
    assert again_code == 0, again.output()
    summary, cost, delta = read_out(tmp_path)
    assert summary["status"] == "completed" and summary["slots_completed"] == slots
    lost_at, back_at = summary["lost_followers"]["2"], summary["taken_back"]["2"]
    assert int(re.search(r"follower 2 taken back at slot (\d+)", log).group(1)) == back_at
    assert lost_at < back_at < slots
    assert not delta[lost_at:back_at, 1].any(), "follower 2 was sent setpoints while it was lost"
    assert delta[back_at:, 1].any(), "follower 2 got nothing after it was taken back"
    assert np.all(np.isfinite(cost))
    # from the slot it rejoined, its telemetry is lockstep again: ODOMETRY one slot apart up to the run's end
    tail = last_lockstep_odometry_slot(tmp_path / "out" / "tlogs" / "follower-2.tlog", SLOT_MS)
    assert tail >= slots - back_at - 1, (tail, slots, back_at)
    assert "takeback setpoints passed" in (tmp_path / "out" / "logs" / "link.log").read_text(errors="replace")
    print(f"measured: lost at slot {lost_at}, restarted; back on the fabric {seen_s or back_s:.1f} s after the "
          f"restart, taken back at slot {back_at} {back_s:.1f} s after it; {summary['wall_time_s']:.1f} s in all")
