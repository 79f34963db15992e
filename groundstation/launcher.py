"""``swarm run``: followers, channel emulator and leader as separate processes, and the results they make.

The launcher

1. picks a port plan on free loopback ports (so two runs on one machine never collide) and a Zenoh
   prefix of its own, and opens the first Zenoh peer (listening on a free port; the children connect
   to it - peer to peer, no router, no multicast);
2. starts ``swarm sim --distributed`` (all followers in one process, or one each), ``swarm link`` and
   ``swarm leader`` as child processes in their own sessions;
3. gathers the run's metrics from Zenoh (:class:`~groundstation.collector.Collector`), writes them to
   the results folder as slots complete (:class:`~groundstation.record.results.ResultsStream`) and shows progress;
4. when the leader is done - or any child fails (in lockstep with ``run.lockstep_drop_followers`` a follower
   process that dies does not: the leader goes on without it), or Ctrl-C / SIGTERM arrives - stops every child it
   started (SIGTERM, then SIGKILL after a grace period, by PID) and completes the results folder of the
   in-process engine's format: complete, or partial and marked so (``summary.json`` ``status``).  If the
   launcher itself is killed, the folder keeps the slots written so far and a ``status.json`` saying
   running (``swarm report FOLDER``).

Port plan (instance i = m - 1): the leader listens on L + i, the emulator's leader side binds L + 100 + i
(where PX4 instance i would send from), the followers send to F + i (the emulator's follower side) from
F + 100 + i.  ``--ports scenario`` uses the scenario's ports instead (e.g. PX4's standard ones).

Secure by default (``run.secure``): the launcher makes a fresh signing key and Zenoh credentials for the run
(:mod:`groundstation.secrets`), hands their paths to every child (``--set``) and opens its own session with the
credentials, so that a process that is not part of the run can neither join its fabric nor talk MAVLink to its
processes; the folder that holds them is removed when the run ends.  ``run.secure = false`` runs unsigned on an
open loopback fabric.  The children die with the launcher: each sets ``PR_SET_PDEATHSIG`` (SIGTERM) at start
(``SWARM_PARENT_PID``, :func:`groundstation.cli.die_with_parent`), so a launcher killed outright leaves no
process running unobserved.

MAVLink signing with the scenario's own key (``[signing]``): the launcher checks the key before it starts anything (a missing or bad key
file or environment variable is an error naming the key, and no process starts); the children read the key
themselves, from the same file or from the environment they inherit - it never crosses a command line, a log
or the results.  Each child's exit report has ``signing-stats`` lines; ``summary.json`` gathers them under
``signing`` (where the key came from, never the key, and every endpoint's counters).
"""
from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from link import fabric
from swarm_scenario.schema import Scenario
from swarm_scenario.validate import ScenarioError
from swarm_sim.host import free_tcp_port, free_tcp_ports, free_udp_block
from swarm_sim.paper_model import paper_setup
from swarm_sim.runner import terminate

from . import secrets
from .collector import Collector
from .record.results import ResultsStream, default_folder


@dataclass
class Child:
    name: str
    proc: subprocess.Popen
    log: Path

    def tail(self, lines: int = 5) -> str:
        try:
            text = self.log.read_text(errors="replace").strip().splitlines()
        except FileNotFoundError:
            return ""
        return "\n".join("    " + ln for ln in text[-lines:])


