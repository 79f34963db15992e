"""Sweeps and comparisons on a Dask distributed cluster (issue 14, item 2): a real ``dask scheduler`` and ``dask worker`` as
processes of their own (ephemeral ports, stopped by PID), on loopback and across two network namespaces.
The rows equal a local run's (but wall time); a worker killed with SIGKILL mid-sweep has its runs redone by
the other; an address nobody answers is a clear error within the timeout, before any work."""
from __future__ import annotations

import copy
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from groundstation.cli import main
from groundstation.lab.runs import Cluster, execute
from groundstation.lab.sweep import build_points, read_rows
from net_helpers import ROOT, Proc, pid_alive, swarm
from swarm_scenario.load import merge
import sweep_helpers as helpers
from sweep_helpers import TABLE, without_wall_time, write_sweep

def dask(*args: str) -> list[str]:
    return [sys.executable, "-m", "dask", *args]


class DaskCluster:
    """A scheduler and workers, each a process in its own session (``netns``: run inside that namespace)."""

    def __init__(self, d: Path, host: str = "127.0.0.1", netns: str | None = None):
        self.d, self.host, self.procs, self.workers = d, host, [], []
        self.prefix = ["ip", "netns", "exec", netns] if netns else []
        info = d / "scheduler.json"
        self.scheduler = self._start(dask("scheduler", "--host", host, "--port", "0", "--dashboard-address",
                                          f"{host}:0", "--scheduler-file", str(info), "--idle-timeout", "300"),
                                     "scheduler")
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not _address(info):
            assert self.scheduler.alive(), self.scheduler.output()
            time.sleep(0.05)
        self.address = _address(info)
        assert self.address, self.scheduler.output()

    def _start(self, args: list[str], name: str) -> Proc:
        p = Proc(self.prefix + args, self.d / f"{name}.log", env={"PYTHONPATH": str(ROOT / "tests")})
        self.procs.append(p)
        return p

    def add_worker(self, netns: str | None = None, host: str | None = None) -> Proc:
        prefix = ["ip", "netns", "exec", netns] if netns else self.prefix
        host = host or self.host
        args = dask("worker", self.address, "--host", host, "--nthreads", "1", "--no-nanny", "--dashboard-address",
                    f"{host}:0", "--local-directory", str(self.d), "--death-timeout", "60")
        p = Proc(prefix + args, self.d / f"worker{len(self.workers)}.log", env={"PYTHONPATH": str(ROOT / "tests")})
        self.procs.append(p)
        self.workers.append(p)
        return p

    def wait_for_workers(self, n: int, timeout: float = 60) -> None:
        """Until the scheduler counts ``n`` workers (read from its own file, no client needed)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for w in self.workers:
                assert w.alive(), w.output()
            if _registered(self.scheduler.log) >= n:
                return
            time.sleep(0.05)
        raise AssertionError("workers did not register:\n" + "\n".join(w.output() for w in self.workers))

    def stop(self) -> None:
        """The workers, then the scheduler, by PID: SIGTERM to the workers at once, each waited for (SIGKILL after
        its grace).  (A worker told to stop while its scheduler closes can hang in its own close.)"""
        workers = [p for p in self.procs if p is not self.scheduler]
        for p in workers:
            if p.alive():
                try:
                    os.killpg(p.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        for p in workers:
            p.stop()
        self.scheduler.stop()
        assert not any(pid_alive(p.pid) for p in self.procs)


def _address(info: Path) -> str | None:
    try:
        return json.loads(info.read_text())["address"]
    except (OSError, ValueError, KeyError):
        return None


def _registered(log: Path) -> int:
    text = log.read_text(errors="replace")
    return text.count("Register worker") - text.count("Remove worker")


@pytest.fixture
def cluster(tmp_path):
    c = DaskCluster(tmp_path)
    try:
        yield c
    finally:
        c.stop()


def test_a_sweep_on_the_cluster_has_the_rows_and_report_of_a_local_run(tmp_path, cluster, small_sweep, capsys):
    # a scheduler without workers is an error within the timeout, not a hang
    assert main(["sweep", str(write_sweep(tmp_path)), "--out", str(tmp_path / "out"), "--cluster", cluster.address,
                 "--cluster-timeout", "1", "--quiet"]) == 2
    assert "the scheduler has no worker after 1 s" in capsys.readouterr().err
    cluster.add_worker()
    cluster.wait_for_workers(1)
    out = tmp_path / "out"
    assert main(["sweep", str(write_sweep(tmp_path)), "--out", str(out), "--cluster", cluster.address,
                 "--quiet"]) == 0
    assert without_wall_time(read_rows(out / "sweep.csv")) == without_wall_time(read_rows(small_sweep / "sweep.csv"))
    assert (out / "report.md").read_text() == (small_sweep / "report.md").read_text()
    assert (out / "claims.json").read_text() == (small_sweep / "claims.json").read_text()
    st = json.loads((out / "status.json").read_text())
    assert st["state"] == "complete" and st["where"] == f"on the Dask cluster at {cluster.address}"
    # runs that raise on a worker come back as errors beside their points; the others finish there
    _, points = build_points(write_sweep(tmp_path))
    bad = execute(points, tmp_path / "bad", 1, progress=False, cluster=Cluster(cluster.address, 10),
                  work=helpers.fail_bad_seed)
    assert len(bad.rows) == 4 and sorted(f.point["seed"] for f in bad.failed) == [4] * 4
    assert all(f.error.startswith("RuntimeError: injected failure") for f in bad.failed)
    # swarm compare: its stages of reruns on the cluster, the same files as here
    compare = ["compare", str(ROOT / "configs" / "paper" / "fig2_feasible.toml"), "--reference", "semantic_riccati",
               "--rivals", "semantic,periodic_pid", "--slots", "60", "--seeds", "2", "--set", "sweep.values=[2]",
               "--quiet"]
    assert main([*compare, "--out", str(tmp_path / "cmp_here")]) == 0
    assert main([*compare, "--out", str(tmp_path / "cmp_cluster"), "--cluster", cluster.address]) == 0
    assert without_wall_time(read_rows(tmp_path / "cmp_cluster" / "runs.csv")) == \
        without_wall_time(read_rows(tmp_path / "cmp_here" / "runs.csv"))
    for name in ("matched.csv", "report.md", "claims.json"):
        assert (tmp_path / "cmp_cluster" / name).read_text() == (tmp_path / "cmp_here" / name).read_text()


def test_an_address_nobody_answers_is_an_error_within_the_timeout_before_any_work(tmp_path, capsys):
    import socket

    with socket.socket() as s:  # a loopback port bound but not listening: connections are refused
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        t0 = time.monotonic()
        code = main(["sweep", str(write_sweep(tmp_path)), "--out", str(tmp_path / "out"), "--cluster",
                     f"tcp://127.0.0.1:{port}", "--cluster-timeout", "2", "--quiet"])
        took = time.monotonic() - t0
    err = capsys.readouterr().err
    assert code == 2 and f"--cluster: tcp://127.0.0.1:{port}: no Dask scheduler answered within 2 s" in err
    assert took < 10
    assert not (tmp_path / "out" / "sweep.csv").exists() and not (tmp_path / "out" / "status.json").exists()
    assert main(["sweep", str(write_sweep(tmp_path)), "--out", str(tmp_path / "out"), "--cluster", "bogus::x",
                 "--quiet"]) == 2
    assert "not a scheduler address" in capsys.readouterr().err


def test_a_worker_killed_mid_sweep_has_its_runs_redone_by_the_other(tmp_path, cluster):
    """SIGKILL to a worker that is running a group, a second worker alive: every row comes, equal to a local
    run's."""
    from distributed import Client

    table = merge(copy.deepcopy(TABLE), {"run": {"slots": 500}, "sweep": {"values": [2]}})
    path = write_sweep(tmp_path, table)
    for _ in range(2):
        cluster.add_worker()
    cluster.wait_for_workers(2)
    out = tmp_path / "out"
    driver = Proc(swarm("sweep", str(path), "--out", str(out), "--cluster", cluster.address, "--quiet"),
                  tmp_path / "driver.log")
    ours = {w.pid for w in cluster.workers}
    try:
        with Client(cluster.address, timeout="10s", set_as_default=False) as client:
            deadline = time.monotonic() + 60
            victim = None
            while time.monotonic() < deadline and victim is None:
                assert driver.alive(), driver.output()
                busy = [a for a, keys in client.processing().items() if keys]
                if busy:
                    victim = client.run(os.getpid, workers=[busy[0]])[busy[0]]
                time.sleep(0.02)
            assert victim in ours
            rows_before = len(read_rows(out / "sweep.csv")) if (out / "sweep.csv").exists() else 0
            os.kill(victim, signal.SIGKILL)
        assert driver.p.wait(timeout=120) == 0, driver.output()
    finally:
        driver.stop()
    assert rows_before < 4
    assert not next(w for w in cluster.workers if w.pid == victim).alive()
    _, points = build_points(path)
    here = execute(points, tmp_path / "here", 1, progress=False)
    assert without_wall_time(read_rows(out / "sweep.csv")) == without_wall_time(here.rows)
    assert json.loads((out / "status.json").read_text())["state"] == "complete"


