"""``swarm run`` and ``swarm trace``: one scenario, distributed or in process, and its recorded draws."""
from __future__ import annotations

import json
import signal
import sys
from pathlib import Path

from swarm_scenario.validate import ScenarioError

from ..lab.references import print_run_references as _print_references
from ..record.report import print_summary as _print_summary, warn as _warn
from .common import EXIT_DIVERGED, EXIT_INTERRUPTED, _overrides, _progress_printer


def cmd_run(args) -> int:
    from swarm_scenario.load import is_sweep_file, load_scenario

    from ..lab.engine import run, save_trace
    from ..record.results import ResultsStream, default_folder

    overrides = _overrides(args)
    scenario = load_scenario(args.scenario, overrides)
    if is_sweep_file(args.scenario):
        print(f"note: {args.scenario} is a sweep file; running its base scenario (`swarm sweep` runs the sweep)",
              file=sys.stderr)
    if args.view and args.in_process:
        raise ScenarioError([("--view", "", "the live view follows a distributed run's fabric; an in-process run "
                                            "has none: drop --in-process, or run it and then `swarm view FOLDER`")])
    if not 0 <= args.view_port <= 65535:
        raise ScenarioError([("--view-port", "", f"{args.view_port} is not a port number (0..65535)")])
    if not args.in_process:
        if args.record_trace is not None:
            raise ScenarioError([("--record-trace", "", "traces are recorded by the in-process engine: add "
                                                        "--in-process (replaying a trace works both ways)")])
        from ..launcher import run_distributed

        code, folder = run_distributed(scenario, args.scenario, overrides, Path(args.out) if args.out else None,
                                       args.results_root, one_process_each=args.one_process_each,
                                       ports=args.ports, progress=not args.quiet, plots=not args.no_plots,
                                       view_port=args.view_port if args.view else None)
        summary = json.loads((folder / "summary.json").read_text())
        _print_summary(summary)
        _print_references(scenario, summary)
        print(f"results: {folder}")
        if not args.no_plots:
            print(f"plots:   {folder / 'error_cost.png'}, {folder / 'delta.png'}, {folder / 'power.png'}")
        print(f"tlogs:   {folder / 'tlogs'}")
        _warn(summary)
        return EXIT_DIVERGED if code == 0 and summary["status"] == "diverged" else code
    folder = Path(args.out) if args.out else default_folder(args.results_root, scenario.run.name)
    stream = ResultsStream(folder, scenario, engine="in-process")
    from link.fabric import SignalFlag

    stop = SignalFlag()  # (set from a signal handler: no lock)

    def on_signal(*_):  # SIGINT and SIGTERM alike: before the slots start, stop now; then end the run cleanly
        if stream.log is None:
            raise KeyboardInterrupt
        stop.set()

    old = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            result = run(scenario, record=args.record_trace is not None, stream=stream, stop=stop,
                         progress=None if args.quiet else _progress_printer(scenario.run.slots))
        except Exception as exc:
            stream.fail(f"{type(exc).__name__}: {exc}")
            raise
        if not args.quiet:
            print(file=sys.stderr)
        stream.finish(result, plots=not args.no_plots)  # a signal now only sets ``stop``: the folder completes
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
    if args.record_trace is not None:
        save_trace(result, args.record_trace)
    _print_summary(result.summary)
    _print_references(scenario, result.summary)
    print(f"results: {folder}")
    if not args.no_plots:
        print(f"plots:   {folder / 'error_cost.png'}, {folder / 'delta.png'}, {folder / 'power.png'}")
    if args.record_trace is not None:
        print(f"trace:   {args.record_trace}")
    _warn(result.summary)
    return {"interrupted": EXIT_INTERRUPTED, "diverged": EXIT_DIVERGED}.get(result.summary["status"], 0)


def cmd_trace_record(args) -> int:
    from swarm_scenario.load import load_scenario

    from ..lab.engine import run, save_trace

    scenario = load_scenario(args.scenario, _overrides(args))
    result = run(scenario, record=True)
    save_trace(result, args.output)
    print(f"trace: {args.output} ({result.log.completed} slots, status {result.summary['status']})")
    return 0


def cmd_trace_info(args) -> int:
    from swarm_scenario.trace import read_trace

    t = read_trace(args.trace)
    print(json.dumps({"path": t.path, "followers": t.followers, "n_t": t.n_t, "slots": t.slots, "meta": t.meta},
                     indent=2))
    return 0
