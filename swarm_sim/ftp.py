"""MAVLink FTP (FILE_TRANSFER_PROTOCOL) over an empty, read-only file system.

The simulator has no files, but it answers every request at once, the way PX4 answers for a file it does not
have, so that a client's first FTP step fails fast instead of timing out: MAVProxy asks for
``@PARAM/param.pck`` on connect and, NAKed with FileNotFound as PX4 does (measured on PX4 SITL a70a5583),
falls back to PARAM_REQUEST_LIST at once instead of after its 12 s FTP timeout.

Payload (``mavlink.io/en/services/ftp.html``): seq u16, session u8, opcode u8, size u8, req_opcode u8,
burst_complete u8, padding u8, offset u32, data[239].  A reply carries the request's seq + 1, opcode ACK (128)
or NAK (129), ``req_opcode`` the request's opcode; a NAK's data[0] is the error.  PX4's answers, measured:
ResetSessions ACK; TerminateSession / ReadFile / BurstReadFile of a session not open NAK InvalidSession;
ListDirectory of a missing path, OpenFileRO, CalcFileCRC32, RemoveFile of a missing file NAK FileNotFound; a
listing past its end NAK EOF; an unknown opcode NAK UnknownCommand; opcode None ACK.  Ours, not PX4's: "/" is
empty (its listing is NAK EOF at once), and writes (CreateFile, WriteFile, ...) are NAK FileProtected.
"""
from __future__ import annotations

import struct

from mavwire.codec import Msg

HEADER = struct.Struct("<HBBBBBBI")
PAYLOAD = 251
NONE, TERMINATE, RESET, LIST, OPEN_RO, READ, CREATE, WRITE, REMOVE, MKDIR, RMDIR, OPEN_WO, TRUNCATE, RENAME, \
    CRC32, BURST = range(16)
ACK, NAK = 128, 129
FAIL, FAIL_ERRNO, INVALID_SIZE, INVALID_SESSION, NO_SESSIONS, EOF, UNKNOWN_COMMAND, FILE_EXISTS, FILE_PROTECTED, \
    FILE_NOT_FOUND = range(1, 11)
_ROOTS = ("", "/", ".", "./")


def answer(m, sender: tuple[int, int]) -> Msg | None:
    """The reply to one FILE_TRANSFER_PROTOCOL request (None if its payload is too short to be one)."""
    payload = bytes(m.payload)
    if len(payload) < HEADER.size:
        return None
    seq, session, opcode, size, _req, _burst, _pad, offset = HEADER.unpack_from(payload)
    data = payload[HEADER.size:HEADER.size + size]
    path = data.split(b"\0", 1)[0].decode("utf-8", errors="replace")
    if opcode in (NONE, RESET):
        return _reply(sender, seq, session, opcode, ACK, b"")
    if opcode in (TERMINATE, READ, BURST):
        return _nak(sender, seq, session, opcode, INVALID_SESSION)
    if opcode == LIST:
        return _nak(sender, seq, session, opcode, EOF if path in _ROOTS else FILE_NOT_FOUND)
    if opcode in (OPEN_RO, CRC32, REMOVE, RMDIR):
        return _nak(sender, seq, session, opcode, FILE_NOT_FOUND)
    if opcode in (CREATE, WRITE, MKDIR, OPEN_WO, TRUNCATE, RENAME):
        return _nak(sender, seq, session, opcode, FILE_PROTECTED)
    return _nak(sender, seq, session, opcode, UNKNOWN_COMMAND)


def _nak(sender, seq: int, session: int, opcode: int, error: int) -> Msg:
    return _reply(sender, seq, session, opcode, NAK, bytes([error]))


def _reply(sender, seq: int, session: int, req_opcode: int, opcode: int, data: bytes) -> Msg:
    head = HEADER.pack((seq + 1) & 0xFFFF, session, opcode, len(data), req_opcode, 0, 0, 0)
    body = head + data
    return Msg("FILE_TRANSFER_PROTOCOL", {"target_network": 0, "target_system": sender[0],
                                          "target_component": sender[1],
                                          "payload": list(body) + [0] * (PAYLOAD - len(body))})
