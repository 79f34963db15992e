"""``swarm sim``: run SITL followers, several in this process or one process each.

Processes this module starts, it stops: on Ctrl-C or SIGTERM every child gets SIGTERM, then SIGKILL after a
grace period, by PID; they also die with it (``PR_SET_PDEATHSIG``).  A child that dies takes only its own
follower with it: the others go on, and the exit status is 1 if any failed.
"""
from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import time

import numpy as np

from swarm_scenario.schema import Scenario
from swarm_scenario.validate import ScenarioError

from .host import build_host, parse_followers
from .udp_shell import UdpSim

GRACE_S = 3.0


def check_ports(scenario: Scenario, source: str) -> None:
    """Reject colliding port plans before anything binds."""
    problems = scenario.sim.port_problems(scenario.swarm.followers)
    if problems:
        raise ScenarioError([(source, f"sim.{k}", r) for k, r in problems])


def banner(scenario: Scenario, followers: list[int], out=sys.stdout) -> None:
    sim = scenario.sim
    for m in followers:
        i = m - 1
        line = (f"follower {m}: sysid {m} comp 1, {scenario.swarm.model} model, "
                f"api udp {sim.bind}:{sim.api_local_base + i} -> {sim.host}:{sim.api_remote_base + i}")
        if sim.gcs_link:
            line += f", gcs udp {sim.bind}:{sim.gcs_local_base + i} -> {sim.host}:{sim.gcs_remote_port}"
        print(line, file=out)
    out.flush()


def _neighbour_exchange(scenario: Scenario, followers: list[int]):
    """Zenoh neighbour states for the paper model when this process hosts only some followers."""
    from link.fabric import ZenohNeighbours, open_session

    from .paper_model import paper_setup

    session = open_session(scenario.zenoh)
    x0 = paper_setup(scenario, streams=()).x0
    return session, ZenohNeighbours(session, scenario.zenoh.prefix, x0, [m - 1 for m in followers])


async def _serve(scenario: Scenario, followers: list[int], duration: float | None, key: bytes | None) -> UdpSim:
    session = neighbours = None
    if scenario.swarm.model == "paper" and len(followers) < scenario.swarm.followers:
        session, neighbours = _neighbour_exchange(scenario, followers)
    try:
        sim = await _serve_with(scenario, followers, duration, neighbours, key)
        if neighbours is not None:
            sim.neighbour_stats = (neighbours.received, neighbours.malformed)
        return sim
    finally:
        if neighbours is not None:
            neighbours.close()
            session.close()


def _state_publisher(neighbours, followers: list[int]):
    def publish(slot: int, x) -> None:
        neighbours.publish(slot, x)

    return publish


async def _serve_with(scenario: Scenario, followers: list[int], duration: float | None, neighbours,
                      key: bytes | None) -> UdpSim:
    host = build_host(scenario, followers, neighbours=None if neighbours is None else neighbours.get, key=key)
    sim = UdpSim(host, scenario.sim, followers,
                 on_slot=None if neighbours is None else _state_publisher(neighbours, followers))
    try:
        await sim.open()
    except OSError as exc:
        sim.close()
        raise ScenarioError([("<sim>", "sim", f"cannot bind the followers' UDP ports ({exc}); another simulator "
                                              "or PX4 may be using them: choose other bases")]) from None
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    try:
        await sim.run_realtime(stop, duration)
    finally:
        sim.close()
    return sim


def report(host, followers: list[int], out=sys.stdout) -> None:
    """The followers' exit report: traffic, setpoints, commands, mode; with signing, its counters (one line each,
    then one ``signing-stats`` JSON line per follower, which ``swarm run`` gathers into summary.json)."""
    import json

    for k, m in enumerate(followers):
        core = host.cores[k]
        line = (f"follower {m}: {core.codec.stats.datagrams_in} datagrams in, {core.codec.stats.malformed} malformed, "
                f"{core.stats['setpoints']} setpoints, {core.stats['commands']} commands, "
                f"mode {core.status.mode.name}, {'armed' if core.status.armed else 'disarmed'}")
        sig = core.codec.signing
        if sig is not None:
            line += f"; signing: {sig.stats.line()}"
        print(line, file=out)
        if sig is not None:
            print("signing-stats " + json.dumps({"role": f"follower {m}", **sig.stats.as_dict()}), file=out)
    out.flush()


def run_in_process(scenario: Scenario, followers: list[int], duration: float | None, quiet: bool = False,
                   key: bytes | None = None) -> int:
    if not quiet:
        banner(scenario, followers)
    sim = asyncio.run(_serve(scenario, followers, duration, key))
    if not quiet:
        report(sim.host, followers)
        stats = getattr(sim, "neighbour_stats", None)
        if stats is not None:
            print(f"neighbour states received over zenoh: {stats[0]} ({stats[1]} malformed)")
    return 0


