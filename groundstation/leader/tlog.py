"""Telemetry logs of the leader's MAVLink traffic in pymavlink's .tlog format."""
from __future__ import annotations

import struct
import time
from pathlib import Path


_TLOG_TIME = struct.Struct(">Q")


def split_frames(data: bytes) -> list[bytes]:
    """Whole MAVLink 1/2 frames of a datagram we built (lengths from the headers; a signed v2 frame is 13 longer)."""
    out, i = [], 0
    while i < len(data):
        magic = data[i]
        if magic == 0xFD and i + 3 <= len(data):
            n = 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
        elif magic == 0xFE and i + 2 <= len(data):
            n = 8 + data[i + 1]
        else:
            out.append(data[i:])
            break
        out.append(data[i:i + n])
        i += n
    return out


class Tlog:
    """One follower's telemetry log in pymavlink's .tlog format."""

    def __init__(self, path: Path):
        self.fh = open(path, "ab", buffering=1 << 16)

    def write(self, msgs) -> None:
        stamp = _TLOG_TIME.pack(int(time.time() * 1e6))
        for m in msgs:
            self.fh.write(stamp + bytes(m.get_msgbuf()))

    def write_raw(self, frames: bytes) -> None:
        """Our own sent datagram: one or more whole MAVLink frames, logged without decoding, each with its stamp
        (pymavlink reads one frame per stamp)."""
        stamp = _TLOG_TIME.pack(int(time.time() * 1e6))
        for frame in split_frames(frames):
            self.fh.write(stamp + frame)

    def close(self) -> None:
        self.fh.flush()
        self.fh.close()
