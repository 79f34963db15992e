"""Real sockets and processes for integration tests: free loopback ports, simulator processes stopped by PID."""
from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def free_udp_block(offsets: list[int], tries: int = 200) -> int:
    """A base B such that every loopback UDP port B + offset can be bound right now (below the ephemeral range)."""
    from swarm_sim.host import free_udp_block as free_block

    return free_block(offsets, random.Random(os.getpid() ^ int(time.time() * 1e6)), tries, high=30000)


def sim_ports(followers: int) -> dict:
    """A [sim] port plan on free loopback ports for ``followers`` followers."""
    offsets = [i for i in range(followers)] + [100 + i for i in range(followers)] + \
              [200 + i for i in range(followers)] + [300]
    b = free_udp_block(offsets)
    return {"api_remote_base": b, "api_local_base": b + 100, "gcs_local_base": b + 200, "gcs_remote_port": b + 300}


def mesh_options(ends: list[str]) -> list[list[str]]:
    """docs/deploy.md's recipe for processes started one by one: process i (in start order) listens on ``ends[i]``
    and connects to every one started before it (connected to the first one only, the others are left to Zenoh's
    gossip to find each other, which tries a link once: one run in three of four local processes never linked
    the emulator and the simulator).  Returns each process's ``--set`` options."""
    import json

    return [["--set", f"zenoh.listen={json.dumps([e])}"]
            + (["--set", f"zenoh.connect={json.dumps(ends[:i])}"] if i else []) for i, e in enumerate(ends)]


def zenoh_mesh(n: int) -> tuple[list[str], list[list[str]]]:
    """:func:`mesh_options` for ``n`` processes on free loopback TCP ports: the endpoints and the options."""
    from swarm_sim.host import free_tcp_ports

    ends = [f"tcp/127.0.0.1:{p}" for p in free_tcp_ports(n, random.Random(os.getpid() ^ time.time_ns()))]
    return ends, mesh_options(ends)


def toml_table(table: dict) -> str:
    from swarm_scenario.load import dump_toml

    return dump_toml(table)


class Proc:
    """A child process in its own session, always stopped (SIGTERM, then SIGKILL) by PID."""

    def __init__(self, args: list[str], log: Path, env: dict | None = None):
        self.log = log
        self._fh = open(log, "wb")
        self.p = subprocess.Popen(args, cwd=ROOT, stdout=self._fh, stderr=subprocess.STDOUT, start_new_session=True,
                                  env={**os.environ, **(env or {})})

    @property
    def pid(self) -> int:
        return self.p.pid

    def alive(self) -> bool:
        return self.p.poll() is None

    def stop(self, grace: float = 5.0) -> int:
        if self.p.poll() is None:
            try:
                os.killpg(self.p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
            try:
                self.p.wait(timeout=grace)
            except subprocess.TimeoutExpired:
                os.killpg(self.p.pid, signal.SIGKILL)
                self.p.wait()
        self._fh.close()
        return self.p.returncode

    def output(self) -> str:
        if not self._fh.closed:  # (readable after stop() too: the log stays)
            self._fh.flush()
        return self.log.read_text(errors="replace")


def swarm(*args: str) -> list[str]:
    return [sys.executable, "-m", "groundstation.cli", *args]


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is dead
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split()[2] != "Z"
    except FileNotFoundError:
        return False
    return True


def make_pki(d: Path, nodes: dict[str, str], cas: tuple[str, ...] = ("ca",)) -> Path:
    """A throw-away PKI made with openssl in ``d``: each CA's ``<ca>.pem``/``.key``, and for each node
    ``name -> (ca, subjectAltName)`` a ``<name>.pem``/``.key`` signed by that CA (EC P-256, 2 days)."""
    def openssl(*args):
        subprocess.run(["openssl", *args], cwd=d, check=True, capture_output=True, timeout=60)

    for ca in cas:
        openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-keyout",
                f"{ca}.key", "-out", f"{ca}.pem", "-days", "2", "-subj", f"/CN={ca}")
    for name, (ca, san) in nodes.items():
        openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-keyout", f"{name}.key",
                "-out", f"{name}.csr", "-subj", f"/CN={name}")
        (d / f"{name}.ext").write_text(f"subjectAltName={san}\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature\n"
                                       "extendedKeyUsage=serverAuth,clientAuth\n")
        openssl("x509", "-req", "-in", f"{name}.csr", "-CA", f"{ca}.pem", "-CAkey", f"{ca}.key", "-CAcreateserial",
                "-out", f"{name}.pem", "-days", "2", "-extfile", f"{name}.ext")
    return d


def assert_no_orphans(pids, grace: float) -> None:
    """Every process of ``pids`` is gone within ``grace`` seconds (a run that ended leaves none behind)."""
    deadline = time.monotonic() + grace
    while any(pid_alive(pid) for pid in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(pid_alive(pid) for pid in pids), "orphans left behind"


def leader_to_follower_1(emu, leader, follower, port: int):
    """``through(data)`` for a real emulator run in process (``emu``, its UDP pumped here): send ``data`` from the
    ``leader`` socket to follower 1's leader-side ``port``, wait until the emulator has taken it in, and return
    the datagrams that reach the ``follower`` socket (read until its timeout)."""
    import socket

    def through(data: bytes) -> list[bytes]:
        c = emu.counters[1]
        n = c["leader frames in"]
        leader.sendto(data, ("127.0.0.1", port))
        deadline = time.monotonic() + 2.0
        while c["leader frames in"] == n and time.monotonic() < deadline:
            emu.pump_udp(timeout=0.01)
        assert c["leader frames in"] == n + 1
        out = []
        try:
            while True:
                out.append(follower.recv(65535))
        except socket.timeout:
            return out

    return through
