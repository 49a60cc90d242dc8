"""Where the off-policy loop's jitted calls run: CPU placement and the update thread.

`placed_updates` is the one interface the loop uses: it pins the loop for its duration
(`pglab.runtime.training_cpus`) and yields `Updates`, which runs the loop's jitted calls,
either in the caller or on a thread of their own.

Why a thread: the off-policy loop's update and MuJoCo's physics each fill a core's cache:
run one after the other on one core, each starts cold. With two CPUs (``cpu=(N, M)``), the
jitted calls run in order on one thread pinned to the update CPU while the caller, on the
host CPU, steps the envs. XLA releases the GIL while it computes and `mujoco.mj_step` does
too, so the two can overlap; only the Python around them takes turns. Only updates that
leave the policy unchanged (`pglab.agents.Algorithm.critic_only_updates`) run beside the
envs, so a pair is used only for agents that have them.

It is opt-in: ``cpu="auto"`` takes one CPU. On this project's 2-core machine the overlap
ran one TD3 HalfCheetah seed at 569 env steps/s against 1,106 on one pinned CPU, and five
seeds at 1,293 against 2,008 (benchmarks/RESULTS.md), although an earlier measurement
there had it 9-12% ahead; a user whose machine differs can measure with
``benchmarks/offpolicy_speed.py --pglab-cpu auto 0,1``.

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

from pglab.runtime import pin_this_thread, training_cpus

__all__ = ["Updates", "placed_updates"]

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


class Updates:
    """Runs the loop's jitted calls: `run` waits for a call's result; `begin` starts one
    whose result `settle` returns, so that the caller can step envs meanwhile.

    With an update thread, calls run on it in submission order; without, each runs at once
    in the caller (`begin` too). The numbers are the same either way: the same programs see
    the same inputs in the same order.
    """

    __slots__ = ("_thread", "_in_flight")

    def __init__(self, thread: _CallThread | None) -> None:
        self._thread = thread
        self._in_flight: Pending | None = None

    @property
    def overlaps(self) -> bool:
        """Whether a begun call runs beside the caller (on its own thread and CPU)."""
        return self._thread is not None

    def run(self, fn: Callable, *args: Any) -> Any:
        """``fn(*args)``, waiting for its result (after any call in flight)."""
        if self._thread is None:
            return fn(*args)
        return self._thread.submit(fn, *args).result()

    def begin(self, fn: Callable, *args: Any) -> None:
        """Start ``fn(*args)``; `settle` returns its result (or raises its error)."""
        assert self._in_flight is None, "settle() the call in flight first"
        self._in_flight = Pending.of(fn, args) if self._thread is None else \
            self._thread.submit(fn, *args)

    def settle(self) -> Any:
        """The result of the begun call, waiting for it; None when none is in flight."""
        pending = self._in_flight
        if pending is None:
            return None
        self._in_flight = None
        return pending.result()


@contextmanager
def placed_updates(cpu: int | str | tuple[int, int] | None,
                   critic_only_updates: bool) -> Iterator[Updates]:
    """Pin the loop for the block (`pglab.runtime.training_cpus`) and yield its `Updates`.

    An (update, host) pair runs the calls on a thread pinned to the update CPU, under a
    short GIL switch interval (`SWITCH_INTERVAL`), while the caller steps the envs on the
    host CPU — but only when the agent has ``critic_only_updates`` to run beside the envs:
    otherwise a second CPU would only add hand-offs, and the update CPU does everything.
    ``auto`` is one CPU (see the module's docstring).
    """
    if isinstance(cpu, tuple) and not critic_only_updates:
        cpu = cpu[0]
    with training_cpus(cpu) as cpus:
        if cpus.host is None:
            yield Updates(None)
            return
        worker = _CallThread(cpus.update)
        interval = sys.getswitchinterval()
        sys.setswitchinterval(SWITCH_INTERVAL)
        try:
            yield Updates(worker)
        finally:
            sys.setswitchinterval(interval)
            worker.close()
