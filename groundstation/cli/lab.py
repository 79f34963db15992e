"""``swarm sweep``, ``swarm compare`` and ``swarm report``: sweeps and trade-offs, matched-power comparisons,
and the reports of finished sweeps and runs."""
from __future__ import annotations

import json
import os
from pathlib import Path

from swarm_scenario.validate import ScenarioError

from ..record.report import print_summary as _print_summary
from .common import EXIT_INTERRUPTED, EXIT_RUNS_FAILED, _overrides


def cmd_sweep(args) -> int:
    from swarm_scenario.load import file_kind

    from ..record.results import default_folder
    from ..lab.sweep import build_points
    from ..lab.runs import execute

    if file_kind(args.sweep) == "tradeoff":
        return _tradeoff(args)
    sw, points = build_points(args.sweep, _overrides(args), seeds=args.seeds)
    folder = Path(args.out) if args.out else default_folder(args.results_root, sw.name)
    jobs = args.jobs if args.jobs is not None else (os.cpu_count() or 1)
    print(f"sweep {sw.name}: {len(points)} runs ({len(sw.values)} values x {len(sw.policies)} policies x "
          f"{len(points) // max(1, len(sw.values) * len(sw.policies))} seeds), {_where(args, jobs)} -> {folder}")
    out = execute(points, folder, jobs, progress=not args.quiet, cluster=_cluster(args), fresh=args.fresh)
    _report(sw, out, folder)
    return _exit_status(out)


def _cluster(args):
    """--cluster and --cluster-timeout as :class:`groundstation.lab.runs.Cluster` (None without --cluster)."""
    from ..lab.runs import Cluster

    if args.cluster is None:
        return None
    if not 0 < args.cluster_timeout <= 3600:
        raise ScenarioError([("--cluster-timeout", str(args.cluster_timeout), "must be in (0, 3600] seconds")])
    return Cluster(args.cluster, args.cluster_timeout)


def _where(args, jobs: int) -> str:
    return f"on the Dask cluster at {args.cluster}" if args.cluster else f"{jobs} jobs"


def failed_note(failed) -> str:
    from ..lab.runs import failed_note as note

    return note(failed)


def _exit_status(out) -> int:
    """130 for an interrupted sweep, 3 if a run failed (each named on stderr), else 0."""
    import sys

    for f in out.failed:
        print(f"error: run failed: {f.label()}: {f.error}", file=sys.stderr)
    if out.failed:
        print(f"error: {len(out.failed)} run(s) failed (status.json says which, with tracebacks); the same command "
              "runs them again and keeps the rest", file=sys.stderr)
    return EXIT_INTERRUPTED if out.interrupted else EXIT_RUNS_FAILED if out.failed else 0


def _tradeoff(args) -> int:
    from ..lab import tradeoff
    from ..record.results import default_folder
    from ..lab.runs import execute

    cfg, points = tradeoff.build_points(args.sweep, _overrides(args), seeds=args.seeds)
    folder = Path(args.out) if args.out else default_folder(args.results_root, cfg.name)
    jobs = args.jobs if args.jobs is not None else (os.cpu_count() or 1)
    print(f"trade-off {cfg.name}: {len(points)} runs ({len(cfg.series)} series), {_where(args, jobs)} -> {folder}")
    out = execute(points, folder, jobs, progress=not args.quiet, fields=tradeoff.FIELDS, cluster=_cluster(args),
                  fresh=args.fresh)
    print(tradeoff.report(cfg, out.rows, folder, not out.interrupted, failed_note(out.failed)))
    print(f"csv:    {folder / 'sweep.csv'}, {folder / 'fronts.csv'}")
    print(f"figure: {folder / (cfg.name + '.png')}")
    return _exit_status(out)


def _report(sw, out, folder: Path) -> None:
    from ..lab import claims as claims_mod
    from ..record.plots import plot_sweep
    from swarm_scenario.files import atomic_write
    from ..lab.sweep import aggregate

    rows = out.rows
    agg = aggregate(rows)
    verdicts = claims_mod.check(sw.parameter, rows)
    png = plot_sweep(agg, sw.parameter, sw.title, sw.xlabel, sw.logx, folder / f"{sw.name}.png")
    report = claims_mod.markdown(sw.parameter, sw.xlabel, agg, verdicts)
    if out.interrupted:
        report = "**PARTIAL: the sweep was interrupted; these rows are what finished.**\n\n" + report
    report = failed_note(out.failed) + report
    atomic_write(folder / "report.md", report)
    atomic_write(folder / "claims.json", json.dumps(verdicts, indent=2) + "\n")
    print(report)
    print(f"csv:    {folder / 'sweep.csv'}")
    print(f"figure: {png}")
    print(f"report: {folder / 'report.md'}")


def cmd_report(args) -> int:
    from swarm_scenario.load import file_kind, load_sweep, load_tradeoff

    from ..lab.sweep import read_rows

    if args.folder is None:  # one path: a run's results folder
        return _run_report(args, Path(args.sweep))
    if args.write or args.json:
        raise ScenarioError([("--write" if args.write else "--json", "", "only for a run's results folder "
                              "(swarm report FOLDER), not a sweep's")])
    folder = Path(args.folder)
    from ..record.report import read_json

    from ..lab.runs import Failure, Outcome

    rows = read_rows(folder / "sweep.csv")
    status = folder / "status.json"
    st = (read_json(status) or {}) if os.path.lexists(status) else {"complete": True}
    failed = [Failure({k: v for k, v in f.items() if k not in ("error", "traceback")}, str(f.get("error", "")))
              for f in st.get("failed", []) if isinstance(f, dict)]
    # (a sweep stopped or killed says so in its state; a status.json of before states: complete or not)
    stopped = st["state"] in ("running", "interrupted") if "state" in st else not st.get("complete", False)
    out = Outcome(rows, failed, interrupted=stopped)
    if file_kind(args.sweep) == "tradeoff":
        from ..lab import tradeoff

        print(tradeoff.report(load_tradeoff(args.sweep)[0].tradeoff, rows, folder, not out.interrupted,
                              failed_note(out.failed)))
        return 0
    sweep_file, _ = load_sweep(args.sweep)
    _report(sweep_file.sweep, out, folder)
    return 0


def _run_report(args, folder: Path) -> int:
    """``swarm report FOLDER``: finished, running, died, failed or unknown; the summary, rebuilt if need be."""
    from ..record import report as run_report
    from ..record.results import finite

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


def cmd_compare(args) -> int:
    import time

    from ..lab import matched
    from ..record.results import default_folder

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
                                     jobs=args.jobs if args.jobs is not None else 1, progress=not args.quiet,
                                     cluster=_cluster(args), fresh=args.fresh)
        print(f"wall time {time.perf_counter() - t0:.0f} s")
    print(out["report"])
    print(f"csv:    {folder / 'runs.csv'}, {folder / 'matched.csv'}")
    print(f"report: {folder / 'report.md'}")
    if args.report:
        return 0
    from ..lab.runs import Outcome

    return _exit_status(Outcome([], out["failed"], out["interrupted"]))
