"""``run.references``: what always-transmit and silence give on the same draws, printed beside a run's summary.

The references run in process (the in-process engine draws exactly what a distributed run draws, and
replays the same trace), after the run itself: ``always`` is the run's semantic policy with
``leader.semantic.trigger = "always"`` (the same input to every follower in every slot; skipped for a
policy that has no such form), ``idle`` never transmits.
"""
from __future__ import annotations

import dataclasses
import sys

from swarm_scenario.schema import Scenario

LABELS = {"always": "always transmit", "idle": "idle (never transmit)"}
#: The policies with an always-transmit form (``leader.semantic.trigger``); for the others 'always' is skipped.
ALWAYS = ("semantic", "semantic_riccati")


def reference_scenario(scenario: Scenario, kind: str) -> Scenario:
    """The scenario of reference ``kind`` ('always' or 'idle'): the run's, with that policy and no references."""
    leader = scenario.leader
    if kind == "always":
        leader = dataclasses.replace(leader, semantic=dataclasses.replace(leader.semantic, trigger="always"))
    elif kind == "idle":
        leader = dataclasses.replace(leader, policy="idle")
    else:
        raise ValueError(f"unknown reference {kind!r}")
    return dataclasses.replace(scenario, leader=leader, run=dataclasses.replace(scenario.run, references=None))


def run_references(scenario: Scenario) -> list[tuple[str, dict]]:
    """(label, summary) of every reference the scenario asks for, run in process."""
    from .engine import run

    out = []
    for kind in scenario.run.references or ():
        if kind == "always" and scenario.leader.policy not in ALWAYS:
            continue  # (the trigger = 'always' reference is the semantic policies')
        label = LABELS[kind] + (f" ({scenario.leader.policy})" if kind == "always" else "")
        out.append((label, run(reference_scenario(scenario, kind)).summary))
    return out


def _cells(s: dict) -> str:
    if s["status"] == "diverged":
        d = s["divergence"]
        g = d["growth_db_per_slot"]
        return f"diverged at slot {d['at_slot']}" + (f" ({g:+.3f} dB/slot)" if g is not None else "")
    avg = s["average_error_cost"]
    return (f"{avg:12.6g}" if avg is not None else f"{'n/a':>12s}") + \
        f"   {s['transmission_rate_mean']:7.3f}   {s['power']['average_w']:10.4g} W"


def print_references(summary: dict, refs: list[tuple[str, dict]], out=sys.stdout) -> None:
    """The run beside its references: average error cost, transmission rate, average power."""
    if not refs:
        return
    rows = [(f"this run ({summary['policy']})", summary)] + refs
    width = max(len(label) for label, _ in rows)
    print(f"  on the same draws (references in process):\n    {'':{width}s}   {'error cost':>12s}   {'rate':>7s}"
          f"   {'power':>12s}", file=out)
    for label, s in rows:
        print(f"    {label:{width}s}   {_cells(s)}", file=out)


def print_run_references(scenario: Scenario, summary: dict) -> None:
    """``run.references``: always-transmit and idle on the same draws, beside the run (when it completed or
    diverged)."""
    if scenario.run.references and summary["status"] in ("completed", "diverged"):
        print_references(summary, run_references(scenario))
