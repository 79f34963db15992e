"""``python -m fuzz --live``: fuzz the UDP ports of a whole unsigned run, and check that the run did not notice.

A ``swarm run`` with ``run.secure = false`` (unsigned MAVLink, the explicit choice for vehicles without keys) and
a fixed port plan is started; while it runs, a local process that is not part of it sends ``inputs`` datagrams to
each of its UDP ports that face the network: the channel emulator's leader side (where a vehicle would listen) and
follower side, and the leader's listen ports - ``3 M`` ports.  The inputs come from the generators of
``fuzz.mavlink_gen`` seeded with what each port really hears (the leader's commands and setpoints on the emulator's
leader side, a follower's telemetry on the others), so that many of them are well-formed frames from the right
system and component: spoofs, not only noise.  They are paced so that the last goes out before the run is at
``finish_at`` of its slots, and no faster than ``max_rate`` datagrams a second in all (beyond some rate no
receiver can keep its socket buffer from overflowing, and a lockstep run loses a frame: that is a flood, not an
intruder).

The run must complete, and its per-slot tables (``slots.csv``, ``delta.csv``, ``power.csv``) must be byte for
byte those of the same scenario unattacked: the in-process engine's, which a distributed lockstep run equals byte
for byte (docs/reliability.md, D1).  ``summary.json`` says how many datagrams the leader and the emulator ignored.
"""
from __future__ import annotations

import json
import random
import re
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

TABLES = ("slots.csv", "delta.csv", "power.csv")


@dataclass
class LiveReport:
    inputs_per_port: int
    ports: dict[str, list[int]]
    sent: dict[int, int] = field(default_factory=dict)  # port -> inputs sent
    valid_frames: int = 0  # inputs made that decode whole (spoofs rather than noise)
    send_errors: int = 0  # inputs the kernel refused (not counted as sent)
    slots: int = 0
    status: str = ""
    exit_code: int | None = None
    identical: dict[str, bool] = field(default_factory=dict)
    ignored: dict[str, int] = field(default_factory=dict)
    fuzz_s: float = 0.0
    run_s: float = 0.0
    slot_at_last_input: int = 0
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return (self.exit_code == 0 and self.status == "completed" and bool(self.identical)
                and all(self.identical.values()) and all(n >= self.inputs_per_port for n in self.sent.values()))

    def lines(self) -> list[str]:
        out = [f"live fuzz: {len(self.sent)} ports, {self.inputs_per_port} inputs each "
               f"({sum(self.sent.values())} sent, {self.send_errors} refused by the kernel; {self.valid_frames} made were"
               f" well-formed frames) in {self.fuzz_s:.1f} s;"
               f" the last at slot {self.slot_at_last_input} of {self.slots}"]
        for kind, ports in self.ports.items():
            out.append(f"  {kind}: ports {', '.join(map(str, ports))}: "
                       + ", ".join(str(self.sent.get(p, 0)) for p in ports) + " inputs")
        out.append(f"  run: {self.status or '?'} (exit {self.exit_code}), {self.run_s:.1f} s; ignored: "
                   + (", ".join(f"{k} {v}" for k, v in sorted(self.ignored.items())) or "none"))
        out.append("  tables against the unattacked run: " + ", ".join(
            f"{name} {'identical' if same else 'DIFFERENT'}" for name, same in self.identical.items()))
        out += [f"  note: {n}" for n in self.notes]
        out.append("live fuzz: " + ("ok" if self.ok else "FAILED"))
        return out


def scenario_table(followers: int, slots: int, plan: dict) -> dict:
    """The run: the feasible family of docs/results.md, unsigned, lockstep, on the given ports."""
    return {"run": {"name": "livefuzz", "seed": 5, "slots": slots, "secure": False, "lockstep_timeout_s": 20.0},
            "swarm": {"followers": followers, "a_spectral_radius": 0.95, "x0": 0.01, "r0": 1.0},
            "channel": {"n_t": 12, "noise_var": 0.01, "noise_only_when_received": True, "csi": "pilot",
                        "pilot_power_dbw": 20.0},
            "leader": {"policy": "semantic", "p_on": 0.0, "power": {"scope": "total", "average_dbw": 8.0}},
            "zenoh": {"prefix": f"fuzz/live{random.Random().randrange(1 << 30):x}"}, **plan}


