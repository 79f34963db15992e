"""The Zenoh fabric between processes: session configuration, key expressions, payload codecs.

Zenoh carries what MAVLink has no message for (DESIGN.md section 3) under one prefix.  Anything
that must arrive is published RELIABLE with BLOCK congestion control (the default DROP loses
samples under load).  Payloads are fixed-layout little-endian binary, decoded with validation:
a payload of the wrong size, or naming a follower outside the swarm, is counted as malformed and dropped.

Keys (``P`` = ``zenoh.prefix``; M followers, N_t antennas; all integers little-endian):

    P/states         true states after a slot: u64 slot, u32 K, K x (u32 m, 9 x f64)   (metrics, neighbours)
    P/up/<m>         a datagram leader -> follower m, raw MAVLink bytes  (emulator leader side -> follower side)
    P/down/<m>       a datagram follower m -> leader, raw MAVLink bytes  (emulator follower side -> leader side)
    P/csi            u64 slot, M x 9 x N_t f64: the leader's CSI estimates Hhat_m(slot)
    P/clock/leader   u64 slot, M x u8 delta: the leader is done with the slot (setpoints sent for delta = 1)
    P/clock/link     u64 slot, M x u8 frames: the emulator delivered the slot (frames sent to each follower)
    P/clock/sim      u64 slot, u64 telemetry time_usec, M x u8 hosted: a simulator stepped to ``slot``
    P/radio          u64 slot, M x f64 radiated power, M x u8 lost: the radio's report of the slot
    P/timing         u64 slot, f64 lateness s, u8 missed: real time, when the leader's decision went out
    P/timing/sim     the same layout: real time, how late a simulator stepped the slot (its clock's jitter)
    P/control        JSON: {"kind": "start" | "done" | "abort" | "lost" | "rejoin", ...}
    P/alive/...      liveliness tokens: who is on the fabric (link.presence)
"""
from __future__ import annotations

import json
import math
import struct
import time
import threading

import numpy as np

from swarm_scenario.schema import ZenohConfig

STATE = struct.Struct("<Q9d")


def session_config(cfg: ZenohConfig, listen: list[str] | None = None, connect: list[str] | None = None):
    """A ``zenoh.Config`` from the scenario's [zenoh] section (arguments override its endpoints)."""
    import zenoh

    return zenoh.Config.from_json5(json.dumps(config_dict(cfg, listen, connect)))


def config_dict(cfg: ZenohConfig, listen: list[str] | None = None, connect: list[str] | None = None) -> dict:
    """The Zenoh configuration (zenoh 1.x keys) of a [zenoh] section, as a dict; docs/deploy.md "Security"."""
    no_tcp = cfg.protocols is not None and "tcp" not in cfg.protocols
    default_listen = () if cfg.mode == "client" or no_tcp else ("tcp/127.0.0.1:0",)  # clients do not listen
    listen = list(listen if listen is not None else (cfg.listen or default_listen))
    connect = list(connect if connect is not None else (cfg.connect or ()))
    conf = {
        "mode": cfg.mode,
        "listen": {"endpoints": listen},
        "connect": {"endpoints": connect},
        "scouting": {"multicast": {"enabled": cfg.multicast_scouting}, "gossip": {"enabled": True}},
    }
    link = {}
    if cfg.protocols is not None:
        link["protocols"] = list(cfg.protocols)
    tls = {}
    if cfg.tls_root_ca is not None:
        tls["root_ca_certificate"] = cfg.tls_root_ca
    if cfg.tls_cert is not None:  # the same identity whichever side opens the link
        tls.update(listen_certificate=cfg.tls_cert, listen_private_key=cfg.tls_key,
                   connect_certificate=cfg.tls_cert, connect_private_key=cfg.tls_key)
    if tls:
        tls.update(enable_mtls=cfg.tls_mutual, verify_name_on_connect=cfg.tls_verify_name)
        link["tls"] = tls
    transport = {"link": link} if link else {}
    usrpwd = {}
    if cfg.user is not None:
        from swarm_scenario.zenoh_files import read_password

        usrpwd.update(user=cfg.user, password=read_password(cfg.password_file))
    if cfg.credentials_file is not None:
        usrpwd["dictionary_file"] = cfg.credentials_file
    if usrpwd:
        transport["auth"] = {"usrpwd": usrpwd}
    if transport:
        conf["transport"] = transport
    if cfg.restrict_keys:
        conf["access_control"] = prefix_acl(cfg.prefix)
    return conf