# -- across two network namespaces -------------------------------------------------------------------------------
def sh(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(args, check=True, capture_output=True, text=True)


@pytest.fixture
def two_hosts():
    """Namespaces S (scheduler and driver) and W (a worker) joined by a veth pair, removed whatever happens."""
    if shutil.which("ip") is None:
        pytest.skip("needs iproute2 (ip netns) to make two hosts")
    if os.geteuid() != 0:
        pytest.skip("needs root to create network namespaces (ip netns add)")
    tag = f"{os.getpid() % 100000}"
    subnet = 10 + os.getpid() % 200
    ns_s, ns_w, veth_s, veth_w = f"dks{tag}", f"dkw{tag}", f"ds{tag}", f"dw{tag}"
    created = []
    try:
        for ns in (ns_s, ns_w):
            try:
                sh("ip", "netns", "add", ns)
            except subprocess.CalledProcessError as exc:
                pytest.skip(f"ip netns add is not permitted here: {exc.stderr.strip()}")
            created.append(ns)
            sh("ip", "-n", ns, "link", "set", "lo", "up")
        sh("ip", "link", "add", veth_s, "netns", ns_s, "type", "veth", "peer", "name", veth_w, "netns", ns_w)
        ips = {ns_s: f"10.78.{subnet}.1", ns_w: f"10.78.{subnet}.2"}
        for ns, veth in ((ns_s, veth_s), (ns_w, veth_w)):
            sh("ip", "-n", ns, "addr", "add", f"{ips[ns]}/24", "dev", veth)
            sh("ip", "-n", ns, "link", "set", veth, "up")
        yield {"S": ns_s, "W": ns_w, "ip_S": ips[ns_s], "ip_W": ips[ns_w]}
    finally:
        for ns in created:  # what still runs in a namespace is killed by PID before it goes
            for pid in subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True).stdout.split():
                try:
                    os.kill(int(pid), signal.SIGKILL)
                except ProcessLookupError:
                    pass
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def test_a_sweep_across_two_network_namespaces_has_a_local_runs_rows(tmp_path, two_hosts, small_sweep):
    """The scheduler and the driver on host S, the worker on host W: every group crosses the veth pair."""
    c = DaskCluster(tmp_path, host=two_hosts["ip_S"], netns=two_hosts["S"])
    try:
        c.add_worker(netns=two_hosts["W"], host=two_hosts["ip_W"])
        c.wait_for_workers(1)
        out = tmp_path / "out"
        driver = subprocess.run(["ip", "netns", "exec", two_hosts["S"]] + swarm(
            "sweep", str(write_sweep(tmp_path)), "--out", str(out), "--cluster", c.address, "--quiet"),
            cwd=ROOT, capture_output=True, text=True, timeout=120)
        assert driver.returncode == 0, driver.stdout + driver.stderr
        assert c.address.startswith(f"tcp://{two_hosts['ip_S']}:")
        assert f"tcp://{two_hosts['ip_W']}:" in c.workers[0].output()  # the worker listens on host W
    finally:
        c.stop()
    assert without_wall_time(read_rows(out / "sweep.csv")) == without_wall_time(read_rows(small_sweep / "sweep.csv"))
    assert (out / "report.md").read_text() == (small_sweep / "report.md").read_text()
