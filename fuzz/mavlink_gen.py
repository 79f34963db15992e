"""MAVLink inputs for fuzzing: valid frames, mutations that keep the CRC valid, structured random messages.

A mutation that breaks the CRC only ever tests the CRC check.  To reach the message handlers with bad
field values, :func:`recrc` recomputes a mutated MAVLink 2 frame's checksum (with the CRC_EXTRA of the
message id in its header), and :func:`structured` packs messages whose fields are drawn from edge values
(NaN, infinities, float32 extremes, wrong target ids, out-of-range enums, undecodable strings).
"""
from __future__ import annotations

import struct

import numpy as np

from mavwire.codec import Codec, Msg, mav

from .mutate import INTERESTING_FLOATS, INTERESTING_INTS, mutate_bytes, pick, random_bytes

_MAGIC_V2 = 0xFD
_HEADER_V2 = 10
_INT_RANGE = {"uint8_t": (0, 0xFF), "int8_t": (-0x80, 0x7F), "uint16_t": (0, 0xFFFF), "int16_t": (-0x8000, 0x7FFF),
              "uint32_t": (0, 0xFFFFFFFF), "int32_t": (-0x80000000, 0x7FFFFFFF),
              "uint64_t": (0, 0xFFFFFFFFFFFFFFFF), "int64_t": (-0x8000000000000000, 0x7FFFFFFFFFFFFFFF)}


def crc_extra(msg_id: int) -> int | None:
    cls = mav.mavlink_map.get(msg_id)
    return None if cls is None else cls.crc_extra


def recrc(frame: bytearray) -> bytes:
    """A MAVLink 2 frame (header, payload of the length its header says, CRC) with its CRC made valid again.

    The payload is cut or zero-extended to the header's length field; unknown message ids keep a random CRC.
    """
    if len(frame) < _HEADER_V2 or frame[0] != _MAGIC_V2:
        return bytes(frame)
    n = frame[1]
    body = bytearray(frame[:_HEADER_V2 + n]).ljust(_HEADER_V2 + n, b"\x00")
    msg_id = body[7] | body[8] << 8 | body[9] << 16
    extra = crc_extra(msg_id)
    if extra is None:
        return bytes(body) + bytes(frame[_HEADER_V2 + n:_HEADER_V2 + n + 2]).ljust(2, b"\x00")
    crc = mav.x25crc(bytes(body[1:]) + bytes([extra])).crc
    tail = bytes(frame[_HEADER_V2 + n + 2:]) if frame[2] & 1 else b""  # a signature block, if flagged
    return bytes(body) + struct.pack("<H", crc) + tail


