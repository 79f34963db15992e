"""The ``swarm`` command line: run scenarios, sweep them, record and inspect traces, check files."""
from __future__ import annotations

import argparse
import json
import os
import signal
import sys
from pathlib import Path

from swarm_scenario.validate import ScenarioError

EXIT_BAD_INPUT = 2
EXIT_DIVERGED = 4
EXIT_INTERRUPTED = 130


def _overrides(args) -> list[str]:
    out = list(getattr(args, "set", None) or [])
    for flag, key in (("policy", "leader.policy"), ("seed", "run.seed"), ("slots", "run.slots")):
        v = getattr(args, flag, None)
        if v is not None:
            out.append(f"{key}={json.dumps(v)}")
    replay = getattr(args, "replay", None)
    if replay is not None:
        out.append(f"replay.trace={json.dumps(str(Path(replay).resolve()))}")
    return out


def _num(v, fmt: str = ".4g") -> str:
    """A summary number (summary.json has null where a diverged run left NaN)."""
    return "n/a" if v is None else format(v, fmt)


def _print_summary(s: dict, out=None) -> None:
    out = out or sys.stdout
    print(f"scenario {s['scenario']}  policy {s['policy']}  seed {s['seed']}  M {s['followers']}  N_t {s['n_t']}",
          file=out)
    if s["status"] == "diverged":
        d = s["divergence"]
        g = d["growth_db_per_slot"]
        print(f"  DIVERGED at slot {d['at_slot']} (error cost > {d['threshold']:.3g})"
              + (f", growing {g:+.3f} dB/slot" if g is not None else ""), file=out)
    else:
        avg = s["average_error_cost"]
        print(f"  {s['status']}: {s['slots_completed']} slots, average error cost "
              + (f"{avg:.6g}" if avg is not None else "n/a"), file=out)
    p = s["power"]
    print(f"  transmission rate {_num(s['transmission_rate_mean'], '.3f')}, average power {_num(p['average_w'])} W"
          + (f" ({p['average_dbw']:.2f} dBW)" if p["average_dbw"] is not None else "")
          + f", peak {_num(p['peak_w'])} W", file=out)
    t3 = s["theorem3"]
    if t3["value_max"] is not None:
        print(f"  Theorem 3 value in [{t3['value_min']:.3g}, {t3['value_max']:.3g}] vs 1/alpha = "
              f"{t3['inverse_alpha']:.3g}: condition held in {t3['slots_condition_held']} slots"
              + (" (it cannot for M >= 2: docs/paper-notes.md)" if s["followers"] >= 2 else ""), file=out)


def _print_references(scenario, summary: dict) -> None:
    """``run.references``: always-transmit and idle on the same draws, beside the run (:mod:`.references`)."""
    if scenario.run.references and summary["status"] in ("completed", "diverged"):
        from .references import print_references, run_references

        print_references(summary, run_references(scenario))


def cmd_run(args) -> int:
    from swarm_scenario.load import is_sweep_file, load_scenario

    from .engine import run, save_trace
    from .results import ResultsStream, default_folder

    overrides = _overrides(args)
    scenario = load_scenario(args.scenario, overrides)
    if is_sweep_file(args.scenario):
        print(f"note: {args.scenario} is a sweep file; running its base scenario (`swarm sweep` runs the sweep)",
              file=sys.stderr)
    if not args.in_process:
        if args.record_trace is not None:
            raise ScenarioError([("--record-trace", "", "traces are recorded by the in-process engine: add "
                                                        "--in-process (replaying a trace works both ways)")])
        from .launcher import run_distributed

        code, folder = run_distributed(scenario, args.scenario, overrides, Path(args.out) if args.out else None,
                                       args.results_root, one_process_each=args.one_process_each,
                                       ports=args.ports, progress=not args.quiet, plots=not args.no_plots)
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


