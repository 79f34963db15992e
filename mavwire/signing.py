"""MAVLink 2 message signing: the outgoing timestamp and the verification of incoming frames (pure: bytes in).

A signed MAVLink 2 frame carries 13 more bytes after its CRC: the sender's link id (1 byte), a timestamp (6 bytes,
little endian, in 10 us units since 2015-01-01 00:00 UTC) and the first 6 bytes of
``SHA-256(secret_key + frame up to and including the timestamp)``.  Outgoing frames are signed by pymavlink
(``MAVLink.signing``: ``secret_key``, ``link_id``, ``timestamp``, ``sign_outgoing``; :class:`mavwire.codec.Codec`
sets the timestamp before every ``pack``).  Incoming frames are verified here, in the order of the C library
(``mavlink_signature_check``): the signature first, then the timestamp against the stream
``(link_id, system id, component id)``: it must be newer than the last one accepted on that stream (a replay or
a reordered frame is not), and a stream seen for the first time must not be more than 60 s behind our own clock.
Only a frame whose signature is good moves a stream's timestamp.  (pymavlink 2.4.50's ``check_signature`` records
the stream's timestamp before it compares the signature: one forged frame with a far-future timestamp then makes
every genuine frame of that stream look replayed.  We do not use it.)

Timestamps as QGroundControl and PX4 keep them: monotonic and current.  Each signed frame takes
``max(last + 1, now)``, so a process that idled for an hour does not send hour-old timestamps (pymavlink and the
C library only add 1 per frame to whatever they were given at start), and a clock stepped back (NTP) does not make
them go backwards; a good incoming timestamp raises ours (the C library's rule).  Our processes keep no timestamp
across restarts (PX4 stores key and timestamp in a file, ArduPilot restarts 60 s past the stored one): a restarted
process starts from the wall clock.

The wall clock comes in as ``clock`` (``time.time`` by default) so that tests can step it.
"""
from __future__ import annotations

import hashlib
import hmac
import threading
import time
from dataclasses import dataclass

#: 2015-01-01T00:00:00Z in Unix seconds: the signing timestamps' epoch.
EPOCH_2015 = 1420070400
#: Timestamp units per second (10 us).
TICKS_PER_S = 100_000
#: A new stream is accepted when its timestamp is at most this far behind ours (60 s, the C library's 6000 * 1000).
NEW_STREAM_WINDOW = 60 * TICKS_PER_S
#: Bytes a signature adds to a frame.
SIGNATURE_LEN = 13
KEY_LEN = 32

#: What each verdict adds to (see :class:`SigningStats`).
GOOD, UNSIGNED, BAD_SIGNATURE, REPLAYED, STALE = "good", "unsigned", "bad_signature", "replayed", "stale"


def timestamp_of(seconds: float) -> int:
    """The signing timestamp of a Unix time (10 us units since 2015-01-01)."""
    return max(0, int((seconds - EPOCH_2015) * TICKS_PER_S))


def signature(key: bytes, signed_part: bytes) -> bytes:
    """The 6 signature bytes over a frame's bytes up to and including its link id and timestamp."""
    return hashlib.sha256(key + signed_part).digest()[:6]


def parse_trailer(frame: bytes) -> tuple[int, int]:
    """(link id, timestamp) of a signed frame."""
    return frame[-SIGNATURE_LEN], int.from_bytes(frame[-12:-6], "little")


@dataclass
class SigningStats:
    """Counters of one endpoint.  Every decoded message lands in exactly one of the receive counters."""

    signed_out: int = 0  # frames we signed
    good: int = 0  # signed, signature and timestamp accepted
    unsigned_accepted: int = 0  # no valid signature, accepted anyway (an allowed message, or signing not required)
    unsigned_rejected: int = 0  # no signature, dropped
    bad_signature: int = 0  # signed with another key, or altered: dropped
    replayed: int = 0  # timestamp not newer than its stream's last (a replay, or out of order): dropped
    stale: int = 0  # a new stream more than 60 s behind our clock (an old capture): dropped

    @property
    def rejected(self) -> int:
        return self.unsigned_rejected + self.bad_signature + self.replayed + self.stale

    def as_dict(self) -> dict[str, int]:
        return {"signed_out": self.signed_out, "good": self.good, "unsigned_accepted": self.unsigned_accepted,
                "unsigned_rejected": self.unsigned_rejected, "bad_signature": self.bad_signature,
                "replayed": self.replayed, "stale": self.stale}

    def line(self) -> str:
        """One human line (for the processes' exit reports)."""
        return (f"signed out {self.signed_out}, good {self.good}, unsigned accepted {self.unsigned_accepted}, "
                f"rejected: unsigned {self.unsigned_rejected}, bad signature {self.bad_signature}, "
                f"replayed {self.replayed}, stale {self.stale}")


