"""The two halves of the stack on two "hosts": network namespaces joined by a veth pair, Zenoh across it.

Namespace L holds the leader and the emulator's leader side; namespace F holds the followers and the
emulator's follower side.  The only path between them is the veth pair (10.77.x.1 <-> 10.77.x.2), so
everything that crosses goes over Zenoh TCP between the two addresses, as it would between two machines.
The test creates the namespaces and removes them, whatever happens.
"""
from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import SMALL, scenario
from groundstation.engine import run
from net_helpers import ROOT, toml_table
from swarm_scenario.load import merge

pytestmark = pytest.mark.skipif(os.geteuid() != 0 or shutil.which("ip") is None,
                                reason="needs root and iproute2 to create network namespaces")


def sh(*args: str) -> None:
    subprocess.run(args, check=True, capture_output=True)


@pytest.fixture
def namespaces():
    tag = f"{os.getpid() % 100000}"
    subnet = 10 + os.getpid() % 200
    ns_l, ns_f = f"swl{tag}", f"swf{tag}"
    veth_l, veth_f = f"vl{tag}", f"vf{tag}"
    ip_l, ip_f = f"10.77.{subnet}.1", f"10.77.{subnet}.2"
    created = []
    try:
        for ns in (ns_l, ns_f):
            sh("ip", "netns", "add", ns)
            created.append(ns)
            sh("ip", "-n", ns, "link", "set", "lo", "up")
        sh("ip", "link", "add", veth_l, "netns", ns_l, "type", "veth", "peer", "name", veth_f, "netns", ns_f)
        sh("ip", "-n", ns_l, "addr", "add", f"{ip_l}/24", "dev", veth_l)
        sh("ip", "-n", ns_f, "addr", "add", f"{ip_f}/24", "dev", veth_f)
        sh("ip", "-n", ns_l, "link", "set", veth_l, "up")
        sh("ip", "-n", ns_f, "link", "set", veth_f, "up")
        yield {"L": ns_l, "F": ns_f, "ip_L": ip_l, "ip_F": ip_f}
    finally:
        for ns in created:  # killing the namespace's processes first, by PID
            pids = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True).stdout.split()
            for pid in pids:
                try:
                    os.kill(int(pid), 9)
                except ProcessLookupError:
                    pass
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def _wait_listening(namespace: str, ip: str, port: int, timeout: float = 30.0) -> None:
    probe = f"import socket; socket.create_connection(({ip!r}, {port}), timeout=1).close()"
    deadline = time.monotonic() + timeout
    while subprocess.run(["ip", "netns", "exec", namespace, sys.executable, "-c", probe],
                         capture_output=True).returncode != 0:
        assert time.monotonic() < deadline, f"nothing listens on {ip}:{port} in {namespace}"
        time.sleep(0.2)


@pytest.mark.parametrize("fabric", ["peer-to-peer", "router"])
def test_leader_and_followers_on_two_hosts(tmp_path, namespaces, fabric):
    ns = namespaces
    table = merge(SMALL, {"run": {"name": "netns", "slots": 60, "seed": 5, "lockstep_timeout_s": 10.0},
                          "sim": {"api_remote_base": 24540, "api_local_base": 24580, "gcs_link": False},
                          "link": {"follower_remote_base": 25540, "follower_local_base": 25580},
                          "zenoh": {"prefix": "test/netns"}})
    path = tmp_path / "netns.toml"
    path.write_text(toml_table(table))
    zl = f"tcp/{ns['ip_L']}:27447"

    def start(namespace, name, *args):
        log = open(tmp_path / f"{name}.log", "wb")
        return subprocess.Popen(["ip", "netns", "exec", namespace, sys.executable, "-m", "groundstation.cli", *args],
                                cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)

    follower_ports = ["--set", "sim.api_remote_base=25540", "--set", "sim.api_local_base=25580"]
    # every process connects to the leader and listens on its host's own address, so the peers that
    # gossip tells about each other can connect directly across the veth
    on_l = ["--set", f'zenoh.connect=["{zl}"]', "--set", f'zenoh.listen=["tcp/{ns["ip_L"]}:0"]']
    on_f = ["--set", f'zenoh.connect=["{zl}"]', "--set", f'zenoh.listen=["tcp/{ns["ip_F"]}:0"]']
    procs = []
    if fabric == "router":  # a router-mode session on host L; every process is a client of it
        procs.append(start(ns["L"], "router", "router", "--listen", zl))
        _wait_listening(ns["L"], ns["ip_L"], 27447)  # clients fail at once if the router is not up yet
        on_l = on_f = ["--set", f'zenoh.connect=["{zl}"]', "--set", "zenoh.mode=client"]
        leader_args = on_l
    else:
        leader_args = ["--set", f'zenoh.listen=["{zl}"]']
    try:
        leader = start(ns["L"], "leader", "leader", str(path), "--out", str(tmp_path / "out"), "--no-plots",
                       *leader_args)
        procs.append(leader)
        procs.append(start(ns["L"], "link-leader", "link", str(path), "--side", "leader", *on_l))
        procs.append(start(ns["F"], "link-follower", "link", str(path), "--side", "follower", *on_f))
        procs.append(start(ns["F"], "sim", "sim", str(path), "--distributed", "--quiet", *follower_ports, *on_f))
        code = leader.wait(timeout=180)
        logs = "\n".join(f"--- {p.name}\n{p.read_text()}" for p in sorted(tmp_path.glob("*.log")))
        assert code == 0, logs
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["slots_completed"] == 60
    engine = run(scenario(base=table))
    cost = np.array([float(r["error_cost"]) for r in csv.DictReader((tmp_path / "out" / "slots.csv").open())])
    np.testing.assert_array_equal(cost, engine.log.cost)  # across "hosts" too, bit for bit
