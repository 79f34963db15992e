"""The files a scenario's ``[zenoh]`` security keys name: certificates, a key, a password, credentials.

Checked when the scenario loads (every process, before any session opens), so a missing or wrong file is
reported as ``file: zenoh.<key>: <path>: reason`` and never as a TLS handshake that fails later.
"""
from __future__ import annotations

import re

from .files import LIMITS, NotReadable, read_limited

#: The ``[zenoh]`` keys that name files, and what each must hold.
FILE_KEYS = ("tls_root_ca", "tls_cert", "tls_key", "password_file", "credentials_file")

_LIMIT = {"tls_root_ca": "pem", "tls_cert": "pem", "tls_key": "pem", "password_file": "password",
          "credentials_file": "credentials"}
_CERT = re.compile(rb"-----BEGIN CERTIFICATE-----")
_KEY = re.compile(rb"-----BEGIN (?:[A-Z]+ )?PRIVATE KEY-----")


def _content_problem(key: str, data: bytes) -> str | None:
    if key in ("tls_root_ca", "tls_cert"):
        return None if _CERT.search(data) else "not a PEM certificate (no -----BEGIN CERTIFICATE----- line)"
    if key == "tls_key":
        return None if _KEY.search(data) else "not a PEM private key (no -----BEGIN ... PRIVATE KEY----- line)"
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        return "not UTF-8 text"
    if key == "password_file":
        return None if text.splitlines() and text.splitlines()[0] else "empty: its first line is the password"
    lines = [(i + 1, ln) for i, ln in enumerate(text.splitlines()) if ln.strip()]
    if not lines:
        return "no user:password line"
    for n, ln in lines:
        user, sep, password = ln.partition(":")
        if not sep or not user or not password:
            return f"line {n} is not user:password"
    return None


def zenoh_file_problems(zenoh, source: str) -> list[tuple[str, str, str]]:
    """``(file, key, reason)`` for every ``[zenoh]`` file that is missing, unreadable or of the wrong kind."""
    problems = []
    for key in FILE_KEYS:
        path = getattr(zenoh, key)
        if path is None:
            continue
        try:
            data = read_limited(path, LIMITS[_LIMIT[key]], "a file")
        except NotReadable as exc:
            reason = str(exc)
        else:
            reason = _content_problem(key, data)
        if reason is not None:
            problems.append((source, f"zenoh.{key}", f"{path}: {reason}"))
    return problems


def read_password(path: str) -> str:
    """The password a ``password_file`` holds: its first line, without the line break (checked at load)."""
    return read_limited(path, LIMITS["password"], "a password file").decode("utf-8").splitlines()[0]