def port_plan(followers: int) -> dict:
    from swarm_sim.host import free_udp_block

    m = followers
    b = free_udp_block([o + i for o in (0, 100, 200, 300) for i in range(m)], random.Random(), high=30000)
    return {"sim": {"api_remote_base": b, "api_local_base": b + 100, "gcs_link": False},
            "link": {"follower_remote_base": b + 200, "follower_local_base": b + 300}}


def input_streams(sc, seed: int) -> dict[str, object]:
    """One generator per kind of port, seeded with what that port hears."""
    from swarm_sim.host import build_host

    from .mavlink_gen import MavlinkInputs
    from .mavlink_targets import LEADER_TYPES, VEHICLE_TYPES, GCS, gcs_seeds

    m = sc.swarm.followers
    host = build_host(sc, list(range(1, m + 1)))
    telemetry = []
    for _ in range(120):
        host.advance(host.now + 0.02)
        telemetry += [d for _, _, d in host.outbox()]
    followers = tuple(range(1, m + 1))
    sources = tuple((k, 1) for k in followers)
    return {
        "emulator leader side": MavlinkInputs([s for k in followers for s in gcs_seeds(k)], VEHICLE_TYPES,
                                              followers, (GCS,) + sources),
        "emulator follower side": MavlinkInputs(telemetry, LEADER_TYPES, followers + (245,), sources + (GCS,)),
        "leader": MavlinkInputs(telemetry, LEADER_TYPES, followers + (245,), sources + (GCS,)),
    }


