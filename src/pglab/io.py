"""Atomic file writes: a reader never sees a half-written file (temp file + os.replace)."""

from __future__ import annotations

import csv
import io
import os
import tempfile
from pathlib import Path


# mkstemp creates files 0600; written files get the mode open() would give them.
_UMASK = os.umask(0)
os.umask(_UMASK)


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
        os.replace(tmp, path)
    except BaseException as e:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(e, OSError) and e.filename is None:
            # write/fsync errors (a full disk) carry no file name: name the target.
            raise OSError(e.errno, e.strerror or str(e), str(path)) from e
        raise
    return path


def write_csv(rows: list[dict], path: str | os.PathLike) -> Path:
    """Rows of dicts (keys of the first row are the columns) as CSV, atomically."""
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    return atomic_write(path, buf.getvalue())