def plan(scenario: Scenario, ports: str, folder: Path) -> tuple[list[str], dict[str, list[str]], str]:
    """Common overrides, per-child overrides, and the Zenoh endpoint the launcher listens on."""
    m = scenario.swarm.followers
    rng = random.Random(os.getpid() ^ time.time_ns())
    zport = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    prefix = f"{scenario.zenoh.prefix}/{scenario.run.name}-{os.getpid()}-{rng.randrange(1 << 30):x}"
    common = [f'zenoh.prefix="{prefix}"']  # (each child's zenoh.listen and zenoh.connect: run_distributed)
    if ports == "scenario":
        lr, ll = scenario.sim.api_remote_base, scenario.sim.api_local_base
        fr, fl = scenario.link.follower_remote_base, scenario.link.follower_local_base
    else:
        lr = free_udp_block([i for i in range(m)] + [100 + i for i in range(m)], rng)
        ll = lr + 100
        fr = free_udp_block([i for i in range(m)] + [100 + i for i in range(m)], rng)
        fl = fr + 100
    leader_side = [f"sim.api_remote_base={lr}", f"sim.api_local_base={ll}"]
    follower_side = [f"link.follower_remote_base={fr}", f"link.follower_local_base={fl}"]
    per = {
        "sim": [f"sim.api_remote_base={fr}", f"sim.api_local_base={fl}", "sim.gcs_link=false"],
        "link": leader_side + follower_side,
        "leader": leader_side,
    }
    return common, per, endpoint


def _stats_lines(children: list[Child], prefix: str):
    """The JSON objects of the children's log lines that start with ``prefix`` (a line that is not one is skipped)."""
    for c in children:
        try:
            lines = c.log.read_text(errors="replace").splitlines()
        except FileNotFoundError:
            continue
        for ln in lines:
            if ln.startswith(prefix):
                try:
                    entry = json.loads(ln[len(prefix):])
                except ValueError:
                    continue
                if isinstance(entry, dict):
                    yield entry


def signing_counters(children: list[Child]) -> dict[str, dict]:
    """The ``signing-stats`` lines of the children's logs: {role: counters}."""
    out: dict[str, dict] = {}
    for entry in _stats_lines(children, "signing-stats "):
        try:
            role = str(entry.pop("role"))
            out[role] = {k: int(v) for k, v in entry.items()}
        except (ValueError, KeyError, TypeError, AttributeError):
            continue
    return out


def _signing_summary(scenario: Scenario, children: list[Child]) -> dict:
    sg = scenario.signing
    counters = signing_counters(children)
    rejected = {role: sum(c.get(k, 0) for k in ("unsigned_rejected", "bad_signature", "replayed", "stale"))
                for role, c in counters.items()}
    source = (f"file {sg.key_file}" if sg.key_file else f"environment {sg.key_env}") if sg.enabled else \
        "a key made for this run (run.secure)"
    return {"enabled": True, "key_source": source, "require_signed": sg.require_signed, "rejected": rejected,
            "counters": counters}


def _security(scenario: Scenario, claims: dict[str, int]) -> dict:
    """summary.json ``security``: how the run kept others out, and what it ignored."""
    z, sg = scenario.zenoh, scenario.signing
    if not scenario.run.secure:
        return {"secure": False, "signing": "scenario key" if sg.enabled else "off",
                "zenoh": "scenario credentials" if z.user or z.credentials_file else "open", "claims_ignored": claims}
    return {"secure": True, "signing": "scenario key" if sg.enabled else "key made for this run",
            "zenoh": "scenario credentials" if z.user or z.credentials_file else "credentials made for this run",
            "claims_ignored": claims}


def claims_counters(children: list[Child]) -> dict[str, int]:
    """The ``claims-stats`` lines of the children's logs: {role: datagrams claiming a peer from elsewhere, ignored}."""
    out: dict[str, int] = {}
    for entry in _stats_lines(children, "claims-stats "):
        try:
            out[str(entry["role"])] = int(entry["ignored"])
        except (ValueError, KeyError, TypeError):
            continue
    return out


def _exit_text(code: int) -> str:
    if code < 0:
        try:
            return f"was killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"was killed by signal {-code}"
    return f"exited with status {code}"


