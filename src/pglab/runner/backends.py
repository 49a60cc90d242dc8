"""Running a plan: in this process, on a pool of worker processes, or on a Ray cluster.

* ``local``: in this process, batch after batch; a batch is the seeds of several grid
  points of one configuration × env (at most ``max_lanes`` lanes), trained together as one
  vmapped program (`pglab.training.train_batch`): the grid's hyperparameters are traced, so
  one compile serves the whole grid.
* ``process``: tasks on a pool of ``workers`` processes, each pinned to its own CPU; a task
  is one run (one seed) by default, or a batch as above with ``max_lanes`` > 1. A worker that dies (SIGKILL, out of memory) breaks the pool; the pool is
  rebuilt and the unfinished runs are resubmitted, up to ``retries`` times each.
* ``ray``: one task (one run by default, or a batch) per Ray task (``max_retries=retries``, so Ray reschedules a task whose
  worker died) on the cluster at ``address`` ("auto" joins a running one; None starts a
  local instance).

Every task is `pglab.training.train` on a run directory, which skips finished runs and
resumes interrupted ones from their checkpoints, truncating their CSVs to the checkpoint;
so a retried or rerun task never duplicates or loses rows, and rerunning a whole sweep
continues it. A run directory is trained by one process at a time (its lock,
`pglab.training.lock`): a run that another process is training is skipped and reported.

Workers die with the process that launched them (`pglab.processes.die_with`): a pool worker
gets the parent-death signal (Linux) and, everywhere, a watchdog thread on its parent; a Ray task on the driver's host
watches the driver. Without that, a killed sweep's workers went on training their runs
beside the rerun's workers.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import multiprocessing
import os
import socket
from typing import Any, Callable, Sequence

from pglab.processes import die_with
from pglab.runner.plan import Plan, Task, tasks_of
from pglab.runner.status import StatusDisplay, SweepStatus
from pglab.runtime import configure_cpu

__all__ = ["BACKENDS", "default_max_lanes", "run_plan"]

BACKENDS = ("local", "process", "ray")


# ---------------------------------------------------------------------------------------
# backends


def _run_task(specs: Sequence[Any]) -> list[str]:
    """Train one task; returns the errors of its runs that failed (empty: all finished).

    One diverging grid point stops its whole batch, so a failed batch goes on point by point
    from the checkpoints: only the points that fail alone are failures. A run that another
    process trains is skipped (the batch trains its other runs first).
    """
    from pglab.training import train_batch
    from pglab.training.lock import RunLocked

    try:
        train_batch(specs, quiet=True)
        return []
    except RunLocked as e:
        return [f"skipped: {e}"]
    except ValueError as e:  # a diverged or refused run: the others go on
        if len(specs) == 1:
            return [str(e)]
    errors = []
    for spec in specs:
        try:   # in this process, as the batch was (`pglab.training.train` may split seeds)
            train_batch([spec], quiet=True)
        except RunLocked as e:
            errors.append(f"skipped: {e}")
        except ValueError as e:
            errors.append(str(e))
    return errors


def _run_local(tasks: list[Task], status: SweepStatus, **_: Any) -> None:
    for i, task in enumerate(tasks):
        status.running.add(i)
        try:
            errors = _run_task(task.specs)
            if errors:
                status.failed[i] = "; ".join(errors)
        finally:
            status.running.discard(i)


def _init_worker(cpus, parent: int) -> None:
    die_with(parent, parent=True)
    configure_cpu()  # a fresh process: the settings of the `pglab` command that spawned it
    # Each pool process takes one CPU of the queue, so N workers use N distinct cores.
    if hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, {cpus.get_nowait()})
        except Exception:  # noqa: BLE001 - more workers than CPUs: leave it unpinned
            pass


def _run_process(tasks: list[Task], status: SweepStatus, workers: int = 2,
                 retries: int = 3, **_: Any) -> None:
    ctx = multiprocessing.get_context("spawn")  # fork + JAX threads can deadlock
    # The workers pin themselves; the runs must not re-pin (RunSpec.cpu=None).
    pending = {i: tuple(dataclasses.replace(s, cpu=None) for s in t.specs)
               for i, t in enumerate(tasks)}
    attempts = {i: 0 for i in pending}
    while pending:
        cpus = ctx.Queue()
        allowed = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") \
            else list(range(os.cpu_count() or 1))
        for k in range(workers):
            cpus.put(allowed[k % len(allowed)])
        broken = False
        with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                    initializer=_init_worker,
                                    initargs=(cpus, os.getpid())) as pool:
            futures = {}
            for i, specs in pending.items():
                attempts[i] += 1
                futures[pool.submit(_run_task, specs)] = i
                status.running.add(i)
            for fut in cf.as_completed(futures):
                i = futures[fut]
                status.running.discard(i)
                try:
                    errors = fut.result()
                    pending.pop(i)
                    if errors:
                        status.failed[i] = "; ".join(errors)
                except cf.process.BrokenProcessPool:
                    broken = True  # a worker died: every unfinished task is resubmitted
        if broken:
            for i in [i for i in pending if attempts[i] > retries]:
                status.failed[i] = f"worker died {attempts[i]} times"
                pending.pop(i)
        status.running.clear()


def _run_ray(tasks: list[Task], status: SweepStatus, address: str | None = None,
             retries: int = 3, **_: Any) -> None:
    try:
        import ray
    except ImportError:
        raise ValueError("--backend ray needs Ray: pip install 'pglab[ray]'") from None
    started = False
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False,
                 configure_logging=False)
        started = True
    try:
        remote = ray.remote(num_cpus=1, max_retries=retries,
                            retry_exceptions=False)(_run_ray_task)
        driver = (os.getpid(), socket.gethostname())
        refs = {}
        for i, t in enumerate(tasks):
            # A task holds one Ray CPU: its runs must not take a second for the envs.
            specs = tuple(dataclasses.replace(s, cpu="one") if s.cpu == "auto" else s
                          for s in t.specs)
            refs[remote.remote(specs, driver)] = i
            status.running.add(i)
        waiting = list(refs)
        while waiting:
            ready, waiting = ray.wait(waiting, num_returns=1)
            for ref in ready:
                i = refs[ref]
                status.running.discard(i)
                try:
                    errors = ray.get(ref)
                    if errors:
                        status.failed[i] = "; ".join(errors)
                except Exception as e:  # noqa: BLE001 - Ray wraps the task's exception
                    cause = getattr(e, "cause", None)
                    status.failed[i] = str(cause or e)
    finally:
        if started:
            ray.shutdown()


def _run_ray_task(specs: Sequence[Any], driver: tuple[int, str]) -> list[str]:
    configure_cpu()  # a Ray worker is another process: the `pglab` command's settings
    # Another host cannot watch the driver's pid; Ray ends a dead driver's tasks there.
    if driver[1] == socket.gethostname():
        die_with(driver[0], parent=False)
    return _run_task(specs)


_BACKENDS: dict[str, Callable] = {"local": _run_local, "process": _run_process, "ray": _run_ray}


def default_max_lanes(backend: str) -> int:
    """Lanes per task: batches of 16 in process; one run per task on the pools."""
    return 16 if backend == "local" else 1


def run_plan(plan: Plan, backend: str = "local", *, workers: int = 2, address: str | None = None,
             retries: int = 3, quiet: bool = False, max_lanes: int | None = None
             ) -> SweepStatus:
    """Run every unfinished run of ``plan``; returns the final status (failures included).
    ``max_lanes`` bounds the lanes (seeds × grid points) one task trains as one batch (each
    lane holds its own replay buffer in memory); 1 means one run per task; default
    `default_max_lanes`."""
    if backend not in _BACKENDS:
        raise ValueError(f"--backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    fn = _BACKENDS[backend]
    lanes = default_max_lanes(backend) if max_lanes is None else max_lanes
    tasks = tasks_of(plan, per_seed=lanes == 1, max_lanes=lanes)
    status = SweepStatus(tasks)
    with StatusDisplay(status, quiet):
        fn(tasks, status, workers=workers, address=address, retries=retries)
    return status
