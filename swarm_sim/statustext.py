"""STATUSTEXT as PX4 sends it: a log of texts, delivered per link only while a ground station listens there.

PX4 publishes every ``mavlink_log_*`` text on one queue; each MAVLink link sends the texts younger than 5 s,
split into 50-character chunks (``id`` numbers a text, ``chunk_seq`` its chunks), and only while a GCS HEARTBEAT
(MAV_TYPE_GCS) was heard on that link within :data:`~swarm_sim.datalink.HEARTBEAT_TIMEOUT_S`
(``src/modules/mavlink/streams/STATUSTEXT.hpp``: ``if (_mavlink->is_gcs_connected() || ...)``; measured on PX4
SITL a70a5583: texts queued while no GCS listened arrive with its first HEARTBEAT, if younger than 5 s).  Many
of PX4's texts end in a tab (PX4's mark for a text that also goes out as an event); we send them exactly as PX4
does.  Texts of our own (what PX4 would not say) start with ``"swarm sim: "``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from mavwire.codec import Msg, mav

MAX_AGE_S = 5.0
CHUNK = 50
DEPTH = 8  # texts kept for a link that is not listening (older ones are dropped)

EMERGENCY, ALERT, CRITICAL, ERROR, WARNING, NOTICE, INFO = (mav.MAV_SEVERITY_EMERGENCY, mav.MAV_SEVERITY_ALERT,
                                                             mav.MAV_SEVERITY_CRITICAL, mav.MAV_SEVERITY_ERROR,
                                                             mav.MAV_SEVERITY_WARNING, mav.MAV_SEVERITY_NOTICE,
                                                             mav.MAV_SEVERITY_INFO)


@dataclass
class StatusLog:
    """The texts of one vehicle and, per link, how far each link has sent them (pure: times are arguments)."""

    links: tuple[str, ...]
    entries: list[tuple[float, int, str, int]] = field(default_factory=list)  # (time, severity, text, id)
    sent: dict[str, int] = field(default_factory=dict)  # link -> id of the next text to send
    next_id: int = 0

    def __post_init__(self):
        self.sent = {link: 0 for link in self.links}

    def log(self, now: float, severity: int, text: str) -> None:
        self.entries.append((now, severity, text, self.next_id))
        self.next_id += 1
        del self.entries[:-DEPTH]

    def deliver(self, link: str, now: float, listening: bool) -> list[Msg]:
        """The STATUSTEXT chunks ``link`` sends now (nothing while no GCS listens there)."""
        if not listening:
            return []
        out = []
        for t, severity, text, ident in self.entries:
            if ident < self.sent[link]:
                continue
            if now - t < MAX_AGE_S:
                out.extend(chunks(severity, text, ident))
        self.sent[link] = self.next_id
        return out

    def texts(self) -> list[str]:
        return [e[2] for e in self.entries]


def chunks(severity: int, text: str, ident: int) -> list[Msg]:
    """PX4's split of one text into STATUSTEXT messages of 50 characters."""
    data = text.encode("utf-8", errors="replace")
    out, seq = [], 0
    while True:
        part = data[:CHUNK]
        out.append(Msg("STATUSTEXT", {"severity": severity, "text": part, "id": ident & 0xFFFF, "chunk_seq": seq}))
        if len(data) <= CHUNK:
            return out
        data, seq = data[CHUNK:], seq + 1
