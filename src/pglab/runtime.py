"""Process-level runtime settings: JAX's CPU runtime and which CPUs a training process uses.

Nothing here runs on import. `configure_cpu` applies the XLA CPU settings pglab relies on
(the `pglab` command calls it first thing); the pinning functions change affinity only for
the duration of a `with` block.

The jitted updates run on one core: XLA runs Eigen single-threaded (`configure_cpu`), and
its threads are pinned to that core. Left unpinned, the caller
and XLA's worker threads are scheduled on different cores, and every one of the thousands
of small calls per second pays a cross-core wake-up: on this project's 2-core machine an
unpinned TD3 run did ~600 env steps/s and the same run pinned ~1000. Pinning also avoids
the jaxlib 0.10.2 thread-pool hang described in README ("Numerics and the CPU runtime").

The off-policy loop can use a second core for the host side (envs, replay, noise) while an
update runs (`training_cpus`): XLA and the thread that calls it stay on the update CPU, and
only the Python thread stepping the envs moves to the host CPU.
"""

from __future__ import annotations

import os
import sys
import warnings
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

__all__ = ["configure_cpu", "cpu_configured", "jax_started", "warn_if_cpu_unconfigured",
           "pin_to_one_cpu",
           "parse_cpu", "pinned", "training_cpus", "TrainingCPUs",
           "pin_this_thread"]

EIGEN_FLAG = "--xla_cpu_multi_thread_eigen"
_warned = False


def _opted_out() -> bool:
    return os.environ.get("PGLAB_XLA_DEFAULTS", "1") == "0"


def jax_started() -> bool:
    """Whether JAX has created its backends (the CPU client reads its settings then)."""
    if "jax" not in sys.modules:
        return False
    try:
        from jax._src.xla_bridge import backends_are_initialized
    except ImportError:  # another JAX layout: assume the worst
        return True
    return backends_are_initialized()


def cpu_configured() -> bool:
    """Whether JAX's CPU client has (or, not created yet, will get) `configure_cpu`'s
    settings: XLA_FLAGS names the Eigen flag (pglab's value or the user's own) and
    asynchronous dispatch is off."""
    if EIGEN_FLAG not in os.environ.get("XLA_FLAGS", "") or "jax" not in sys.modules:
        return False
    import jax

    return not jax.config.read("jax_cpu_enable_async_dispatch")


def configure_cpu() -> bool:
    """Run XLA's CPU client with single-threaded Eigen and synchronous dispatch.

    On jaxlib 0.10.2 a jitted, vmapped computation on the CPU occasionally never completes:
    the caller waits on the result while every Eigen worker thread sleeps (seen in this
    project's test suite; reported upstream, e.g. jax-ml/jax#25861 and PyAutoFit#1530, where
    the multi-threaded Eigen pool is the culprit). This appends
    ``--xla_cpu_multi_thread_eigen=false`` to ``XLA_FLAGS`` (unless ``XLA_FLAGS`` already
    sets that flag: the user's value wins; child processes inherit it) and sets
    ``jax_cpu_enable_async_dispatch`` to False.

    Both are read when JAX creates its CPU client, so call this before the first JAX
    computation (importing pglab or jax is fine; the `pglab` command calls it first). Called
    later it changes nothing and, if the settings are not already in effect, warns once.
    ``PGLAB_XLA_DEFAULTS=0`` makes it a no-op that keeps JAX's defaults.

    Returns:
        Whether the settings are in effect for this process's CPU client.
    """
    if _opted_out():
        return False
    if jax_started():
        warn_if_cpu_unconfigured()
        return cpu_configured()
    flags = os.environ.get("XLA_FLAGS", "")
    if EIGEN_FLAG not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {EIGEN_FLAG}=false".strip()
    import jax

    jax.config.update("jax_cpu_enable_async_dispatch", False)
    return True


def warn_if_cpu_unconfigured() -> None:
    """One warning, once per process, if JAX's CPU client runs (or is about to, with its
    current settings) without `configure_cpu`'s settings; silent with PGLAB_XLA_DEFAULTS=0.
    Training calls it where it starts."""
    global _warned
    if _warned or _opted_out() or cpu_configured():
        return
    _warned = True
    when = "started" if jax_started() else "about to start"
    warnings.warn(f"pglab: JAX's CPU runtime {when} without pglab.configure_cpu() (single-"
                  f"threaded Eigen, synchronous dispatch), so jaxlib 0.10.2 may hang on a "
                  f"vmapped program; call it before the first JAX computation, or set "
                  f"PGLAB_XLA_DEFAULTS=0 to keep JAX's defaults", RuntimeWarning, stacklevel=3)

CPU_CHOICES = "'auto', 'one', 'none', a CPU index N or a pair N,M"

