"""Jitted calls on a thread of their own, so the host can step envs on another core meanwhile.

The off-policy loop's update and MuJoCo's physics each fill a core's cache: run one after the
other on one core, each starts cold (MuJoCo's step took ~100 µs in the loop against ~40 µs
alone, and the update ~25% longer than back to back). With two CPUs, `update_calls` runs the
jitted calls in order on one thread pinned to the update CPU while the caller, on the host
CPU, steps the envs. XLA releases the GIL while it computes and `mujoco.mj_step` does too,
so the two overlap; only the Python around them takes turns.

Hand-written rather than `concurrent.futures`: a round trip through a `ThreadPoolExecutor`
future costs tens of µs in locks and conditions, per env step; a `queue.SimpleQueue` per
direction costs a few.
"""

from __future__ import annotations

import queue
import sys
import threading
from contextlib import contextmanager
from typing import Any, Callable, Iterator

from pglab.runtime import TrainingCPUs, pin_this_thread

__all__ = ["Pending", "update_calls"]

SWITCH_INTERVAL = 5e-5
"""The interpreter's GIL switch interval while a call thread runs (CPython's default is
5 ms): when a call returns from XLA it needs the GIL back for a few µs, and should not wait
milliseconds for the host thread's Python to yield it."""


class Pending:
    """The result of a submitted call; `result()` waits for it and re-raises its error."""

    __slots__ = ("_box", "_done", "_value", "_error")

    def __init__(self) -> None:
        self._box: queue.SimpleQueue | None = queue.SimpleQueue()
        self._done = False
        self._value: Any = None
        self._error: BaseException | None = None

    @classmethod
    def of(cls, fn: Callable, args: tuple) -> "Pending":
        """Run ``fn(*args)`` now."""
        p = cls()
        p._box = None
        p._done = True
        try:
            p._value = fn(*args)
        except BaseException as e:  # noqa: BLE001 - re-raised by result()
            p._error = e
        return p

    def _settle(self, value: Any, error: BaseException | None) -> None:
        assert self._box is not None
        self._box.put((value, error))

    def result(self) -> Any:
        if not self._done:
            assert self._box is not None
            self._value, self._error = self._box.get()
            self._done = True
        if self._error is not None:
            raise self._error
        return self._value


class _CallThread:
    def __init__(self, cpu: int | None) -> None:
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, args=(cpu,), daemon=True,
                                        name="pglab-update")
        self._thread.start()

    def _run(self, cpu: int | None) -> None:
        pin_this_thread(cpu)
        while True:
            job = self._jobs.get()
            if job is None:
                return
            fn, args, pending = job
            try:
                value, error = fn(*args), None
            except BaseException as e:  # noqa: BLE001 - handed to the caller
                value, error = None, e
            pending._settle(value, error)
            del job, fn, args, pending, value, error   # hold no arrays between jobs

    def submit(self, fn: Callable, *args: Any) -> Pending:
        pending = Pending()
        self._jobs.put((fn, args, pending))
        return pending

    def close(self) -> None:
        self._jobs.put(None)
        self._thread.join()


@contextmanager
def update_calls(cpus: TrainingCPUs) -> Iterator[Callable[..., Pending]]:
    """``submit(fn, *args) -> Pending`` for the loop's jitted calls.

    With a host CPU (`pglab.runtime.training_cpus`), calls run in submission order on one
    thread pinned to the update CPU; without, each runs at once in the caller. The numbers
    are the same either way: the same programs see the same inputs in the same order.
    """
    if cpus.host is None:
        yield lambda fn, *args: Pending.of(fn, args)
        return
    worker = _CallThread(cpus.update)
    interval = sys.getswitchinterval()
    sys.setswitchinterval(SWITCH_INTERVAL)
    try:
        yield worker.submit
    finally:
        sys.setswitchinterval(interval)
        worker.close()