def _failure(died: list[Child], leader: Child) -> str:
    """Why the run stopped: the first child that died, then the leader's own reason (its log's ``stopped-because``
    line) if it has exited with an error - e.g. "sim (pid 12) was killed by SIGKILL; then the leader (pid 14) exited
    with status 3: every follower is lost: ...", not "the leader exited with status 3" when the leader only
    reported another's death."""
    parts = [f"{c.name} (pid {c.proc.pid}) {_exit_text(c.proc.returncode)}" for c in died[:1]]
    if leader.proc.poll() not in (None, 0):
        reason = None
        try:
            for ln in leader.log.read_text(errors="replace").splitlines():
                if ln.startswith("stopped-because "):
                    try:
                        reason = str(json.loads(ln[len("stopped-because "):]))
                    except ValueError:
                        pass
        except FileNotFoundError:
            pass
        parts.append(f"the leader (pid {leader.proc.pid}) {_exit_text(leader.proc.returncode)}"
                     + (f": {reason}" if reason else ""))
    return "; then ".join(parts) or "a process of the run failed"


def _spawn(name: str, args: list[str], folder: Path) -> Child:
    log = folder / "logs" / f"{name}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    fh = open(log, "wb")
    # its own session (Ctrl-C on the terminal reaches the launcher, which stops the children in order), and it dies
    # with the launcher (cli.die_with_parent)
    env = {**os.environ, "SWARM_PARENT_PID": str(os.getpid())}
    proc = subprocess.Popen([sys.executable, "-m", "groundstation.cli", *args], stdout=fh, stderr=subprocess.STDOUT,
                            start_new_session=True, env=env)
    fh.close()
    return Child(name, proc, log)


#: How long ``swarm run --view`` waits for the page to be up before it starts the run's processes.
VIEW_START_S = 30.0


def _start_view(scenario_path: str, overrides: list[str], listen: str, connect: str, port: int,
                folder: Path) -> Child:
    """``swarm view`` of this run (its prefix and credentials), listening for the run's processes on ``listen``;
    prints the page's URL once it answers.  A view that does not come up is said and the run goes on without it."""
    from .view.server import READY

    args = ["view", scenario_path, "--port", str(port)]
    for o in overrides + [f"zenoh.listen={json.dumps([listen])}", f"zenoh.connect={json.dumps([connect])}"]:
        args += ["--set", o]
    view = _spawn("view", args, folder)
    deadline = time.monotonic() + VIEW_START_S
    while time.monotonic() < deadline and view.proc.poll() is None:
        try:
            for line in view.log.read_text(errors="replace").splitlines():
                if line.startswith(READY):
                    print(line + "  (stops with the run; swarm view " + str(folder) + " shows it afterwards)",
                          flush=True)
                    return view
        except FileNotFoundError:
            pass
        time.sleep(0.1)
    print(f"swarm view did not come up in {VIEW_START_S:.0f} s (log: {view.log}); running without it:\n"
          + view.tail(), file=sys.stderr, flush=True)
    terminate([view.proc])
    return None