#: Every message kind Zenoh's access control filters (zenoh 1.x).
ACL_MESSAGES = ("put", "delete", "declare_subscriber", "query", "reply", "declare_queryable", "liveliness_token",
                "liveliness_query", "declare_liveliness_subscriber")


def prefix_acl(prefix: str) -> dict:
    """Access control that allows every message on ``prefix/**``, both ways, and denies everything else."""
    return {"enabled": True, "default_permission": "deny",
            "rules": [{"id": "run-prefix", "permission": "allow", "flows": ["ingress", "egress"],
                       "messages": list(ACL_MESSAGES), "key_exprs": [f"{prefix}/**"]}],
            "subjects": [{"id": "anyone"}],
            "policies": [{"rules": ["run-prefix"], "subjects": ["anyone"]}]}


def open_session(cfg: ZenohConfig, listen: list[str] | None = None, connect: list[str] | None = None):
    import zenoh

    return zenoh.open(session_config(cfg, listen, connect))


def reliable_publisher(session, key: str):
    """RELIABLE, BLOCK congestion control (never dropped), express (sent at once, not batched)."""
    import zenoh

    return session.declare_publisher(key, reliability=zenoh.Reliability.RELIABLE,
                                     congestion_control=zenoh.CongestionControl.BLOCK, express=True)


def view_publisher(session, key: str):
    """For what only an onlooker (``swarm view``) reads: best effort, DROP congestion control, so that a slow
    or stalled onlooker can never hold the run back (a sample it misses is a gap on its page)."""
    import zenoh

    return session.declare_publisher(key, reliability=zenoh.Reliability.BEST_EFFORT,
                                     congestion_control=zenoh.CongestionControl.DROP)


def undeclare(*entities) -> None:
    """Undeclare every subscriber and publisher in the given iterables (a process's shutdown)."""
    for group in entities:
        for entity in group:
            entity.undeclare()


def subscribe(session, key: str, callback):
    """A subscriber whose callback runs on Zenoh's own thread (no hand-off to a Python thread).

    Callbacks here only decode a payload and store it, so they are quick and never block.
    """
    import zenoh

    return session.declare_subscriber(key, zenoh.handlers.Callback(callback, indirect=False))


U64 = struct.Struct("<Q")
U64x2 = struct.Struct("<QQ")


def encode_csi(slot: int, hhat: np.ndarray) -> bytes:
    return U64.pack(slot) + np.ascontiguousarray(hhat, dtype="<f8").tobytes()


def decode_csi(payload: bytes, followers: int, n_t: int) -> tuple[int, np.ndarray]:
    n = followers * 9 * n_t
    if len(payload) != 8 + 8 * n:
        raise ValueError(f"CSI payload has {len(payload)} bytes, expected {8 + 8 * n}")
    slot = U64.unpack_from(payload)[0]
    hhat = np.frombuffer(payload, dtype="<f8", offset=8).reshape(followers, 9, n_t).astype(np.float64)
    if not np.all(np.isfinite(hhat)):  # a pilot estimate is always finite; a policy fed NaN would decide NaN
        raise ValueError("CSI payload has non-finite entries")
    return slot, hhat


def encode_values(slot: int, values: np.ndarray) -> bytes:
    """One float64 per follower of a slot (``P/csi_error``: ``||Hhat_m - H_m||_F^2``)."""
    return U64.pack(slot) + np.asarray(values, dtype="<f8").tobytes()


def decode_values(payload: bytes, followers: int) -> tuple[int, np.ndarray]:
    if len(payload) != 8 + 8 * followers:
        raise ValueError(f"values payload has {len(payload)} bytes, expected {8 + 8 * followers}")
    return U64.unpack_from(payload)[0], np.frombuffer(payload, dtype="<f8", offset=8).astype(np.float64)


def encode_vehicles(states: dict[int, tuple[str | None, bool]]) -> bytes:
    """The leader's view of its vehicles' heartbeats (``P/vehicles``, about once a second): {sysid: (PX4 mode
    name or None before a heartbeat, armed)}."""
    return json.dumps({str(k): [mode, bool(armed)] for k, (mode, armed) in states.items()}).encode()


