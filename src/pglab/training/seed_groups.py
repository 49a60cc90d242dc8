"""The seeds of one run spec trained as per-core groups, one process per group.

One process trains its seeds as one vmapped batch on one core. With k allowed cores and n ≥ 2
seeds, `pglab.training.train` instead splits the seeds into k = min(cores, n) contiguous
groups of near-equal size (`plan_seed_groups`) and trains each in its own process pinned to
its own core, as the sweep's ``process`` backend does with its runs. Every group writes the
run directories the single process would (``OUT/seed=S/``), and the summaries come back one
per seed, in seed order.

Numbers: a seed trained in a group equals, bit for bit, that seed trained by one process
on a spec of the group's seeds (same compiled batch, same inputs); against all n seeds in
one batch it differs only by the rounding of batched kernels of another batch size.

When it applies (`seed_groups`): ``spec.cpu == "auto"`` (an explicit ``cpu`` keeps one
process), at least two seeds and two allowed CPUs, and no Python callbacks (they live in
this process and cannot follow the seeds into others).

A group process is ``python -c`` importing this module (not multiprocessing's spawn, which
re-imports the caller's ``__main__``: a script calling `pglab.train` without a
``__main__`` guard would start itself again). It receives its spec pickled on stdin,
trains quietly, and pickles back its summaries or its exception, which the parent raises
with the same type and message once every group has ended: a failure in one group does
not stop the others, and a rerun resumes whatever was interrupted. Group processes die
with the parent (`pglab.processes.die_with`: the parent-death signal and a watchdog), so a
killed ``pglab train`` leaves nothing training behind.
"""

from __future__ import annotations

import dataclasses
import os
import pickle
import signal
import subprocess
import sys
import threading
from dataclasses import dataclass
from typing import Any, Sequence

__all__ = ["SeedGroup", "allowed_cpus", "plan_seed_groups", "seed_groups", "group_spec",
           "train_seed_groups", "serve_group"]


@dataclass(frozen=True)
class SeedGroup:
    """Seeds trained together by one process pinned to ``cpu``."""

    cpu: int
    seeds: tuple[int, ...]

    @property
    def label(self) -> str:
        return f"seed{'s' * (len(self.seeds) > 1)} {','.join(map(str, self.seeds))}"


def allowed_cpus() -> list[int]:
    """The CPUs this process may run on (its affinity); [] where that is unknown."""
    return sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []


def plan_seed_groups(seeds: Sequence[int], cpus: Sequence[int]) -> list[SeedGroup]:
    """``seeds`` in k = min(len(cpus), len(seeds)) contiguous groups, the first ones one
    seed larger where they do not divide evenly, on the first k of ``cpus``."""
    seeds = tuple(seeds)
    k = min(len(cpus), len(seeds))
    if k < 1:
        raise ValueError(f"no seed groups of {len(seeds)} seeds on {len(cpus)} CPUs")
    size, extra = divmod(len(seeds), k)
    groups, start = [], 0
    for i in range(k):
        end = start + size + (i < extra)
        groups.append(SeedGroup(int(cpus[i]), seeds[start:end]))
        start = end
    return groups


def seed_groups(spec: Any, cpus: Sequence[int] | None = None) -> list[SeedGroup]:
    """The groups `pglab.training.train` splits ``spec`` into; [] means one process.

    ``cpus``: the CPUs the groups may use (default `allowed_cpus`).
    """
    if spec.cpu != "auto" or spec.callbacks or len(spec.seeds) < 2:
        return []
    cpus = allowed_cpus() if cpus is None else list(cpus)
    if len(cpus) < 2:
        return []
    return plan_seed_groups(spec.seeds, cpus)


def group_spec(spec: Any, group: SeedGroup) -> Any:
    """``spec`` restricted to the group's seeds, pinned to its CPU, in the same run
    directories as the whole spec."""
    return dataclasses.replace(spec, seeds=group.seeds, seed_dirs=spec.per_seed_dirs,
                               cpu=group.cpu)


# ---------------------------------------------------------------------------------------
# the parent


# The child's bootstrap: the parent's sys.path first (so it imports the same pglab), then
# this module. The outer pickle holds only a list and bytes: it needs nothing imported.
_BOOTSTRAP = ("import pickle, sys; path, payload = pickle.load(sys.stdin.buffer); "
              "sys.path[:] = path; from pglab.training.seed_groups import serve_group; "
              "serve_group(payload)")


