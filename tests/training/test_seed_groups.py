"""`pglab.training.train` on several CPUs: seeds in per-core groups, one process each.

The groups run on this test's own CPU (``cpus=(CPU, CPU)``: two allowed CPUs that are the
same core), so the test neither depends on nor loads the machine's other cores; the split,
the processes and the run directories are the ones users get on two cores.
"""

import contextlib
import dataclasses
import json
import os
import shutil
import subprocess

import pytest

from pglab.crashtest import compare_runs, run_spec
from pglab.training import train
from pglab.training.seed_groups import SeedGroup, plan_seed_groups, seed_groups

CPU = sorted(os.sched_getaffinity(0))[0] if hasattr(os, "sched_getaffinity") else 0
TWO = (CPU, CPU)
STEPS = 200   # 100 random steps, then 100 TD3 updates; evaluations at 0, 100 and 200


def tiny(out, seeds=(0, 1, 2), **changes):
    """The crash harness's tiny TD3 case (Pendulum-v1, (16, 16) nets), as `pglab train`
    builds it: cpu "auto"."""
    return dataclasses.replace(run_spec("td3", out, STEPS),
                               **{"seeds": tuple(seeds), "cpu": "auto", **changes})


@contextlib.contextmanager
def started_processes():
    """The pids of the processes `pglab.training.seed_groups` starts meanwhile."""
    pids = []
    real = subprocess.Popen

    def spy(*args, **kwargs):
        proc = real(*args, **kwargs)
        pids.append(proc.pid)
        return proc

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr("pglab.training.seed_groups.subprocess.Popen", spy)
        yield pids


@pytest.fixture
def processes():
    with started_processes() as pids:
        yield pids


def test_seeds_split_into_contiguous_near_equal_groups_one_per_cpu():
    assert plan_seed_groups((0, 1, 2), [4, 7]) == [SeedGroup(4, (0, 1)), SeedGroup(7, (2,))]
    assert [g.seeds for g in plan_seed_groups(range(5), [0, 1])] == [(0, 1, 2), (3, 4)]
    assert plan_seed_groups((3, 1), [0, 1, 2, 3]) == [SeedGroup(0, (3,)), SeedGroup(1, (1,))]
    spec = tiny("unused")
    assert seed_groups(spec, [0, 1]) == plan_seed_groups((0, 1, 2), [0, 1])
    # One process: an explicit CPU choice, one seed, one CPU, or callbacks to call.
    assert seed_groups(dataclasses.replace(spec, cpu="one"), [0, 1]) == []
    assert seed_groups(dataclasses.replace(spec, cpu=0), [0, 1]) == []
    assert seed_groups(dataclasses.replace(spec, seeds=(0,)), [0, 1]) == []
    assert seed_groups(spec, [0]) == []
    assert seed_groups(dataclasses.replace(spec, callbacks=(print,)), [0, 1]) == []


@pytest.fixture(scope="module")
def grouped(tmp_path_factory):
    """Seeds 0, 1, 2 trained as groups {0, 1} and {2}, and the pids that trained them."""
    out = tmp_path_factory.mktemp("grouped") / "run"
    with started_processes() as pids:
        summaries = train(tiny(out), quiet=True, cpus=TWO)
    return out, summaries, pids


def test_groups_write_the_runs_one_process_per_group_writes(grouped, tmp_path, processes):
    out, summaries, pids = grouped
    assert len(pids) == len(set(pids)) == 2 and os.getpid() not in pids
    assert [s["seed"] for s in summaries] == [0, 1, 2]
    assert sorted(p.name for p in out.iterdir()) == ["seed=0", "seed=1", "seed=2"]
    # The references: each group's seeds trained by this process (cpu "one": no split).
    ref = tmp_path / "ref"
    assert [s["seed"] for s in train(tiny(ref, (0, 1), cpu="one"), quiet=True, cpus=TWO)] \
        == [0, 1]
    train(tiny(ref, (2,), cpu="one", seed_dirs=True), quiet=True, cpus=TWO)
    assert processes == []
    for seed in (0, 1, 2):
        # Rows (timings aside), checkpoints and done.json equal bit for bit.
        assert compare_runs(out / f"seed={seed}", ref / f"seed={seed}") == []


def test_an_error_in_one_group_surfaces_and_the_rerun_finishes(grouped, tmp_path, processes):
    done, _, _ = grouped
    out = tmp_path / "run"
    for seed in (0, 1):
        shutil.copytree(done / f"seed={seed}", out / f"seed={seed}")
    # Seed 2's directory holds a run of another config: its group is refused.
    (out / "seed=2").mkdir()
    other = json.loads((done / "seed=2" / "config.json").read_text())
    other["agent"]["tau"] = 0.5
    (out / "seed=2" / "config.json").write_text(json.dumps(other))
    with pytest.raises(ValueError) as alone:   # the refusal, in this process
        train(tiny(out, (2,), seed_dirs=True), quiet=True, cpus=TWO)
    with pytest.raises(ValueError) as grouped_error:
        train(tiny(out), quiet=True, cpus=TWO)
    assert type(grouped_error.value) is type(alone.value)
    assert str(grouped_error.value) == str(alone.value)
    assert len(processes) == 2
    # The other group finished its runs (here: found them done); the rerun trains seed 2.
    shutil.rmtree(out / "seed=2")
    assert [s["seed"] for s in train(tiny(out), quiet=True, cpus=TWO)] == [0, 1, 2]
    assert compare_runs(out / "seed=2", done / "seed=2") == []