def decode_vehicles(payload: bytes) -> dict[int, tuple[str | None, bool]]:
    if len(payload) > CONTROL_MAX_BYTES:
        raise ValueError(f"vehicles payload of {len(payload)} bytes is over {CONTROL_MAX_BYTES}")
    try:
        msg = json.loads(payload.decode())
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise ValueError(f"vehicles payload is not JSON ({type(exc).__name__})") from None
    if not isinstance(msg, dict):
        raise ValueError("vehicles payload is not an object")
    out = {}
    for k, v in msg.items():
        if not (k.isdigit() and 1 <= int(k) <= 255) or not isinstance(v, list) or len(v) != 2 \
                or not (v[0] is None or isinstance(v[0], str) and len(v[0]) <= 32) or not isinstance(v[1], bool):
            raise ValueError(f"vehicles payload: bad entry {k!r}")
        out[int(k)] = (v[0], v[1])
    return out


def encode_flags(slot: int, flags: np.ndarray) -> bytes:
    return U64.pack(slot) + np.asarray(flags, dtype=np.uint8).tobytes()


def decode_flags(payload: bytes, followers: int) -> tuple[int, np.ndarray]:
    if len(payload) != 8 + followers:
        raise ValueError(f"flags payload has {len(payload)} bytes, expected {8 + followers}")
    return U64.unpack_from(payload)[0], np.frombuffer(payload, dtype=np.uint8, offset=8).copy()


def encode_sim_done(slot: int, time_usec: int, hosted: np.ndarray) -> bytes:
    return U64x2.pack(slot, time_usec) + np.asarray(hosted, dtype=np.uint8).tobytes()


def decode_sim_done(payload: bytes, followers: int) -> tuple[int, int, np.ndarray]:
    if len(payload) != 16 + followers:
        raise ValueError(f"sim clock payload has {len(payload)} bytes, expected {16 + followers}")
    slot, usec = U64x2.unpack_from(payload)
    return slot, usec, np.frombuffer(payload, dtype=np.uint8, offset=16).astype(bool)


def encode_radio(slot: int, power: np.ndarray, lost: np.ndarray) -> bytes:
    return U64.pack(slot) + np.asarray(power, dtype="<f8").tobytes() + np.asarray(lost, dtype=np.uint8).tobytes()


def decode_radio(payload: bytes, followers: int) -> tuple[int, np.ndarray, np.ndarray]:
    if len(payload) != 8 + 9 * followers:
        raise ValueError(f"radio payload has {len(payload)} bytes, expected {8 + 9 * followers}")
    slot = U64.unpack_from(payload)[0]
    power = np.frombuffer(payload, dtype="<f8", count=followers, offset=8).astype(np.float64)
    lost = np.frombuffer(payload, dtype=np.uint8, offset=8 + 8 * followers).astype(bool)
    return slot, power, lost


TIMING = struct.Struct("<QdB")


def encode_timing(slot: int, lateness: float, missed: bool) -> bytes:
    return TIMING.pack(slot, lateness, int(missed))


def decode_timing(payload: bytes) -> tuple[int, float, bool]:
    if len(payload) != TIMING.size:
        raise ValueError(f"timing payload has {len(payload)} bytes, expected {TIMING.size}")
    slot, late, missed = TIMING.unpack(payload)
    return slot, late, bool(missed)


def encode_control(kind: str, **fields) -> bytes:
    return json.dumps({"kind": kind, **fields}).encode()


#: Largest control message accepted (ours are under 1 KiB).
CONTROL_MAX_BYTES = 1 << 16
#: Most slots a ``start`` may announce (``run.slots`` admits at most this many).
MAX_SLOTS = 100_000_000
#: Most followers a ``lost`` may name (``swarm.followers`` admits at most this many).
MAX_FOLLOWERS = 10_000


