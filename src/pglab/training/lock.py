"""One trainer per run directory: an exclusive advisory lock on ``RUN/lock``.

Two processes training one run directory write and prune the same checkpoints, which is how
a killed sweep's orphaned workers once left a "complete" checkpoint without its agent.npz.
The lock is ``fcntl.flock`` on ``RUN/lock``, held for as long as something trains the run;
the file holds the holder's ``PID HOST`` so a refusal can name it. The kernel releases the
lock when its holder dies however it dies, so the lock of a killed run is simply taken over
by the next trainer; the pid left in the file is only a name. The file is never deleted
(a process that opened the old file would lock a different inode than the next one).
"""

from __future__ import annotations

import errno
import os
import socket
from pathlib import Path

__all__ = ["RunLock", "RunLocked", "LOCK_NAME", "clear_stale_holder"]

LOCK_NAME = "lock"

try:
    import fcntl
except ImportError:   # not POSIX: no advisory locks, one trainer per directory is on the user
    fcntl = None  # type: ignore[assignment]


class RunLocked(ValueError):
    """The run directory is being trained by another process."""


class RunLock:
    """``with RunLock(run_dir):`` holds the run's lock or raises `RunLocked` naming the
    holder. The directory is created if needed."""

    def __init__(self, run_dir: str | os.PathLike):
        self.run_dir = Path(run_dir)
        self.path = self.run_dir / LOCK_NAME
        self._fd: int | None = None

    def acquire(self) -> None:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o644)
        if fcntl is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as e:
                holder = _read_holder(fd)
                os.close(fd)
                if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    raise OSError(e.errno, e.strerror, str(self.path)) from None
                raise RunLocked(f"{self.run_dir} is being trained by {holder} (it holds "
                                f"{self.path}); wait for that run to finish or stop it, "
                                f"then rerun") from None
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()} {socket.gethostname()}\n".encode(), 0)
        except OSError as e:
            os.close(fd)
            raise OSError(e.errno, e.strerror, str(self.path)) from None
        self._fd = fd

    def release(self) -> None:
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        try:
            os.ftruncate(fd, 0)   # while still held: the next holder writes its own name
        except OSError:
            pass
        os.close(fd)              # closing the descriptor releases the flock

    def __enter__(self) -> "RunLock":
        self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def clear_stale_holder(run_dir: str | os.PathLike) -> None:
    """Blank the name a killed trainer left in a run's lock file, if nothing holds the lock.

    A trainer keeps the locks of every run it claimed until all of them are trained, so one
    killed after a run's done.json but before that release leaves the finished run's file
    naming a dead pid (the kernel released the lock itself). A live holder keeps its name.
    """
    path = Path(run_dir) / LOCK_NAME
    if fcntl is None:
        return
    try:
        if path.stat().st_size == 0:
            return
        fd = os.open(path, os.O_RDWR | getattr(os, "O_CLOEXEC", 0))
    except OSError:
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        os.ftruncate(fd, 0)
    except OSError:
        pass   # held by a live trainer (or unwritable): its name stays
    finally:
        os.close(fd)   # releases the flock if it was taken


def _read_holder(fd: int) -> str:
    try:
        text = os.pread(fd, 256, 0).decode(errors="replace").split()
    except OSError:
        text = []
    if not text:
        return "another process"
    pid, host = text[0], (text[1] if len(text) > 1 else "")
    where = f" on {host}" if host and host != socket.gethostname() else ""
    return f"pid {pid}{where}"
