"""MAVLink connections of the leader, named by URL as pymavlink and MAVSDK name them.

Accepted forms (pymavlink style / MAVSDK style):

    udpin:HOST:PORT     udpin://HOST:PORT    udp://:PORT (MAVSDK: listen)   bind and answer every peer heard
    udpout:HOST:PORT    udpout://HOST:PORT   udp://HOST:PORT (MAVSDK: send)  send to HOST:PORT, read the replies
    tcp:HOST:PORT       tcp://HOST:PORT      tcpout://HOST:PORT              connect as a client (byte stream)
    serial:DEV:BAUD     serial://DEV:BAUD    DEV:BAUD (e.g. /dev/ttyUSB0:57600)   a serial port (byte stream)

A connection may carry several vehicles (PX4 SITL puts every instance past 9 on one port; a telemetry
radio carries a whole swarm): the leader tells them apart by system id and addresses everything it
sends by target system.  On a UDP listen port each vehicle is answered at the address it last spoke
from.  Datagram connections parse each datagram on its own; stream connections keep the partial frame
between reads.
"""
from __future__ import annotations

import re
import socket
from dataclasses import dataclass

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
        self.peers: dict[int, object] = {}  # sysid -> address it last spoke from (UDP listen)
        self.default_peer = None
        if ep.kind == "udpin":
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
            s.bind((ep.host, ep.port))
            self._sock = s
        elif ep.kind == "udpout":
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
            s.bind(("0.0.0.0", 0))
            self._sock = s
            self.default_peer = (ep.host, ep.port)
        elif ep.kind == "tcp":
            self._sock = socket.create_connection((ep.host, ep.port), timeout=10.0)
        else:
            import serial  # pyserial

            self._serial = serial.Serial(ep.host, ep.port, timeout=0)
        if self._sock is not None:
            self._sock.setblocking(False)

    def fileno(self) -> int:
        return self._sock.fileno() if self._sock is not None else self._serial.fileno()

    def read(self) -> list[tuple[bytes, object]]:
        """Everything waiting now, as (bytes, address) chunks (address None for streams)."""
        out = []
        if self._serial is not None:
            data = self._serial.read(65536)
            return [(data, None)] if data else []
        while True:
            try:
                if self.ep.kind == "tcp":
                    data = self._sock.recv(65536)
                    if not data:
                        raise ConnectionError(f"{self.ep.url}: the vehicle closed the TCP connection")
                    out.append((data, None))
                else:
                    data, addr = self._sock.recvfrom(65535)
                    out.append((data, addr))
            except (BlockingIOError, InterruptedError):
                return out

    def heard(self, sysid: int, addr) -> None:
        if addr is not None:
            self.peers[sysid] = addr

    def send(self, data: bytes, sysid: int | None = None) -> bool:
        """Send to a vehicle (its address on a listen port; the one remote otherwise)."""
        try:
            if self._serial is not None:
                self._serial.write(data)
            elif self.ep.kind == "tcp":
                self._sock.sendall(data)
            else:
                addr = self.peers.get(sysid) if sysid is not None else None
                addr = addr or self.default_peer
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


def default_urls(scenario) -> list[str]:
    """Without --connect: listen where a MAVSDK client listens for each PX4 instance i (api_remote_base + i)."""
    sim, c = scenario.sim, scenario.leader.connection
    return [f"udpin://{c.bind}:{sim.api_remote_base + i}" for i in range(scenario.swarm.followers)]


__all__ = ["Connection", "Endpoint", "default_urls", "open_all", "parse_url"]
