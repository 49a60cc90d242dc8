"""The off-policy loop's placement of its jitted calls: order, results and errors come back
as inline, and a second CPU (an update thread) only for an explicit CPU pair and agents with
critic-only updates."""

import os
import threading

import pytest

from pglab.training.update_thread import placed_updates

CPU = min(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
needs_affinity = pytest.mark.skipif(CPU is None, reason="no sched_setaffinity")


@needs_affinity
@pytest.mark.parametrize("cpu", [CPU, (CPU, CPU)], ids=["inline", "thread"])
def test_calls_run_in_order_and_errors_reach_the_caller(cpu):
    seen = []

    def record(i):
        seen.append((i, threading.current_thread().name))
        return i * i

    def fail():
        raise ZeroDivisionError("boom")

    with placed_updates(cpu, critic_only_updates=True) as updates:
        assert updates.overlaps == isinstance(cpu, tuple)
        assert updates.settle() is None   # nothing in flight
        assert [updates.run(record, i) for i in range(3)] == [0, 1, 4]
        updates.begin(record, 3)
        with pytest.raises(AssertionError, match="settle"):
            updates.begin(record, 99)    # one call in flight at a time
        assert updates.run(record, 4) == 16   # runs after the one in flight
        assert updates.settle() == 9 and updates.settle() is None
        updates.begin(fail)
        with pytest.raises(ZeroDivisionError, match="boom"):
            updates.settle()
        with pytest.raises(ZeroDivisionError, match="boom"):
            updates.run(fail)
        assert updates.run(record, 5) == 25   # the thread goes on after an error
    assert [i for i, _ in seen] == list(range(6))
    names = {name for _, name in seen}
    if isinstance(cpu, tuple):
        assert names == {"pglab-update"}
    else:
        assert names == {threading.current_thread().name}


@needs_affinity
@pytest.mark.parametrize("cpu", ["auto", (CPU, CPU)], ids=["auto", "pair"])
def test_no_update_thread_for_auto_or_without_critic_only_updates(cpu):
    before = os.sched_getaffinity(0)
    for critic_only in (True, False):
        if isinstance(cpu, tuple) and critic_only:
            continue   # the pair with critic-only updates is the thread case above
        with placed_updates(cpu, critic_only_updates=critic_only) as updates:
            assert not updates.overlaps
            assert len(os.sched_getaffinity(0)) == 1   # pinned to one CPU
        assert os.sched_getaffinity(0) == before
