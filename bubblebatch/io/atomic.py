"""Atomic file replacement: write a temporary file in the same folder, flush and fsync, then rename.

A reader (a farm manager polling status.json, a resume after a crash) sees either the old file or the
new one, never a half-written one.
"""

from __future__ import annotations

import contextlib
import errno
import os
import secrets
from pathlib import Path


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: Path, durable: bool = True):
    """Yield a temporary path beside ``path``; on success it replaces ``path`` atomically."""
    path = Path(path)
    if not path.parent.is_dir():
        raise FileNotFoundError(f"output folder does not exist: {path.parent}")
    # unique per process and call (two threads writing one path never share a temporary); the suffix is
    # kept because some writers (USD) pick the format from it
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}-{secrets.token_hex(4)}{path.suffix}")
    try:
        yield tmp
        _commit(tmp, path, durable)
    except BaseException as err:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(err, OSError) and getattr(err, "final_path", None) is None:
            err.final_path = path  # the file that was being written, for the one-line message
        raise


def _commit(tmp: Path, path: Path, durable: bool) -> None:
    """Make ``tmp`` (complete) the file ``path``: fsync it when ``durable``, rename it, fsync the folder."""
    if durable:
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    os.replace(tmp, path)
    if durable:
        _fsync_dir(path.parent)


# What a refused write says, by errno: the disk is full (or over quota), read-only, or not ours to write.
WRITE_FAILURES = {errno.ENOSPC: "no space left on device", errno.EDQUOT: "disk quota exceeded",
                  errno.EROFS: "read-only file system", errno.EACCES: "permission denied",
                  errno.EPERM: "operation not permitted", errno.EFBIG: "file too large"}


def write_failure(err: BaseException) -> str | None:
    """Why a write failed when the disk refused it (``WRITE_FAILURES``), else None.

    Libraries that report a refused write in their own words (HDF5 puts the errno in its text, USD its
    strerror) are matched on that text too.
    """
    if not isinstance(err, OSError):
        return None
    if err.errno in WRITE_FAILURES:
        return WRITE_FAILURES[err.errno]
    text = str(err)
    for code, why in WRITE_FAILURES.items():
        if f"errno = {code}," in text or os.strerror(code) in text:
            return why
    return None


@contextlib.contextmanager
def h5_file_atomic(path: Path, durable: bool = True):
    """Yield a new HDF5 file (h5py) built in memory; on success its image replaces ``path`` atomically.

    The image goes to disk in one plain write, so a refused write (a full disk) is an OSError of
    Python's: one inside HDF5 leaves its objects unclosable, and the process crashing at exit.
    """
    import h5py

    with atomic_path(path, durable=durable) as tmp:
        f = h5py.File(tmp.name, "w", driver="core", backing_store=False)
        try:
            yield f
            f.flush()
            image = f.id.get_file_image()
        finally:
            f.close()
        with open(tmp, "wb") as out:
            out.write(image)


def write_text_atomic(path: Path, text: str, durable: bool = False) -> None:
    with atomic_path(path, durable=durable) as tmp:
        tmp.write_text(text, encoding="utf-8")
