"""The thin UDP shell around a :class:`~swarm_sim.host.SwarmHost`: sockets, the clock, nothing else.

Each hosted follower (PX4 SITL instance i = m - 1) gets one UDP socket per link, bound like PX4's:
the API/offboard link on ``api_local_base + i``, sending to ``host:api_remote_base + i``; the GCS link
on ``gcs_local_base + i``, sending to ``host:gcs_remote_port``.  As in PX4, a link sends to its
default remote until it hears a peer, then answers that peer (:class:`Peer`); unlike PX4 it only
locks onto a peer that sent a well-formed MAVLink message (so garbage cannot hijack a link), and it
re-learns a new peer when the locked one has been silent for ``RELEARN_S`` seconds.

In real time the shell wakes every ``sim.realtime_tick_ms``, advances the host to the monotonic
clock and sends what is due.  Lockstep stepping (an external slot clock) is driven by the
distributed stack through :meth:`UdpSim.step_slot`.
"""
from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass

from .host import SwarmHost

RELEARN_S = 5.0


@dataclass
class Peer:
    """Where a link sends: its default remote until a peer speaks, then that peer."""

    default: tuple[str, int]
    current: tuple[str, int] | None = None
    last_heard: float = -1e9

    def heard(self, addr: tuple[str, int], now: float) -> None:
        if self.current is None or addr == self.current or now - self.last_heard > RELEARN_S:
            self.current = addr
        if addr == self.current:
            self.last_heard = now

    @property
    def address(self) -> tuple[str, int]:
        return self.current or self.default


class _Endpoint(asyncio.DatagramProtocol):
    def __init__(self, sim: "UdpSim", index: int, link: str):
        self.sim, self.index, self.link = sim, index, link
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        self.sim.on_datagram(self.index, self.link, data, addr)

    def error_received(self, exc: Exception) -> None:  # e.g. ICMP port unreachable on loopback
        self.sim.send_errors += 1


class UdpSim:
    """Real sockets for a host of followers (``followers``: their 1-based numbers, in host order)."""

    def __init__(self, host: SwarmHost, sim_cfg, followers: list[int], on_slot=None):
        self.host = host
        self.on_slot = on_slot  # on_slot(slot, states): after each slot of slot-discrete physics
        self.cfg = sim_cfg
        self.followers = followers
        self.endpoints: dict[tuple[int, str], _Endpoint] = {}
        self.peers: dict[tuple[int, str], Peer] = {}
        self.send_errors = 0
        self.datagrams_in = 0
        self.datagrams_out = 0
        self._t0 = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self._t0

    def local_port(self, m: int, link: str) -> int:
        i = m - 1
        return self.cfg.api_local_base + i if link == "api" else self.cfg.gcs_local_base + i

    def remote(self, m: int, link: str) -> tuple[str, int]:
        i = m - 1
        port = self.cfg.api_remote_base + i if link == "api" else self.cfg.gcs_remote_port
        return self.cfg.host, port

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        for k, m in enumerate(self.followers):
            for link in self.host.cores[k].cfg.links:
                transport, proto = await loop.create_datagram_endpoint(
                    lambda k=k, link=link: _Endpoint(self, k, link), local_addr=(self.cfg.bind, self.local_port(m, link)))
                self.endpoints[(k, link)] = proto
                self.peers[(k, link)] = Peer(self.remote(m, link))

    def close(self) -> None:
        for ep in self.endpoints.values():
            if ep.transport is not None:
                ep.transport.close()
        self.endpoints.clear()

    def on_datagram(self, index: int, link: str, data: bytes, addr) -> None:
        self.datagrams_in += 1
        now = self.now()
        good = self.host.receive(index, link, data, now)
        if good:
            self.peers[(index, link)].heard(addr, now)

    def flush(self) -> None:
        for index, link, data in self.host.outbox():
            ep = self.endpoints.get((index, link))
            if ep is None or ep.transport is None:
                continue
            try:
                ep.transport.sendto(data, self.peers[(index, link)].address)
                self.datagrams_out += 1
            except OSError:
                self.send_errors += 1

    def step_slot(self) -> None:
        """Lockstep: one slot, then send its telemetry."""
        self.host.step_slot()
        self.flush()

    async def run_realtime(self, stop: asyncio.Event, duration: float | None = None) -> None:
        """Advance the host with the wall clock until ``stop`` is set (or ``duration`` seconds pass)."""
        tick = self.cfg.realtime_tick_ms / 1000.0
        self._t0 = time.monotonic() - self.host.now
        end = None if duration is None else self.now() + duration
        while not stop.is_set():
            now = self.now()
            if end is not None and now >= end:
                break
            slot = self.host.slot
            self.host.advance(now)
            if self.on_slot is not None and self.host.slot != slot:
                self.on_slot(self.host.slot, self.host.physics.x)
            self.flush()
            next_tick = now + tick - self.now()
            try:
                await asyncio.wait_for(stop.wait(), timeout=max(next_tick, 0.0005))
            except asyncio.TimeoutError:
                pass
