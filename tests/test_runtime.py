"""CPU pinning of training processes."""

import os
import threading

import pytest

from pglab.runtime import (TrainingCPUs, parse_cpu, pin_to_one_cpu, pinned,
                            training_cpus)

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


def test_parse_cpu_accepts_one_and_pairs_of_allowed_cpus(monkeypatch):
    assert parse_cpu("one") == "one"
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    assert parse_cpu("0,1") == (0, 1) and parse_cpu("1") == 1
    for bad, needle in [("1,1", "two distinct"), ("0,1,2", "two distinct"), ("a,b", "--cpu must"),
                        ("0,7", "not available")]:
        with pytest.raises(ValueError, match=needle):
            parse_cpu(bad)


def _thread_masks() -> dict[str, set]:
    masks = {}
    for tid in os.listdir("/proc/self/task"):
        name = open(f"/proc/self/task/{tid}/comm").read().strip()
        masks.setdefault(name, set()).update(os.sched_getaffinity(int(tid)))
    return masks


@linux
def test_a_cpu_pair_puts_xla_on_one_cpu_and_the_caller_on_the_other():
    before = os.sched_getaffinity(0)
    cpus = sorted(os.sched_getaffinity(0) | set(range(os.cpu_count() or 1)))
    if len(cpus) < 2:
        pytest.skip("needs a machine with two CPUs")
    update, host = cpus[0], cpus[1]
    import jax.numpy as jnp
    with training_cpus((update, host)) as used:
        assert used == TrainingCPUs(update, host)
        assert os.sched_getaffinity(0) == {host}
        (jnp.ones((64, 64)) @ jnp.ones((64, 64))).block_until_ready()  # XLA's pool exists now
        masks = _thread_masks()
        pool = [n for n in masks if n.startswith("tf_")]            # XLA's pool threads
        assert pool, f"no XLA pool thread found among {sorted(masks)}"
        for name in pool:
            assert masks[name] == {update}, name
    assert os.sched_getaffinity(0) == before
    for one in ("one", "auto"):   # auto takes no second CPU even where one is free
        with training_cpus(one) as used:
            assert used.host is None and os.sched_getaffinity(0) == {used.update}
    with training_cpus("none") as used:
        assert used == TrainingCPUs(None) and os.sched_getaffinity(0) == before