def parse_cpu(value: str) -> int | None | str | tuple[int, int]:
    """``auto`` | ``one`` | ``none`` | a CPU index | ``N,M`` (updates on N, envs on M), as
    given to ``--cpu``."""
    if value in ("auto", "one", "none"):
        return value
    try:
        cpus = tuple(int(x) for x in value.split(","))
    except ValueError:
        raise ValueError(f"--cpu must be {CPU_CHOICES}, got {value!r}") from None
    if len(cpus) not in (1, 2) or len(set(cpus)) != len(cpus):
        raise ValueError(f"--cpu must be {CPU_CHOICES} (two distinct CPUs), got {value!r}")
    allowed = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    for cpu in cpus:
        if allowed and cpu not in allowed:
            raise ValueError(f"--cpu {cpu} is not available to this process; "
                             f"allowed: {allowed}")
    return cpus[0] if len(cpus) == 1 else cpus


def pin_to_one_cpu(cpu: int | str | None = "auto") -> int | None:
    """Pin every thread of this process (and the threads it creates later) to one CPU.

    ``auto`` (or ``one``) keeps an existing single-CPU affinity, else picks the allowed CPU that was
    least busy over the last 0.1 s (from /proc/stat; ties and non-Linux systems fall back to
    the process id modulo their number, so concurrent runs tend to spread); ``none`` or None
    does nothing. Returns the CPU used, or None where affinity is unsupported (not Linux).
    """
    if cpu in (None, "none") or not hasattr(os, "sched_setaffinity"):
        return None
    allowed = sorted(os.sched_getaffinity(0))
    if cpu in ("auto", "one"):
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


def _busy_fractions(allowed: list[int]) -> dict[int, float]:
    """Each allowed CPU's busy fraction over 0.1 s (from /proc/stat); {} where unknown."""
    import time
    try:
        a = _cpu_times()
        time.sleep(0.1)
        b = _cpu_times()
    except (OSError, ValueError, IndexError):
        return {}
    busy = {}
    for cpu in allowed:
        if cpu in a and cpu in b:
            total = b[cpu][0] - a[cpu][0]
            busy[cpu] = (total - (b[cpu][1] - a[cpu][1])) / total if total > 0 else 0.0
    return busy


def _least_busy(allowed: list[int], busy: dict[int, float] | None = None) -> int:
    fallback = allowed[os.getpid() % len(allowed)]
    busy = _busy_fractions(allowed) if busy is None else busy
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
def pinned(cpu: int | str | tuple[int, int] | None = "auto") -> Iterator[int | None]:
    """`pin_to_one_cpu` for the duration of a block (one CPU whatever ``cpu`` asks: a pair
    gives its update CPU); the previous affinity comes back. Yields the CPU or None."""
    one = cpu[0] if isinstance(cpu, tuple) else "one" if cpu == "auto" else cpu
    with training_cpus(one) as cpus:
        yield cpus.update


@dataclass(frozen=True)
class TrainingCPUs:
    """Where a training loop runs: ``update`` is the CPU of XLA and of the thread that calls
    it (None: unpinned); ``host`` is the CPU that steps the envs while an update runs, or
    None to do everything on one thread, one call after the other."""

    update: int | None
    host: int | None = None


@contextmanager
def training_cpus(cpu: int | str | tuple[int, int] | None = "auto") -> Iterator[TrainingCPUs]:
    """Pin a training loop for the duration of a block; the previous affinity comes back.

    ``auto`` or ``one``: the least busy allowed CPU for everything; N: CPU N for
    everything; (N, M): updates on N, host on M; ``none``/None: no pinning, one thread.
    ``auto`` takes no second CPU: overlapping updates and envs on two CPUs ran TD3 at
    ~0.5-0.65x one pinned CPU on this project's machine (benchmarks/RESULTS.md).

    With a host CPU, every thread (XLA's pool included: it is created here if JAX has not
    made its CPU client yet, so it is sized for one core) is pinned to the update CPU, then
    the calling thread moves to the host CPU. The caller runs its jitted calls on a thread
    pinned with `pin_this_thread(update)`.
    """
    if cpu in (None, "none") or not hasattr(os, "sched_setaffinity"):
        yield TrainingCPUs(None)
        return
    before = set(os.sched_getaffinity(0))
    try:
        if isinstance(cpu, tuple):
            update, host = cpu
        else:
            update, host = pin_to_one_cpu("one" if cpu == "auto" else cpu), None
        if host is not None:
            _set_all_threads({update})
            import jax
            jax.devices("cpu")   # XLA's threads start now, on the update CPU
            os.sched_setaffinity(0, {host})
        yield TrainingCPUs(update, host)
    finally:
        _set_all_threads(before)


def pin_this_thread(cpu: int | None) -> None:
    """Pin the calling thread alone (Linux's sched_setaffinity(0) is per thread)."""
    if cpu is not None and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {cpu})
