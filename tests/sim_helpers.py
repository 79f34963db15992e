"""Pumping bytes between a MAVLink client codec and a SwarmHost, no sockets (h11's ConnectionPair idea)."""
from __future__ import annotations

import math
import weakref
from collections import defaultdict

from conftest import scenario
from mavwire.codec import Codec, Msg, mav
from swarm_sim.host import build_host

NAN = float("nan")
CLIENT = (245, 190)


def host_for(extra=None, followers=(1,)):
    sc = scenario({"swarm": {"followers": max(followers), **((extra or {}).pop("swarm", {}))}, **(extra or {})})
    return build_host(sc, list(followers)), sc


_PENDING: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _route(host) -> dict:
    """Move everything the host queued into per-(follower, link) lists shared by all clients of it."""
    pending = _PENDING.setdefault(host, defaultdict(list))
    for i, link, data in host.outbox():
        pending[(i, link)].append(data)
    return pending


class Client:
    """A MAVLink peer that talks to one follower of a host over a named link."""

    def __init__(self, host, index=0, link="api", sysid=CLIENT[0], compid=CLIENT[1]):
        self.host, self.index, self.link = host, index, link
        self.codec = Codec(sysid, compid)
        self.inbox: list = []

    @property
    def target(self) -> int:
        return self.host.cores[self.index].cfg.sysid

    def send(self, *msgs: Msg, now: float | None = None) -> None:
        self.host.receive(self.index, self.link, self.codec.encode_many(msgs), self.host.now if now is None else now)

    def pump(self) -> list:
        """Decode everything the host queued for this follower and link."""
        got = []
        pending = _route(self.host)
        for data in pending.pop((self.index, self.link), []):
            got.extend(self.codec.decode(data))
        self.inbox.extend(got)
        return got

    def command(self, command: int, *params: float, target_system=None, target_component=1, now=None):
        p = list(params) + [NAN] * (7 - len(params))
        self.send(Msg("COMMAND_LONG", {"target_system": self.target if target_system is None else target_system,
                                       "target_component": target_component, "command": command,
                                       "confirmation": 0, **{f"param{i + 1}": p[i] for i in range(7)}}), now=now)
        acks = [m for m in self.pump() if m.get_type() == "COMMAND_ACK" and m.command == command]
        return acks

    def result(self, command: int, *params: float, **kw) -> int | None:
        acks = self.command(command, *params, **kw)
        return acks[-1].result if acks else None

    def setpoint(self, x=0.0, y=0.0, z=0.0, vx=0.0, vy=0.0, vz=0.0, ax=0.0, ay=0.0, az=0.0, type_mask=0x0C00,
                 frame=None, target_system=None, now=None) -> None:
        self.send(Msg("SET_POSITION_TARGET_LOCAL_NED", {
            "time_boot_ms": 0, "target_system": self.target if target_system is None else target_system,
            "target_component": 1, "coordinate_frame": mav.MAV_FRAME_LOCAL_NED if frame is None else frame,
            "type_mask": type_mask, "x": x, "y": y, "z": z, "vx": vx, "vy": vy, "vz": vz,
            "afx": ax, "afy": ay, "afz": az, "yaw": 0.0, "yaw_rate": 0.0}), now=now)

    def of(self, name: str) -> list:
        return [m for m in self.inbox if m.get_type() == name]


def run_for(host, seconds: float, tick: float = 0.01, every=None) -> None:
    """Advance a host in real-time steps of ``tick`` seconds; ``every(now)`` runs before each step."""
    steps = int(math.ceil(seconds / tick - 1e-9))
    for _ in range(steps):
        if every is not None:
            every(host.now)
        host.advance(host.now + tick)


def set_mode_params(mode) -> tuple:
    main, sub = mode.value
    return (float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub))
