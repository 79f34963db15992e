"""Fuzz targets for every Zenoh payload decoder, through the subscriber callbacks that use it.

One target per decoder of :mod:`link.fabric`; each input goes to every process callback that decodes that
key (the leader's, the emulator's, the followers' lockstep shell, the launcher's collector, the neighbour
exchange), exactly as a Zenoh sample would.  The decoder's contract is to return or raise ``ValueError``;
a callback must count each rejected payload in its ``malformed`` counter and never raise.
"""
from __future__ import annotations

import json

import numpy as np

from link import fabric

from .mavlink_targets import fuzz_scenario
from .mutate import INTERESTING_FLOATS, mutate_bytes, mutate_json, pick, random_bytes

M, N_T = 2, 3


class Sample:
    """What a callback reads of a Zenoh sample: ``payload.to_bytes()`` (a real ``zenoh.ZBytes``)."""

    __slots__ = ("payload",)

    def __init__(self, data: bytes):
        import zenoh

        self.payload = zenoh.ZBytes(data)


class Owners:
    """One of each process object that subscribes to the fabric, on one real (isolated) Zenoh session."""

    def __init__(self, session):
        from groundstation.collector import Collector
        from groundstation.leader import LeaderProcess
        from link.emulator import Emulator
        from swarm_sim.host import build_host
        from swarm_sim.lockstep_shell import LockstepSim
        from swarm_sim.paper_model import paper_setup

        sc = fuzz_scenario("paper", followers=M, extra={"run": {"slots": 50}})
        ps = paper_setup(sc, streams=())
        self.leader = LeaderProcess(sc, session, None)
        self.emulator = Emulator(sc, session)
        self.sim = LockstepSim(sc, build_host(sc, [1, 2]), [1, 2], session)
        self.collector = Collector(sc, session, ps.model, ps.x0, ps.r0)
        self.neighbours = fabric.ZenohNeighbours(session, "fuzz/nb", ps.x0, [0])

    def close(self) -> None:
        self.collector.close()
        self.neighbours.close()


def _rng_slot(rng) -> int:
    return int(rng.integers(0, 60)) if rng.random() < 0.8 else int(rng.integers(0, 1 << 63))


def _seed_csi(rng):
    return fabric.encode_csi(_rng_slot(rng), rng.normal(size=(M, 9, N_T)))


def _seed_sim(rng):
    return fabric.encode_sim_done(_rng_slot(rng), int(rng.integers(0, 1 << 40)), rng.integers(0, 2, M))


def _seed_flags(rng):
    return fabric.encode_flags(_rng_slot(rng), rng.integers(0, 2, M))


def _seed_radio(rng):
    return fabric.encode_radio(_rng_slot(rng), rng.exponential(size=M), rng.integers(0, 2, M))


def _seed_timing(rng):
    return fabric.encode_timing(_rng_slot(rng), float(rng.normal()), bool(rng.random() < 0.5))


def _seed_control(rng):
    kind = pick(rng, ("start", "start", "done", "abort"))
    if kind == "start":
        extra = {"slots": int(rng.integers(1, 60))}
        if rng.random() < 0.5:
            extra["t0"] = 1.7e9 + float(rng.random())
        return fabric.encode_control("start", **extra)
    if kind == "abort":
        return fabric.encode_control("abort", who=pick(rng, ("sim", "link", "launcher")), reason="slot 3: no CSI")
    return fabric.encode_control("done")


def _seed_states(rng):
    k = int(rng.integers(1, M + 1))
    followers = sorted(rng.choice(np.arange(1, M + 1), size=k, replace=False).tolist())
    return fabric.encode_states(_rng_slot(rng), followers, rng.normal(size=(k, 9)))


