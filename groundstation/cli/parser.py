"""The ``swarm`` argument parser: every subcommand, its options, and the function that runs it."""
from __future__ import annotations

import argparse

from .check import cmd_check, cmd_schema
from .lab import cmd_sweep, cmd_report, cmd_compare
from .processes import cmd_sim, cmd_link, cmd_leader, cmd_router, cmd_secrets
from .run import cmd_run, cmd_trace_record, cmd_trace_info
from .view import cmd_view


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="swarm", description="The ``swarm`` command line: run scenarios, sweep them, record and inspect traces, check files.")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def scenario_flags(sp, runs: bool = True) -> None:
        sp.add_argument("--set", action="append", metavar="KEY=VALUE",
                        help="override a scenario key, e.g. --set swarm.followers=8 (repeatable)")
        if runs:
            sp.add_argument("--policy", help="shorthand for --set leader.policy=...")
            sp.add_argument("--seed", type=int, help="shorthand for --set run.seed=...")
            sp.add_argument("--slots", type=int, help="shorthand for --set run.slots=...")

    def cluster_flags(sp) -> None:
        sp.add_argument("--cluster", metavar="ADDRESS",
                        help="send the runs to the Dask scheduler at ADDRESS (e.g. tcp://10.0.0.5:8786; `dask "
                             "scheduler` and `dask worker ADDRESS` on the hosts, each with this project installed: "
                             "docs/cluster.md) instead of --jobs local processes; the same rows")
        sp.add_argument("--cluster-timeout", type=float, default=10.0, metavar="SECONDS",
                        help="with --cluster: how long to wait for the scheduler to answer, and again for a worker "
                             "(default 10)")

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
    r.add_argument("--view", action="store_true", help="also start `swarm view` beside the run (distributed runs) "
                                                       "and print its URL; it stops with the run")
    r.add_argument("--view-port", type=int, default=0, metavar="PORT",
                   help="with --view: the page's port on 127.0.0.1 (default 0: a free one)")
    r.set_defaults(func=cmd_run)

    v = sub.add_parser("view", help="a live web page of a run (its scenario file) or of a results folder",
                       description="Serve a web page (Bokeh, on 127.0.0.1 by default; nothing is fetched from the "
                                   "internet) that shows a run as it happens: the formation, the delta raster, the "
                                   "channel per follower, the error cost and the power against its budget, the "
                                   "run's status. TARGET a scenario file: follow the run of its [zenoh] prefix and "
                                   "endpoints (processes started by hand; `swarm run --view` for a launched run). "
                                   "TARGET a results folder: the finished (or stopped) run, with a time slider. "
                                   "docs/view.md.")
    v.add_argument("target", help="scenario file (a live run) or results folder")
    scenario_flags(v, runs=False)
    v.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1: this machine only)")
    v.add_argument("--port", type=int, default=None, help="port to serve on (default 5006; 0: a free one)")
    v.set_defaults(func=cmd_view)

    s = sub.add_parser("sweep", help="run a sweep or trade-off file: keys over values, several policies and seeds",
                       description="Run every point of a sweep file ([sweep]: one key over values for several "
                                   "policies) or a trade-off file ([tradeoff]: one front per series) in worker "
                                   "processes or on a Dask cluster (--cluster); write sweep.csv, a figure, report.md and "
                                   "claims.json (and fronts.csv). Started again with the same command and --out, it "
                                   "runs only what is missing. Exit status: 0 done, 2 bad input, 3 some run failed "
                                   "(named on stderr and in status.json; the others finished), 130 interrupted.")
    s.add_argument("sweep", help="sweep file (TOML with a [sweep] or [tradeoff] section)")
    scenario_flags(s, runs=False)
    s.add_argument("--slots", type=int, help="shorthand for --set run.slots=...")
    s.add_argument("--seeds", type=int, help="number of seeds per point (overrides sweep.seeds)")
    s.add_argument("--jobs", type=int, help="worker processes (default: CPU count)")
    cluster_flags(s)
    s.add_argument("--out", help="output folder (default: RESULTS_ROOT/<sweep name>-<timestamp>); a folder that "
                                 "holds part of the same sweep is resumed: only the missing runs are made")
    s.add_argument("--fresh", action="store_true", help="start over in --out: its earlier rows are replaced "
                                                        "(needed for a folder of another sweep)")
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

    from .. import identify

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
                                    "within the tolerance; judge seed-paired (docs/results.md). Runs locally or on a "
                                    "Dask cluster (--cluster); resumes a folder it left unfinished. Exit status: 0 "
                                    "done, 2 bad input, 3 some run failed, 130 interrupted.")
    cp.add_argument("sweep", help="sweep file (TOML with a [sweep] section); its policies are replaced")
    cp.add_argument("--reference", required=True, help="the policy compared, e.g. semantic_riccati")
    cp.add_argument("--rivals", required=True, help="comma-separated policies, e.g. semantic,csi_lqr,paper")
    cp.add_argument("--tolerance", type=float, default=0.02, help="relative power mismatch accepted (default 0.02)")
    scenario_flags(cp, runs=False)
    cp.add_argument("--slots", type=int, help="shorthand for --set run.slots=...")
    cp.add_argument("--seeds", type=int, help="number of seeds per point (overrides sweep.seeds)")
    cp.add_argument("--jobs", type=int, help="worker processes (default: 1)")
    cluster_flags(cp)
    cp.add_argument("--out", help="output folder (default: RESULTS_ROOT/compare-<file>-<timestamp>); a folder that "
                                  "holds part of the same comparison is resumed")
    cp.add_argument("--fresh", action="store_true", help="start over in --out (its earlier stages are replaced)")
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
