"""The MAVLink signing key a scenario's ``[signing]`` section names: from a file or an environment variable.

The key file is checked when the scenario loads (every process, ``swarm check`` too); the environment variable
when a process starts (:func:`load_key`).  Problems are ``file: signing.<key>: reason`` and never show the key,
nor any part of it.
"""
from __future__ import annotations

import os
import re

KEY_LEN = 32
_HEX = re.compile(rb"[0-9a-fA-F]{64}")


def _parse(data: bytes) -> tuple[bytes | None, str | None]:
    """(key, None) or (None, reason): 32 raw bytes, or 64 hex characters with surrounding whitespace."""
    if len(data) == KEY_LEN:
        key = data
    else:
        text = data.strip()
        if len(text) != 2 * KEY_LEN:
            return None, f"holds {len(data)} bytes; expected 32 raw bytes or 64 hexadecimal characters"
        if not _HEX.fullmatch(text):
            return None, "holds 64 characters that are not all hexadecimal digits (0-9, a-f)"
        key = bytes.fromhex(text.decode("ascii"))
    if not any(key):
        return None, "is all zeros (PX4 and ArduPilot take an all-zero key for signing switched off)"
    return key, None


def _read_file(path: str) -> tuple[bytes | None, str | None]:
    from .files import LIMITS, NotReadable, read_limited

    try:
        data = read_limited(path, LIMITS["key"], "a key file")
    except NotReadable as exc:
        return None, str(exc)
    return _parse(data)


def key_file_problems(cfg, source: str) -> list[tuple[str, str, str]]:
    """``(file, "signing.key_file", reason)`` when the key file is missing, unreadable or not a key."""
    if cfg.key_file is None:
        return []
    _, reason = _read_file(cfg.key_file)
    return [] if reason is None else [(source, "signing.key_file", f"{cfg.key_file}: {reason}")]


def load_key(cfg, source: str, environ=None) -> bytes | None:
    """The key of an enabled ``[signing]`` section (None when signing is off); raises ScenarioError otherwise."""
    from .validate import ScenarioError

    if not cfg.enabled:
        return None
    if cfg.key_file is not None:
        key, reason = _read_file(cfg.key_file)
        if reason is not None:
            raise ScenarioError([(source, "signing.key_file", f"{cfg.key_file}: {reason}")])
        return key
    env = os.environ if environ is None else environ
    value = env.get(cfg.key_env)
    if value is None:
        raise ScenarioError([(source, "signing.key_env", f"environment variable {cfg.key_env} is not set")])
    if len(value.strip()) != 2 * KEY_LEN:
        raise ScenarioError([(source, "signing.key_env", f"environment variable {cfg.key_env} holds {len(value)} "
                                                         "characters; expected 64 hexadecimal characters")])
    key, reason = _parse(value.encode("utf-8", "replace"))
    if reason is not None:
        raise ScenarioError([(source, "signing.key_env", f"environment variable {cfg.key_env} {reason}")])
    return key
