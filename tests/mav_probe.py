"""A MAVLink probe: send scripted messages to one vehicle's API link, record every reply with its time.

The same probe sequences run against real PX4 SITL and against ``swarm sim`` (tests/test_px4_differential.py);
what they return is plain data (message kinds, counts, fields), so the two vehicles' answers compare reply by
reply.  The shell is one UDP socket bound where the vehicle sends its API link (PX4: 14540 + k): the vehicle
speaks first, the probe learns its address from the first datagram and answers there, as MAVSDK's
``udpin://`` does.  Time is ``time.monotonic()`` relative to the probe's start; every decoded message is kept
in :attr:`Probe.log` as ``(t, msg)``, t the time its datagram reached the socket (the kernel's timestamp), not
the time the probe read it.
"""
from __future__ import annotations

import math
import socket
import struct
import time
from collections import Counter
from dataclasses import dataclass

from mavwire.codec import Codec, Msg, mav, message_name

NAN = float("nan")
#: the probe's own ids: a ground station (QGroundControl's 255/190 would be filtered by MAVSDK-based tools)
PROBE_IDS = (245, 190)
#: Linux's SO_TIMESTAMPNS (= SCM_TIMESTAMPNS; Python's socket module does not name it): each datagram comes with
#: the kernel's receive time, a struct timespec (CLOCK_REALTIME)
SO_TIMESTAMPNS = 35
TIMESPEC = struct.Struct("@qq")


def _arrival(ancillary) -> float | None:
    """The kernel's receive time of a datagram (time.time()'s clock) from recvmsg's ancillary data, or None."""
    for level, kind, data in ancillary:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(data) >= TIMESPEC.size:
            sec, nsec = TIMESPEC.unpack_from(data)
            return sec + nsec * 1e-9
    return None


