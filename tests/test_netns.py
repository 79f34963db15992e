"""The two halves of the stack on two "hosts": network namespaces joined by a veth pair, Zenoh across it.

Namespace L holds the leader and the emulator's leader side; namespace F holds the followers and the
emulator's follower side; secure variants run docs/deploy.md's "Security" configuration (mutual TLS only, a
certificate per host, passwords, keys restricted to the run's prefix).  The only path between them is the veth pair (10.77.x.1 <-> 10.77.x.2), so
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
from groundstation.lab.engine import run
from net_helpers import ROOT, make_pki, mesh_options, toml_table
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


def mesh(ns: dict, proto: str = "tcp") -> tuple[list[str], ...]:
    """docs/deploy.md "Peer to peer": the `--set` options of leader, emulator leader side, emulator follower
    side and simulator.  Each listens on a fixed port of its host's address and connects to every one started
    before it, so all six links are asked for explicitly (and retried until they come up): a link left to
    gossip is tried once, and under load a TLS handshake that times out then never comes (seen in CI: the
    emulator's halves never linked, nothing crossed for 30 s).  The ports are the test's namespaces' own."""
    return tuple(mesh_options([f"{proto}/{ns['ip_L']}:27447", f"{proto}/{ns['ip_L']}:27448",
                               f"{proto}/{ns['ip_F']}:27449", f"{proto}/{ns['ip_F']}:27450"]))


def stop_all(procs: list[subprocess.Popen]) -> None:
    """SIGTERM each process still running, SIGKILL after 5 s, by PID."""
    for p in procs:
        if p.poll() is None:
            p.terminate()
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def _secure(tmp_path, ns) -> tuple[dict, dict]:
    """docs/deploy.md "Security": mutual TLS only, a certificate per host, passwords, keys kept to the prefix."""
    d = tmp_path / "pki"
    d.mkdir()
    make_pki(d, {"host-l": ("ca", f"IP:{ns['ip_L']}"), "host-f": ("ca", f"IP:{ns['ip_F']}")})
    (d / "credentials.txt").write_text("leader:l3ader-pw\nfollowers:f0llowers-pw\n")
    (d / "leader.pw").write_text("l3ader-pw\n")
    (d / "followers.pw").write_text("f0llowers-pw\n")
    common = {"protocols": ["tls"], "tls_root_ca": str(d / "ca.pem"), "tls_mutual": True, "restrict_keys": True,
              "credentials_file": str(d / "credentials.txt")}
    per_host = {h: [f"zenoh.tls_cert={d / f'host-{h.lower()}.pem'}", f"zenoh.tls_key={d / f'host-{h.lower()}.key'}",
                    f"zenoh.user={who}", f"zenoh.password_file={d / f'{who}.pw'}"]
                for h, who in (("L", "leader"), ("F", "followers"))}
    return common, per_host


@pytest.mark.parametrize("fabric,secure", [("peer-to-peer", False), ("router", False), ("peer-to-peer", True),
                                           ("router", True)])
def test_leader_and_followers_on_two_hosts(tmp_path, namespaces, fabric, secure):
    ns = namespaces
    if secure and shutil.which("openssl") is None:
        pytest.skip("needs openssl to make certificates")
    zsec, per_host = _secure(tmp_path, ns) if secure else ({}, {"L": [], "F": []})
    table = merge(SMALL, {"run": {"name": "netns", "slots": 60, "seed": 5, "lockstep_timeout_s": 10.0},
                          "sim": {"api_remote_base": 24540, "api_local_base": 24580, "gcs_link": False},
                          "link": {"follower_remote_base": 25540, "follower_local_base": 25580},
                          "zenoh": {"prefix": "test/netns", **zsec}})
    path = tmp_path / "netns.toml"
    path.write_text(toml_table(table))
    proto = "tls" if secure else "tcp"
    zl = f"{proto}/{ns['ip_L']}:27447"
    host = {"L": [a for o in per_host["L"] for a in ("--set", o)], "F": [a for o in per_host["F"] for a in ("--set", o)]}

    def start(namespace, name, *args):
        log = open(tmp_path / f"{name}.log", "wb")
        side = host["L"] if namespace == ns["L"] else host["F"]
        return subprocess.Popen(["ip", "netns", "exec", namespace, sys.executable, "-m", "groundstation.cli", *args,
                                 *side], cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)

    follower_ports = ["--set", "sim.api_remote_base=25540", "--set", "sim.api_local_base=25580"]
    leader_args, on_l, link_f, on_f = mesh(ns, proto)
    procs = []
    if fabric == "router":  # a router-mode session on host L; every process is a client of it
        procs.append(start(ns["L"], "router", "router", "--listen", zl, *(["--scenario", str(path)] if secure else [])))
        deadline = time.monotonic() + 20  # clients give up at once if nobody listens yet
        while "router:" not in (tmp_path / "router.log").read_text() and time.monotonic() < deadline:
            assert procs[-1].poll() is None, (tmp_path / "router.log").read_text()
            time.sleep(0.05)
        leader_args = on_l = link_f = on_f = ["--set", f'zenoh.connect=["{zl}"]', "--set", "zenoh.mode=client"]
    try:
        leader = start(ns["L"], "leader", "leader", str(path), "--out", str(tmp_path / "out"), "--no-plots",
                       *leader_args)
        procs.append(leader)
        procs.append(start(ns["L"], "link-leader", "link", str(path), "--side", "leader", *on_l))
        procs.append(start(ns["F"], "link-follower", "link", str(path), "--side", "follower", *link_f))
        procs.append(start(ns["F"], "sim", "sim", str(path), "--distributed", "--quiet", *follower_ports, *on_f))
        code = leader.wait(timeout=180)
        logs = "\n".join(f"--- {p.name}\n{p.read_text()}" for p in sorted(tmp_path.glob("*.log")))
        assert code == 0, logs
    finally:
        stop_all(procs)
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["slots_completed"] == 60
    engine = run(scenario(base={k: v for k, v in table.items() if k != "zenoh"}))  # (its files are per host)
    cost = np.array([float(r["error_cost"]) for r in csv.DictReader((tmp_path / "out" / "slots.csv").open())])
    np.testing.assert_array_equal(cost, engine.log.cost)  # across "hosts" too, bit for bit


def _sh_ok(*args: str) -> None:
    subprocess.run(args, capture_output=True)


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_network_trouble_between_the_hosts_degrades_the_run_and_never_deadlocks(tmp_path, namespaces, clock):
    """Mid-run the veth between the two hosts goes down for 2 s, then comes back shaped by a token bucket
    (`tc qdisc tbf`: the kernel here has no netem, so no random delay or loss; the bucket queues, delays
    and, when full, drops).  Lockstep waits it out and ends bit-identical to the in-process engine;
    real time goes on through it, with the slots it could not serve counted as stale or missed."""
    ns = namespaces
    slots = 300
    table = merge(SMALL, {"run": {"name": "trouble", "slots": slots, "seed": 5, "lockstep_timeout_s": 10.0,
                                  "clock": clock, "slot_ms": 50.0},
                          "sim": {"api_remote_base": 24540, "api_local_base": 24580, "gcs_link": False},
                          "link": {"follower_remote_base": 25540, "follower_local_base": 25580},
                          "zenoh": {"prefix": "test/trouble"}})
    path = tmp_path / "trouble.toml"
    path.write_text(toml_table(table))

    def start(namespace, name, *args):
        log = open(tmp_path / f"{name}.log", "wb")
        return subprocess.Popen(["ip", "netns", "exec", namespace, sys.executable, "-m", "groundstation.cli", *args],
                                cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)

    leader_args, on_l, link_f, on_f = mesh(ns)
    veths = [(ns["L"], f"vl{ns['L'][3:]}"), (ns["F"], f"vf{ns['F'][3:]}")]
    procs = []
    try:
        leader = start(ns["L"], "leader", "leader", str(path), "--out", str(tmp_path / "out"), "--no-plots",
                       *leader_args)
        procs.append(leader)
        procs.append(start(ns["L"], "link-leader", "link", str(path), "--side", "leader", *on_l))
        procs.append(start(ns["F"], "link-follower", "link", str(path), "--side", "follower", *link_f))
        procs.append(start(ns["F"], "sim", "sim", str(path), "--distributed", "--quiet",
                           "--set", "sim.api_remote_base=25540", "--set", "sim.api_local_base=25580", *on_f))
        deadline = time.monotonic() + 120
        while f"progress {slots // 20 * 3}/{slots}" not in (tmp_path / "leader.log").read_text():
            assert time.monotonic() < deadline and leader.poll() is None, (tmp_path / "leader.log").read_text()
            time.sleep(0.05)
        for n, dev in veths:  # the cable is pulled for 2 s ...
            sh("ip", "-n", n, "link", "set", dev, "down")
        time.sleep(2.0)
        for n, dev in veths:  # ... and comes back as a slow, queueing link
            sh("ip", "-n", n, "link", "set", dev, "up")
            sh("ip", "netns", "exec", n, "tc", "qdisc", "add", "dev", dev, "root", "tbf", "rate", "600kbit",
               "burst", "16kbit", "latency", "100ms")
        code = leader.wait(timeout=240)
        logs = "\n".join(f"--- {p.name}\n{p.read_text()}" for p in sorted(tmp_path.glob("*.log")))
        assert code == 0, logs
        drops = subprocess.run(["ip", "netns", "exec", ns["F"], "tc", "-s", "qdisc", "show", "dev", veths[1][1]],
                               capture_output=True, text=True).stdout
    finally:
        stop_all(procs)
        for n, dev in veths:
            _sh_ok("ip", "netns", "exec", n, "tc", "qdisc", "del", "dev", dev, "root")
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["slots_completed"] == slots, summary
    # measured (2 cores): lockstep 300 slots in 15.6 s, bit-identical; real time 255 of 300 slots decided on
    # stale inputs, 10 deadline misses, average error cost 17,227 (lockstep: 24.7), 2,607 packets dropped by tbf
    print(clock, summary["wall_time_s"], summary["timing"], drops.replace("\n", " | "))
    cost = np.array([float(r["error_cost"]) for r in csv.DictReader((tmp_path / "out" / "slots.csv").open())])
    if clock == "lockstep":  # the trouble only cost time
        engine = run(scenario(base={k: v for k, v in table.items() if k != "zenoh"}))
        np.testing.assert_array_equal(cost, engine.log.cost)
    else:  # it went on in real time and the trouble shows in what it measured
        import re

        stale = re.search(r"(\d+) slots decided on stale inputs", (tmp_path / "leader.log").read_text())
        assert stale and int(stale.group(1)) > 0 or summary["timing"]["deadline_misses"] > 0, summary
        assert np.all(np.isfinite(cost))
