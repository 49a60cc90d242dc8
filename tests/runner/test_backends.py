"""How the local backend batches a plan: grid points of one configuration and env share a
vmapped batch up to --max-lanes lanes, and a failing batch falls back to its points."""

import dataclasses
import signal
import subprocess
import sys
import time

import pglab.training
from pglab.runner import backends, expand, parse_sweep
from pglab.runner.plan import tasks_of
from pglab.runner.status import SweepStatus

SPEC = """\
name: grid
envs: [Pendulum-v1, MountainCarContinuous-v0]
seeds: [0, 1]
steps: 400
configs:
  d:
    algo: td3-ald
    preset: d
    grid: {beta: [1.0e-4, 1.0e-6], exploration_sigma: [0.1, 0.3]}
  other:
    algo: td3
    grid: {tau: [0.01, 0.02]}
"""


def plan(tmp_path):
    return expand(parse_sweep(SPEC), tmp_path / "out")


def test_grid_points_of_one_config_and_env_share_a_batch(tmp_path):
    p = plan(tmp_path)
    tasks = tasks_of(p, per_seed=False, max_lanes=16)
    # d: 4 traced grid points × 2 seeds per env = one batch of 8 lanes per env;
    # other: tau is compiled in, so each of its points is a batch of its own.
    sizes = sorted((t.specs[0].out.parent.parent.name, t.specs[0].env_id, len(t.run_dirs))
                   for t in tasks)
    assert sizes == sorted([("d", "Pendulum-v1", 8), ("d", "MountainCarContinuous-v0", 8)]
                           + [("other", e, 2) for e in ("Pendulum-v1",
                                                        "MountainCarContinuous-v0")] * 2)
    assert sum(len(t.run_dirs) for t in tasks) == p.n_runs
    small = tasks_of(p, per_seed=False, max_lanes=4)
    assert max(len(t.run_dirs) for t in small) == 4 and len(small) == len(tasks) + 2
    per_seed = tasks_of(p, per_seed=True)
    assert len(per_seed) == p.n_runs and all(len(t.run_dirs) == 1 for t in per_seed)


def test_a_failing_batch_is_retried_point_by_point(tmp_path, monkeypatch):
    p = plan(tmp_path)
    task = next(t for t in tasks_of(p, False, 16) if len(t.specs) > 1)
    bad = task.specs[2]
    alone = []

    def batch(specs, quiet=False):
        if len(specs) > 1:
            raise ValueError("critic_loss became nan")
        # The retry trains each point alone, still in this process (never `train`, which
        # may split its seeds into processes).
        alone.append(specs[0])
        if specs[0] is bad:
            raise ValueError(f"{specs[0].out} diverged")
        return [[]]

    def never(spec, quiet=False):
        raise AssertionError("the retry must not go through pglab.training.train")

    monkeypatch.setattr(pglab.training, "train_batch", batch)
    monkeypatch.setattr(pglab.training, "train", never)
    status = SweepStatus([task])
    backends._run_local([task], status)
    assert alone == list(task.specs)
    assert list(status.failed) == [0] and str(bad.out) in status.failed[0]
    assert "Pendulum" in task.label or "MountainCar" in task.label


def test_a_run_another_process_trains_is_skipped_and_reported(tmp_path):
    task = tasks_of(plan(tmp_path), per_seed=True)[0]
    task = dataclasses.replace(task, specs=tuple(dataclasses.replace(s, cpu=None)
                                                 for s in task.specs))
    run = task.run_dirs[0]
    holder = subprocess.Popen(
        [sys.executable, "-c", "import time; from pglab.training.lock import RunLock; "
         f"RunLock({str(run)!r}).acquire(); print('held', flush=True); time.sleep(60)"],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        status = SweepStatus([task])
        backends._run_local([task], status)
    finally:
        holder.kill()
        holder.wait()
    assert status.failed[0].startswith(f"skipped: {run} is being trained by pid {holder.pid}")
    assert [p.name for p in run.iterdir()] == ["lock"]   # nothing of it was touched


def test_a_worker_watching_the_sweep_dies_with_it():
    """The watchdog half of `die_with` (the parent-death signal covers only a parent, and
    only on Linux): a process watching another one kills itself once that one is gone."""
    sweep = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    worker = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from pglab.processes import die_with; "
         "die_with(int(sys.argv[1]), parent=False); print('watching', flush=True); "
         "time.sleep(60)", str(sweep.pid)], stdout=subprocess.PIPE, text=True)
    try:
        assert worker.stdout.readline().strip() == "watching"
        time.sleep(0.6)
        assert worker.poll() is None
        sweep.kill()
        sweep.wait()
        assert worker.wait(timeout=5) == -signal.SIGKILL
    finally:
        for p in (sweep, worker):
            if p.poll() is None:
                p.kill()
                p.wait()
