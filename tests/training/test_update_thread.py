"""Jitted calls on a thread of their own: order, results and errors come back as inline."""

import os
import threading

import pytest

from pglab.runtime import TrainingCPUs
from pglab.training.update_thread import update_calls

CPU = min(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None


@pytest.mark.parametrize("cpus", [TrainingCPUs(CPU), TrainingCPUs(CPU, CPU)],
                         ids=["inline", "thread"])
def test_calls_run_in_order_and_errors_reach_the_caller(cpus):
    seen = []

    def record(i):
        seen.append((i, threading.current_thread().name))
        return i * i

    def fail():
        raise ZeroDivisionError("boom")

    with update_calls(cpus) as call:
        pending = [call(record, i) for i in range(5)]
        bad = call(fail)
        after = call(record, 5)
        assert [p.result() for p in pending] == [0, 1, 4, 9, 16]
        with pytest.raises(ZeroDivisionError, match="boom"):
            bad.result()
        assert after.result() == 25   # the thread goes on after an error
    assert [i for i, _ in seen] == list(range(6))
    names = {name for _, name in seen}
    if cpus.host is None:
        assert names == {threading.current_thread().name}
    else:
        assert names == {"pglab-update"}