def decode_control(payload: bytes) -> dict:
    """A control message, its fields checked: ``start`` has ``slots`` (int) and maybe ``t0`` (finite seconds),
    ``abort`` may have ``who`` and ``reason`` (strings) and ``followers`` (a simulator's: the ones it hosts),
    ``lost`` (lockstep: the leader goes on without a follower) has ``follower`` (1-based int), ``slot`` (int,
    the first slot without it) and maybe ``reason`` (string); ``rejoin`` (lockstep: the leader takes a
    restarted follower back) has ``follower``, ``slot`` (the first slot with it again) and ``slots`` (the
    run's length).  Anything else raises ValueError."""
    if len(payload) > CONTROL_MAX_BYTES:
        raise ValueError(f"control payload of {len(payload)} bytes is over {CONTROL_MAX_BYTES}")
    try:
        msg = json.loads(payload.decode())
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:  # JSONDecodeError is a ValueError
        raise ValueError(f"control payload is not JSON ({type(exc).__name__})") from None
    if not isinstance(msg, dict) or msg.get("kind") not in ("start", "done", "abort", "lost", "rejoin"):
        raise ValueError("control payload has no known kind")
    if msg["kind"] == "start":
        slots, t0 = msg.get("slots"), msg.get("t0", 0.0)
        if type(slots) is not int or not 1 <= slots <= MAX_SLOTS:
            raise ValueError(f"start: slots must be an integer in 1..{MAX_SLOTS}")
        if not _finite_number(t0):
            raise ValueError("start: t0 must be a finite number of seconds")
    elif msg["kind"] == "abort":
        if not all(isinstance(msg.get(k, ""), str) for k in ("who", "reason")):
            raise ValueError("abort: who and reason must be strings")
        fol = msg.get("followers", [])
        if not isinstance(fol, list) or len(fol) > MAX_FOLLOWERS or not all(
                type(f) is int and 1 <= f <= MAX_FOLLOWERS for f in fol):
            raise ValueError(f"abort: followers must be a list of integers in 1..{MAX_FOLLOWERS}")
    elif msg["kind"] in ("lost", "rejoin"):
        kind, follower, slot = msg["kind"], msg.get("follower"), msg.get("slot")
        if type(follower) is not int or not 1 <= follower <= MAX_FOLLOWERS:
            raise ValueError(f"{kind}: follower must be an integer in 1..{MAX_FOLLOWERS}")
        if type(slot) is not int or not 0 <= slot <= MAX_SLOTS:
            raise ValueError(f"{kind}: slot must be an integer in 0..{MAX_SLOTS}")
        if not isinstance(msg.get("reason", ""), str):
            raise ValueError(f"{kind}: reason must be a string")
        if kind == "rejoin" and (type(msg.get("slots")) is not int or not slot < msg["slots"] <= MAX_SLOTS):
            raise ValueError(f"rejoin: slots must be an integer in slot+1..{MAX_SLOTS}")
    return msg


def from_lost_followers(msg: dict, lost) -> bool:
    """An abort from a simulator whose followers the leader has all lost (``lost``: 1-based followers): that
    process is out of the run already (e.g. resumed after a stall, its old waits running out), so it stops
    nobody."""
    fol = msg.get("followers") or []
    return msg.get("kind") == "abort" and bool(fol) and all(f in lost for f in fol)


def _finite_number(v) -> bool:
    try:
        return type(v) in (int, float) and math.isfinite(v)
    except OverflowError:  # an integer too large for a float
        return False


_STATES_HEAD = struct.Struct("<QI")
_STATE_ROW = np.dtype([("m", "<u4"), ("x", "<f8", (9,))])


def encode_states(slot: int, followers: list[int], x: np.ndarray) -> bytes:
    """The states of the followers a process hosts (1-based numbers, (K, 9) float64), in one payload."""
    rows = np.zeros(len(followers), dtype=_STATE_ROW)
    rows["m"] = followers
    rows["x"] = x
    return _STATES_HEAD.pack(slot, len(followers)) + rows.tobytes()


def decode_states(payload: bytes) -> tuple[int, list[int], np.ndarray]:
    """``(slot, followers (1-based), states (K, 9))``; raises ValueError on a malformed payload."""
    if len(payload) < _STATES_HEAD.size:
        raise ValueError("states payload too short")
    slot, k = _STATES_HEAD.unpack_from(payload)
    if len(payload) != _STATES_HEAD.size + k * _STATE_ROW.itemsize:
        raise ValueError(f"states payload of {len(payload)} bytes does not hold {k} states")
    rows = np.frombuffer(payload, dtype=_STATE_ROW, offset=_STATES_HEAD.size)
    return slot, [int(m) for m in rows["m"]], rows["x"].astype(np.float64)


HISTORY = 8