def _warn(s: dict, out=None) -> None:
    """What the console summary must not let pass quietly: a diverged run, real-time slots that missed their
    deadline (stderr)."""
    out = out or sys.stderr
    if s.get("status") == "diverged":
        d = s.get("divergence") or {}
        print(f"warning: the run diverged at slot {d.get('at_slot')} (error cost above {_num(d.get('threshold'), '.3g')}):"
              f" it stopped there (exit status {EXIT_DIVERGED})", file=out)
    timing = s.get("timing") or {}
    missed, n = int(timing.get("deadline_misses") or 0), int(s.get("slots_completed") or 0)
    if missed:
        print(f"warning: {missed} of {n} slots missed their deadline (the leader's decision went out after the slot"
              " ended)" + ("; run.slot_ms is too short for this machine" if missed * 10 > n else ""), file=out)


def _progress_printer(total: int):
    def show(done: int) -> None:
        width = 30
        k = int(width * done / total)
        sys.stderr.write(f"\r[{'#' * k}{'.' * (width - k)}] {done}/{total} slots")
        sys.stderr.flush()

    return show


def cmd_sweep(args) -> int:
    from swarm_scenario.load import file_kind

    from .results import default_folder
    from .sweep import build_points, execute

    if file_kind(args.sweep) == "tradeoff":
        return _tradeoff(args)
    sw, points = build_points(args.sweep, _overrides(args), seeds=args.seeds)
    folder = Path(args.out) if args.out else default_folder(args.results_root, sw.name)
    jobs = args.jobs if args.jobs is not None else (os.cpu_count() or 1)
    print(f"sweep {sw.name}: {len(points)} runs ({len(sw.values)} values x {len(sw.policies)} policies x "
          f"{len(points) // max(1, len(sw.values) * len(sw.policies))} seeds), {jobs} jobs -> {folder}")
    rows, complete = execute(points, folder, jobs, progress=not args.quiet)
    _report(sw, rows, folder, complete)
    return 0 if complete else EXIT_INTERRUPTED


def _tradeoff(args) -> int:
    from . import tradeoff
    from .results import default_folder
    from .sweep import execute

    cfg, points = tradeoff.build_points(args.sweep, _overrides(args), seeds=args.seeds)
    folder = Path(args.out) if args.out else default_folder(args.results_root, cfg.name)
    jobs = args.jobs if args.jobs is not None else (os.cpu_count() or 1)
    print(f"trade-off {cfg.name}: {len(points)} runs ({len(cfg.series)} series), {jobs} jobs -> {folder}")
    rows, complete = execute(points, folder, jobs, progress=not args.quiet, fields=tradeoff.FIELDS)
    print(tradeoff.report(cfg, rows, folder, complete))
    print(f"csv:    {folder / 'sweep.csv'}, {folder / 'fronts.csv'}")
    print(f"figure: {folder / (cfg.name + '.png')}")
    return 0 if complete else EXIT_INTERRUPTED


def _report(sw, rows: list[dict], folder: Path, complete: bool) -> None:
    from . import claims as claims_mod
    from .plots import plot_sweep
    from swarm_scenario.files import atomic_write
    from .sweep import aggregate

    agg = aggregate(rows)
    verdicts = claims_mod.check(sw.parameter, rows)
    png = plot_sweep(agg, sw.parameter, sw.title, sw.xlabel, sw.logx, folder / f"{sw.name}.png")
    report = claims_mod.markdown(sw.parameter, sw.xlabel, agg, verdicts)
    if not complete:
        report = "**PARTIAL: the sweep was interrupted; these rows are what finished.**\n\n" + report
    atomic_write(folder / "report.md", report)
    atomic_write(folder / "claims.json", json.dumps(verdicts, indent=2) + "\n")
    print(report)
    print(f"csv:    {folder / 'sweep.csv'}")
    print(f"figure: {png}")
    print(f"report: {folder / 'report.md'}")