class Signing:
    """The signing state of one endpoint: key, link id, outgoing timestamp, incoming streams, counters.

    ``require``: drop incoming frames without a valid signature, except the message ids in ``unsigned_ok``
    (PX4 accepts RADIO_STATUS, ADSB_VEHICLE and COLLISION unsigned, ``mavlink_sign_control.cpp``;
    QGroundControl RADIO_STATUS).
    With ``require`` false every frame is accepted and only counted (PX4's optional signing).  Thread-safe.
    """

    def __init__(self, key: bytes, link_id: int, *, require: bool = True, unsigned_ok=(), clock=time.time):
        if len(key) != KEY_LEN:
            raise ValueError(f"a signing key has {KEY_LEN} bytes, got {len(key)}")
        if not 0 <= link_id <= 255:
            raise ValueError(f"link id {link_id} is outside 0..255")
        self._key = bytes(key)
        self.link_id = link_id
        self.require = require
        self.unsigned_ok = frozenset(unsigned_ok)
        self.clock = clock
        self.stats = SigningStats()
        self.streams: dict[tuple[int, int, int], int] = {}  # (link id, sysid, compid) -> last accepted timestamp
        self._last = 0  # the last timestamp we signed with (or a higher one we accepted)
        self._lock = threading.Lock()

    def __repr__(self) -> str:  # never the key
        return f"Signing(link_id={self.link_id}, require={self.require}, streams={len(self.streams)})"

    @property
    def key(self) -> bytes:
        return self._key

    def now(self) -> int:
        return timestamp_of(self.clock())

    # -- outgoing ---------------------------------------------------------------------------
    def next_timestamp(self) -> int:
        """The timestamp of the next signed frame: ``max(last + 1, now)``."""
        with self._lock:
            ts = max(self._last + 1, self.now())
            self._last = ts
            self.stats.signed_out += 1
            return ts

    # -- incoming ---------------------------------------------------------------------------
    def verify(self, frame: bytes, sysid: int, compid: int) -> str:
        """The verdict on one signed frame (GOOD, BAD_SIGNATURE, REPLAYED or STALE); GOOD moves its stream on."""
        frame = bytes(frame)
        if not hmac.compare_digest(signature(self._key, frame[:-6]), frame[-6:]):
            return BAD_SIGNATURE
        link_id, ts = parse_trailer(frame)
        stream = (link_id, sysid, compid)
        with self._lock:
            last = self.streams.get(stream)
            if last is not None and ts <= last:
                return REPLAYED
            if last is None and ts + NEW_STREAM_WINDOW < max(self._last, self.now()):
                return STALE
            self.streams[stream] = ts
            self._last = max(self._last, ts)
        return GOOD

    def admit(self, msg) -> bool:
        """Whether to deliver a decoded pymavlink message; counts it.  A verified one is marked
        (``get_signed()`` true, ``get_link_id()`` its link id) as pymavlink marks the frames it verifies."""
        buf = msg.get_msgbuf()
        signed = msg.get_header().incompat_flags & 0x01 and len(buf) > SIGNATURE_LEN
        verdict = self.verify(buf, msg.get_srcSystem(), msg.get_srcComponent()) if signed else UNSIGNED
        if verdict == GOOD:
            msg._signed, msg._link_id = True, buf[-SIGNATURE_LEN]
            with self._lock:
                self.stats.good += 1
            return True
        with self._lock:
            if not self.require or msg.get_msgId() in self.unsigned_ok:
                self.stats.unsigned_accepted += 1
                return True
            if verdict == UNSIGNED:
                self.stats.unsigned_rejected += 1
            elif verdict == BAD_SIGNATURE:
                self.stats.bad_signature += 1
            elif verdict == REPLAYED:
                self.stats.replayed += 1
            else:
                self.stats.stale += 1
        return False

    def trusted(self, msg) -> bool:
        """Whether a delivered message came from a key holder (or signing is not required): only such a
        sender may re-point a link (a UDP peer) at itself."""
        return not self.require or msg.get_signed()
