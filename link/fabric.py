"""The Zenoh fabric between processes: session configuration, key expressions, payload codecs.

Zenoh carries what MAVLink has no message for (DESIGN.md section 3) under one prefix.  Anything
that must arrive is published RELIABLE with BLOCK congestion control (the default DROP loses
samples under load).  Payloads are fixed-layout little-endian binary, decoded with validation:
a payload of the wrong size, or naming a follower outside the swarm, is counted as malformed and dropped.

Keys (``P`` = ``zenoh.prefix``):

    P/state/<m>     follower m's state after a slot: u64 slot, 9 x f64 state   (80 bytes)
"""
from __future__ import annotations

import json
import struct
import threading
import numpy as np

from swarm_scenario.schema import ZenohConfig

STATE = struct.Struct("<Q9d")


def session_config(cfg: ZenohConfig, listen: list[str] | None = None, connect: list[str] | None = None):
    """A ``zenoh.Config`` from the scenario's [zenoh] section (arguments override its endpoints)."""
    import zenoh

    listen = list(listen if listen is not None else (cfg.listen or ("tcp/127.0.0.1:0",)))
    connect = list(connect if connect is not None else (cfg.connect or ()))
    conf = {
        "mode": cfg.mode,
        "listen": {"endpoints": listen},
        "connect": {"endpoints": connect},
        "scouting": {"multicast": {"enabled": cfg.multicast_scouting}, "gossip": {"enabled": True}},
    }
    return zenoh.Config.from_json5(json.dumps(conf))


def open_session(cfg: ZenohConfig, listen: list[str] | None = None, connect: list[str] | None = None):
    import zenoh

    return zenoh.open(session_config(cfg, listen, connect))


def reliable_publisher(session, key: str):
    import zenoh

    return session.declare_publisher(key, reliability=zenoh.Reliability.RELIABLE,
                                     congestion_control=zenoh.CongestionControl.BLOCK)


def encode_state(slot: int, x: np.ndarray) -> bytes:
    return STATE.pack(slot, *(float(v) for v in x))


def decode_state(payload: bytes) -> tuple[int, np.ndarray]:
    """``(slot, x)``; raises ValueError on a malformed payload."""
    if len(payload) != STATE.size:
        raise ValueError(f"state payload has {len(payload)} bytes, expected {STATE.size}")
    slot, *x = STATE.unpack(payload)
    return slot, np.array(x)


HISTORY = 8


class ZenohNeighbours:
    """Neighbour states of the paper model's ring, exchanged over Zenoh.

    ``publish(m, slot, x)`` after each slot (x = the state at the start of ``slot``);
    ``get(m, slot)`` returns follower m's state at ``slot`` (0-based m).  In real time it returns the
    newest state received up to that slot (or the initial state); with ``wait_s`` (lockstep) it waits
    up to that long for exactly ``slot``.  The last few slots of every follower are kept, so a
    neighbour one slot ahead does not hide the state asked for.
    """

    def __init__(self, session, prefix: str, x0: np.ndarray, hosted: list[int], wait_s: float | None = None):
        self.session = session
        self.prefix = prefix
        self.wait_s = wait_s
        self.malformed = 0
        self.received = 0
        self._cond = threading.Condition()
        self._history = {m: {0: np.array(x0[m], dtype=float)} for m in range(len(x0))}
        self._publishers = {m: reliable_publisher(session, f"{prefix}/state/{m + 1}") for m in hosted}
        self._sub = session.declare_subscriber(f"{prefix}/state/*", self._on_sample)

    def _on_sample(self, sample) -> None:
        try:
            m = int(str(sample.key_expr).rsplit("/", 1)[1]) - 1
            slot, x = decode_state(sample.payload.to_bytes())
            if m not in self._history:  # non-finite states pass: a diverging paper model is a legitimate state
                raise ValueError(f"follower {m + 1} is not in this swarm")
        except (ValueError, IndexError):
            self.malformed += 1
            return
        with self._cond:
            self.received += 1
            hist = self._history[m]
            hist[slot] = x
            for old in sorted(hist)[:-HISTORY]:
                del hist[old]
            self._cond.notify_all()

    def publish(self, m: int, slot: int, x: np.ndarray) -> None:
        self._publishers[m].put(encode_state(slot, x))

    def get(self, m: int, slot: int) -> np.ndarray:
        with self._cond:
            hist = self._history[m]
            if self.wait_s is not None:
                if not self._cond.wait_for(lambda: slot in hist, timeout=self.wait_s):
                    raise TimeoutError(f"no state of follower {m + 1} for slot {slot} within {self.wait_s} s")
                return hist[slot].copy()
            usable = [s for s in hist if s <= slot]
            return hist[max(usable) if usable else min(hist)].copy()

    def close(self) -> None:
        for p in self._publishers.values():
            p.undeclare()
        self._sub.undeclare()