def _bound(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return True
    return False


def _send(sock: socket.socket, data: bytes, port: int) -> bool:
    """Send one input; an ICMP "port unreachable" left by an earlier datagram fails the next send: try again once."""
    for _ in range(2):
        try:
            sock.sendto(data, ("127.0.0.1", port))
            return True
        except ConnectionRefusedError:
            continue
        except OSError:
            return False
    return False


def _progress(log: Path) -> int:
    try:
        text = log.read_bytes()[-4000:].decode(errors="replace")
    except FileNotFoundError:
        return 0
    done = re.findall(r"\] (\d+)/\d+ slots", text)
    return int(done[-1]) if done else 0


def run_live(inputs: int = 100_000, seed: int = 0, followers: int = 2, slots: int = 30_000, finish_at: float = 0.7,
             max_rate: float = 4000.0, workdir: str | None = None, progress=print) -> LiveReport:
    """Fuzz a whole unsigned run's UDP ports (module docstring); returns the report."""
    from groundstation.lab.engine import run as run_engine
    from groundstation.record.results import write_results
    from mavwire.codec import Codec
    from swarm_scenario.load import dump_toml, scenario_from_table

    work = Path(workdir or tempfile.mkdtemp(prefix="swarm-livefuzz-"))
    work.mkdir(parents=True, exist_ok=True)
    plan = port_plan(followers)
    table = scenario_table(followers, slots, plan)
    sc = scenario_from_table(table, "<live fuzz>")
    (work / "run.toml").write_text(dump_toml(table))
    m = followers
    ports = {"emulator leader side": [plan["sim"]["api_local_base"] + i for i in range(m)],
             "emulator follower side": [plan["link"]["follower_remote_base"] + i for i in range(m)],
             "leader": [plan["sim"]["api_remote_base"] + i for i in range(m)]}
    rep = LiveReport(inputs, ports, sent={p: 0 for ps in ports.values() for p in ps}, slots=slots)
    progress(f"live fuzz: reference run in process ({slots} slots, M = {m}) in {work}")
    write_results(work / "reference", run_engine(sc), plots=False)
    g0 = time.monotonic()  # the inputs, made before the run: sending is then cheap and paced, not CPU-bound
    streams, checker = input_streams(sc, seed), Codec(0, 0)
    kind_of = {p: kind for kind, ps in ports.items() for p in ps}
    queued: dict[int, list[bytes]] = {}
    for p in rep.sent:
        rng = np.random.default_rng([seed, p - min(rep.sent)])
        queued[p] = [streams[kind_of[p]].next(rng) for _ in range(inputs)]
        for data in queued[p]:
            before = checker.stats.malformed
            if checker.decode(data) and checker.stats.malformed == before:
                rep.valid_frames += 1
    progress(f"live fuzz: {inputs * len(queued)} inputs made in {time.monotonic() - g0:.1f} s")

    log = work / "run.log"
    progress(f"live fuzz: swarm run (unsigned) on ports {plan}; {inputs} inputs per port")
    t0 = time.monotonic()
    with open(log, "wb") as fh:
        proc = subprocess.Popen([sys.executable, "-m", "groundstation.cli", "run", str(work / "run.toml"), "--ports",
                                 "scenario", "--out", str(work / "attacked"), "--no-plots"], stdout=fh,
                                stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 120  # every port bound (by the run: not ours to bind any more)
        while not all(_bound(p) for p in rep.sent) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        f0 = time.monotonic()
        total, sent = inputs * len(rep.sent), 0
        since, order = None, list(rep.sent)  # (when, slot) the slot rate is measured from
        while sent < total and proc.poll() is None:
            # pace: the rest before the run reaches finish_at of its slots, at the slot rate seen so far
            tick, done = time.monotonic(), _progress(log)
            if done < 50 or since is None or tick - since[0] < 1.0:  # (bring-up: no slot rate to go by yet)
                since = since or ((tick, done) if done >= 50 else None)
                rate = max_rate / 4
            else:
                rate_slots = (done - since[1]) / (tick - since[0])
                rate = min(max_rate, (total - sent) / max((finish_at * slots - done) / max(rate_slots, 1e-3), 1.0))
            n = max(1, int(rate * 0.05))  # this 50 ms, over all ports
            while n > 0 and sent < total:
                for port in order:
                    if rep.sent[port] >= inputs or n <= 0:
                        continue
                    data = queued[port][rep.sent[port]]
                    n -= 1
                    if not _send(sock, data, port):
                        rep.send_errors += 1
                        continue
                    rep.sent[port] += 1
                    sent += 1
            time.sleep(max(0.0, 0.05 - (time.monotonic() - tick)))
        sock.close()
        rep.fuzz_s = time.monotonic() - f0
        rep.slot_at_last_input = _progress(log)
        progress(f"live fuzz: {sent} inputs sent in {rep.fuzz_s:.1f} s, the run at slot {rep.slot_at_last_input}")
        if sent < total:
            rep.notes.append(f"the run ended before the fuzz did ({sent} of {total} inputs): give it more slots")
        rep.exit_code = proc.wait(timeout=3600)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    rep.run_s = time.monotonic() - t0
    try:
        summary = json.loads((work / "attacked" / "summary.json").read_text())
        rep.status = summary.get("status", "")
        rep.ignored = {k: int(v) for k, v in (summary.get("security") or {}).get("claims_ignored", {}).items()}
    except (OSError, ValueError) as exc:
        rep.notes.append(f"no summary: {exc}")
    for name in TABLES:
        a, b = work / "attacked" / name, work / "reference" / name
        rep.identical[name] = a.exists() and a.read_bytes() == b.read_bytes()
    return rep


def main(argv=None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="python -m fuzz --live", description=__doc__)
    p.add_argument("--live", action="store_true")
    p.add_argument("--inputs", type=int, default=100_000, help="inputs per port (default 100000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--followers", type=int, default=2, help="followers of the run (3 ports each)")
    p.add_argument("--slots", type=int, default=30_000, help="slots of the run: long enough to outlast the fuzz")
    p.add_argument("--max-rate", type=float, default=4000.0, help="datagrams per second in all, at most")
    p.add_argument("--workdir", help="where the runs go (default: a new temporary folder)")
    p.add_argument("--json", metavar="PATH", help="also write the report as JSON")
    a = p.parse_args(argv)
    rep = run_live(a.inputs, a.seed, a.followers, a.slots, max_rate=a.max_rate, workdir=a.workdir)
    for line in rep.lines():
        print(line, flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps(rep.__dict__, indent=1, default=str))
    return 0 if rep.ok else 1
