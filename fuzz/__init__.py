"""Fuzzing of every decoder that faces the network (docs/reliability.md).

UDP: the follower core (``VehicleCore.receive``, both physics models), the leader core
(a connection decoder, then ``LeaderCore.receive`` routing by system id) and the channel emulator's leader-side input (``Emulator._to_follower`` through a
real socket).  Zenoh: every payload decoder of ``link.fabric`` through the callbacks that use it.  Inputs
are seeded from valid frames and payloads the code itself produces, then mutated (``fuzz.mutate``,
``fuzz.mavlink_gen``).  ``python -m fuzz --help`` runs them; ``tests/test_fuzz.py`` runs a short pass.
"""
from __future__ import annotations

from contextlib import contextmanager

from .runner import HEADER, Report, run_target

UDP_TARGETS = ("vehicle (paper)", "vehicle (quadrotor)", "vehicle (signed paper)", "leader", "emulator")
ZENOH_DECODERS = ("csi", "sim clock", "flags", "radio", "timing", "control", "states")
TARGETS = UDP_TARGETS + tuple(f"zenoh {d}" for d in ZENOH_DECODERS)


@contextmanager
def isolated_session():
    """A Zenoh peer session that listens nowhere and connects to nobody: the callbacks' owners need one."""
    import json

    import zenoh

    conf = {"mode": "peer", "listen": {"endpoints": []}, "connect": {"endpoints": []},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}
    session = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
    try:
        yield session
    finally:
        session.close()


def make_target(name: str, session):
    from .mavlink_targets import EmulatorTarget, LeaderTarget, VehicleTarget
    from .zenoh_targets import ZenohTarget

    if name.startswith("vehicle"):
        model = name[name.index("(") + 1:-1]
        return VehicleTarget(model.removeprefix("signed "), model.startswith("signed "))
    if name == "leader":
        return LeaderTarget()
    if name == "emulator":
        return EmulatorTarget(session)
    if name.startswith("zenoh "):
        return ZenohTarget(name[len("zenoh "):], session)
    raise KeyError(f"no fuzz target {name!r}; targets: {', '.join(TARGETS)}")


def run(names=TARGETS, inputs: int = 100_000, seed: int = 0, hang_s: float = 2.0, progress=None) -> list[Report]:
    """Run the named targets, ``inputs`` inputs each; returns one :class:`Report` per target."""
    reports = []
    with isolated_session() as session:
        for name in names:
            target = make_target(name, session)
            try:
                reports.append(run_target(target, inputs, seed, hang_s))
            finally:
                getattr(target, "close", lambda: None)()
            if progress is not None:
                progress(reports[-1])
    return reports


__all__ = ["HEADER", "Report", "TARGETS", "run", "run_target", "make_target", "isolated_session"]