def _aligned_float(rng, data: bytes) -> bytes:
    """Overwrite an aligned float64 (after the u64 slot) with an edge value."""
    b = bytearray(data)
    if len(b) >= 16:
        at = 8 + 8 * int(rng.integers((len(b) - 8) // 8))
        b[at:at + 8] = np.float64(pick(rng, INTERESTING_FLOATS)).tobytes()
    return bytes(b)


# decoder name -> (seed generator, reference decoder, callbacks of the owners)
DECODERS = {
    "csi": (_seed_csi, lambda p: fabric.decode_csi(p, M, N_T), lambda o: [(o.leader._on_csi, o.leader.board)]),
    "sim clock": (_seed_sim, lambda p: fabric.decode_sim_done(p, M),
                  lambda o: [(o.leader._on_sim_clock, o.leader.board)]),
    "flags": (_seed_flags, lambda p: fabric.decode_flags(p, M),
              lambda o: [(o.emulator._on_leader_clock, o.emulator.board), (o.sim._on_link_clock, o.sim.board),
                         (o.collector._on_delta, o.collector)]),
    "radio": (_seed_radio, lambda p: fabric.decode_radio(p, M), lambda o: [(o.collector._on_radio, o.collector)]),
    "timing": (_seed_timing, fabric.decode_timing,
               lambda o: [(o.collector._on_timing, o.collector), (o.collector._on_step_timing, o.collector)]),
    "control": (_seed_control, fabric.decode_control,
                lambda o: [(o.leader._on_control, o.leader.board), (o.emulator._on_control, o.emulator.board),
                           (o.sim._on_control, o.sim.board)]),
    "states": (_seed_states, fabric.decode_states,
               lambda o: [(o.collector._on_state, o.collector), (o.neighbours._on_sample, o.neighbours)]),
}


class ZenohTarget:
    """One decoder of ``link.fabric`` and every callback that uses it."""

    RENEW = 20000  # fresh owners now and then: their per-slot boards keep what they accepted

    def __init__(self, decoder: str, session):
        self.name = f"zenoh {decoder}"
        self.decoder = decoder
        self.session = session
        self.seed_fn, self.reference, self.callbacks_of = DECODERS[decoder]
        self.owners = None
        self.fed = 0

    def close(self) -> None:
        if self.owners is not None:
            self.owners.close()

    def next_input(self, rng) -> bytes:
        seed = self.seed_fn(rng)
        r = rng.random()
        if r < 0.1:
            return seed
        if self.decoder == "control" and r < 0.55:
            return mutate_json(rng, seed)
        if r < 0.7:
            return mutate_bytes(rng, seed, [self.seed_fn(rng)])
        if r < 0.9:
            return _aligned_float(rng, seed)
        return random_bytes(rng, int(rng.integers(0, 300)))

    def feed(self, data: bytes) -> str:
        if self.fed % self.RENEW == 0:
            self.close()
            self.owners = Owners(self.session)
        self.fed += 1
        try:
            value = self.reference(data)
            accepted = True
        except ValueError:
            accepted = False
        if accepted:
            _check_value(self.decoder, value)
        for callback, counter in self.callbacks_of(self.owners):
            before = counter.malformed
            callback(Sample(data))
            moved = counter.malformed - before
            assert moved in ((0, 1) if accepted else (1,)), f"{callback.__qualname__}: malformed moved by {moved}"
        return "accepted" if accepted else "malformed"


def _check_value(decoder: str, value) -> None:
    """What an accepted payload must look like."""
    if decoder == "csi":
        assert value[1].shape == (M, 9, N_T) and np.all(np.isfinite(value[1]))
    elif decoder in ("flags", "sim clock"):
        assert value[-1].shape == (M,)
    elif decoder == "control":
        assert value["kind"] in ("start", "done", "abort")
        if value["kind"] == "start":
            assert type(value["slots"]) is int and float(value.get("t0", 0.0)) == float(value.get("t0", 0.0))
        json.dumps(value)
    elif decoder == "states":
        assert value[2].shape == (len(value[1]), 9)