def mutate_with_valid_crc(rng: np.random.Generator, frame: bytes, sysids: tuple[int, ...]) -> bytes:
    """Mutate the payload, length, message id, flags or source of a v2 frame, then make the CRC valid."""
    if len(frame) < _HEADER_V2 + 2 or frame[0] != _MAGIC_V2:
        return mutate_bytes(rng, frame)
    b = bytearray(frame)
    n = b[1]
    for _ in range(int(rng.integers(1, 4))):
        op = int(rng.integers(8))
        if op in (0, 1) and n:  # payload bytes or an aligned float word
            if op == 0:
                for _ in range(int(rng.integers(1, 5))):
                    b[_HEADER_V2 + int(rng.integers(n))] = int(rng.integers(256))
            else:
                at = _HEADER_V2 + 4 * int(rng.integers(max(1, n // 4)))
                word = struct.pack("<f", _f32(pick(rng, INTERESTING_FLOATS)))
                b[at:at + 4] = word
        elif op == 2:  # shorter or longer payload (MAVLink 2 truncates trailing zeros; extra bytes are ignored)
            new = int(rng.integers(0, 256))
            payload = bytes(b[_HEADER_V2:_HEADER_V2 + n])
            payload = payload[:new] if new <= n else payload + random_bytes(rng, new - n)
            b = b[:_HEADER_V2] + bytearray(payload) + b[_HEADER_V2 + n:]
            b[1] = n = len(payload)
        elif op == 3:  # another (known) message id: the payload is read as another message
            msg_id = pick(rng, _KNOWN_IDS)
            b[7:10] = msg_id.to_bytes(3, "little")
        elif op == 4:  # incompatibility / compatibility flags (bit 0 = signed, the others are invalid)
            b[2 if rng.random() < 0.7 else 3] = pick(rng, (0, 1, 2, 0xFF, int(rng.integers(256))))
        elif op == 5:  # source system / component: ours, the target's, broadcast or random
            b[5] = pick(rng, sysids + (0, 255, int(rng.integers(256))))
            b[6] = pick(rng, (1, 0, 190, int(rng.integers(256))))
        elif op == 6 and n >= 2:  # target fields sit early in most payloads: set them to interesting ids
            at = _HEADER_V2 + int(rng.integers(n))
            b[at] = pick(rng, sysids + (0, 255))
        else:  # sequence number
            b[4] = int(rng.integers(256))
    return recrc(b)


def _f32(v: float) -> float:
    return v if abs(v) <= 3.4028234663852886e38 or v != v else (float("inf") if v > 0 else float("-inf"))


_KNOWN_IDS = tuple(sorted(mav.mavlink_map))


def _field_value(rng: np.random.Generator, ftype: str, length: int, sysids: tuple[int, ...], name: str):
    if length and ftype == "char":
        return pick(rng, (b"MIS_TAKEOFF_ALT", b"COM_OF_LOSS_T", b"\xff\xfe\xfd", b"", random_bytes(rng, length),
                          b"A" * length))
    if length:
        return [_field_value(rng, ftype, 0, sysids, name) for _ in range(length)]
    if ftype in ("float", "double"):
        if rng.random() < 0.35:
            return float(rng.normal() * 10 ** int(rng.integers(-2, 4)))
        v = pick(rng, INTERESTING_FLOATS)
        return _f32(v) if ftype == "float" else v
    if ftype == "char":
        return bytes([int(rng.integers(256))])
    lo, hi = _INT_RANGE[ftype]
    if name.startswith("target_system") or name == "target":
        return pick(rng, sysids + (0, 255)) if rng.random() < 0.9 else int(rng.integers(lo, hi + 1))
    if name == "target_component":
        return pick(rng, (1, 0, 190, 255))
    if name == "command":
        return pick(rng, _COMMANDS) if rng.random() < 0.8 else int(rng.integers(0, 0x10000))
    if rng.random() < 0.5:
        v = pick(rng, INTERESTING_INTS)
        v = v if lo <= v <= hi else (hi if v > hi else lo)
        return -v if lo < 0 and rng.random() < 0.3 and v <= hi else v
    return int(rng.integers(lo, hi, endpoint=True, dtype=np.uint64 if hi > 0x7FFFFFFFFFFFFFFF else np.int64))


_COMMANDS = (mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_CMD_DO_SET_MODE, mav.MAV_CMD_NAV_TAKEOFF, mav.MAV_CMD_NAV_LAND,
             mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAV_CMD_REQUEST_MESSAGE,
             mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, mav.MAV_CMD_REQUEST_PROTOCOL_VERSION,
             mav.MAV_CMD_GET_HOME_POSITION)


def structured(rng: np.random.Generator, names: tuple[str, ...], sysids: tuple[int, ...],
               sources: tuple[tuple[int, int], ...]) -> bytes:
    """One to three messages of the given types with edge-valued fields, validly packed (CRC included)."""
    out = b""
    for _ in range(int(rng.integers(1, 4))):
        name = pick(rng, names) if rng.random() < 0.9 else pick(rng, _ALL_NAMES)
        cls = mav.mavlink_map[_ID_OF[name]]
        lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
        fields = {f: _field_value(rng, t, lengths.get(f, 0), sysids, f) for f, t in zip(cls.fieldnames, cls.fieldtypes)}
        if name == "SET_POSITION_TARGET_LOCAL_NED":
            fields["coordinate_frame"] = pick(rng, (1, 1, 1, 8, 7, 9, int(rng.integers(256))))
            fields["type_mask"] = pick(rng, (0x0C00, 0x0DF8, 0x0C07, 0x0C3F, 0x0FFF, 0x0E00, 0,
                                              int(rng.integers(0x10000))))
        src = pick(rng, sources)
        try:
            out += Codec(*src).encode(Msg(name, fields))
        except Exception:  # noqa: BLE001 - a value pymavlink cannot pack: draw again next time
            continue
    return out


_ALL_NAMES = tuple(sorted(cls.msgname for cls in mav.mavlink_map.values()))
_ID_OF = {cls.msgname: i for i, cls in mav.mavlink_map.items()}


class MavlinkInputs:
    """A stream of inputs for one MAVLink-facing decoder, from valid ``seeds`` (datagrams the code produces)."""

    def __init__(self, seeds: list[bytes], names: tuple[str, ...], sysids: tuple[int, ...],
                 sources: tuple[tuple[int, int], ...]):
        self.seeds = [s for s in seeds if s]
        self.frames = [f for s in self.seeds for f in split_frames(s)]
        self.names, self.sysids, self.sources = names, sysids, sources

    def next(self, rng: np.random.Generator) -> bytes:
        r = rng.random()
        if r < 0.08:  # a valid datagram as the code sends it
            return pick(rng, self.seeds)
        if r < 0.33:  # byte-level mutation (mostly caught by the CRC or the framing)
            return mutate_bytes(rng, pick(rng, self.seeds), self.seeds)
        if r < 0.63:  # CRC-consistent mutation of one frame, maybe with valid frames around it
            frame = mutate_with_valid_crc(rng, pick(rng, self.frames), self.sysids)
            return frame if rng.random() < 0.7 else pick(rng, self.frames) + frame
        if r < 0.93:  # structured messages with edge values
            return structured(rng, self.names, self.sysids, self.sources)
        if r < 0.96:
            return b"" if rng.random() < 0.3 else bytes([0xFD]) * int(rng.integers(1, 300))
        return random_bytes(rng, int(rng.integers(1, 600)))


def split_frames(datagram: bytes) -> list[bytes]:
    """The MAVLink 2 frames of a datagram the codec produced (a signed frame with its 13-byte signature)."""
    out, i = [], 0
    while i + _HEADER_V2 + 2 <= len(datagram) and datagram[i] == _MAGIC_V2:
        n = _HEADER_V2 + datagram[i + 1] + 2 + (13 if datagram[i + 2] & 1 else 0)
        out.append(datagram[i:i + n])
        i += n
    return out