class ZenohNeighbours:
    """Neighbour states of the paper model's ring, exchanged over Zenoh.

    ``publish(slot, x)`` after each slot (the hosted followers' states at the start of ``slot``);
    ``get(m, slot)`` returns follower m's state at ``slot`` (0-based m).  In real time it returns the
    newest state received up to that slot (or the initial state); with ``wait_s`` (lockstep) it waits
    up to that long for exactly ``slot``.  The last few slots of every follower are kept, so a
    neighbour one slot ahead does not hide the state asked for.  ``lose(m, slot)`` (the leader went on
    without follower m from ``slot``): from ``slot`` on ``get`` returns m's newest state before ``slot``,
    frozen, without waiting, and states of m for ``slot`` or later are ignored; ``rejoin(m, back)`` (a
    restarted follower taken back): from ``back`` on its states count again.
    """

    def __init__(self, session, prefix: str, x0: np.ndarray, hosted: list[int], wait_s: float | None = None):
        self.session = session
        self.prefix = prefix
        self.wait_s = wait_s
        self.malformed = 0
        self.received = 0
        self._cond = threading.Condition()
        self._x0 = np.array(x0, dtype=float)
        self._history = {m: {0: self._x0[m].copy()} for m in range(len(x0))}
        self._lost: dict[int, int] = {}  # follower (0-based) -> first slot without it
        self._back: dict[int, int] = {}  # follower (0-based) -> first slot with it again (a rejoin)
        self.hosted = list(hosted)
        self._publisher = reliable_publisher(session, f"{prefix}/states")
        self._sub = subscribe(session, f"{prefix}/states", self._on_sample)

    def _on_sample(self, sample) -> None:
        try:
            slot, followers, x = decode_states(sample.payload.to_bytes())
            if any(m - 1 not in self._history for m in followers):
                raise ValueError("a follower outside this swarm")
        except ValueError:  # non-finite states pass: a diverging paper model is a legitimate state
            self.malformed += 1
            return
        with self._cond:
            self.received += len(followers)
            for m, xm in zip(followers, x):
                if self._frozen(m - 1, slot):
                    continue  # lost from an earlier slot (and not back yet): frozen
                hist = self._history[m - 1]
                hist[slot] = xm
                for old in sorted(hist)[:-HISTORY]:
                    del hist[old]
            self._cond.notify_all()

    def publish(self, slot: int, x: np.ndarray) -> None:
        """The hosted followers' states (K, 9) at ``slot``."""
        self._publisher.put(encode_states(slot, [m + 1 for m in self.hosted], x))

    def lose(self, m: int, slot: int) -> None:
        """Follower m (0-based) is lost from ``slot`` on (the leader's ``lost``): its state freezes."""
        with self._cond:
            if m in self._back and slot >= self._back.pop(m):  # lost again after it was taken back
                self._lost[m] = slot
            else:
                self._lost[m] = min(slot, self._lost.get(m, slot))
            hist = self._history[m]
            for old in [s for s in hist if s >= self._lost[m]]:
                del hist[old]
            if not hist:  # (only if it was lost at slot 0 and its history was dropped)
                hist[0] = self._x0[m].copy()
            self._cond.notify_all()

    def rejoin(self, m: int, slot: int) -> None:
        """Follower m (0-based) is back from ``slot`` on (the leader's ``rejoin``): its states count again."""
        with self._cond:
            if m in self._lost:
                self._back[m] = slot
            self._cond.notify_all()

    def _frozen(self, m: int, slot: int) -> bool:
        return self._lost.get(m, slot + 1) <= slot < self._back.get(m, MAX_SLOTS + 1)

    def get(self, m: int, slot: int) -> np.ndarray:
        with self._cond:
            hist = self._history[m]
            if self.wait_s is not None:
                if not self._cond.wait_for(lambda: slot in hist or self._frozen(m, slot), timeout=self.wait_s):
                    raise TimeoutError(f"no state of follower {m + 1} for slot {slot} within {self.wait_s} s")
                if slot in hist:
                    return hist[slot].copy()
                before = [s for s in hist if s < self._lost[m]] or [min(hist)]
                return hist[max(before)].copy()  # frozen: its newest state before the loss
            usable = [s for s in hist if s <= slot]
            return hist[max(usable) if usable else min(hist)].copy()

    def close(self) -> None:
        self._publisher.undeclare()
        self._sub.undeclare()


class Missing(TimeoutError):
    """A lockstep wait ran out: ``what`` names each missing participant or message."""

    def __init__(self, what: list[str], slot: int, timeout: float, why: str | None = None):
        self.what = what
        self.slot = slot
        self.why = why  # a participant left the fabric (link.presence), instead of the timeout running out
        super().__init__(f"slot {slot}: no {', '.join(what)} " + (f"({why})" if why else f"within {timeout:g} s"))


