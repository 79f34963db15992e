"""swarm sim with real clients on loopback: MAVSDK (4.x asyncio) and pymavlink, real sockets, real processes."""
from __future__ import annotations

import os
import socket
import sys
import time

import pytest

from net_helpers import ROOT, Proc, pid_alive, sim_ports, swarm, toml_table

pytest.importorskip("mavsdk")


def scenario_file(tmp_path, followers: int, model: str = "quadrotor", extra: dict | None = None):
    ports = sim_ports(followers)
    table = {"run": {"name": "sitl"}, "swarm": {"followers": followers, "model": model, "a_spectral_radius": 0.9},
             "sim": ports}
    for k, v in (extra or {}).items():
        table.setdefault(k, {}).update(v)
    path = tmp_path / "sitl.toml"
    path.write_text(toml_table(table))
    return path, ports


@pytest.fixture
def started(tmp_path):
    procs: list[Proc] = []

    def start(args, name="proc"):
        p = Proc(args, tmp_path / f"{name}-{len(procs)}.log")
        procs.append(p)
        return p

    yield start
    for p in procs:
        p.stop()


def wait_listening(port: int, timeout: float = 15.0) -> None:
    """Wait until something is bound to UDP ``port`` on loopback (binding it fails)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return
        finally:
            s.close()
        time.sleep(0.05)
    raise TimeoutError(f"nothing listens on UDP {port}")


@pytest.fixture(scope="module")
def three_mavsdk_flights(tmp_path_factory):
    """One `swarm sim` of 3 quadrotors and examples/mavsdk_offboard.py flying each of them at once (script i flies
    follower i + 1, `--north 3 + i`; script 0 flies the script's defaults): (scripts, sim, whether the sim was
    still running when the scripts had ended), all stopped before the tests (their logs stay readable)."""
    tmp_path = tmp_path_factory.mktemp("mavsdk")
    procs: list[Proc] = []
    try:
        path, ports = scenario_file(tmp_path, 3)
        sim = Proc(swarm("sim", str(path)), tmp_path / "sim.log")
        procs.append(sim)
        for i in range(3):
            wait_listening(ports["api_local_base"] + i)
        scripts = []
        for i in range(3):
            scripts.append(Proc([sys.executable, str(ROOT / "examples" / "mavsdk_offboard.py"),
                                 "--url", f"udpin://0.0.0.0:{ports['api_remote_base'] + i}"]
                                + (["--north", str(3 + i)] if i else []), tmp_path / f"mavsdk{i}.log"))
            procs.append(scripts[-1])
        for s in scripts:
            s.p.wait(timeout=150)
        sim_alive = sim.alive()
    finally:
        for p in procs:
            p.stop()
    return scripts, sim, sim_alive


def test_mavsdk_script_flies_a_quadrotor_follower(three_mavsdk_flights):
    """(Flown beside two others: the flight of test_mavsdk_three_followers_at_once, script 0 with its defaults.)"""
    scripts, sim, sim_alive = three_mavsdk_flights
    script = scripts[0]
    out = script.output()
    assert script.p.returncode == 0, out + sim.output()
    assert "reached" in out and "landed and disarmed" in out
    assert sim_alive  # (the simulator outlived the flights: looked at when they had ended)


def test_mavsdk_three_followers_at_once(three_mavsdk_flights):
    scripts, sim, _ = three_mavsdk_flights
    for s in scripts:
        assert s.p.returncode == 0, s.output() + sim.output()


def test_pymavlink_client_decodes_modes_and_switches_them(tmp_path, started):
    from pymavlink import mavutil

    path, ports = scenario_file(tmp_path, 2)
    started(swarm("sim", str(path)), "sim")
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{ports['api_remote_base'] + 1}", source_system=250)
    try:
        hb = conn.wait_heartbeat(timeout=15)
        assert hb is not None and hb.get_srcSystem() == 2
        assert conn.flightmode == "LOITER"
        assert mavutil.interpret_px4_mode(hb.base_mode, hb.custom_mode) == "LOITER"
        assert "OFFBOARD" in conn.mode_mapping()
        conn.mav.command_long_send(2, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
        assert ack.result == 0 and ack.target_system == 250
        conn.set_mode("LAND")  # pymavlink's own PX4 set_mode
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            m = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=2)
            if m is not None and conn.flightmode == "LAND":
                break
        assert conn.flightmode == "LAND"
    finally:
        conn.close()


def test_random_datagrams_are_counted_and_the_sim_lives(tmp_path, started):
    from pymavlink import mavutil

    path, ports = scenario_file(tmp_path, 1, model="paper")
    sim = started(swarm("sim", str(path)), "sim")
    wait_listening(ports["api_local_base"])
    junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for n in range(2000):  # paced: a burst would overflow the socket buffer and the kernel would drop it
        junk.sendto(os.urandom(1 + n % 300), ("127.0.0.1", ports["api_local_base"]))
        if n % 50 == 49:
            time.sleep(0.01)
    junk.close()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{ports['api_remote_base']}", source_system=250)
    try:
        st = None
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            m = conn.recv_match(type="SYS_STATUS", blocking=True, timeout=2)
            if m is not None and m.errors_comm >= 1900:
                st = m
                break
        assert st is not None, sim.output()
    finally:
        conn.close()
    assert sim.alive()


def test_one_process_each_and_no_orphans(tmp_path, started):
    path, ports = scenario_file(tmp_path, 3)
    parent = started(swarm("sim", str(path), "--one-process-each"), "sim")
    for i in range(3):
        wait_listening(ports["api_local_base"] + i)
    deadline = time.monotonic() + 10
    pids = []
    while time.monotonic() < deadline and len(pids) < 3:
        line = next((ln for ln in parent.output().splitlines() if ln.startswith("started 3 follower processes")), "")
        pids = [int(tok) for tok in line.replace(",", " ").split() if tok.isdigit()][1:]
        time.sleep(0.1)
    assert len(pids) == 3, parent.output()
    assert all(pid_alive(p) for p in pids)
    assert parent.stop() == 0
    time.sleep(0.2)
    assert not any(pid_alive(p) for p in pids), "a follower process outlived its parent"


def test_colliding_ports_are_rejected_before_binding(tmp_path):
    import subprocess

    path = tmp_path / "bad.toml"
    path.write_text("[swarm]\nfollowers = 12\nmodel = \"quadrotor\"\n")  # PX4's defaults: 14540 + 10 = 14550
    out = subprocess.run(swarm("sim", str(path)), cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert out.returncode == 2 and "sim.gcs_remote_port" in out.stderr and "14550" in out.stderr
    assert "Traceback" not in out.stderr
