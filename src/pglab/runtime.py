"""Process-level runtime settings: CPU pinning of a training process.

A training process does its work on one core: XLA runs Eigen single-threaded (see
`pglab._configure_xla`) and the envs are stepped in the caller's thread. Left unpinned, the
caller and XLA's worker threads are scheduled on different cores, and every one of the
thousands of small calls per second pays a cross-core wake-up: on this project's 2-core
machine an unpinned TD3 run did ~600 env steps/s and the same run pinned ~1000. Pinning
also avoids the jaxlib 0.10.2 thread-pool hang described in README ("Numerics and the CPU
runtime").
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

__all__ = ["pin_to_one_cpu", "parse_cpu", "pinned"]


def parse_cpu(value: str) -> int | None | str:
    """``auto`` | ``none`` | a CPU index, as given to ``--cpu``."""
    if value in ("auto", "none"):
        return value
    try:
        cpu = int(value)
    except ValueError:
        raise ValueError(f"--cpu must be 'auto', 'none' or a CPU index, got {value!r}") from None
    allowed = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    if allowed and cpu not in allowed:
        raise ValueError(f"--cpu {cpu} is not available to this process; allowed: {allowed}")
    return cpu


def pin_to_one_cpu(cpu: int | str | None = "auto") -> int | None:
    """Pin every thread of this process (and the threads it creates later) to one CPU.

    ``auto`` keeps an existing single-CPU affinity, else picks the allowed CPU that was
    least busy over the last 0.1 s (from /proc/stat; ties and non-Linux systems fall back to
    the process id modulo their number, so concurrent runs tend to spread); ``none`` or None
    does nothing. Returns the CPU used, or None where affinity is unsupported (not Linux).
    """
    if cpu in (None, "none") or not hasattr(os, "sched_setaffinity"):
        return None
    allowed = sorted(os.sched_getaffinity(0))
    if cpu == "auto":
        if len(allowed) == 1:
            return allowed[0]
        cpu = _least_busy(allowed)
    _set_all_threads({int(cpu)})
    return int(cpu)


def _cpu_times() -> dict[int, tuple[int, int]]:
    out = {}
    with open("/proc/stat") as f:
        for line in f:
            name, *fields = line.split()
            if name.startswith("cpu") and name[3:].isdigit():
                ticks = [int(x) for x in fields]
                idle = ticks[3] + (ticks[4] if len(ticks) > 4 else 0)
                out[int(name[3:])] = (sum(ticks), idle)
    return out


def _least_busy(allowed: list[int]) -> int:
    import time
    fallback = allowed[os.getpid() % len(allowed)]
    try:
        a = _cpu_times()
        time.sleep(0.1)
        b = _cpu_times()
    except (OSError, ValueError, IndexError):
        return fallback
    busy = {}
    for cpu in allowed:
        if cpu in a and cpu in b:
            total = b[cpu][0] - a[cpu][0]
            busy[cpu] = (total - (b[cpu][1] - a[cpu][1])) / total if total > 0 else 0.0
    if not busy:
        return fallback
    low = min(busy.values())
    calm = [c for c in allowed if c in busy and busy[c] <= low + 0.05]
    return fallback if fallback in calm else calm[0]


def _set_all_threads(cpus: set[int]) -> None:
    tasks = Path("/proc/self/task")
    tids = [int(p.name) for p in tasks.iterdir()] if tasks.is_dir() else [0]
    for tid in tids:
        try:
            os.sched_setaffinity(tid, cpus)
        except OSError:  # a thread that exited meanwhile
            pass


@contextmanager
def pinned(cpu: int | str | None = "auto") -> Iterator[int | None]:
    """`pin_to_one_cpu` for the duration of a block; the previous affinity comes back."""
    if not hasattr(os, "sched_getaffinity"):
        yield None
        return
    before = set(os.sched_getaffinity(0))
    try:
        yield pin_to_one_cpu(cpu)
    finally:
        if cpu not in (None, "none"):
            _set_all_threads(before)
