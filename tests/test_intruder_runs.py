"""Whole runs under attack from another local process (docs/reliability.md, "Intruders on one machine").

``swarm run`` signs with a key made for the run and admits only Zenoh sessions with credentials made for it
(``run.secure``, the default); ``run.secure = false`` is the explicit unsigned choice, where the leader and the
emulator still answer only the peers they were configured with or discovered.  Each test is the attack: stray and
spoofed datagrams at every port of the leader and the emulator for a whole run, a rogue Zenoh peer with and without
the run's credentials, the launcher killed outright.
"""
from __future__ import annotations

import csv
import json
import os
import re
import signal
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import SMALL, scenario
from groundstation.lab.engine import run as run_engine
from mavwire.codec import Codec, Msg, mav
from net_helpers import Proc, free_udp_block, pid_alive, swarm, toml_table
from swarm_scenario.load import merge

M = 4
RUN = merge(SMALL, {"run": {"name": "intruded", "slots": 300, "seed": 3, "lockstep_timeout_s": 5.0},
                    "zenoh": {"prefix": "test/intruded"}})


def port_plan() -> dict:
    b = free_udp_block([o + i for o in (0, 100, 200, 300) for i in range(M)])
    return {"sim": {"api_remote_base": b, "api_local_base": b + 100},
            "link": {"follower_remote_base": b + 200, "follower_local_base": b + 300}}


def launch(tmp_path: Path, table: dict, *args: str) -> Proc:
    path = tmp_path / "run.toml"
    path.write_text(toml_table(table))
    return Proc(swarm("run", str(path), "--out", str(tmp_path / "out"), "--no-plots", *args), tmp_path / "run.log")


def wait_for(p: Proc, pattern: str, timeout: float = 60.0) -> re.Match:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = re.search(pattern, p.output())
        if m:
            return m
        assert p.alive(), p.output()
        time.sleep(0.05)
    raise AssertionError(f"no {pattern!r} within {timeout} s:\n{p.output()}")


def slots_done(p: Proc) -> int:
    done = [int(x) for x in re.findall(r"\] (\d+)/\d+ slots", p.output())]
    return max(done) if done else 0


def child_pids(p: Proc) -> dict[str, int]:
    line = wait_for(p, r"processes \((.*?)\)").group(1)
    return {w.split()[0]: int(w.split()[2]) for w in line.split(", ")}


def cmdline(pid: int) -> list[str]:
    return Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0")


def set_value(args: list[str], key: str) -> str | None:
    for a in args:
        if a.startswith(key + "="):
            return json.loads(a.split("=", 1)[1])
    return None


def read_out(out: Path):
    summary = json.loads((out / "summary.json").read_text())
    cost = np.array([float(r["error_cost"]) for r in csv.DictReader((out / "slots.csv").open())])
    delta = np.loadtxt(out / "delta.csv", delimiter=",", skiprows=1, ndmin=2)[:, 1:]
    return summary, cost, delta


def attacks(slot_ms: float) -> dict[str, list[bytes]]:
    """What a local process throws at each kind of port: strays, and frames spoofing the peer that port hears."""
    strays = [b"", bytes(range(1, 9)), b"\xfd" + bytes(30)]
    gcs = Codec(245, 190)

    def heartbeat(sysid):
        return Codec(sysid, 1).encode(Msg("HEARTBEAT", {
            "type": mav.MAV_TYPE_QUADROTOR, "autopilot": mav.MAV_AUTOPILOT_PX4, "base_mode": 0, "custom_mode": 0,
            "system_status": 4, "mavlink_version": 3}))

    def setpoint(sysid, t):
        return gcs.encode(Msg("SET_POSITION_TARGET_LOCAL_NED", {
            "time_boot_ms": int(round(t * slot_ms)), "target_system": sysid, "target_component": 1,
            "coordinate_frame": 1, "type_mask": 0x0C00, **{f: 50.0 for f in ("x", "y", "z", "vx", "vy", "vz",
                                                                              "afx", "afy", "afz")},
            "yaw": 0.0, "yaw_rate": 0.0}))

    return {"leader": strays + [heartbeat(m) for m in range(1, M + 1)],
            "emulator leader side": strays + [setpoint(m, t) for m in range(1, M + 1) for t in range(0, 300, 7)],
            "emulator follower side": strays + [heartbeat(m) for m in range(1, M + 1)]}


