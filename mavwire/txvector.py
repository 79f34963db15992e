"""The leader's transmit vector beside its setpoint: MAVLink TUNNEL messages (DESIGN.md section 3, "The MIMO symbol").

The nine fields of SET_POSITION_TARGET_LOCAL_NED carry ``s_m = Hhat_m u_m``, what the leader predicts the
follower receives (and what a direct link delivers).  The channel emulator radiates the transmit vector
``u_m`` itself, N_t values (up to 1024), which nine fields cannot carry for N_t > 9.  So the leader sends
``u_m``, in the same datagram as the setpoint, in TUNNEL messages (common dialect, id 385: "arbitrary
variable-length data", its content defined by ``payload_type``; types above 32767 are for local use):

- ``target_system``, ``target_component``: those of the setpoint (the follower, component 1);
- ``payload_type`` = :data:`PAYLOAD_TYPE`;
- ``payload`` (little-endian): uint32 ``time_boot_ms`` of the setpoint it belongs to, uint16 ``offset`` of
  its first value in u, uint16 ``n_t``, then up to :data:`PER_MESSAGE` float64 values
  (``payload_length`` = 8 + 8 x count): u in double precision, so the emulator radiates, and charges
  ``||u||^2`` for, exactly what the policy decided.

:func:`vector` checks a datagram's messages of this type and returns ``{time_boot_ms: u}``; anything
inconsistent (a length that is not 8 + 8 k, another N_t, a gap, an overlap, a non-finite value) raises
:class:`TxVectorError` naming it.  Pure: no I/O.
"""
from __future__ import annotations

import math
import struct

import numpy as np

from .codec import Msg

#: TUNNEL payload type of a transmit vector (a local type: MAVLink reserves 0..32767 for registered ones).
PAYLOAD_TYPE = 0xB1E5
#: float64 values per TUNNEL message (8 header bytes + 15 x 8 = 128, the payload's size).
PER_MESSAGE = 15
_HEAD = struct.Struct("<IHH")
MAX_N_T = 0xFFFF


class TxVectorError(ValueError):
    """A transmit vector that cannot be used (the message names what is wrong)."""


def is_tx_vector(msg) -> bool:
    """Whether a decoded message is one part of a transmit vector."""
    return msg.get_type() == "TUNNEL" and msg.payload_type == PAYLOAD_TYPE


def messages(u: np.ndarray, stamp_ms: int, target_system: int, target_component: int = 1) -> list[Msg]:
    """The TUNNEL messages that carry ``u`` (N_t,) for the setpoint stamped ``stamp_ms``."""
    u = np.asarray(u, dtype="<f8")
    n = u.shape[0]
    if not 1 <= n <= MAX_N_T:
        raise ValueError(f"a transmit vector has 1 to {MAX_N_T} values, not {n}")
    out = []
    for offset in range(0, n, PER_MESSAGE):
        chunk = u[offset:offset + PER_MESSAGE]
        payload = _HEAD.pack(int(stamp_ms) & 0xFFFFFFFF, offset, n) + chunk.tobytes()
        out.append(Msg("TUNNEL", {"target_system": target_system, "target_component": target_component,
                                  "payload_type": PAYLOAD_TYPE, "payload_length": len(payload),
                                  "payload": list(payload.ljust(128, b"\0"))}))
    return out


def vector(parts: list, n_t: int) -> dict[int, np.ndarray]:
    """``{time_boot_ms: u}`` from the transmit-vector messages of one datagram (see :func:`is_tx_vector`)."""
    got: dict[int, dict[int, np.ndarray]] = {}
    for msg in parts:
        length = msg.payload_length
        if length < _HEAD.size + 8 or (length - _HEAD.size) % 8 or length > 128:
            raise TxVectorError(f"payload_length {length} is not 8 + 8 k (k = 1..{PER_MESSAGE})")
        raw = bytes(msg.payload[:length])
        stamp, offset, n = _HEAD.unpack_from(raw)
        if n != n_t:
            raise TxVectorError(f"a vector of {n} values for a transmitter of N_t = {n_t}")
        values = np.frombuffer(raw, dtype="<f8", offset=_HEAD.size).astype(float)
        if offset + len(values) > n:
            raise TxVectorError(f"values {offset}..{offset + len(values) - 1} beyond N_t = {n}")
        if not np.all(np.isfinite(values)):
            raise TxVectorError("a non-finite value")
        chunks = got.setdefault(stamp, {})
        if offset in chunks:
            raise TxVectorError(f"the values from {offset} on twice")
        chunks[offset] = values
    out = {}
    for stamp, chunks in got.items():
        u = np.empty(n_t)
        at = 0
        for offset in sorted(chunks):
            if offset != at:
                raise TxVectorError(f"values {at}..{offset - 1} missing" if offset > at else f"values from {offset} overlap")
            u[at:at + len(chunks[offset])] = chunks[offset]
            at += len(chunks[offset])
        if at != n_t:
            raise TxVectorError(f"values {at}..{n_t - 1} missing")
        out[stamp] = u
    return out


def per_datagram(n_t: int) -> int:
    """How many TUNNEL messages a transmit vector of N_t values takes."""
    return math.ceil(n_t / PER_MESSAGE)
