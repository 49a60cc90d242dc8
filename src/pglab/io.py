"""Atomic file writes: a reader never sees a half-written file (temp file + os.replace).

A write is also durable once it returns: the file is fsynced before the rename and its
directory after it, so a power loss cannot undo a rename that later writes depend on (a
checkpoint must never outlive the rows written before it). A SIGKILL at any instant leaves
either the old file or the new one, and at worst a stale ``.NAME.XXXX.tmp`` beside it
(`is_temporary` recognises those; the run-directory claim removes them).
"""

from __future__ import annotations

import csv
import io
import os
import re
import tempfile
from pathlib import Path

from pglab import faults

__all__ = ["atomic_write", "write_csv", "fsync_dir", "is_temporary"]

# mkstemp creates files 0600; written files get the mode open() would give them.
_UMASK = os.umask(0)
os.umask(_UMASK)
_TEMP = re.compile(r"\.(?P<name>.+)\.[^.]+\.tmp")


def is_temporary(name: str, of: str | None = None) -> bool:
    """Whether ``name`` is a temporary file of `atomic_write` (of the file ``of``)."""
    m = _TEMP.fullmatch(name)
    return bool(m) and (of is None or m["name"] == of)


def fsync_dir(path: str | os.PathLike) -> None:
    """Make the entries of directory ``path`` (renames, creations, deletions) durable."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError as e:
        if e.filename is None:
            raise OSError(e.errno, e.strerror or str(e), str(path)) from e
        raise
    try:
        os.fsync(fd)
    except OSError as e:
        raise OSError(e.errno, e.strerror or str(e), str(path)) from e
    finally:
        os.close(fd)


def atomic_write(path: str | os.PathLike, data: str | bytes) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode() if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        faults.point("atomic-write", path)
        os.replace(tmp, path)
    except BaseException as e:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(e, OSError) and e.filename is None:
            # write/fsync errors (a full disk) carry no file name: name the target.
            raise OSError(e.errno, e.strerror or str(e), str(path)) from e
        raise
    fsync_dir(path.parent)
    return path


def write_csv(rows: list[dict], path: str | os.PathLike) -> Path:
    """Rows of dicts (keys of the first row are the columns) as CSV, atomically."""
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    return atomic_write(path, buf.getvalue())
