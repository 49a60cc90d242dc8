"""CPU pinning of training processes."""

import os
import threading

import pytest

from pglab.runtime import parse_cpu, pin_to_one_cpu, pinned

linux = pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="Linux affinity API")


@linux
def test_pinned_pins_every_thread_and_restores():
    before = os.sched_getaffinity(0)
    cpu = sorted(before)[-1]
    seen = {}
    with pinned(cpu) as used:
        assert used == cpu and os.sched_getaffinity(0) == {cpu}
        t = threading.Thread(target=lambda: seen.update(mask=os.sched_getaffinity(0)))
        t.start()
        t.join()
    assert seen["mask"] == {cpu}  # threads created while pinned inherit the CPU
    assert os.sched_getaffinity(0) == before


@linux
def test_auto_keeps_a_single_cpu_affinity_and_none_does_nothing():
    before = os.sched_getaffinity(0)
    with pinned("none") as used:
        assert used is None and os.sched_getaffinity(0) == before
    with pinned("auto") as used:
        assert os.sched_getaffinity(0) == {used} and used in before
        assert pin_to_one_cpu("auto") == used  # already on one CPU: kept


def test_parse_cpu_errors_name_the_option():
    assert parse_cpu("auto") == "auto" and parse_cpu("none") == "none"
    with pytest.raises(ValueError, match="--cpu must be"):
        parse_cpu("fast")
    with pytest.raises(ValueError, match="not available"):
        parse_cpu("9999")