def run_distributed(scenario: Scenario, scenario_path: str, overrides: list[str], folder: Path | None,
                    results_root: str, one_process_each: bool = False, ports: str = "auto",
                    progress: bool = True, plots: bool = True, view_port: int | None = None) -> tuple[int, Path]:
    """Run a scenario as separate processes; returns (exit status, results folder).  With ``view_port`` (0: a
    free one), ``swarm view`` runs beside them (:func:`_start_view`)."""
    from dataclasses import replace

    from swarm_scenario.signing_key import load_key

    load_key(scenario.signing, scenario_path)  # a missing or bad key stops the run before any process starts
    protocols = scenario.zenoh.protocols
    if protocols is not None and "tcp" not in protocols:
        raise ScenarioError([(scenario_path, "zenoh.protocols", f"{list(protocols)} refuses tcp, but swarm run joins "
                              "its processes over tcp on loopback; across hosts start them one by one "
                              "(docs/deploy.md)")])
    folder = folder or default_folder(results_root, scenario.run.name)
    folder.mkdir(parents=True, exist_ok=True)
    common, per, endpoint = plan(scenario, ports, folder)
    prefix = common[0].split("=", 1)[1].strip('"')
    sc = replace(scenario, zenoh=replace(scenario.zenoh, prefix=prefix))
    run_secrets, zc = None, sc.zenoh
    if scenario.run.secure:
        secrets.remove_stale()
        run_secrets = secrets.make()
        signing_sets, zenoh_sets = secrets.overrides(scenario, run_secrets)
        common += signing_sets + zenoh_sets
        if zenoh_sets:  # the collector's session presents the same credentials (sc, written to the results, not)
            zc = replace(zc, user=secrets.USER, password_file=str(run_secrets.password_file),
                         credentials_file=str(run_secrets.credentials_file))
    signed = scenario.signing.enabled or scenario.run.secure
    session = None
    try:
        session = fabric.open_session(zc, listen=[endpoint], connect=[])  # (restrict_keys: this run's prefix)
        ps = paper_setup(sc, streams=())
        collector = Collector(sc, session, ps.model, ps.x0, ps.r0, ps.trace_path,
                              stream=ResultsStream(folder, sc, engine="distributed"))
        control = fabric.reliable_publisher(session, f"{prefix}/control")
    except BaseException:
        if session is not None:
            session.close()
        secrets.remove(run_secrets)
        raise

    # Every child listens on a port of its own and connects to the collector and to every child started before
    # it: all links between the processes are asked for, and retried until they come up (a link left to Zenoh's
    # gossip is tried once: seen failing, across hosts in CI and once here with passwords; docs/deploy.md)
    n_children = (scenario.swarm.followers if one_process_each else 1) + 2
    mesh = [f"tcp/127.0.0.1:{p}" for p in free_tcp_ports(n_children + 1, random.Random(os.getpid() ^ time.time_ns()))]
    view_ep = mesh.pop()  # (the view's, if any: it connects to the collector, and every child connects to it)
    view = None
    if view_port is not None:
        try:
            view = _start_view(scenario_path, overrides + common, view_ep, endpoint, view_port, folder)
        except BaseException:
            collector.close()
            session.close()
            secrets.remove(run_secrets)
            raise
    seen = [endpoint] + ([view_ep] if view is not None else [])

    def sets(name: str) -> list[str]:
        i = len(children)  # (this child's place in the start order)
        own = [f"zenoh.listen={json.dumps([mesh[i]])}", f"zenoh.connect={json.dumps([*seen, *mesh[:i]])}"]
        out = []
        for o in overrides + common + per[name] + own:
            out += ["--set", o]
        return out

    children: list[Child] = []
    status, code, failure = "completed", 0, None
    interrupted = {"flag": False}

    def on_signal(*_):
        interrupted["flag"] = True

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    started = time.monotonic()
    try:
        if one_process_each:
            for m in range(1, scenario.swarm.followers + 1):
                children.append(_spawn(f"sim-{m}", ["sim", scenario_path, "--distributed", "--quiet",
                                                     "--followers", str(m), *sets("sim")], folder))
        else:
            children.append(_spawn("sim", ["sim", scenario_path, "--distributed", "--quiet", *sets("sim")], folder))
        children.append(_spawn("link", ["link", scenario_path, *sets("link")], folder))
        leader = _spawn("leader", ["leader", scenario_path, "--tlog-dir", str(folder / "tlogs"), *sets("leader")],
                        folder)
        children.append(leader)
        print(f"run {scenario.run.name}: {len(children)} processes ("
              + ", ".join(f"{c.name} pid {c.proc.pid}" for c in children) + f"), logs in {folder / 'logs'}; "
              + ("secure (run.secure)" if scenario.run.secure else
                 "unsigned, open loopback fabric (run.secure = false)"), flush=True)
        total = scenario.run.slots
        shown = -1
        # lockstep with run.lockstep_drop_followers: a dead follower process is the leader's to handle (it goes
        # on without those followers, or stops the run when none is left); the emulator's death still ends it
        drop = scenario.run.clock == "lockstep" and scenario.run.lockstep_drop_followers
        reported = set()
        died: list[Child] = []  # children other than the leader that failed, in the order seen
        while True:
            if interrupted["flag"]:
                status, code, failure = "interrupted", 130, "interrupted"
                break
            dead = [c for c in children if c.proc.poll() is not None]
            died += [c for c in dead if c not in died and c is not leader and c.proc.returncode != 0]
            if leader in dead:
                if leader.proc.returncode != 0:
                    status, code = "failed", 3
                    failure = _failure(died, leader)
                break
            bad = [c for c in dead if c.proc.returncode != 0 and not (drop and c.name.startswith("sim"))]
            if bad:  # a follower process or the emulator failed (exiting 0 after the leader's done is fine)
                wait_until = time.monotonic() + 2.0  # the leader usually says why in a moment: wait for its reason
                while leader.proc.poll() is None and time.monotonic() < wait_until:
                    time.sleep(0.05)
                status, code = "failed", 3
                failure = _failure(died, leader)
                break
            for c in dead:
                if c.name.startswith("sim") and c.proc.returncode != 0 and c.name not in reported:
                    reported.add(c.name)
                    sys.stderr.write(f"\r{c.name} (pid {c.proc.pid}) {_exit_text(c.proc.returncode)}; the leader goes "
                                     "on without its followers while others are left (run.lockstep_drop_followers)\n")
            if progress and collector.completed != shown:
                shown = collector.completed
                width = 30
                k = int(width * shown / max(total, 1))
                sys.stderr.write(f"\r[{'#' * k}{'.' * (width - k)}] {shown}/{total} slots")
                sys.stderr.flush()
            collector.tick()
            time.sleep(0.05)
        if status == "completed":
            collector.wait_for(total, 5.0)
            if collector.stopped:
                status = "diverged"
            elif collector.completed < total:
                status, code = "failed", 3
                failure = f"the leader finished but only {collector.completed} of {total} slots were reported"
    finally:
        if progress:
            sys.stderr.write("\n")
        if failure is not None:
            collector.stopping()  # (what the processes report while they stop is not the run's: no more losses)
            control.put(fabric.encode_control("abort", who="launcher", reason=failure))
        # the others finish on the leader's "done"; give them a moment, then stop what is left
        deadline = time.monotonic() + (3.0 if failure is None else 0.5)
        while time.monotonic() < deadline and any(c.proc.poll() is None for c in children):
            time.sleep(0.05)
        terminate([c.proc for c in children] + ([view.proc] if view is not None else []))
        signing = _signing_summary(scenario, children) if signed else None
        if failure is not None:
            print(f"run stopped: {failure}", file=sys.stderr)
            refused = {role: n for role, n in (signing or {}).get("rejected", {}).items() if n}
            if refused:
                print("  signing rejected frames: " + ", ".join(f"{role} {n}" for role, n in refused.items())
                      + " (counters in summary.json; another key, or a process without signing?)", file=sys.stderr)
            for c in children:
                if c.tail():
                    print(f"  {c.name} (exit {c.proc.returncode}):\n{c.tail()}", file=sys.stderr)
        result = collector.result(status)
        result.summary["processes"] = {c.name: {"pid": c.proc.pid, "exit": c.proc.returncode} for c in children}
        result.summary["wall_time_s"] = time.monotonic() - started
        if failure is not None:
            result.summary["stopped_because"] = failure
        if signing is not None:
            result.summary["signing"] = signing
        result.summary["security"] = _security(scenario, claims_counters(children))
        collector.close()
        control.undeclare()
        session.close()
        secrets.remove(run_secrets)
        collector.finish(result, plots=plots)  # (a signal now only sets the flag: the folder completes)
        for s, h in old.items():
            signal.signal(s, h)
    return code, folder
