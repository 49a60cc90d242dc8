"""Processes that die with the one that started them.

A killed sweep or ``pglab train`` must not leave its workers training on beside the rerun's:
each worker calls `die_with` on its parent (the sweep's pool workers, the per-core seed
groups of `pglab.training.seed_groups`) or, for a Ray task on the driver's host, on the
driver.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Callable

__all__ = ["die_with"]

_PR_SET_PDEATHSIG = 1
_watched: set[int] = set()


def die_with(pid: int, parent: bool) -> None:
    """SIGKILL this process as soon as process ``pid`` (its ``parent``, or another process
    on this host) is gone; once per process and pid."""
    if pid in _watched:
        return
    _watched.add(pid)
    if parent and sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL),
                                                    0, 0, 0)
        except (OSError, AttributeError):
            pass
    # The signal fires only for a parent that dies after prctl, and only on Linux; the
    # watchdog covers the rest (and the Ray case, where the driver is not the parent).
    alive = (lambda: os.getppid() == pid) if parent else (lambda: _alive(pid))
    threading.Thread(target=_watch, args=(alive,), name="pglab-parent-watch",
                     daemon=True).start()


def _watch(alive: Callable[[], bool], period: float = 0.5) -> None:
    while alive():
        time.sleep(period)
    os.kill(os.getpid(), signal.SIGKILL)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:   # a killed process nobody has reaped yet is a zombie: dead for our purpose
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True