class Probe:
    """One UDP MAVLink client of one vehicle (see module docstring)."""

    def __init__(self, listen_port: int, target_system: int, sysid: int = PROBE_IDS[0], compid: int = PROBE_IDS[1],
                 host: str = "127.0.0.1"):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        # PX4 streams ~500 messages/s; a probe thread descheduled for seconds on a loaded machine (load 12-16 on 2
        # cores) overflowed the default 208 KB buffer and lost the answer it waited for
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        # each datagram's time is when the kernel received it, not when this thread read it: a probe thread
        # behind on a loaded machine (load 9-11 on 2 cores) read PX4's failsafe HEARTBEAT 0.9 s after it came
        # and a timing check failed (3.15 s against 2.3 s)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            self.kernel_times = True
        except OSError:
            self.kernel_times = False
        self.lag_max = 0.0  # the longest a datagram waited in the socket before it was read [s]
        self.sock.bind((host, listen_port))
        self.sock.settimeout(0.02)
        self.codec = Codec(sysid, compid)
        self.target = target_system
        self.peer: tuple[str, int] | None = None
        self.t0 = time.monotonic()
        self.log: list[tuple[float, object]] = []
        self.sent: list[tuple[float, str]] = []
        self.unknown: Counter = Counter()  # message ids outside pymavlink's common dialect (EVENT 410, ...)

    def close(self) -> None:
        self.sock.close()

    def now(self) -> float:
        return time.monotonic() - self.t0

    # -- the shell ------------------------------------------------------------------------------------
    def pump(self, seconds: float = 0.0) -> list:
        """Receive for ``seconds`` (at least one read); returns the messages that arrived, also logged."""
        got = []
        end = time.monotonic() + seconds
        while True:
            try:
                data, ancillary, _, addr = self.sock.recvmsg(65535, socket.CMSG_SPACE(TIMESPEC.size))
            except (socket.timeout, BlockingIOError):
                data = None
            if data:
                for mid in frame_ids(data):
                    if message_name(mid) is None:
                        self.unknown[mid] += 1
                msgs = [m for m in self.codec.decode(data) if m.get_srcSystem() == self.target]
                if msgs and self.peer is None:
                    self.peer = addr
                t = self.now()
                if self.kernel_times:
                    arrived = _arrival(ancillary)
                    if arrived is not None:  # (the kernel's wall clock, onto time.monotonic())
                        lag = max(0.0, time.time() - arrived)
                        self.lag_max = max(self.lag_max, lag)
                        t -= lag
                for m in msgs:
                    self.log.append((t, m))
                got.extend(msgs)
            if time.monotonic() >= end:
                return got

    def wait_peer(self, timeout: float = 30.0) -> None:
        end = time.monotonic() + timeout
        while self.peer is None:
            if time.monotonic() > end:
                raise TimeoutError(f"no MAVLink from system {self.target} in {timeout:g} s")
            self.pump(0.1)

    def send(self, *msgs: Msg) -> float:
        assert self.peer is not None, "the vehicle has not spoken yet (wait_peer)"
        t = self.now()
        self.sock.sendto(self.codec.encode_many(msgs), self.peer)
        self.sent.extend((t, m.name) for m in msgs)
        return t

    def heartbeat(self) -> float:
        return self.send(Msg("HEARTBEAT", {"type": mav.MAV_TYPE_GCS, "autopilot": mav.MAV_AUTOPILOT_INVALID,
                                           "base_mode": 0, "custom_mode": 0, "system_status": mav.MAV_STATE_ACTIVE,
                                           "mavlink_version": 3}))

    # -- requests ------------------------------------------------------------------------------------------
    def since(self, t: float, name: str | None = None, where=None) -> list:
        return [m for (tm, m) in self.log if tm >= t and (name is None or m.get_type() == name)
                and (where is None or where(m))]

    def wait(self, t: float, name: str | None, where=None, timeout: float = 2.0):
        """The first ``name`` message logged at or after ``t`` (that ``where`` accepts), waiting up to ``timeout``;
        None if none came."""
        end = time.monotonic() + timeout
        while True:
            found = self.since(t, name, where)
            if found:
                return found[0]
            if time.monotonic() > end:
                return None
            self.pump(0.02)

    def command(self, command: int, *params: float, target_system: int | None = None, target_component: int = 1,
                timeout: float = 3.0, settle: float = 0.0):
        """Send a COMMAND_LONG (unset params NaN, as MAVSDK); returns (ack or None, send time).  ``settle``: keep
        receiving this long after the ack (for what the vehicle says after it)."""
        p = list(params) + [NAN] * (7 - len(params))
        t = self.send(Msg("COMMAND_LONG", {
            "target_system": self.target if target_system is None else target_system,
            "target_component": target_component, "command": command, "confirmation": 0,
            **{f"param{i + 1}": p[i] for i in range(7)}}))
        ack = self.wait(t, "COMMAND_ACK", lambda m: m.command == command, timeout)
        if settle:
            self.pump(settle)
        return ack, t

    def result(self, command: int, *params: float, **kw) -> int | None:
        ack, _ = self.command(command, *params, **kw)
        return None if ack is None else ack.result

    def set_mode(self, main: int, sub: int = 0, **kw):
        return self.command(mav.MAV_CMD_DO_SET_MODE, float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main),
                            float(sub), **kw)

    def setpoint(self, x=NAN, y=NAN, z=NAN, vx=0.0, vy=0.0, vz=0.0, type_mask=None) -> float:
        """A SET_POSITION_TARGET_LOCAL_NED; by default a zero-velocity one (position and acceleration ignored)."""
        if type_mask is None:
            type_mask = 0b110111000111 if math.isnan(x) else 0b110111111000
        return self.send(Msg("SET_POSITION_TARGET_LOCAL_NED", {
            "time_boot_ms": int(self.now() * 1000), "target_system": self.target, "target_component": 1,
            "coordinate_frame": mav.MAV_FRAME_LOCAL_NED, "type_mask": type_mask,
            "x": 0.0 if math.isnan(x) else x, "y": 0.0 if math.isnan(y) else y, "z": 0.0 if math.isnan(z) else z,
            "vx": vx, "vy": vy, "vz": vz, "afx": 0.0, "afy": 0.0, "afz": 0.0, "yaw": 0.0, "yaw_rate": 0.0}))

    def statustexts(self, t: float) -> list[str]:
        """The texts of the STATUSTEXTs since ``t``, chunks joined (by ``id``), in the order they began."""
        texts: list[list] = []  # [id, text]
        for m in self.since(t, "STATUSTEXT"):
            if m.chunk_seq > 0 and texts and texts[-1][0] == m.id:
                texts[-1][1] += m.text
            else:
                texts.append([m.id, m.text])
        return [text for _, text in texts]


# -- pure helpers over a log ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Rate:
    name: str
    count: int
    hz: float


def rates(log, t0: float, t1: float) -> dict[str, float]:
    """Messages per second of each kind received in [t0, t1)."""
    c = Counter(m.get_type() for (t, m) in log if t0 <= t < t1)
    return {k: v / (t1 - t0) for k, v in c.items()}


def custom_mode_of(hb) -> tuple[int, int]:
    return (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF


def frame_ids(data: bytes) -> list[int]:
    """The message ids of the MAVLink 2 frames in a datagram (by their headers; CRC not checked)."""
    ids, i = [], 0
    while i + 10 <= len(data):
        if data[i] != 0xFD:
            i += 1
            continue
        n, incompat = data[i + 1], data[i + 2]
        ids.append(data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16)
        i += 12 + n + (13 if incompat & 1 else 0)
    return ids
