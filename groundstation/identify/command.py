"""The ``swarm identify`` command: its parser, the outputs (.npz, ``identify.json``, scenario TOML) and ``main``."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from swarm_scenario.validate import ScenarioError

from .slots import GROUPS
from .fit import FollowerFit
from .tlog import identify_tlogs


#: The scenario `swarm identify` writes when it does not know the one flown: a formation flight of the identified
#: vehicles on direct links (what flies), hovering where they took off (docs/px4.md).
FLIGHT_TEMPLATE = {
    "swarm": {"model": "quadrotor", "formation_origin_m": [0.0, 0.0, -2.5]},
    "channel": {"medium": "direct", "n_t": 9},
    "run": {"clock": "realtime", "slots": 400, "divergence_factor": 1e6},
    "leader": {"policy": "semantic", "p_on": 5.0},
}


def flown_scenario(tlogs: list[str], given: str | None) -> Path | None:
    """The scenario the tlogs were flown with: ``--scenario``, else the ``scenario.toml`` of the results folder
    the tlogs lie in (``<results>/tlogs/follower-<m>.tlog``, as ``swarm leader --out`` writes them)."""
    if given:
        return Path(given)
    found = {Path(t).resolve().parent.parent / "scenario.toml" for t in tlogs}
    found = {p for p in found if p.is_file()}
    return found.pop() if len(found) == 1 else None


def write_outputs(fits: list[FollowerFit], out: Path, settings: dict, base: Path | None = None) -> dict[str, Path]:
    """Write ``identified.npz``, ``identify.json`` and ``scenario.toml`` into ``out``; returns their paths.

    The scenario is ``base`` (the scenario flown) with ``swarm.matrices`` set to the fit and ``run.slot_ms`` to
    the model's slot, or, without one, :data:`FLIGHT_TEMPLATE`; it is validated before it is written."""
    from swarm_scenario.files import atomic_open, atomic_write
    from swarm_scenario.load import dump_toml, merge, read_toml, scenario_from_table, to_table

    out.mkdir(parents=True, exist_ok=True)
    a = np.stack([f.fit.a for f in fits])
    paths = {"npz": out / "identified.npz", "report": out / "identify.json", "scenario": out / "scenario.toml"}
    with atomic_open(paths["npz"]) as fh:
        np.savez(fh, a_self=a, a_next=np.zeros_like(a), b=np.stack([f.fit.b for f in fits]))
    report = {**settings, "groups": list(GROUPS), "followers": [f.report() for f in fits]}
    atomic_write(paths["report"], json.dumps(report, indent=2) + "\n")
    table = read_toml(base) if base is not None else json.loads(json.dumps(FLIGHT_TEMPLATE))
    table = merge(table, {"run": {"name": "identified", "slot_ms": float(settings["slot_ms"])},
                          "swarm": {"followers": len(fits), "matrices": paths["npz"].name}})
    table.get("replay", {}).pop("trace", None)
    full = to_table(scenario_from_table(table, str(base or "<identify template>")))
    full["swarm"]["matrices"] = paths["npz"].name  # (relative to the scenario, beside it)
    origin = f"the scenario flown ({base})" if base is not None else "a template (no scenario flown was given)"
    header = ("# Written by `swarm identify` from " + ", ".join(settings["tlogs"]) + ".\n"
              f"# {origin}, with swarm.matrices: the identified (A_mm, B_m) of follower m (fit report: identify.json).\n")
    atomic_write(paths["scenario"], header + dump_toml(full))
    return paths


def _summary(fits: list[FollowerFit]) -> str:
    lines = []
    for f in fits:
        r, q = f.report(), f.heldout_quality or f.train_quality
        lines.append(f"system {f.sysid}: {r['slots']['usable']} of {r['slots']['total']} slots usable "
                     f"({r['slots']['train']} fitted), state from {f.state_source}; "
                     f"{'held-out' if f.heldout_quality else 'training'} RMS error (vs predicting no change):")
        for g, name in enumerate(GROUPS):
            h = "n/a" if q.horizon is None else f"{q.horizon[g]:.2e} ({q.horizon[g] / q.horizon_scale[g]:.0%})"
            lines.append(f"  {name:18s} one-step {q.one_step[g]:.2e} ({q.one_step[g] / q.one_step_scale[g]:.0%}), "
                         f"{q.horizon_slots}-step {h}")
    return "\n".join(lines)


def add_parser(subparsers) -> None:
    """Register ``swarm identify`` on an ``add_subparsers()`` object."""
    p = subparsers.add_parser(
        "identify", help="fit each follower's (A_mm, B_m) from tlogs and write a scenario the leader can run",
        description="Least-squares fit of each follower's closed-loop setpoint response x(t+1) = A x(t) + B u(t) "
                    "from tlogs (setpoints in, ODOMETRY out, resampled to the slot); writes identified.npz, "
                    "identify.json (fit quality) and scenario.toml into --out (docs/models.md, Identification).")
    p.add_argument("tlogs", nargs="+", help="tlog files, e.g. a leader's follower-<m>.tlog (one or more per vehicle)")
    p.add_argument("--slot-ms", type=float, default=20.0, help="slot length of the model (default 20 ms)")
    p.add_argument("--out", default="identified", help="output folder (default: ./identified)")
    p.add_argument("--scenario", default=None,
                   help="the scenario the tlogs were flown with (default: the scenario.toml of the results folder the "
                        "tlogs are in); the written scenario is it with the identified matrices")
    p.add_argument("--horizon", type=int, default=50, help="slots of the open-loop prediction error (default 50)")
    p.add_argument("--holdout", type=float, default=0.25,
                   help="fraction of each follower's usable slots (the last ones) held out for scoring (default 0.25)")
    p.add_argument("--ridge", type=float, default=0.0, help="ridge weight on standardised regressors (default 0)")
    p.add_argument("--no-translation-invariance", action="store_true",
                   help="fit A and B freely instead of enforcing A[:, :3] + B[:, :3] = [I; 0; 0]")
    p.set_defaults(func=main)


def main(args) -> int:
    """``swarm identify``: fit, write the three files, print a summary; :class:`ScenarioError` on bad input."""
    problems = [(flag, "", reason) for flag, ok, reason in (
        ("--slot-ms", args.slot_ms > 0 and math.isfinite(args.slot_ms), f"must be > 0, got {args.slot_ms}"),
        ("--horizon", args.horizon >= 1, f"must be >= 1, got {args.horizon}"),
        ("--holdout", 0 <= args.holdout < 1, f"must be in [0, 1), got {args.holdout}"),
        ("--ridge", args.ridge >= 0, f"must be >= 0, got {args.ridge}")) if not ok]
    if problems:
        raise ScenarioError(problems)
    invariant = not getattr(args, "no_translation_invariance", False)
    fits = identify_tlogs(args.tlogs, args.slot_ms / 1000.0, horizon=args.horizon, holdout=args.holdout,
                          ridge=args.ridge, translation_invariant=invariant)
    settings = {"tlogs": [str(t) for t in args.tlogs], "slot_ms": args.slot_ms, "horizon_slots": args.horizon,
                "holdout": args.holdout, "ridge": args.ridge, "translation_invariant": invariant}
    base = flown_scenario(args.tlogs, getattr(args, "scenario", None))
    paths = write_outputs(fits, Path(args.out), settings, base)
    print(_summary(fits))
    print(f"matrices: {paths['npz']}\nreport:   {paths['report']}\nscenario: {paths['scenario']}")
    return 0