def barrage(stop: threading.Event, plan: dict, sent: list[int]) -> None:
    """Until ``stop``: at every port, one attack of its kind after the other, a round every 10 ms (about 1,200
    datagrams a second in all: an intruder, not a flood, which no receiver can keep from filling its socket buffer)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    kinds = attacks(20.0)
    ports = {"leader": [plan["sim"]["api_remote_base"] + i for i in range(M)],
             "emulator leader side": [plan["sim"]["api_local_base"] + i for i in range(M)],
             "emulator follower side": [plan["link"]["follower_remote_base"] + i for i in range(M)]}
    n = 0
    while not stop.is_set():
        for kind, datagrams in kinds.items():
            for port in ports[kind]:
                try:
                    s.sendto(datagrams[n % len(datagrams)], ("127.0.0.1", port))
                    sent[0] += 1
                except OSError:
                    pass
        n += 1
        time.sleep(0.01)
    s.close()


@pytest.mark.parametrize("secure", [False, True], ids=["unsigned", "secure"])
def test_stray_and_spoofed_datagrams_at_every_port_change_nothing(tmp_path, secure):
    """The issue's attacks 1 and 2 for a whole run: garbage and spoofed frames (the followers' heartbeats, the
    leader's setpoints for slots to come) at every UDP port of the leader and of the emulator.  The run completes
    with the in-process engine's result bit for bit, and says how many claims it ignored."""
    plan = port_plan()
    table = merge(RUN, {**plan, "run": {"secure": secure}})
    p = launch(tmp_path, table, "--ports", "scenario")
    stop, sent = threading.Event(), [0]
    attacker = threading.Thread(target=barrage, args=(stop, plan, sent))
    try:
        child_pids(p)
        attacker.start()
        assert p.p.wait(timeout=240) == 0, p.output()
    finally:
        stop.set()
        if attacker.is_alive():
            attacker.join()
        p.stop()
    summary, cost, delta = read_out(tmp_path / "out")
    engine = run_engine(scenario(None, base=RUN))
    np.testing.assert_array_equal(delta, engine.log.delta)
    np.testing.assert_array_equal(cost, engine.log.cost)
    claims = summary["security"]["claims_ignored"]
    assert sent[0] > 1000 and claims.get("link", 0) > 0, (sent, claims)
    if secure:  # the leader's decoder refuses the unsigned frames before any claim is weighed
        assert summary["signing"]["rejected"]["leader"] > 0, summary["signing"]
    else:
        assert claims.get("leader", 0) > 0, claims
    assert summary["security"]["secure"] is secure
    print(f"measured ({'secure' if secure else 'unsigned'}): {sent[0]} datagrams at 12 ports during "
          f"{summary['slots_completed']} slots; ignored {claims}; signing rejected "
          f"{(summary.get('signing') or {}).get('rejected', {}).get('leader', 0)} at the leader")


def _rogue(endpoints: list[str], credentials: tuple[str, str] | None = None):
    import zenoh

    conf = {"mode": "peer", "listen": {"endpoints": []}, "connect": {"endpoints": endpoints},
            "scouting": {"multicast": {"enabled": False}}}
    if credentials is not None:
        conf["transport"] = {"auth": {"usrpwd": {"user": credentials[0], "password": credentials[1]}}}
    return zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))


def _watch(session, seconds: float) -> int:
    """Samples of anything the rogue sees in ``seconds``."""
    seen = []
    sub = session.declare_subscriber("**", lambda s: seen.append(str(s.key_expr)))
    time.sleep(seconds)
    sub.undeclare()
    return len(seen)