class SignalFlag:
    """A stop flag that a signal handler may set: no lock (``threading.Event.set`` takes a non-reentrant lock, so a
    second signal arriving while a handler held it re-entered the handler in the same thread and waited on that
    lock forever: a leader given SIGTERM twice hung, 1 run in 17).  ``handler(then)`` is a handler that sets it and
    calls ``then()`` once per signal, never re-entered by a signal that comes while it runs."""

    __slots__ = ("on", "_busy")

    def __init__(self):
        self.on = False
        self._busy = False

    def set(self) -> None:
        self.on = True

    def is_set(self) -> bool:
        return self.on

    def handler(self, then=None):
        def on_signal(signum, frame):
            if self._busy:
                return
            self._busy = True
            try:
                self.on = True
                if then is not None:
                    then()
            finally:
                self._busy = False

        return on_signal


class SlotBoard:
    """Values that other processes publish per slot, and waits that time out naming what is missing.

    Filled from Zenoh callbacks (any thread), read by the process's lockstep loop.  ``abort`` wakes
    every waiter: a participant that gave up says so on ``P/control`` and the others stop too.
    """

    def __init__(self):
        self._cond = threading.Condition()
        self._data: dict[tuple[str, int], object] = {}
        self.aborted: dict | None = None
        self.malformed = 0

    def put(self, key: str, slot: int, value) -> None:
        with self._cond:
            self._data[(key, slot)] = value
            self._cond.notify_all()

    def abort(self, msg: dict) -> None:
        with self._cond:
            if self.aborted is None:
                self.aborted = msg
            self._cond.notify_all()

    def update(self, key: str, slot: int, fn) -> None:
        """Replace the value with ``fn(old or None)`` atomically."""
        with self._cond:
            self._data[(key, slot)] = fn(self._data.get((key, slot)))
            self._cond.notify_all()

    def get(self, key: str, slot: int, default=None):
        with self._cond:
            return self._data.get((key, slot), default)

    #: While a participant waits, it publishes its last report again this often (``resend``): Zenoh delivers a
    #: sample only to the subscriptions matched when it is published, and two peers that learn of each other
    #: by gossip connect some time after the run may have started (seen in the two-host TLS test: the
    #: emulator's first slot report never reached the followers).  Receivers take a report again as the same.
    RESEND_S = 0.5

    def _wait_for(self, ready, timeout: float, resend, gone=None) -> bool:
        """``ready()`` under the lock within ``timeout``; every RESEND_S without it, ``resend()`` (outside the
        lock: a publication may block).  ``gone()``: why what is awaited will never come (a participant left,
        :mod:`link.presence`), or None; once it says so the wait ends (False)."""
        deadline = time.monotonic() + timeout
        done = ready if gone is None else (lambda: ready() or gone() is not None)
        while True:
            left = deadline - time.monotonic()
            with self._cond:
                if self._cond.wait_for(done, timeout=max(0.0, left if resend is None else min(left, self.RESEND_S))):
                    return ready()
            if time.monotonic() >= deadline:
                return False
            if resend is not None:
                resend()

    def wait(self, keys: list[str], slot: int, timeout: float, describe=lambda k: k, resend=None, gone=None) -> dict:
        """Block until every key has a value for ``slot``; raise :class:`Missing` (or Aborted) otherwise.
        ``resend``: called every RESEND_S while waiting; ``gone``: as for :meth:`_wait_for`."""
        def ready():
            return self.aborted is not None or all((k, slot) in self._data for k in keys)

        ok = self._wait_for(ready, timeout, resend, gone)
        with self._cond:
            if self.aborted is not None:
                raise Aborted(self.aborted)
            if not ok:
                raise Missing([describe(k) for k in keys if (k, slot) not in self._data], slot, timeout,
                              gone() if gone is not None else None)
            return {k: self._data[(k, slot)] for k in keys}

    def wait_until(self, predicate, timeout: float, what: str, slot: int, resend=None, gone=None):
        """Block until ``predicate()`` (called under the lock) is true; ``resend``, ``gone`` as for :meth:`wait`."""
        ok = self._wait_for(lambda: self.aborted is not None or predicate(), timeout, resend, gone)
        with self._cond:
            if self.aborted is not None:
                raise Aborted(self.aborted)
            if not ok:
                raise Missing([what], slot, timeout, gone() if gone is not None else None)

    def notify(self) -> None:
        with self._cond:
            self._cond.notify_all()

    def prune(self, before: int) -> None:
        with self._cond:
            for k in [k for k in self._data if k[1] < before]:
                del self._data[k]


class Aborted(RuntimeError):
    """Another participant stopped the run (its ``abort`` message is ``.msg``)."""

    def __init__(self, msg: dict):
        self.msg = msg
        super().__init__(f"{msg.get('who', 'a participant')} stopped the run: {msg.get('reason', '')}")
