"""``swarm check`` (every check a run would make before it starts) and ``swarm schema``."""
from __future__ import annotations

import sys

from swarm_scenario.validate import ScenarioError

from .common import EXIT_BAD_INPUT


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

    from ..lab import tradeoff
    from ..lab.sweep import build_points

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

    from ..policies.context import policy_context
    from ..policies import BaselineDesignError, RiccatiDesignError, make_policy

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