def run_one_process_each(scenario_path: str, overrides: list[str], followers: list[int],
                         duration: float | None) -> int:
    """One child process per follower; this process only supervises them."""
    children: dict[int, subprocess.Popen] = {}
    stopping = False
    from .host import free_tcp_port

    rendezvous = f"tcp/127.0.0.1:{free_tcp_port()}"  # the paper model's neighbour states meet here

    def stop_all(*_):
        nonlocal stopping
        stopping = True

    old = {s: signal.signal(s, stop_all) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        env = {**os.environ, "SWARM_PARENT_PID": str(os.getpid())}  # (they die with this supervisor)
        for m in followers:
            cmd = [sys.executable, "-m", "groundstation.cli", "sim", scenario_path, "--followers", str(m)]
            for o in overrides:
                cmd += ["--set", o]
            key = "zenoh.listen" if m == followers[0] else "zenoh.connect"
            cmd += ["--set", f'{key}=["{rendezvous}"]']
            if duration is not None:
                cmd += ["--duration", str(duration)]
            children[m] = subprocess.Popen(cmd, start_new_session=True, env=env)
        print(f"started {len(children)} follower processes: "
              + ", ".join(f"{m}: pid {p.pid}" for m, p in children.items()), flush=True)
        # one vehicle's process dying is that vehicle's failure, as with PX4 SITL instances: the others fly on
        ended: dict[int, int] = {}
        while not stopping and len(ended) < len(children):
            for m, p in children.items():
                code = p.poll()
                if code is not None and m not in ended:
                    ended[m] = code
                    if code != 0:
                        print(f"follower {m} (pid {p.pid}) exited with status {code}; the other followers go on",
                              file=sys.stderr, flush=True)
            time.sleep(0.1)
        return 1 if any(code != 0 for code in ended.values()) else 0
    finally:
        terminate(list(children.values()))
        for s, h in old.items():
            signal.signal(s, h)


def terminate(procs: list[subprocess.Popen], grace: float = GRACE_S) -> None:
    """SIGTERM every live process, then SIGKILL what is left after ``grace`` seconds; reap them all."""
    for p in procs:
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
    deadline = time.monotonic() + grace
    for p in procs:
        try:
            p.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait()


def run_distributed(scenario: Scenario, followers: list[int], quiet: bool = False, key: bytes | None = None) -> int:
    """Followers of a ``swarm run``: real time until the leader's start, then the Zenoh slot clock."""
    from link import fabric

    from .lockstep_shell import LockstepSim

    session = fabric.open_session(scenario.zenoh)
    neighbours = None
    if scenario.swarm.model == "paper" and len(followers) < scenario.swarm.followers:
        from link.fabric import ZenohNeighbours

        from .paper_model import paper_setup

        x0 = paper_setup(scenario, streams=()).x0
        neighbours = ZenohNeighbours(session, scenario.zenoh.prefix, x0, [m - 1 for m in followers],
                                     wait_s=scenario.run.lockstep_timeout_s)
    host = build_host(scenario, followers, neighbours=None if neighbours is None else neighbours.get, key=key)
    sim = LockstepSim(scenario, host, followers, session, neighbours)
    code = 0
    try:
        sim.open()
    except OSError as exc:
        print(f"sim: cannot bind the followers' UDP ports ({exc})", file=sys.stderr)
        sim.close()
        session.close()
        return 2
    stop = {"flag": False}

    def on_signal(*_):
        stop["flag"] = True
        sim.board.abort({"who": "sim", "reason": "interrupted by a signal"})

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    import threading

    udp = threading.Thread(target=sim.serve_udp, daemon=True)
    udp.start()
    if not quiet:
        banner(scenario, followers)
    try:
        sim.prerun()
        if scenario.run.clock == "lockstep":
            sim.run()
            print(sim.phases.report("sim"), flush=True)
        else:
            late = np.array(sim.run_realtime()) * 1e3
            if late.size:
                print(f"sim: slot steps late by p50 {np.percentile(late, 50):.3f} ms, p99 {np.percentile(late, 99):.3f}"
                      f" ms, max {late.max():.3f} ms; {int(np.sum(late > scenario.run.slot_ms))} steps more than a "
                      "slot late", flush=True)
        sim.board.wait_until(lambda: sim.board.get("done", 0) is not None, 30.0, "done from the leader", 0)
    except fabric.Aborted as exc:
        if not stop["flag"]:
            print(f"sim: {exc.msg['reason'] if exc.msg.get('kind') == 'lost' else exc}", file=sys.stderr)
        code = 130 if stop["flag"] else 3
    except (fabric.Missing, TimeoutError) as exc:
        dropped = sim.dropped(0.5) if sim.begun else None
        print(f"sim: {dropped or exc}", file=sys.stderr)
        if dropped is None:
            sim.abort(str(exc))
        code = 3
    finally:
        sim.close()
        if neighbours is not None:
            neighbours.close()
        session.close()
        with sim.lock:
            report(host, followers)
    return code


def main(args, scenario: Scenario, overrides: list[str]) -> int:
    from swarm_scenario.signing_key import load_key

    check_ports(scenario, args.scenario)
    key = load_key(scenario.signing, args.scenario)  # before anything binds: a missing key is a clear error
    try:
        followers = parse_followers(args.followers, scenario.swarm.followers)
    except ValueError as exc:
        raise ScenarioError([("--followers", args.followers or "", str(exc))]) from None
    if getattr(args, "distributed", False):
        return run_distributed(scenario, followers, quiet=args.quiet, key=key)
    if args.one_process_each and len(followers) > 1:
        return run_one_process_each(args.scenario, overrides, followers, args.duration)
    return run_in_process(scenario, followers, args.duration, quiet=args.quiet, key=key)
