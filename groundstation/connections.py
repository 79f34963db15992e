"""MAVLink connections of the leader, named by URL as pymavlink and MAVSDK name them.

Accepted forms (pymavlink style / MAVSDK style):

    udpin:HOST:PORT     udpin://HOST:PORT    udp://:PORT (MAVSDK: listen)   bind and answer every peer heard
    udpout:HOST:PORT    udpout://HOST:PORT   udp://HOST:PORT (MAVSDK: send)  send to HOST:PORT, read the replies
    tcp:HOST:PORT       tcp://HOST:PORT      tcpout://HOST:PORT              connect as a client (byte stream)
    serial:DEV:BAUD     serial://DEV:BAUD    DEV:BAUD (e.g. /dev/ttyUSB0:57600)   a serial port (byte stream)

A connection may carry several vehicles (PX4 SITL puts every instance past 9 on one port; a telemetry
radio carries a whole swarm): the leader tells them apart by system id and addresses everything it
sends by target system.  Each vehicle's system id is bound to one connection and address (:class:`Routes`,
:class:`mavwire.peer.PeerBinding`): the port plan's when the leader listens on loopback where PX4 SITL
instance i's API link sends to (instance i sends from ``127.0.0.1 : sim.api_local_base + i``, as the channel
emulator does), else where it is first heard.  A message claiming that system id on another connection or
from another address is a conflict - counted, reported once per address, ignored - unless the claim is valid
(its whole datagram decodes, it holds a frame of that vehicle's autopilot, signed when signing is on) and the
bound place is not the plan's and has been silent for ``mavwire.peer.REBIND_AFTER_S``.  On a ``udpout``
connection the remote is configured: nothing else is heard on it.  Datagram connections parse each datagram on its own; stream connections keep the partial
frame between reads.

A listen socket is bound without ``SO_REUSEADDR``: on Linux a second UDP socket of any user that sets it may
bind the same port too, and then receives the datagrams meant for ours.
"""
from __future__ import annotations

import re
import socket
from dataclasses import dataclass

