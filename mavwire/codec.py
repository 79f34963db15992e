"""The MAVLink 2 codec: outgoing messages are plain data, encoded here; datagrams are decoded here.

pymavlink's generated ``MAVLink`` class of the common dialect is used as a codec only: ``pack``
for encoding (we own the sequence number: ``pack`` does not advance it) and ``parse_buffer`` with
robust parsing for decoding.  A datagram is parsed on its own: bytes left over from a truncated
packet are dropped with the datagram, never glued to the next one.  Anything that fails to parse
(bad prefix, bad CRC, a message id outside the common dialect, truncated frame, an empty datagram, or any
exception from the decoder) is counted as malformed; nothing raises.

With a :class:`~mavwire.signing.Signing`, every frame it encodes is signed (pymavlink signs it; the timestamp is
ours, see :mod:`mavwire.signing`) and every well-formed frame it decodes is verified: what the signing policy
refuses (unsigned, wrongly signed, replayed, stale) is counted in ``signing.stats`` and not delivered.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

from pymavlink.dialects.v20 import common as mavlink2

from .signing import Signing

#: The dialect module, for enum constants (``mav.MAV_CMD_...``).
mav = mavlink2


@dataclass(frozen=True)
class Msg:
    """An outgoing message: its MAVLink name (``"HEARTBEAT"``) and field values."""

    name: str
    fields: Mapping[str, Any] = field(default_factory=dict)


@dataclass
class CodecStats:
    """Counters of one codec (``messages_in``: well-formed messages, before any signing check)."""

    datagrams_in: int = 0
    messages_in: int = 0
    malformed: int = 0
    messages_out: int = 0
    bytes_out: int = 0


_CLASSES: dict[str, type] = {}


def message_class(name: str) -> type:
    """The pymavlink message class of ``name`` (e.g. ``"SET_POSITION_TARGET_LOCAL_NED"``)."""
    cls = _CLASSES.get(name)
    if cls is None:
        cls = getattr(mavlink2, f"MAVLink_{name.lower()}_message", None)
        if cls is None:
            raise KeyError(f"no MAVLink message named {name!r} in the common dialect")
        _CLASSES[name] = cls
    return cls


def has_message(name: str) -> bool:
    """Whether the common dialect defines ``name`` (pymavlink 2.4.50 has no PROTOCOL_VERSION, for one)."""
    try:
        message_class(name)
    except KeyError:
        return False
    return True


def message_id(name: str) -> int:
    return message_class(name).id


def message_name(msg_id: int) -> str | None:
    cls = mavlink2.mavlink_map.get(msg_id)
    return None if cls is None else cls.msgname


_F32_MAX = 3.4028234663852886e38


def _float32_safe(v):
    if isinstance(v, float):  # also numpy float64
        return v if -_F32_MAX <= v <= _F32_MAX or v != v else (float("inf") if v > 0 else float("-inf"))
    if type(v) is list and v and isinstance(v[0], float):
        return [_float32_safe(x) for x in v]
    return v


class Codec:
    """Encoder/decoder for one MAVLink endpoint (system id, component id)."""

    def __init__(self, sysid: int, compid: int, signing: Signing | None = None):
        self.sysid = sysid
        self.compid = compid
        self._mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)  # decodes (never checks signatures)
        self._mav.robust_parsing = True
        self.signing = signing
        self._tx = self._mav
        if signing is not None:  # a second object signs: pymavlink's own check_signature must never run on input
            self._tx = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
            self._tx.signing.secret_key = signing.key
            self._tx.signing.link_id = signing.link_id
            self._tx.signing.sign_outgoing = True
        self.seq = 0
        self.stats = CodecStats()

    def encode(self, msg: Msg) -> bytes:
        """Pack one message with the next sequence number.

        Finite floats beyond float32's range become +-inf (pymavlink's struct packing would raise):
        a diverging simulation must still be able to say so on the wire.
        """
        cls = message_class(msg.name)
        mav = self._tx
        mav.seq = self.seq
        if self.signing is not None:
            mav.signing.timestamp = self.signing.next_timestamp()
        try:
            data = cls(**msg.fields).pack(mav)
        except OverflowError:  # rare: only then pay for the conversion (raised before anything is signed)
            data = cls(**{k: _float32_safe(v) for k, v in msg.fields.items()}).pack(mav)
        self.seq = (self.seq + 1) & 0xFF
        self.stats.messages_out += 1
        self.stats.bytes_out += len(data)
        return data

    def encode_many(self, msgs) -> bytes:
        """Pack several messages back to back (one datagram)."""
        return b"".join(self.encode(m) for m in msgs)

    def decode_stream(self, chunk: bytes) -> list:
        """Messages completed by a chunk of a byte stream (TCP, serial): a partial frame is kept for the next one."""
        mav = self._mav
        try:
            parsed = mav.parse_buffer(chunk) or []
        except Exception:
            parsed = []
            self.stats.malformed += 1
            mav.buf, mav.buf_index = bytearray(), 0
        out = self._well_formed(parsed)
        self.stats.messages_in += len(out)
        return self._admitted(out)

    def _well_formed(self, parsed: list) -> list:
        """The parsed messages that are real ones; the others are counted in ``stats.malformed``.  BAD_DATA: bad
        prefix, CRC or length.  UNKNOWN_<id>: a message id outside the common dialect, whose CRC cannot be
        checked (no CRC_EXTRA): indistinguishable from garbage."""
        out = []
        for m in parsed:
            kind = m.get_type()
            if kind == "BAD_DATA" or kind.startswith("UNKNOWN_"):
                self.stats.malformed += 1
            else:
                out.append(m)
        return out

    def decode(self, datagram: bytes) -> list:
        """All well-formed messages of one datagram; the rest is counted in ``stats.malformed``."""
        self.stats.datagrams_in += 1
        if not datagram:  # a zero-length datagram holds no message: malformed too
            self.stats.malformed += 1
            return []
        mav = self._mav
        try:
            parsed = mav.parse_buffer(datagram) or []
        except Exception:  # a decoder bug or an input pymavlink does not anticipate: count, drop
            parsed = []
            self.stats.malformed += 1
        out = self._well_formed(parsed)
        if mav.buf_len() > 0:  # a truncated frame at the end of the datagram
            self.stats.malformed += 1
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
        mav.have_prefix_error = False
        self.stats.messages_in += len(out)
        return self._admitted(out)

    def _admitted(self, msgs: list) -> list:
        """The messages the signing policy lets through (all of them without signing)."""
        if self.signing is None:
            return msgs
        return [m for m in msgs if self.signing.admit(m)]

    def trusted(self, msg) -> bool:
        """Whether a delivered message may re-point a link at its sender: signed with the key, or no signing
        required (a message accepted unsigned, such as a HEARTBEAT, is delivered but not trusted)."""
        return self.signing is None or self.signing.trusted(msg)