def _endpoints(pids: dict[str, int]) -> tuple[list[str], str, list[str]]:
    """Every Zenoh endpoint of a run (the children's own and the collector's), its prefix, the leader's args."""
    eps, prefix, args = set(), None, []
    for pid in pids.values():
        args = cmdline(pid)
        for key in ("zenoh.listen", "zenoh.connect"):
            for a in [a for a in args if a.startswith(key + "=")]:
                eps.update(json.loads(a.split("=", 1)[1]))
        prefix = set_value(args, "zenoh.prefix") or prefix
    return sorted(eps), prefix, cmdline(pids["leader"])


def test_a_rogue_zenoh_peer_without_the_runs_credentials_sees_nothing_and_stops_nothing(tmp_path):
    """The issue's attack 3: a plain zenoh-python peer on a run's loopback endpoints saw its prefix within 2 s and
    stopped it with an abort.  Without the run's credentials it now gets no link at all; with them (read from the
    file the run's processes were given, as only this user can) it is part of the run - which shows that the
    credentials are what keeps it out."""
    table = merge(RUN, {"run": {"slots": 100000}})
    p = launch(tmp_path, table)
    try:
        pids = child_pids(p)
        endpoints, prefix, leader_args = _endpoints(pids)
        wait_for(p, r"\] [1-9]\d*/100000 slots")
        with _rogue(endpoints) as rogue:
            seen = _watch(rogue, 3.0)
            peers = list(rogue.info.peers_zid())
            for _ in range(5):
                rogue.put(f"{prefix}/control", json.dumps({"kind": "abort", "who": "intruder",
                                                           "reason": "intruder stopped the run"}))
            before = slots_done(p)
            time.sleep(2.0)
            assert p.alive() and slots_done(p) > before, p.output()
        assert seen == 0 and peers == [], (seen, peers)
        print(f"measured: without credentials {seen} samples in 3 s, {len(peers)} peers, the run went on "
              f"({before} -> {slots_done(p)} slots after 5 aborts)")
        user = set_value(leader_args, "zenoh.user")
        password = Path(set_value(leader_args, "zenoh.password_file")).read_text().splitlines()[0]
        with _rogue(endpoints, (user, password)) as insider:
            inside = _watch(insider, 3.0)
            print(f"measured: with the run's credentials {inside} samples in 3 s")
            assert inside > 0
            insider.put(f"{prefix}/control", json.dumps({"kind": "abort", "who": "intruder", "reason": "insider"}))
            assert p.p.wait(timeout=60) != 0
    finally:
        p.stop()
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["status"] == "failed" and "insider" in summary["stopped_because"], summary["stopped_because"]


def test_an_open_run_is_open_to_any_local_peer(tmp_path):
    """``run.secure = false`` is what the issue found: the same rogue, no credentials, reads the run and stops it."""
    table = merge(RUN, {"run": {"slots": 100000, "secure": False}})
    p = launch(tmp_path, table)
    try:
        endpoints, prefix, _ = _endpoints(child_pids(p))
        wait_for(p, r"\] [1-9]\d*/100000 slots")
        with _rogue(endpoints) as rogue:
            seen = _watch(rogue, 3.0)
            print(f"measured: an open run, a plain peer: {seen} samples in 3 s")
            assert seen > 0
            rogue.put(f"{prefix}/control", json.dumps({"kind": "abort", "who": "intruder", "reason": "intruder"}))
            assert p.p.wait(timeout=60) != 0
    finally:
        p.stop()


