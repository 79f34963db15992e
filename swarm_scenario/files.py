"""Files: atomic writes, and reads that check what a file is before they read it.

Writes: a temporary file in the target's folder, fsync, then ``os.replace``.
A reader sees the old file or the new one, never half of one; an interrupted write leaves no
temporary file behind.  ``fsync=False`` skips the fsync: still atomic for a process that dies (the
rename is), not against a power loss - for small files rewritten often (a run's ``status.json``).

Reads (:func:`read_limited`, :func:`check_regular`, :func:`open_npz`): every file a scenario, a trace or a results
folder names is checked first - a regular file, not a directory, a named pipe (which would block), a device
(``/dev/zero`` never ends) or a socket, and within a size limit - and a problem is a :class:`NotReadable` whose text
goes into ``file: key: reason``.
"""
from __future__ import annotations

import contextlib
import os
import stat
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


# -- reading: what a file is, before it is read ------------------------------------------------------------------
class NotReadable(Exception):
    """A file that cannot be what the caller reads: missing, a directory, a named pipe or device, too large,
    unreadable.  ``str()`` is the reason, for a ``file: key: reason`` line."""


#: Largest file each kind of input may be [bytes]: far above anything real, far below what hurts.
LIMITS = {"toml": 8 << 20, "key": 4096, "pem": 1 << 20, "password": 64 << 10, "credentials": 4 << 20,
          "json": 64 << 20}

_KINDS = ((stat.S_ISFIFO, "a named pipe"), (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISSOCK, "a socket"))


def _kind_problem(mode: int, what: str) -> str | None:
    if stat.S_ISREG(mode):
        return None
    if stat.S_ISDIR(mode):
        return f"is a directory, expected {what}"
    kind = next((name for test, name in _KINDS if test(mode)), None)
    return f"is {kind}, not a regular file" if kind else "is not a regular file"


def read_limited(path: str | os.PathLike, limit: int, what: str = "a file") -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes; raises :class:`NotReadable` otherwise.

    The file is opened without blocking (a named pipe with no writer would block a plain ``open``) and checked with
    ``fstat`` before a byte is read (``/dev/zero`` is a character device, ``/dev/urandom`` too); at most ``limit + 1``
    bytes are ever read (a file that grows while read is caught too)."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOCTTY", 0))
    except FileNotFoundError:
        raise NotReadable("file not found") from None
    except OSError as exc:
        raise NotReadable(f"cannot be read ({exc.strerror or exc})") from None
    try:
        st = os.fstat(fd)
        problem = _kind_problem(st.st_mode, what)
        if problem is not None:
            raise NotReadable(problem)
        if st.st_size > limit:
            raise NotReadable(f"is {st.st_size} bytes, more than the {limit} bytes {what} may have")
        chunks, n = [], 0
        while n <= limit:
            try:
                chunk = os.read(fd, min(1 << 20, limit + 1 - n))
            except OSError as exc:
                raise NotReadable(f"cannot be read ({exc.strerror or exc})") from None
            if not chunk:
                break
            chunks.append(chunk)
            n += len(chunk)
        if n > limit:
            raise NotReadable(f"grew past the {limit} bytes {what} may have while it was read")
        return b"".join(chunks)
    finally:
        os.close(fd)


def check_regular(path: str | os.PathLike, what: str = "a file") -> int:
    """The size of a regular file (for readers that open it themselves, e.g. ``np.load``); :class:`NotReadable` for
    anything else - a named pipe would block them, a device never end."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise NotReadable("file not found") from None
    except OSError as exc:
        raise NotReadable(f"cannot be read ({exc.strerror or exc})") from None
    problem = _kind_problem(st.st_mode, what)
    if problem is not None:
        raise NotReadable(problem)
    return st.st_size


_ZIP_MAGIC = b"PK\x03\x04"


def open_npz(path: str | os.PathLike, what: str = ".npz file"):
    """``np.load`` of an .npz archive, never of anything else: a regular file that is a zip archive, whose members
    are .npy arrays that hold the bytes their headers declare (a header that claims more would have numpy allocate
    it before it finds out).  Raises :class:`NotReadable` with a plain reason (a text file is "not a zip archive",
    not numpy's advice to allow pickles)."""
    import zipfile

    import numpy as np

    check_regular(path, f"a {what}")
    try:
        with open(path, "rb") as fh:
            head = fh.read(6)
    except OSError as exc:
        raise NotReadable(f"cannot be read ({exc.strerror or exc})") from None
    if not head.startswith(_ZIP_MAGIC):
        raise NotReadable(f"not a {what}: " + ("the file is empty" if not head else "a single .npy array, not an .npz"
                                             if head.startswith(b"\x93NUMPY") else "not a zip archive"))
    try:
        with zipfile.ZipFile(path) as z:
            for info in z.infolist():
                if not info.filename.endswith(".npy"):  # (not an array of the archive for np.load either)
                    continue
                with z.open(info) as member:
                    fmt = np.lib.format
                    version = fmt.read_magic(member)
                    header = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
                    shape, _, dtype = header(member)
                    declared = int(np.prod(shape, dtype=object)) * dtype.itemsize
                    if declared > info.file_size:
                        raise NotReadable(f"member {info.filename} declares {declared} bytes of data but holds "
                                          f"{info.file_size}")
        return np.load(path, allow_pickle=False)
    except NotReadable:
        raise
    except Exception as exc:  # noqa: BLE001 - a corrupted archive or member: reported, never a traceback
        raise NotReadable(f"not a readable {what} ({type(exc).__name__}: {exc})") from None