def cmd_report(args) -> int:
    from swarm_scenario.load import file_kind, load_sweep, load_tradeoff

    from .sweep import read_rows

    if args.folder is None:  # one path: a run's results folder
        return _run_report(args, Path(args.sweep))
    if args.write or args.json:
        raise ScenarioError([("--write" if args.write else "--json", "", "only for a run's results folder "
                              "(swarm report FOLDER), not a sweep's")])
    folder = Path(args.folder)
    from .run_report import read_json

    rows = read_rows(folder / "sweep.csv")
    status = folder / "status.json"
    complete = bool((read_json(status) or {}).get("complete", False)) if os.path.lexists(status) else True
    if file_kind(args.sweep) == "tradeoff":
        from . import tradeoff

        print(tradeoff.report(load_tradeoff(args.sweep)[0].tradeoff, rows, folder, complete))
        return 0
    sweep_file, _ = load_sweep(args.sweep)
    _report(sweep_file.sweep, rows, folder, complete)
    return 0


def _run_report(args, folder: Path) -> int:
    """``swarm report FOLDER``: finished, running, died, failed or unknown; the summary, rebuilt if need be."""
    from . import run_report
    from .results import finite

    st = run_report.inspect(folder)
    if args.json:
        print(json.dumps({"state": st.state, "slots": st.slots, "rebuilt": st.rebuilt, "notes": st.notes,
                          "summary": finite(st.summary)}, indent=2, sort_keys=True, allow_nan=False))
    else:
        print(f"{folder}: {run_report.headline(st)}")
        for note in st.notes:
            print(f"  note: {note}")
        if st.summary is not None:
            if st.rebuilt:
                print("  summary rebuilt from the rows on disk (power to the 9 digits of power.csv):")
            try:
                _print_summary(st.summary)
            except (KeyError, TypeError, ValueError) as exc:
                print(f"  note: summary.json is not a whole run summary ({type(exc).__name__}: {exc})")
    if args.write:
        print(f"summary: {run_report.write_rebuilt(st)}")
    if st.state == "finished" and (st.summary or {}).get("status") == "failed":
        return 1  # (the help's "exit status 1 for a failed run": finished, but not as a run should)
    return 0 if st.state in ("finished", "running") else 1


def cmd_sim(args) -> int:
    from swarm_scenario.load import load_scenario
    from swarm_sim import runner

    overrides = _overrides(args)
    scenario = load_scenario(args.scenario, overrides)
    return runner.main(args, scenario, overrides)


def cmd_link(args) -> int:
    from link import emulator
    from swarm_scenario.load import load_scenario

    return emulator.main(args, load_scenario(args.scenario, _overrides(args)))


def cmd_leader(args) -> int:
    from swarm_scenario.load import load_scenario

    from . import leader

    return leader.main(args, load_scenario(args.scenario, _overrides(args)))


def cmd_router(args) -> int:
    """A Zenoh router-mode session (for hosts without zenohd): routes between clients and peers."""
    import signal
    import time
    from dataclasses import replace

    from link import fabric
    from swarm_scenario.schema import ZenohConfig

    base = ZenohConfig()
    if args.scenario is not None:  # its [zenoh] security keys: TLS, user/password, protocols, restrict_keys
        from swarm_scenario.load import load_scenario

        base = load_scenario(args.scenario, args.set or []).zenoh
    cfg = replace(base, mode="router", listen=tuple(args.listen), connect=tuple(args.connect or ()))
    session = fabric.open_session(cfg)
    extra = f"; only {cfg.prefix}/** is routed" if cfg.restrict_keys else ""
    print(f"router: {session.info.zid()} listening on {', '.join(args.listen)}{extra}", flush=True)
    stop = fabric.SignalFlag()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, stop.handler())
    while not stop.is_set():  # (no Event: a handler must not take the lock the main thread may hold in wait())
        time.sleep(0.2)
    session.close()
    return 0