class _Group:
    """One group's process and, once it has ended, its reply."""

    def __init__(self, spec: Any, group: SeedGroup):
        self.spec, self.group = spec, group
        # The parent's pid first: the child watches it even if the spec cannot be loaded.
        payload = (pickle.dumps(os.getpid()), pickle.dumps(spec))
        self.proc = subprocess.Popen([sys.executable, "-c", _BOOTSTRAP],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        self.reply: tuple | None = None
        self.thread = threading.Thread(target=self._talk, args=(payload,), daemon=True,
                                       name=f"pglab-{group.label.replace(' ', '-')}")
        self.thread.start()

    def _talk(self, payload: tuple[bytes, bytes]) -> None:
        try:
            out, _ = self.proc.communicate(pickle.dumps((list(sys.path), payload)))
            self.reply = pickle.loads(out) if out else None
        except Exception as e:  # noqa: BLE001 - a broken reply is reported as the group's
            self.reply = ("error", RuntimeError(f"unreadable reply ({e})"))

    def error(self) -> BaseException | None:
        """The group's exception, None when it finished."""
        if self.reply is not None:
            return self.reply[1] if self.reply[0] == "error" else None
        code = self.proc.returncode
        how = f"signal {signal.Signals(-code).name}" if code is not None and code < 0 \
            else f"exit code {code}"
        return ChildProcessError(f"the process training {self.group.label} (pid "
                                 f"{self.proc.pid}) died ({how}); rerun the same command to "
                                 f"resume")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def train_seed_groups(spec: Any, groups: Sequence[SeedGroup], quiet: bool = False
                      ) -> list[dict]:
    """Train each group of ``spec``'s seeds in its own process (`group_spec`), all at once;
    returns one summary per seed of ``spec``, in seed order.

    Raises:
        The first failed group's exception (type and message as raised there; several of
        one type are joined into one message, as `RunLocked` joins its runs), after every
        other group has ended. ChildProcessError: a group process died without a reply.
    """
    from pglab.runner.plan import Task
    from pglab.runner.status import StatusDisplay, SweepStatus
    from pglab.training.spec import run_dirs

    specs = [group_spec(spec, g) for g in groups]
    tasks = [Task((s,), tuple(run_dirs(s)), s.loop.steps) for s in specs]
    status = SweepStatus(tasks)
    running: list[_Group] = []
    try:
        for s, g in zip(specs, groups):
            running.append(_Group(s, g))
            status.running.add(len(running) - 1)
        if not quiet:
            from rich.console import Console
            console = Console(stderr=True)
            console.print(f"{spec.algo} {spec.env_id}: " + "; ".join(
                f"{r.group.label} on CPU {r.group.cpu} (pid {r.proc.pid})" for r in running),
                highlight=False)
        with StatusDisplay(status, quiet):
            left = list(range(len(running)))
            while left:
                for i in list(left):
                    r = running[i]
                    r.thread.join(0.2)
                    if r.thread.is_alive():
                        continue
                    left.remove(i)
                    status.running.discard(i)
                    err = r.error()
                    if err is not None:
                        status.failed[i] = str(err)
                        if left and not quiet:   # the others go on: say so now
                            console.print(f"{r.group.label}: error: {err}", highlight=False,
                                          markup=False)
    finally:
        for r in running:   # interrupted (Ctrl-C) or failed to start one: stop the rest
            r.stop()
    errors = [r.error() for r in running]
    failed = [e for e in errors if e is not None]
    if failed:
        raise _joined(failed)
    return [summary for r in running for summary in r.reply[1]]


def _joined(errors: list[BaseException]) -> BaseException:
    first = errors[0]
    if len(errors) > 1 and all(type(e) is type(first) for e in errors):
        try:
            # dict: each message once (a missing extra fails every group alike)
            joined = type(first)("; ".join(dict.fromkeys(str(e) for e in errors)))
        except TypeError:  # an exception with another constructor: the first one
            return first
        for e in errors:
            for note in getattr(e, "__notes__", ()):
                joined.add_note(note)
        return joined
    for e in errors[1:]:
        first.add_note(f"another group failed too: {type(e).__name__}: {e}")
    return first


# ---------------------------------------------------------------------------------------
# the child


def serve_group(payload: tuple[bytes, bytes]) -> None:
    """A group process: train the pickled parent pid and spec quietly and write
    ``("ok", summaries)`` or ``("error", exception)`` pickled to stdout, which nothing else
    writes to (prints go to stderr)."""
    import traceback

    replies = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    parent, what = pickle.loads(payload[0]), "its seeds"
    try:
        from pglab.processes import die_with
        from pglab.runtime import configure_cpu

        die_with(parent, parent=True)
        spec = pickle.loads(payload[1])
        what = f"seeds {','.join(map(str, spec.seeds))}"
        if hasattr(os, "sched_setaffinity"):
            os.sched_setaffinity(0, {spec.cpu})   # before JAX sizes its threads
        configure_cpu()   # a fresh process: the settings of the `pglab` command
        from pglab.training.loops import train_here

        reply: tuple = ("ok", train_here(spec, quiet=True))
    except KeyboardInterrupt:
        raise SystemExit(130) from None
    except Exception as e:  # noqa: BLE001 - every failure goes back to the parent
        e.add_note(f"in the process training {what} (pid {os.getpid()}):\n"
                   f"{traceback.format_exc().rstrip()}")
        try:
            pickle.loads(pickle.dumps(e))
        except Exception:  # noqa: BLE001 - it cannot cross: its type and message can
            note = e.__notes__[-1]
            e = RuntimeError(f"{type(e).__name__}: {e}")
            e.add_note(note)
        reply = ("error", e)
    pickle.dump(reply, replies)
    replies.close()
