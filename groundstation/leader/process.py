"""``swarm leader``: the leader process put together, and its entry point (:func:`main`)."""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from link import fabric
from swarm_scenario.schema import Scenario

from . import flight as leader_flight
from .base import LeaderBase
from .bringup import BringUp
from .flight import SetupError
from .lockstep import LockstepRun
from .realtime import RealtimeRun
from .vehicles import VehicleRun


class LeaderProcess(LockstepRun, RealtimeRun, VehicleRun, BringUp, LeaderBase):
    """The leader process: the shared core (:mod:`.base`), the bring-up (:mod:`.bringup`) and one run mode per
    clock: :meth:`run_lockstep` (:mod:`.lockstep`), :meth:`run_realtime` (:mod:`.realtime`) and
    :meth:`run_vehicles` (:mod:`.vehicles`)."""


def main(args, scenario: Scenario) -> int:
    """``swarm leader``: bring the followers up, run the slots, stop; results via ``--out``.

    Followers of the paper model run on the slot clock of the simulators (Zenoh); followers that fly
    run on their own clock: preflight, takeoff, :meth:`LeaderProcess.run_vehicles`, and the exit action
    (land / hold) whatever ends the run.  Zenoh is opened only when something speaks it: the
    simulators' clock, or the emulator's CSI (``channel.medium = "mimo"``).
    """
    import signal

    from swarm_scenario.signing_key import load_key

    from ..collector import Collector
    from ..record.results import ResultsStream

    key = load_key(scenario.signing, args.scenario)  # before anything opens: a missing key is a clear error
    flying = leader_flight.flies(scenario)
    out_dir = Path(args.out) if args.out else None
    tlog_dir = Path(args.tlog_dir) if args.tlog_dir else (out_dir / "tlogs" if out_dir else None)
    if tlog_dir:
        tlog_dir.mkdir(parents=True, exist_ok=True)
    urls = list(args.connect) if getattr(args, "connect", None) else None
    if urls:
        from ..connections import parse_url

        for url in urls:
            parse_url(url)  # a bad URL is a ScenarioError naming it, before anything opens
    session = fabric.open_session(scenario.zenoh) if (not flying or scenario.channel.medium != "direct") else None
    leader = LeaderProcess(scenario, session, tlog_dir, urls=urls, key=key)
    try:
        leader.open()
    except OSError as exc:
        leader.close()
        if session is not None:
            session.close()
        print(f"error: cannot open the leader's MAVLink connections ({exc})", file=sys.stderr)
        return 2
    collector = None
    if out_dir is not None and not flying:  # the results folder fills as slots complete
        ps = leader.setup
        collector = Collector(scenario, session, ps.model, ps.x0, ps.r0, ps.trace_path,
                              stream=ResultsStream(out_dir, scenario, engine="distributed"))
    elif out_dir is not None:
        leader.stream = ResultsStream(out_dir, scenario, engine="vehicles")
    interrupted = fabric.SignalFlag()
    on_signal = interrupted.handler(lambda: leader.board.abort({"who": "leader", "reason": "interrupted by a signal"}))
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    leader.start_udp()
    status, code, log, started, report = "completed", 0, None, time.perf_counter(), None
    farewell = ("done", None)  # what the other processes hear at the end: done, or abort with a reason
    failure = None  # why the run stopped early (summary.json "stopped_because", as swarm run writes it)
    try:
        leader.discover()
        if flying and scenario.channel.medium != "direct":
            leader_flight.require_emulator(leader, scenario.leader.connection.discovery_timeout_s)
        if flying and scenario.leader.flight.preflight:
            leader_flight.preflight(leader, scenario.leader.connection.discovery_timeout_s)
        leader.bring_up()
        altitude = leader_flight.takeoff_altitude(scenario)
        if flying and altitude > 0:
            leader_flight.takeoff(leader, altitude, scenario.leader.flight.takeoff_timeout_s)
        started = time.perf_counter()
        if flying:
            status, log = leader.run_vehicles(scenario.run.slots)
        elif scenario.run.clock == "lockstep":
            status = leader.run_lockstep(scenario.run.slots)
            print(leader.phases.report("leader"), file=leader.out, flush=True)
        else:
            status = leader.run_realtime(scenario.run.slots)
        if scenario.run.clock == "realtime" or flying:
            print(f"leader: {leader.stale} slots decided on stale inputs", file=leader.out, flush=True)
    except (SetupError, fabric.Missing) as exc:
        print(f"leader: {exc}", file=sys.stderr, flush=True)
        farewell = ("abort", str(exc))
        status, code, failure = "failed", 3, str(exc)
    except fabric.Aborted as exc:
        if interrupted.is_set():
            farewell = ("abort", "interrupted by a signal")
            status, code = "interrupted", 130
        else:
            print(f"leader: {exc}", file=sys.stderr, flush=True)
            farewell = (None, None)  # someone else aborted: everyone knows
            status, code, failure = "failed", 3, str(exc)
    finally:
        if flying:  # before the farewell: an emulator in front of the vehicles forwards the landing
            action = leader_flight.exit_action(scenario)
            print(f"leader: run {status}; exit action: {action}", file=leader.out, flush=True)
            report = leader_flight.leave(leader, action, scenario.leader.flight.exit_timeout_s)
            if status in ("completed", "interrupted"):
                for fault in leader.flight_faults(action, report):
                    print(f"leader: FAULT: {fault}", file=sys.stderr, flush=True)
                if status == "completed" and leader.faults:
                    print(f"leader: the run completed its slots, but with {len(leader.faults)} vehicle fault(s)"
                          " (summary.json vehicles.faults)", file=sys.stderr, flush=True)
                    code = 4
        if session is not None and farewell[0] == "done":
            leader.done()
        elif session is not None and farewell[0] == "abort":
            leader.abort(farewell[1])
        if collector is not None:
            collector.wait_for(len(leader.decisions), 2.0)
            result = collector.result(status)
            if failure is not None:
                result.summary["stopped_because"] = failure
            collector.close()
            collector.finish(result, plots=not getattr(args, "no_plots", False))
            print(f"results: {out_dir}", flush=True)
        elif out_dir is not None and flying:
            result = leader.vehicle_result(status, log or leader.vehicle_log, report, time.perf_counter() - started)
            if failure is not None:
                result.summary["stopped_because"] = failure
            leader.stream.finish(result, plots=not getattr(args, "no_plots", False))
            if getattr(leader, "watch", None) is not None:
                from swarm_scenario.files import atomic_write

                atomic_write(out_dir / "vehicles.csv", leader.watch.csv())
            print(f"results: {out_dir}", flush=True)
        leader.close()
        if failure is not None:  # (swarm run's summary.json stopped_because)
            print("stopped-because " + json.dumps(failure), file=leader.out, flush=True)
        leader.report_claims()
        leader.report_signing()
        if session is not None:
            session.close()
    return code