def cmd_secrets(args) -> int:
    """``swarm secrets DIR``: a fresh signing key and Zenoh credentials for one run of processes started by hand."""
    from swarm_scenario.load import load_scenario
    from swarm_scenario.schema import Scenario

    from . import secrets

    sc = load_scenario(args.scenario) if args.scenario is not None else Scenario()  # (before anything is written)
    try:
        made = secrets.make(args.folder)
    except OSError as exc:
        raise ScenarioError([(args.folder, "", str(exc))]) from None
    signing, zenoh = secrets.overrides(sc, made)
    print(f"secrets: {made.folder} (signing.key, zenoh.pw, credentials.txt; mode 0600 in a 0700 folder)")
    print("give every process of the run these options (the paths cross command lines, the secrets do not):")
    print(" ".join(f"--set '{o}'" for o in signing + zenoh))
    print(f"remove the folder when the run is over: rm -r {made.folder}")
    return 0


def cmd_compare(args) -> int:
    import time

    from . import matched
    from .results import default_folder

    rivals = [r.strip() for r in args.rivals.split(",") if r.strip()]
    matched.check_names(args.reference, rivals)
    if not 0.0 < args.tolerance <= 0.5:
        raise ScenarioError([("--tolerance", str(args.tolerance), "must be in (0, 0.5]")])
    if args.report and not args.out:
        raise ScenarioError([("--report", "", "needs --out FOLDER (the comparison's folder)")])
    folder = Path(args.out) if args.out else default_folder(args.results_root, f"compare-{Path(args.sweep).stem}")
    if args.report:
        out = matched.report_from_folder(args.sweep, args.reference, rivals, folder, args.tolerance,
                                         _overrides(args), args.seeds)
    else:
        t0 = time.perf_counter()
        out = matched.run_comparison(args.sweep, args.reference, rivals, folder, overrides=_overrides(args),
                                     seeds=args.seeds, tolerance=args.tolerance,
                                     jobs=args.jobs if args.jobs is not None else 1, progress=not args.quiet)
        print(f"wall time {time.perf_counter() - t0:.0f} s")
    print(out["report"])
    print(f"csv:    {folder / 'runs.csv'}, {folder / 'matched.csv'}")
    print(f"report: {folder / 'report.md'}")
    return 0


def cmd_trace_record(args) -> int:
    from swarm_scenario.load import load_scenario

    from .engine import run, save_trace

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


def cmd_check(args) -> int:
    bad = 0
    for f in args.files:
        try:
            print(f"{f}: ok ({_check_file(f)})")
        except ScenarioError as exc:
            bad += 1
            print(str(exc), file=sys.stderr)
    return EXIT_BAD_INPUT if bad else 0


def _check_file(f: str) -> str:
    """Validate one scenario, sweep or trace (.npz) file as ``swarm run`` and ``swarm sim`` would before they start:
    the files it names (for every point of a sweep), the port plan, the signing key, the policy's design (of a
    scenario, and of a sweep's base point, which ``swarm run`` runs: designing every point of a sweep takes
    minutes); say what it is, with a note for what only some commands refuse."""
    from swarm_scenario.load import file_kind, load_scenario
    from swarm_scenario.trace import read_trace

    from . import tradeoff
    from .sweep import build_points

    if f.endswith(".npz"):
        t = read_trace(f)
        return f"trace of {t.followers} followers, N_t = {t.n_t}, {t.slots} slots"
    kind = file_kind(f)
    scenario = load_scenario(f)  # a sweep or trade-off file's base point
    _check_points([scenario], f, design=True)
    if kind == "tradeoff":
        _, pts = tradeoff.build_points(f)
        _check_points([p.scenario for p in pts], f)
        return f"trade-off, {len(pts)} runs"
    if kind == "sweep":
        _, pts = build_points(f)
        _check_points([p.scenario for p in pts], f)
        return f"sweep, {len(pts)} runs"
    _check_processes(scenario, f)
    notes = []
    protocols = scenario.zenoh.protocols
    if protocols is not None and "tcp" not in protocols:
        notes.append("swarm run joins its processes over tcp on loopback: start them one by one (docs/deploy.md)")
    return "scenario" + "".join(f"; note: {n}" for n in notes)


