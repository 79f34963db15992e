"""Per-run secrets: a MAVLink signing key and Zenoh credentials made fresh for one run (``swarm run``, ``swarm secrets``).

On one machine loopback keeps other hosts out, not other local processes: any of them can send a datagram to a
run's UDP ports or open a Zenoh session to its loopback endpoints.  A run that signs every MAVLink frame with a
key nobody else has and admits only Zenoh sessions that present credentials nobody else has cannot be stopped,
steered or read by such a process.  :func:`make` writes the three files into a new folder of their own (mode
0700, each file 0600, on the machine's temporary file system, never in a results folder):

- ``signing.key``: 32 random bytes (``[signing] key_file``);
- ``zenoh.pw``: a random password (``[zenoh] password_file``, user ``run``);
- ``credentials.txt``: ``run:<password>``, the one credential every session accepts (``[zenoh] credentials_file``).

:func:`overrides` gives the ``--set`` options that hand them to a process: the paths cross command lines, the
secrets do not.  ``swarm run`` makes them in a ``swarm-run-<pid>-...`` folder when ``run.secure`` is on
(default), hands them to its children and removes the folder when the run ends (a folder whose launcher was
killed is removed by the next ``swarm run``: :func:`remove_stale`).  ``swarm secrets DIR`` makes them for
processes started by hand (docs/deploy.md).

What it does not stop: a process of the same user that reads the files or another process's memory, and root.
"""
from __future__ import annotations

import json
import os
import re
import secrets as _random
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

USER = "run"
_STALE = re.compile(r"^swarm-run-(\d+)-")


@dataclass(frozen=True)
class RunSecrets:
    """Where one run's secrets are."""

    folder: Path

    @property
    def key_file(self) -> Path:
        return self.folder / "signing.key"

    @property
    def password_file(self) -> Path:
        return self.folder / "zenoh.pw"

    @property
    def credentials_file(self) -> Path:
        return self.folder / "credentials.txt"


def _write_private(path: Path, data: bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)


def make(folder: str | os.PathLike | None = None) -> RunSecrets:
    """Fresh secrets in ``folder`` (created, mode 0700; it must not exist or be empty), or in a new temporary one."""
    if folder is None:
        path = Path(tempfile.mkdtemp(prefix=f"swarm-run-{os.getpid()}-"))
    else:
        path = Path(folder)
        path.mkdir(mode=0o700, parents=True, exist_ok=True)
        if any(path.iterdir()):
            raise FileExistsError(f"{path} is not empty: secrets go into a folder of their own")
    os.chmod(path, 0o700)
    password = _random.token_hex(24)
    out = RunSecrets(path)
    _write_private(out.key_file, _random.token_bytes(32))
    _write_private(out.password_file, (password + "\n").encode())
    _write_private(out.credentials_file, f"{USER}:{password}\n".encode())
    return out


def overrides(scenario, s: RunSecrets) -> tuple[list[str], list[str]]:
    """The ``--set`` options that make a process use ``s``: (signing, zenoh).  A scenario with a key of its own
    (``[signing] enabled``) keeps it (no signing options), one with Zenoh credentials of its own
    (``[zenoh] user`` or ``credentials_file``) keeps them (no Zenoh options)."""
    signing = [] if scenario.signing.enabled else [
        "signing.enabled=true", f"signing.key_file={json.dumps(str(s.key_file))}", "signing.key_env=unset"]
    z = scenario.zenoh
    zenoh = [] if (z.user is not None or z.credentials_file is not None) else [
        f"zenoh.user={json.dumps(USER)}", f"zenoh.password_file={json.dumps(str(s.password_file))}",
        f"zenoh.credentials_file={json.dumps(str(s.credentials_file))}"]
    return signing, zenoh


def remove(s: RunSecrets | None) -> None:
    if s is not None:
        shutil.rmtree(s.folder, ignore_errors=True)


def remove_stale(root: str | os.PathLike | None = None) -> int:
    """Remove the secrets folders of ``swarm run`` launchers that are gone (killed before they could); returns how
    many.  Only folders of this user, named ``swarm-run-<pid>-...``, whose PID is not running."""
    root = Path(root or tempfile.gettempdir())
    removed = 0
    try:
        entries = list(os.scandir(root))
    except OSError:
        return 0
    for entry in entries:
        m = _STALE.match(entry.name)
        if not m:
            continue
        try:
            if not entry.is_dir(follow_symlinks=False) or entry.stat(follow_symlinks=False).st_uid != os.getuid():
                continue
        except OSError:
            continue
        if _running(int(m.group(1))):
            continue
        shutil.rmtree(entry.path, ignore_errors=True)
        removed += 1
    return removed


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return True


__all__ = ["RunSecrets", "make", "overrides", "remove", "remove_stale"]
