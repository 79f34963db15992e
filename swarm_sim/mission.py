"""The MAVLink mission protocol, as PX4's mission manager answers it: uploads stored and acknowledged, downloads,
clear, set current.  Missions, fences and rally points are stored, never flown (MISSION mode cannot be armed in).

Pure: each handler takes the message and ``now`` and returns the messages to send; :meth:`Missions.due` gives
the retransmissions.  Measured on PX4 SITL a70a5583 (docs/px4-reference.md, "Mission protocol"):

- upload: MISSION_COUNT n -> MISSION_REQUEST_INT 0 (sent again every 0.25 s until the item comes) -> ... ->
  MISSION_ACK ACCEPTED after the last item; an item out of sequence is ignored (the expected one is requested
  again); MISSION_COUNT 0 clears;
- download: MISSION_REQUEST_LIST -> MISSION_COUNT n -> MISSION_REQUEST_INT i -> MISSION_ITEM_INT i (``current``
  1 on the current item) -> the client's MISSION_ACK ends it;
- while a transfer is open (until it ends, or 5 s after its last step) the manager is busy, also after a download
  of count 0: a MISSION_COUNT gets MISSION_ACK ERROR during a download and is ignored during an upload;
  MISSION_CLEAR_ALL and a client's MISSION_ACK are ignored (during an upload);
- MISSION_CLEAR_ALL -> MISSION_ACK ACCEPTED; a MISSION_REQUEST(_INT) outside a download is not answered;
- MISSION_CURRENT: seq, total (65535 with no mission), mission_state 1 (none) or 2 (not started), mission_mode 2.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from mavwire.codec import Msg, mav

RETRY_S = 0.25
TIMEOUT_S = 5.0
MAX_ITEMS = 2000
ACCEPTED, ERROR = mav.MAV_MISSION_ACCEPTED, mav.MAV_MISSION_ERROR
#: item commands stored without question (navigation, conditions, the usual DO_ commands, fence and rally items)
KNOWN_COMMANDS = frozenset({16, 17, 18, 19, 20, 21, 22, 82, 84, 85, 93, 112, 113, 114, 115, 176, 177, 178, 179, 183,
                            184, 189, 192, 194, 195, 197, 201, 203, 205, 206, 530, 2000, 2001, 2003, 2004, 3000,
                            5000, 5001, 5002, 5003, 5004, 5100})


@dataclass
class Transfer:
    kind: str  # "upload" or "download"
    mission_type: int
    count: int
    peer: tuple[int, int]
    next_seq: int = 0
    items: list = field(default_factory=list)
    last_sent: float = 0.0
    started: float = 0.0


class Missions:
    """Stored lists per mission type (0 mission, 1 fence, 2 rally) and the transfer in progress."""

    def __init__(self):
        self.lists: dict[int, list] = {0: [], 1: [], 2: []}
        self.current = 0
        self.transfer: Transfer | None = None
        self.stats: dict[str, int] = {}

    # -- helpers -------------------------------------------------------------------------------------
    def _count(self, what: str) -> None:
        self.stats[what] = self.stats.get(what, 0) + 1

    @staticmethod
    def _ack(peer, mission_type: int, result: int) -> Msg:
        return Msg("MISSION_ACK", {"target_system": peer[0], "target_component": peer[1], "type": result,
                                   "mission_type": mission_type})

    @staticmethod
    def _request(peer, mission_type: int, seq: int) -> Msg:
        return Msg("MISSION_REQUEST_INT", {"target_system": peer[0], "target_component": peer[1], "seq": seq,
                                           "mission_type": mission_type})

    # -- upload ----------------------------------------------------------------------------------------
    def _busy(self, now: float) -> Transfer | None:
        t = self.transfer
        if t is not None and now - t.started > TIMEOUT_S:
            self.transfer = t = None
            self._count("mission transfer timed out")
        return t

    def on_count(self, m, peer, now: float) -> list[Msg]:
        t = self._busy(now)
        if t is not None:
            self._count("mission count while busy")
            return [self._ack(peer, t.mission_type, ERROR)] if t.kind == "download" else []
        mtype = m.mission_type
        if mtype not in self.lists:
            return [self._ack(peer, mtype, mav.MAV_MISSION_UNSUPPORTED)]
        if m.count == 0:
            self.lists[mtype] = []
            return [self._ack(peer, mtype, ACCEPTED)]
        if m.count > MAX_ITEMS:
            return [self._ack(peer, mtype, mav.MAV_MISSION_NO_SPACE)]
        self.transfer = Transfer("upload", mtype, m.count, peer, last_sent=now, started=now)
        return [self._request(peer, mtype, 0)]

    def on_item(self, m, peer, now: float) -> list[Msg]:
        t = self._busy(now)
        if t is None or t.kind != "upload" or m.mission_type != t.mission_type:
            self._count("mission item outside an upload")
            return []
        if m.seq != t.next_seq:  # a repeat, or out of sequence: ask for the one expected again
            self._count("mission item out of sequence")
            t.last_sent = now
            return [self._request(peer, t.mission_type, t.next_seq)]
        if m.command not in KNOWN_COMMANDS:
            self.transfer = None
            return [self._ack(peer, t.mission_type, mav.MAV_MISSION_UNSUPPORTED)]
        if m.get_type() == "MISSION_ITEM" and not (math.isfinite(m.x) and math.isfinite(m.y)
                                                   and abs(m.x) <= 180 and abs(m.y) <= 180):
            self.transfer = None  # (float degrees that no int 1e7 degrees can hold)
            return [self._ack(peer, t.mission_type, mav.MAV_MISSION_INVALID_PARAM5_X)]
        t.items.append(_item_fields(m))
        t.next_seq += 1
        t.last_sent, t.started = now, now
        if t.next_seq == t.count:
            self.lists[t.mission_type] = t.items
            if t.mission_type == 0:
                self.current = 0
            self.transfer = None
            return [self._ack(peer, t.mission_type, ACCEPTED)]
        return [self._request(peer, t.mission_type, t.next_seq)]

    # -- download --------------------------------------------------------------------------------------
    def on_request_list(self, m, peer, now: float) -> list[Msg]:
        t = self._busy(now)
        if t is not None and t.kind == "upload":
            self._count("mission request list while busy")
            return []
        mtype = m.mission_type
        if mtype not in self.lists:
            return [self._ack(peer, mtype, mav.MAV_MISSION_UNSUPPORTED)]
        n = len(self.lists[mtype])
        self.transfer = Transfer("download", mtype, n, peer, started=now)
        return [Msg("MISSION_COUNT", {"target_system": peer[0], "target_component": peer[1], "count": n,
                                      "mission_type": mtype})]

    def on_request(self, m, peer, now: float, as_int: bool) -> list[Msg]:
        t = self._busy(now)
        if t is None or t.kind != "download" or m.mission_type != t.mission_type:
            self._count("mission request outside a download")
            return []
        t.started = now
        if not 0 <= m.seq < t.count:
            return [self._ack(peer, t.mission_type, mav.MAV_MISSION_INVALID_SEQUENCE)]
        item = dict(self.lists[t.mission_type][m.seq])
        item.update(target_system=peer[0], target_component=peer[1], seq=m.seq, mission_type=t.mission_type,
                    current=int(t.mission_type == 0 and m.seq == self.current))
        if not as_int:
            item["x"], item["y"] = item["x"] / 1e7, item["y"] / 1e7
        return [Msg("MISSION_ITEM_INT" if as_int else "MISSION_ITEM", item)]

    def on_ack(self, m, peer, now: float) -> list[Msg]:
        if self.transfer is not None and self.transfer.kind == "download":
            self.transfer = None
        return []

    # -- the rest --------------------------------------------------------------------------------------
    def on_clear_all(self, m, peer, now: float) -> list[Msg]:
        if self._busy(now) is not None:
            self._count("mission clear while busy")
            return []
        types = list(self.lists) if m.mission_type == mav.MAV_MISSION_TYPE_ALL else [m.mission_type]
        for mtype in types:
            if mtype in self.lists:
                self.lists[mtype] = []
        self.current = 0
        self.transfer = None
        return [self._ack(peer, m.mission_type, ACCEPTED)]

    def on_set_current(self, m, peer, now: float) -> list[Msg]:
        if 0 <= m.seq < len(self.lists[0]):
            self.current = m.seq
            return [self.current_msg()]
        self._count("mission set current out of range")
        return []

    def current_msg(self) -> Msg:
        n = len(self.lists[0])
        return Msg("MISSION_CURRENT", {"seq": self.current if n else 0, "total": n if n else 65535,
                                       "mission_state": mav.MISSION_STATE_NOT_STARTED if n else
                                       mav.MISSION_STATE_NO_MISSION, "mission_mode": 2})

    def due(self, now: float) -> list[Msg]:
        """The upload's request again every 0.25 s, until the transfer times out (5 s without an item)."""
        t = self._busy(now)
        if t is None or t.kind != "upload":
            return []
        if now - t.last_sent >= RETRY_S:
            t.last_sent = now
            return [self._request(t.peer, t.mission_type, t.next_seq)]
        return []

    @property
    def has_mission(self) -> bool:
        return bool(self.lists[0])


def _item_fields(m) -> dict:
    """What is stored of a MISSION_ITEM_INT or MISSION_ITEM (x, y as int 1e7 degrees)."""
    if m.get_type() == "MISSION_ITEM":
        x, y = int(round(m.x * 1e7)), int(round(m.y * 1e7))
    else:
        x, y = m.x, m.y
    return {"frame": m.frame, "command": m.command, "current": 0, "autocontinue": m.autocontinue,
            "param1": m.param1, "param2": m.param2, "param3": m.param3, "param4": m.param4, "x": x, "y": y,
            "z": m.z}