def _check_points(scenarios: list, source: str, design: bool = False) -> None:
    """What every run of these scenarios checks when it starts: the trace and model files, and (``design``) the
    policy's design (a Riccati equation without a stabilising solution, a baseline's poles)."""
    from swarm_sim.paper_model import paper_setup

    from .engine import policy_context
    from .policies import BaselineDesignError, RiccatiDesignError, make_policy

    problems, seen = [], set()
    for sc in scenarios:
        refs = (sc.replay.trace, sc.swarm.matrices, sc.swarm.followers, sc.channel.n_t, sc.run.slots)
        if not design and refs in seen:
            continue
        seen.add(refs)
        try:
            _check_references(sc, source)
            if design:
                ps = paper_setup(sc, source, streams=())
                make_policy(policy_context(sc, ps.model, r0=ps.r0))
        except ScenarioError as exc:
            problems += exc.problems
        except (BaselineDesignError, RiccatiDesignError) as exc:
            problems.append((source, "leader.policy", f"{sc.leader.policy} (seed {sc.run.seed}): {exc}"))
    if problems:
        raise ScenarioError(list(dict.fromkeys(problems)))


def _check_processes(scenario, source: str) -> None:
    """What the processes of a distributed run check before they bind anything: the followers' port plan (``swarm
    sim``, ``swarm run --ports scenario``), and a signing key that must be in the environment."""
    from swarm_scenario.signing_key import load_key
    from swarm_sim.runner import check_ports

    problems = []
    for check in (lambda: check_ports(scenario, source), lambda: load_key(scenario.signing, source)):
        try:
            check()
        except ScenarioError as exc:
            problems += exc.problems
    if problems:
        raise ScenarioError(problems)


def _check_references(scenario, source: str) -> None:
    """The trace and the model file a scenario names must exist, be valid and fit it (``file: key: reason``)."""
    from swarm_scenario.trace import check_compatible, read_trace
    from swarm_sim.paper_model import load_matrices

    sw = scenario.swarm
    if scenario.replay.trace is not None:
        try:
            trace = read_trace(scenario.replay.trace)
        except ScenarioError as exc:
            raise ScenarioError([(source, "replay.trace", f"{f}: {k + ': ' if k else ''}{r}")
                                 for f, k, r in exc.problems]) from None
        check_compatible(trace, sw.followers, scenario.channel.n_t, scenario.run.slots, source)
    if sw.matrices is not None:
        load_matrices(sw, source)


