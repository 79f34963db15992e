"""Atomic file writes: a temporary file in the target's folder, fsync, then ``os.replace``.

A reader sees the old file or the new one, never half of one; an interrupted write leaves no
temporary file behind.  ``fsync=False`` skips the fsync: still atomic for a process that dies (the
rename is), not against a power loss - for small files rewritten often (a run's ``status.json``).
"""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import BinaryIO, Iterator


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, fsync: bool = True) -> Iterator[BinaryIO]:
    """Open ``path`` for writing in binary; the file appears only when the block ends without error."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            yield fh
            fh.flush()
            if fsync:
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write(path: str | os.PathLike, data: bytes | str, fsync: bool = True) -> None:
    """Write ``data`` (text is UTF-8 encoded) to ``path`` atomically."""
    with atomic_open(path, fsync) as fh:
        fh.write(data.encode() if isinstance(data, str) else data)