from mavwire.peer import CONFLICT, PeerBinding
from swarm_scenario.validate import ScenarioError


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection URL."""

    kind: str  # "udpin", "udpout", "tcp", "serial"
    host: str  # host, or the serial device
    port: int  # port, or the baud rate
    url: str

    @property
    def stream(self) -> bool:
        return self.kind in ("tcp", "serial")


_FORMS = [
    (r"^udpin://([^:]*):(\d+)$", "udpin"), (r"^udpin:([^:]*):(\d+)$", "udpin"),
    (r"^udpout://([^:]+):(\d+)$", "udpout"), (r"^udpout:([^:]+):(\d+)$", "udpout"),
    (r"^udp://([^:]*):(\d+)$", "udp"), (r"^udp:([^:]*):(\d+)$", "udpin"),
    (r"^tcp(?:out)?://([^:]+):(\d+)$", "tcp"), (r"^tcp:([^:]+):(\d+)$", "tcp"),
    (r"^serial://(.+):(\d+)$", "serial"), (r"^serial:(.+):(\d+)$", "serial"),
    (r"^(/dev/[^:]+):(\d+)$", "serial"),
]


def parse_url(url: str, source: str = "--connect") -> Endpoint:
    """Parse a connection URL; raises :class:`ScenarioError` naming what is wrong."""
    for pattern, kind in _FORMS:
        m = re.match(pattern, url.strip())
        if not m:
            continue
        host, number = m.group(1), int(m.group(2))
        if kind == "udp":  # MAVSDK: no host or 0.0.0.0 listens, any other host sends
            kind = "udpin" if host in ("", "0.0.0.0") else "udpout"
        if kind == "udpin" and host == "":
            host = "0.0.0.0"
        if kind == "udpout" and host == "0.0.0.0":
            raise ScenarioError([(source, url, "0.0.0.0 is not an address to send to (use udpin to listen)")])
        if kind != "serial" and not 0 < number < 65536:
            raise ScenarioError([(source, url, f"port {number} is outside 1..65535")])
        if kind == "serial" and number <= 0:
            raise ScenarioError([(source, url, "the baud rate must be positive")])
        return Endpoint(kind, host, number, url)
    raise ScenarioError([(source, url, "not a connection URL (udpin://HOST:PORT, udpout://HOST:PORT, "
                                       "tcp://HOST:PORT, serial:///dev/ttyX:BAUD, or pymavlink's udpin:HOST:PORT ...)")])


class Connection:
    """One open connection: a file descriptor to select on, ``read()`` and ``send()``."""

    def __init__(self, ep: Endpoint):
        self.ep = ep
        self._sock: socket.socket | None = None
        self._serial = None
        self.default_peer = None
        self.strangers = 0  # udpout: datagrams from another address than the remote, dropped
        if ep.kind == "udpin":
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
            s.bind((ep.host, ep.port))
            self._sock = s
        elif ep.kind == "udpout":
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
            s.bind(("0.0.0.0", 0))
            self._sock = s
            self.default_peer = (socket.gethostbyname(ep.host), ep.port)
        elif ep.kind == "tcp":
            self._sock = socket.create_connection((ep.host, ep.port), timeout=10.0)
        else:
            import serial  # pyserial

            self._serial = serial.Serial(ep.host, ep.port, timeout=0)
        if self._sock is not None:
            self._sock.setblocking(False)

    def fileno(self) -> int:
        return self._sock.fileno() if self._sock is not None else self._serial.fileno()

    #: At most this many reads per :meth:`read`: a flood of datagrams must not keep the reader from the rest.
    READS = 256

    def read(self) -> list[tuple[bytes, object]]:
        """What is waiting now (at most ``READS`` chunks), as (bytes, address) chunks (address None for streams)."""
        out = []
        if self._serial is not None:
            data = self._serial.read(65536)
            return [(data, None)] if data else []
        for _ in range(self.READS):
            try:
                if self.ep.kind == "tcp":
                    data = self._sock.recv(65536)
                    if not data:
                        raise ConnectionError(f"{self.ep.url}: the vehicle closed the TCP connection")
                    out.append((data, None))
                else:
                    data, addr = self._sock.recvfrom(65535)
                    if self.default_peer is not None and addr != self.default_peer:
                        self.strangers += 1  # (udpout: only the configured remote is heard)
                        continue
                    out.append((data, addr))
            except (BlockingIOError, InterruptedError):
                break
        return out

    def send(self, data: bytes, addr=None) -> bool:
        """Send to a vehicle: at ``addr`` on a listen port (where :class:`Routes` says it is), the remote otherwise."""
        try:
            if self._serial is not None:
                self._serial.write(data)
            elif self.ep.kind == "tcp":
                self._sock.sendall(data)
            else:
                addr = self.default_peer if self.default_peer is not None else addr
                if addr is None:
                    return False
                self._sock.sendto(data, addr)
            return True
        except OSError:
            return False

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
        if self._serial is not None:
            self._serial.close()


class Routes:
    """Where each vehicle is heard and answered, over all of the leader's connections: a system id is bound to one
    (connection, address) - the port plan's, or the first valid claim - by a :class:`mavwire.peer.PeerBinding` (module
    docstring).  Sans I/O: the leader says what it received where, and asks where to send."""

    def __init__(self):
        self.bindings: dict[int, PeerBinding] = {}

    def expect(self, sysid: int, conn: int, addr, now: float) -> None:
        """Vehicle ``sysid`` speaks on connection ``conn`` from ``addr`` (the port plan's)."""
        self.bindings[sysid] = PeerBinding(default=(conn, addr), opened_at=now)

    def claim(self, sysid: int, conn: int, addr, now: float, valid: bool) -> str:
        """Frames of vehicle ``sysid`` on connection ``conn`` from ``addr`` (None on a stream): ADMIT, MOVED (the
        first valid claim binds: discovery) or CONFLICT."""
        binding = self.bindings.get(sysid)
        if binding is None:
            if not valid:  # an address is learnt only from a valid claim
                return CONFLICT
            binding = self.bindings[sysid] = PeerBinding()
        return binding.claim((conn, addr), now, valid)

    def route(self, sysid: int) -> tuple[int, object] | None:
        """(connection, address) of vehicle ``sysid``, or None before it is heard."""
        binding = self.bindings.get(sysid)
        return None if binding is None else binding.address

    def ignored(self, sysid: int) -> int:
        binding = self.bindings.get(sysid)
        return 0 if binding is None else binding.conflicts_total


def open_all(urls: list[str]) -> list[Connection]:
    """Open every URL, closing what was opened if one fails (OSError names the URL)."""
    conns: list[Connection] = []
    try:
        for url in urls:
            ep = parse_url(url)
            try:
                conns.append(Connection(ep))
            except OSError as exc:
                raise OSError(f"{url}: {exc}") from None
    except BaseException:
        for c in conns:
            c.close()
        raise
    return conns


def plan_peers(scenario) -> list[tuple[str, int]] | None:
    """Where follower k's vehicle speaks from when the leader listens on the default URLs on loopback: PX4 SITL
    instance k's API link sends from ``sim.api_local_base + k`` (as the channel emulator's leader side does);
    None when the leader listens on another address (the vehicles may be anywhere: discovered)."""
    import ipaddress

    try:
        loopback = ipaddress.ip_address(socket.gethostbyname(scenario.leader.connection.bind)).is_loopback
    except (OSError, ValueError):
        return None
    base = scenario.sim.api_local_base
    return [("127.0.0.1", base + k) for k in range(scenario.swarm.followers)] if loopback else None


def default_urls(scenario) -> list[str]:
    """Without --connect: listen where a MAVSDK client listens for each PX4 instance i (api_remote_base + i)."""
    sim, c = scenario.sim, scenario.leader.connection
    return [f"udpin://{c.bind}:{sim.api_remote_base + i}" for i in range(scenario.swarm.followers)]


__all__ = ["Connection", "Endpoint", "Routes", "default_urls", "open_all", "parse_url", "plan_peers"]