def cmd_schema(args) -> int:
    from swarm_scenario.schema import Scenario, SweepConfig, TradeoffConfig
    from swarm_scenario.validate import field_docs

    rows = field_docs(Scenario) + field_docs(SweepConfig, "sweep") + field_docs(TradeoffConfig, "tradeoff")
    print("| key | type | default | meaning |")
    print("|---|---|---|---|")
    for key, tp, default, doc in rows:
        print(f"| `{key}` | {tp} | {default} | {doc} |")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="swarm", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def scenario_flags(sp, runs: bool = True) -> None:
        sp.add_argument("--set", action="append", metavar="KEY=VALUE",
                        help="override a scenario key, e.g. --set swarm.followers=8 (repeatable)")
        if runs:
            sp.add_argument("--policy", help="shorthand for --set leader.policy=...")
            sp.add_argument("--seed", type=int, help="shorthand for --set run.seed=...")
            sp.add_argument("--slots", type=int, help="shorthand for --set run.slots=...")

    r = sub.add_parser("run", help="run a scenario: leader, channel emulator and followers as separate processes",
                       description="Run a scenario (TOML): followers (swarm sim), channel emulator (swarm link) and "
                                   "leader (swarm leader) as separate processes on loopback, or with --in-process the "
                                   "in-process engine; write per-slot CSVs, summary.json and plots into a results "
                                   "folder. Distributed runs are signed with a key made for the run and join Zenoh "
                                   "with credentials made for it (run.secure). Exit status: 0 completed, 2 bad input, "
                                   "3 failed, 4 diverged, 130 interrupted.")
    r.add_argument("scenario", help="scenario file (TOML)")
    scenario_flags(r)
    r.add_argument("--in-process", action="store_true", help="run the in-process engine instead of processes")
    r.add_argument("--one-process-each", action="store_true", help="one OS process per follower")
    r.add_argument("--ports", choices=("auto", "scenario"), default="auto",
                   help="auto: free loopback ports (default); scenario: the scenario's [sim] and [link] ports")
    r.add_argument("--out", help="results folder (default: RESULTS_ROOT/<name>-<timestamp>)")
    r.add_argument("--results-root", default="results", help="where default results folders go (default: results)")
    r.add_argument("--record-trace", metavar="PATH", help="also record every random draw into a trace (.npz; with "
                                                              "--in-process)")
    r.add_argument("--replay", metavar="TRACE", help="replay the draws of a trace instead of drawing fresh ones")
    r.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=cmd_run)

    s = sub.add_parser("sweep", help="run a sweep or trade-off file: keys over values, several policies and seeds",
                       description="Run every point of a sweep file ([sweep]: one key over values for several "
                                   "policies) or a trade-off file ([tradeoff]: one front per series) in worker "
                                   "processes; write sweep.csv, a figure, report.md and claims.json (and fronts.csv).")
    s.add_argument("sweep", help="sweep file (TOML with a [sweep] or [tradeoff] section)")
    scenario_flags(s, runs=False)
    s.add_argument("--slots", type=int, help="shorthand for --set run.slots=...")
    s.add_argument("--seeds", type=int, help="number of seeds per point (overrides sweep.seeds)")
    s.add_argument("--jobs", type=int, help="worker processes (default: CPU count)")
    s.add_argument("--out", help="output folder (default: RESULTS_ROOT/<sweep name>-<timestamp>)")
    s.add_argument("--results-root", default="results", help="where default output folders go")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_sweep)

    sm = sub.add_parser("sim", help="run SITL followers: MAVLink vehicles on UDP that pass for PX4",
                        description="Run the scenario's followers as MAVLink 2 vehicles on UDP (PX4 SITL ports: "
                                    "instance i = m - 1 sends to 14540+i and listens on 14580+i; GCS link to "
                                    "14550), in real time, until Ctrl-C or --duration.")
    sm.add_argument("scenario", help="scenario file (TOML); swarm.model picks the physics")
    sm.add_argument("--followers", help="which followers, e.g. 1,3-5 (default: all)")
    sm.add_argument("--one-process-each", action="store_true", help="one OS process per follower")
    sm.add_argument("--duration", type=float, help="stop after this many seconds (default: run until Ctrl-C)")
    sm.add_argument("--quiet", action="store_true", help="no banner and no exit statistics")
    sm.add_argument("--distributed", action="store_true",
                    help="part of a distributed run: follow the leader's start and the Zenoh slot clock")
    scenario_flags(sm, runs=False)
    sm.set_defaults(func=cmd_sim)

    lk = sub.add_parser("link", help="run the channel emulator between the leader and the followers",
                        description="The channel emulator: UDP endpoints where the PX4 instances would send (leader "
                                    "side) and where the followers send (follower side), joined by Zenoh; applies "
                                    "fading, zero-forcing, noise and losses to setpoints.")
    lk.add_argument("scenario")
    lk.add_argument("--side", choices=("both", "leader", "follower"), default="both",
                    help="run both halves here (default), or one of them (the other on another host)")
    scenario_flags(lk, runs=False)
    lk.set_defaults(func=cmd_link)

    ld = sub.add_parser("leader", help="run the leader (ground station) as its own process",
                        description="The leader: discovers the followers by heartbeat, brings them into OFFBOARD, "
                                    "then runs the scenario's policy slot by slot over MAVLink (setpoints) and Zenoh "
                                    "(CSI, clock); writes a .tlog per follower. With flying followers (PX4 SITL, "
                                    "hardware, swarm sim quadrotors): preflight checks, takeoff, wall-clock slots on "
                                    "their telemetry, and land or hold at the end (docs/px4.md).")
    ld.add_argument("scenario")
    ld.add_argument("--out", help="write the run's results folder here (tlogs in OUT/tlogs)")
    ld.add_argument("--tlog-dir", help="where the .tlog files go (default OUT/tlogs)")
    ld.add_argument("--no-plots", action="store_true")
    ld.add_argument("--connect", action="append", metavar="URL",
                    help="a MAVLink connection, repeatable: udpin://HOST:PORT, udpout://HOST:PORT, udp://:PORT "
                         "(MAVSDK style), tcp://HOST:PORT, serial:/dev/ttyUSB0:57600; one per vehicle or one shared "
                         "by several (told apart by system id). Default: udpin on sim.api_remote_base + i, "
                         "PX4 instance i's API port")
    scenario_flags(ld, runs=False)
    ld.set_defaults(func=cmd_leader)

    from . import identify

    identify.add_parser(sub)

    ro = sub.add_parser("router", help="run a Zenoh router (instead of zenohd) for runs across hosts",
                        description="A Zenoh session in router mode that routes between the processes of a run "
                                    "(docs/deploy.md). Stops on Ctrl-C / SIGTERM.")
    ro.add_argument("--listen", action="append", required=True, metavar="ENDPOINT",
                    help="endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)")
    ro.add_argument("--connect", action="append", metavar="ENDPOINT", help="another router to connect to")
    ro.add_argument("--scenario", metavar="FILE", help="take TLS, user/password, protocols and restrict_keys (with "
                                                      "zenoh.prefix) from this scenario's [zenoh] section")
    ro.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a key of --scenario")
    ro.set_defaults(func=cmd_router)
    se = sub.add_parser("secrets", help="make a signing key and Zenoh credentials for one run started by hand",
                        description="Write a fresh MAVLink signing key, a Zenoh password and a credentials file (mode "
                                    "0600) into a new folder and print the --set options that give them to each "
                                    "process of a run started one by one (docs/deploy.md). swarm run does this "
                                    "itself (run.secure).")
    se.add_argument("folder", help="a new or empty folder for the secrets")
    se.add_argument("--scenario", help="the run's scenario: keeps its own [signing] key or [zenoh] credentials")
    se.set_defaults(func=cmd_secrets)
    cp = sub.add_parser("compare", help="compare a policy with rivals at equal measured average power on every point "
                                        "of a sweep",
                        description="For every point and seed of a sweep file, run the reference and the rivals, "
                                    "then rerun whichever spent more at the other's measured power until they match "
                                    "within the tolerance; judge seed-paired (docs/results.md).")
    cp.add_argument("sweep", help="sweep file (TOML with a [sweep] section); its policies are replaced")
    cp.add_argument("--reference", required=True, help="the policy compared, e.g. semantic_riccati")
    cp.add_argument("--rivals", required=True, help="comma-separated policies, e.g. semantic,csi_lqr,paper")
    cp.add_argument("--tolerance", type=float, default=0.02, help="relative power mismatch accepted (default 0.02)")
    scenario_flags(cp, runs=False)
    cp.add_argument("--slots", type=int, help="shorthand for --set run.slots=...")
    cp.add_argument("--seeds", type=int, help="number of seeds per point (overrides sweep.seeds)")
    cp.add_argument("--jobs", type=int, help="worker processes (default: 1)")
    cp.add_argument("--out", help="output folder (default: RESULTS_ROOT/compare-<file>-<timestamp>)")
    cp.add_argument("--results-root", default="results", help="where default output folders go")
    cp.add_argument("--report", action="store_true", help="rebuild the report from OUT/runs.csv without running")
    cp.add_argument("--quiet", action="store_true", help="no progress bar")
    cp.set_defaults(func=cmd_compare)

    rp = sub.add_parser("report", help="what a run's results folder holds (finished, running, died), or re-aggregate "
                                       "a sweep folder",
                        description="swarm report FOLDER: say whether a run's results folder is finished (and how), "
                                    "still running, or left by a process that died or failed; without summary.json, "
                                    "rebuild the summary from the rows on disk (--write saves it). "
                                    "swarm report SWEEP FOLDER: rebuild the figure, report.md and claims.json of a "
                                    "sweep from its sweep.csv. Exit status 1 for a died, failed or unknown run.")
    rp.add_argument("sweep", metavar="SWEEP_OR_FOLDER",
                    help="a run's results folder; or the sweep file a sweep folder was made from")
    rp.add_argument("folder", nargs="?", help="with a sweep file: the sweep's output folder (holds sweep.csv)")
    rp.add_argument("--write", action="store_true", help="a died or failed run: save the rebuilt summary as its "
                                                         "summary.json (marked rebuilt_from_csv)")
    rp.add_argument("--json", action="store_true", help="print the state and the summary as JSON")
    rp.set_defaults(func=cmd_report)

    t = sub.add_parser("trace", help="record or inspect traces (every random draw of a run)",
                       description="Traces pin every random draw of a run (docs/traces.md).")
    tsub = t.add_subparsers(dest="trace_command", required=True, metavar="ACTION")
    tr = tsub.add_parser("record", help="run a scenario and record its draws", description="Run a scenario in "
                         "process and write its trace.")
    tr.add_argument("scenario")
    tr.add_argument("output", help="trace file to write (.npz)")
    scenario_flags(tr)
    tr.set_defaults(func=cmd_trace_record)
    ti = tsub.add_parser("info", help="validate a trace and print its shape and metadata",
                         description="Validate a trace and print its dimensions and metadata.")
    ti.add_argument("trace")
    ti.set_defaults(func=cmd_trace_info)

    c = sub.add_parser("check", help="validate scenario, sweep and trace files without running them",
                       description="Validate scenario and sweep files (TOML), the trace and model files they name, "
                                   "and traces (.npz); exit status 2 if any is invalid.")
    c.add_argument("files", nargs="+")
    c.set_defaults(func=cmd_check)

    sc = sub.add_parser("schema", help="print every scenario key with its type, default and meaning (Markdown)",
                        description="Print the scenario schema as a Markdown table.")
    sc.set_defaults(func=cmd_schema)
    return p