def test_a_launcher_killed_outright_takes_its_children_with_it_and_report_says_it_died(tmp_path):
    """kill -9 of ``swarm run`` left the simulator, the emulator and the leader running unobserved to the run's end,
    and status.json said running forever.  Now every child gets SIGTERM when the launcher dies (PR_SET_PDEATHSIG)
    and stops as on Ctrl-C; ``swarm report`` says the folder's writer died (exit 1); the next ``swarm run`` removes
    the secrets the killed one left."""
    import subprocess
    import sys

    table = merge(RUN, {"run": {"slots": 100000}})
    p = launch(tmp_path, table)
    pids = child_pids(p)
    key_file = Path(set_value(cmdline(pids["leader"]), "signing.key_file"))
    wait_for(p, r"\] [1-9]\d*/100000 slots")
    killed = time.monotonic()
    os.kill(p.pid, signal.SIGKILL)
    p.p.wait()
    while any(pid_alive(pid) for pid in pids.values()) and time.monotonic() - killed < 15:
        time.sleep(0.05)
    gone = time.monotonic() - killed
    alive = [n for n, pid in pids.items() if pid_alive(pid)]
    logs = "".join(f"\n--- {n}\n" + (tmp_path / "out" / "logs" / f"{n}.log").read_text(errors="replace")[-2000:]
                   for n in alive if (tmp_path / "out" / "logs" / f"{n}.log").exists())
    for n in alive:  # (stopped by PID whatever the verdict; py-spy-like evidence is the log)
        os.kill(pids[n], signal.SIGKILL)
    assert not alive, f"{alive} outlived the launcher by {gone:.1f} s{logs}"
    p.stop()
    report = subprocess.run([sys.executable, "-m", "groundstation.cli", "report", str(tmp_path / "out")],
                            capture_output=True, text=True, timeout=60)
    assert report.returncode == 1 and "died" in report.stdout, report.stdout + report.stderr
    assert key_file.exists()  # (nobody left to remove it)
    from groundstation import secrets

    assert secrets.remove_stale(key_file.parent.parent) >= 1 and not key_file.exists()
    print(f"children gone {gone:.2f} s after the launcher's kill -9")


def test_processes_started_by_hand_with_swarm_secrets_complete_and_keep_a_rogue_out(tmp_path):
    """The recipe of docs/deploy.md for processes started one by one: ``swarm secrets DIR`` makes the run's key and
    credentials, every process gets its --set options; the run completes signed (the in-process result bit for
    bit), and a plain peer on the leader's endpoint sees nothing of it."""
    import shlex
    import subprocess
    import sys

    from net_helpers import sim_ports, zenoh_mesh

    out = subprocess.run([sys.executable, "-m", "groundstation.cli", "secrets", str(tmp_path / "secrets")],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    sets = shlex.split(out.stdout.splitlines()[2])
    lead, foll = sim_ports(4), sim_ports(4)
    (ep, _, _), (leader_zenoh, link_zenoh, sim_zenoh) = zenoh_mesh(3)  # (docs/deploy.md's recipe)
    table = merge(RUN, {"run": {"slots": 200}, "zenoh": {"prefix": f"test/byhand-{os.getpid()}"},
                        "sim": {"api_remote_base": lead["api_remote_base"], "api_local_base": lead["api_local_base"],
                                "gcs_link": False},
                        "link": {"follower_remote_base": foll["api_remote_base"],
                                 "follower_local_base": foll["api_local_base"]}})
    path = tmp_path / "run.toml"
    path.write_text(toml_table(table))
    procs = {"leader": Proc(swarm("leader", str(path), "--out", str(tmp_path / "out"), "--no-plots", *sets,
                                  *leader_zenoh), tmp_path / "leader.log"),
             "link": Proc(swarm("link", str(path), *sets, *link_zenoh), tmp_path / "link.log"),
             "sim": Proc(swarm("sim", str(path), "--distributed", "--quiet", *sets,
                               "--set", f"sim.api_remote_base={foll['api_remote_base']}",
                               "--set", f"sim.api_local_base={foll['api_local_base']}", *sim_zenoh), tmp_path / "sim.log")}
    try:
        with _rogue([ep]) as rogue:
            seen = _watch(rogue, 3.0)
        for name, p in procs.items():
            assert p.p.wait(timeout=180) == 0, f"{name}:\n{p.output()}"
    finally:
        for p in procs.values():
            p.stop()
    assert seen == 0
    summary, cost, delta = read_out(tmp_path / "out")
    engine = run_engine(scenario({"run": {"slots": 200}}, base=RUN))
    np.testing.assert_array_equal(cost, engine.log.cost)
    np.testing.assert_array_equal(delta, engine.log.delta)
    said = (tmp_path / "leader.log").read_text()
    assert "leader signing: signed out" in said and "rejected: unsigned 0" in said, said