def die_with_parent() -> bool:
    """A process ``swarm run`` started (``SWARM_PARENT_PID`` in its environment) gets SIGTERM when the launcher dies,
    however it dies (``PR_SET_PDEATHSIG``, Linux): it then stops as on Ctrl-C instead of running on unobserved.
    Returns False if the launcher is gone already.  The variable is removed, so that this process's own children
    (``swarm sim --one-process-each``) are not tied to the launcher."""
    parent = os.environ.pop("SWARM_PARENT_PID", None)
    if parent is None:
        return True
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: no parent-death signal
        return True
    return str(os.getppid()) == parent  # (it may have died before the prctl: then no signal would come)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not die_with_parent():
        print("error: the swarm run that started this process is gone", file=sys.stderr)
        return EXIT_INTERRUPTED
    if args.command in ("sim", "link", "leader", "run"):
        # Several threads (sockets, Zenoh callbacks, the slot loop) hand work to each other every slot; a
        # thread woken by another waits for the GIL up to the switch interval (5 ms by default).
        sys.setswitchinterval(0.0002)
    if args.command in ("sweep", "compare", "trace"):
        # SIGTERM (a service manager, a batch system, kill) stops these as Ctrl-C does: the rows and the
        # partial marker are kept (the other commands install handlers of their own for both signals)
        signal.signal(signal.SIGTERM, signal.default_int_handler)
    from .policies import BaselineDesignError, RiccatiDesignError

    try:
        return args.func(args)
    except ScenarioError as exc:
        print(f"error: invalid input\n{exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (BaselineDesignError, RiccatiDesignError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (OverflowError, FloatingPointError) as exc:  # (the schema's bounds should make this unreachable)
        print(f"error: a quantity derived from the scenario overflowed ({type(exc).__name__}: {exc}); a value is "
              "beyond what the math holds", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
