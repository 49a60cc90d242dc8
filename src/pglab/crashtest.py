"""The crash harness: SIGKILL training at named fault points and at random instants, rerun
it to completion, and require what an uninterrupted run gives.

Families of cases (`FAMILIES`): off-policy TD3 with its replay buffer (one seed, and two
seeds trained as one vmapped batch), on-policy PPO (env snapshots, normalisers), and a
``process``-backend sweep of two runs on two pool workers, where the sweep's parent is what
gets killed and its workers must be gone within seconds.

Processes, all with the same environment (so every program compiles the same way; a
persistent compilation cache in the work directory saves the recompiles):

* the *runner* (``python -m pglab.crashtest serve``) stays up, warm, and trains the
  uninterrupted references and every rerun to completion;
* a *trial* (``python -m pglab.crashtest trial FILE``) trains several cases, one thread each,
  and dies by SIGKILL: with aimed cases every thread pauses at its own point (a
  `pglab.faults` rule confined to its run directory) and the process kills itself once all
  have paused; with random ones the threads start staggered and the process kills itself a
  random time after its first checkpoint. One SIGKILL stops every thread at once, so each
  run directory is left exactly as a process killed at that instant leaves it, and one
  start-up (imports, tracing) serves many kills;
* a sweep case runs ``pglab sweep`` itself, with ``PGLAB_FAULTS`` in its environment.

After a kill each case is rerun to completion and compared with its reference
(`compare_runs`): eval.csv and train.csv rows (timings aside) equal, steps strictly
increasing, every kept checkpoint's agent, replay buffer and host state bit-identical,
done.json equal, no leftovers, the lock released. Tests: tests/training/
test_crash_consistency.py (the CI share); benchmarks/crash_kills.py (the long version).
"""

from __future__ import annotations

import dataclasses
import json
import os
import queue
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pglab.faults import POINTS

__all__ = ["FAMILIES", "Case", "Outcome", "Harness", "compare_runs", "SWEEP_SPEC"]

FAMILIES: dict[str, dict] = {
    "td3": dict(algo="td3", env_id="Pendulum-v1", seeds=(0,),
                agent=dict(actor_hidden=(16, 16), critic_hidden=(16, 16), batch_size=32),
                loop=dict(steps=400, learning_starts=100, eval_every=100, eval_episodes=1,
                          max_episode_steps=50, log_every=100)),
    "ppo": dict(algo="ppo", env_id="CartPole-v1", seeds=(0,),
                agent=dict(policy_hidden=(16,), value_hidden=(16,), n_steps=64, n_envs=2,
                           minibatch_size=32, epochs=2),
                loop=dict(steps=512, eval_every=128, eval_episodes=1, max_episode_steps=50)),
}
# Two seeds as one vmapped batch: a kill between the lanes' checkpoints.
FAMILIES["td3x2"] = {**FAMILIES["td3"], "seeds": (0, 1)}

SWEEP_SPEC = """\
name: crash
envs: [Pendulum-v1]
seeds: [0, 1]
steps: 400
evaluation: {every: 100, episodes: 1}
settings: {actor_hidden: [16, 16], critic_hidden: [16, 16], batch_size: 32,
           learning_starts: 100, max_episode_steps: 50, log_every: 100}
configs:
  td3: {algo: td3}
"""
TIMINGS = ("wall_time", "steps_per_second", "finished")
# Not training state: wall-clock fields inside saved env wrappers (gymnasium's
# RecordEpisodeStatistics), and the samplers of the envs' spaces, which nothing samples and
# gymnasium seeds from OS entropy, so two uninterrupted runs already differ there.
CLOCKS = TIMINGS + ("episode_elapsed", "time_queue", "spaces")


def run_spec(family: str, out: str | os.PathLike, steps: int | None = None) -> Any:
    """The `RunSpec` of a family's case in ``out`` (``steps``: another budget)."""
    from pglab.agents import ALGORITHMS, agent_config
    from pglab.training.spec import LoopConfig, OnPolicyLoopConfig, RunSpec

    f = FAMILIES[family]
    agent = dataclasses.replace(agent_config(f["algo"]), **f["agent"])
    loop_cls = OnPolicyLoopConfig if ALGORITHMS[f["algo"]].family == "on-policy" \
        else LoopConfig
    loop = loop_cls(**{**f["loop"], **({"steps": steps} if steps else {})})
    return RunSpec(algo=f["algo"], env_id=f["env_id"], seeds=f["seeds"], out=Path(out),
                   agent=agent, loop=loop, cpu=None)


def run_dirs_of(family: str, out: Path) -> list[Path]:
    seeds = FAMILIES[family]["seeds"]
    return [out] if len(seeds) == 1 else [out / f"seed={s}" for s in seeds]


@dataclass(frozen=True)
class Case:
    """One run directory to kill and rerun.

    ``rule``: where to stop it, ``NAME[@N][:GLOB]`` (`pglab.faults`; the glob is relative to
    the case's directory, default everything in it); None: a random instant. ``stage``:
    what the directory holds before the kill: None (nothing), ``killed:RULE`` (a fresh run
    killed at RULE first), ``killed-damaged:RULE`` (the same, then its newest checkpoint's
    agent.npz cut short), ``shorter:STEPS`` (a finished run of fewer steps, resumed with a
    longer budget). ``checkpointed``: a checkpoint must exist when it is killed.
    """

    family: str
    rule: str | None = None
    stage: str | None = None
    checkpointed: bool = False

    @property
    def label(self) -> str:
        where = self.rule or "random"
        return f"{self.family} {where}" + (f" after {self.stage}" if self.stage else "")


@dataclass
class Outcome:
    case: Case
    out: Path
    fired: str | None = None
    """The point the kill came at (aimed cases), or what happened instead."""
    fired_at: str | None = None
    """The path of that point."""
    checkpoints: list[int] = field(default_factory=list)
    """Checkpoint steps on disk right after the kill (all of the case's run directories)."""
    problems: list[str] = field(default_factory=list)
    killed: bool = True
    """False for a random case that had finished before the kill came (not counted)."""

    @property
    def survived(self) -> bool:
        return not self.problems


# ---------------------------------------------------------------------------------------
# comparing a rerun with its reference


def _untimed(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _untimed(v) for k, v in x.items() if k not in CLOCKS}
    if isinstance(x, list):
        return [_untimed(v) for v in x]
    return x


def _rows(path: Path) -> list[dict]:
    import csv
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k not in TIMINGS} for r in csv.DictReader(f)]


def compare_runs(run: Path, ref: Path) -> list[str]:
    """What differs between run directory ``run`` (a rerun after a kill) and ``ref`` (an
    uninterrupted run of the same config); empty when they agree."""
    import numpy as np

    from pglab.training.checkpoint import list_checkpoints

    problems = []
    if not (run / "done.json").exists():
        return [f"{run}: no done.json"]
    for name in ("eval.csv", "train.csv"):
        rows, want = _rows(run / name), _rows(ref / name)
        steps = [int(r["step"]) for r in rows]
        if steps != sorted(set(steps)):
            problems.append(f"{run / name}: steps duplicated or out of order: {steps}")
        if [int(r["step"]) for r in want] != steps:
            problems.append(f"{run / name}: steps {steps}, uninterrupted "
                            f"{[int(r['step']) for r in want]}")
        elif rows != want:
            bad = next(i for i, (a, b) in enumerate(zip(rows, want)) if a != b)
            problems.append(f"{run / name}: row at step {steps[bad]} differs: {rows[bad]} vs "
                            f"{want[bad]}")
    got, exp = list_checkpoints(run / "checkpoints"), list_checkpoints(ref / "checkpoints")
    if [s for s, _ in got] != [s for s, _ in exp]:
        problems.append(f"{run}: checkpoints {[s for s, _ in got]}, uninterrupted "
                        f"{[s for s, _ in exp]}")
    for (_, a), (_, b) in zip(got, exp):
        for f in sorted(b.iterdir()):
            mine = a / f.name
            if not mine.exists():
                problems.append(f"{mine}: missing")
            elif f.suffix == ".npz":
                with np.load(mine, allow_pickle=False) as x, np.load(f, allow_pickle=False) as y:
                    if sorted(x.files) != sorted(y.files) or any(
                            not np.array_equal(x[k], y[k]) for k in y.files):
                        problems.append(f"{mine}: differs from the uninterrupted run's")
            elif f.suffix == ".json":
                if _untimed(json.loads(mine.read_text())) != _untimed(json.loads(f.read_text())):
                    problems.append(f"{mine}: differs from the uninterrupted run's")
    done = _untimed(json.loads((run / "done.json").read_text()))
    want_done = _untimed(json.loads((ref / "done.json").read_text()))
    if done != want_done:
        problems.append(f"{run / 'done.json'}: {done}, uninterrupted {want_done}")
    left = [p.name for p in (run / "checkpoints").iterdir() if p.name.startswith(".")] \
        if (run / "checkpoints").is_dir() else []
    left += [p.name for p in run.iterdir() if p.name.endswith(".tmp")]
    if left:
        problems.append(f"{run}: leftovers {left}")
    if (run / "lock").exists() and (run / "lock").read_text():
        problems.append(f"{run}/lock still names a holder: {(run / 'lock').read_text()!r}")
    return problems


# ---------------------------------------------------------------------------------------
# the harness (the test process's side)


def _point_name(rule: str) -> str:
    return rule.split(":")[0].split("@")[0].split("=")[0]


def _pids_gone(pids: list[int], timeout: float) -> list[int]:
    """Wait up to ``timeout`` s for ``pids`` to be gone (zombies count as gone); returns
    the ones still alive."""
    deadline = time.monotonic() + timeout
    while True:
        alive = []
        for pid in pids:
            try:
                state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
            except (OSError, IndexError):
                continue
            if state != "Z":
                alive.append(pid)
        if not alive or time.monotonic() > deadline:
            return alive
        time.sleep(0.05)


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(x) for x in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


class Harness:
    """Kills cases and checks their reruns; ``work`` holds every directory it makes."""

    def __init__(self, work: str | os.PathLike, seed: int = 0, timeout: float = 300.0):
        self.work = Path(work)
        self.work.mkdir(parents=True, exist_ok=True)
        self.rng = random.Random(seed)
        self.timeout = timeout
        self.env = {**os.environ,
                    "JAX_COMPILATION_CACHE_DIR": str(self.work / "jax-cache"),
                    "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
                    "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0"}
        for k in ("PGLAB_FAULTS", "PGLAB_FAULTS_PAUSED"):
            self.env.pop(k, None)
        self._runner: subprocess.Popen | None = None
        self._refs: dict[tuple, Path] = {}
        self._n = 0
        self.run_seconds: dict[str, float] = {}

    # -- the runner ------------------------------------------------------------------------

    def _call(self, **request) -> dict:
        if self._runner is None:
            self._runner = subprocess.Popen(
                [sys.executable, "-m", "pglab.crashtest", "serve"], stdin=subprocess.PIPE,
                stdout=subprocess.PIPE, env=self.env, text=True)
        self._runner.stdin.write(json.dumps(request) + "\n")
        self._runner.stdin.flush()
        line = self._runner.stdout.readline()
        if not line:
            raise RuntimeError(f"the crash harness's runner died (exit {self._runner.wait()})")
        return json.loads(line)

    def train(self, family: str, out: Path, steps: int | None = None) -> str | None:
        """Train ``out`` to completion in the runner; the error, or None."""
        reply = self._call(op="train", family=family, out=str(out), steps=steps)
        if reply["ok"]:
            self.run_seconds.setdefault(family, reply["seconds"])
        return None if reply["ok"] else reply["error"]

    def cli(self, argv: list[str], faults: str = "") -> tuple[int, str]:
        """``pglab ARGV`` in the runner, with the `pglab.faults` rules ``faults`` in force
        for that call; returns its exit code and what it wrote on stderr."""
        reply = self._call(op="cli", argv=argv, faults=faults)
        if not reply["ok"]:
            raise RuntimeError(f"pglab {' '.join(argv)} raised {reply['error']}")
        return reply["code"], reply["stderr"]

    def reference(self, family: str) -> Path:
        if ("run", family) not in self._refs:
            out = self.work / "ref" / family
            shutil.rmtree(out, ignore_errors=True)
            error = self.train(family, out)
            if error:
                raise RuntimeError(f"the uninterrupted {family} run failed: {error}")
            # The rate of a warm run: what the random kills' window is made of.
            shutil.rmtree(self.work / "ref" / "timing", ignore_errors=True)
            t = time.perf_counter()
            self.train(family, self.work / "ref" / "timing")
            self.run_seconds[family] = time.perf_counter() - t
            self._refs["run", family] = out
        return self._refs["run", family]

    def close(self) -> None:
        if self._runner is not None:
            self._runner.stdin.close()
            self._runner.wait(timeout=60)
            self._runner = None

    def __enter__(self) -> "Harness":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- killing training runs -------------------------------------------------------------

    def _new_dir(self, case: Case) -> Path:
        self._n += 1
        out = self.work / "cases" / f"{self._n:04d}-{case.family}"
        shutil.rmtree(out, ignore_errors=True)
        return out

    def _trial(self, cases: list[tuple[Case, Path, str | None]], clock: float | None
               ) -> dict[Path, str]:
        """Run one trial process over (case, out, rule) and wait for its SIGKILL; returns
        what fired in each case directory."""
        report = Path(tempfile.mkstemp(dir=self.work, prefix="trial-", suffix=".log")[1])
        rmax = max(self.run_seconds.get(c.family, 1.0) for c, _, _ in cases)
        plan = {"report": str(report), "clock": clock, "timeout": self.timeout,
                "cases": [{"family": c.family, "out": str(out), "rule": rule,
                           "delay": 0.0 if clock is None else self.rng.uniform(0, rmax)}
                          for c, out, rule in cases]}
        cfg = self.work / f"{report.stem}.json"
        cfg.write_text(json.dumps(plan))
        proc = subprocess.run([sys.executable, "-m", "pglab.crashtest", "trial", str(cfg)],
                              env=self.env, timeout=self.timeout + 60)
        fired: dict[Path, str] = {}
        for line in report.read_text().splitlines():
            kind, index, *rest = line.split(" ", 2)
            out = Path(plan["cases"][int(index)]["out"])
            if kind == "paused":
                fired[out] = rest[0]   # "NAME PATH"
            elif kind in ("finished", "error", "timeout"):
                fired.setdefault(out, f"{kind} {' '.join(rest)}".strip())
        if proc.returncode != -signal.SIGKILL:
            for _, out, _ in cases:
                fired.setdefault(out, f"trial exited {proc.returncode}")
        return fired

    def _stage(self, case: Case) -> tuple[Path, list[tuple[Case, Path, str]]]:
        """The directory of ``case``, and the kill that prepares it (if any)."""
        out = self._new_dir(case)
        if case.stage is None:
            return out, []
        kind, _, arg = case.stage.partition(":")
        if kind == "shorter":
            error = self.train(case.family, out, steps=int(arg))
            if error:
                raise RuntimeError(f"staging {case.label}: {error}")
            return out, []
        return out, [(case, out, arg)]

    def _after_staging(self, case: Case, out: Path) -> None:
        from pglab.training.checkpoint import latest_checkpoint
        if case.stage and case.stage.startswith("killed-damaged:"):
            for d in run_dirs_of(case.family, out):
                found = latest_checkpoint(d / "checkpoints")
                if found:
                    agent = found[1] / "agent.npz"
                    agent.write_bytes(agent.read_bytes()[: agent.stat().st_size // 2])

    def kill_cases(self, cases: list[Case]) -> list[Outcome]:
        """Aimed cases (each with a rule): stage them, kill every one at its point in one
        trial, rerun each to completion and compare with its family's reference."""
        for c in cases:
            self.reference(c.family)
        staged = [self._stage(c) for c in cases]
        prep = [s for _, pre in staged for s in pre]
        if prep:
            fired = self._trial(prep, None)
            for c, out, rule in prep:
                if str(fired.get(out, "")).split(" ")[0] != _point_name(rule):
                    raise RuntimeError(f"staging {c.label}: the kill at {rule} did not come "
                                       f"({fired.get(out)})")
                self._after_staging(c, out)
        fired = self._trial([(c, out, c.rule) for c, (out, _) in zip(cases, staged)], None)
        outcomes = []
        for c, (out, _) in zip(cases, staged):
            what = fired.get(out, "")
            o = Outcome(c, out, *(what.split(" ", 1) if what.split(" ")[0] in POINTS
                                  else (what, None)))
            if o.fired != _point_name(c.rule):
                o.problems.append(f"the kill point {c.rule} was not reached ({what})")
            self._finish(o)
            outcomes.append(o)
        return outcomes

    def random_kills(self, families: list[str], window: float | None = None) -> list[Outcome]:
        """One trial with one fresh case per entry of ``families``, killed at a random
        instant up to ``window`` s after its first checkpoint (default: half the time the
        runs take together, which they do sharing one interpreter, so that most are
        still running)."""
        for f in families:
            self.reference(f)
        cases = [Case(f) for f in families]
        outs = [self._new_dir(c) for c in cases]
        if window is None:
            window = 0.5 * sum(self.run_seconds[f] for f in families)
        clock = self.rng.uniform(0.0, window)
        fired = self._trial([(c, o, None) for c, o in zip(cases, outs)], clock)
        outcomes = []
        for c, o in zip(cases, outs):
            outcome = Outcome(c, o, fired.get(o))
            self._finish(outcome)
            outcomes.append(outcome)
        return outcomes

    def _finish(self, o: Outcome) -> None:
        from pglab.training.checkpoint import list_checkpoints
        dirs = run_dirs_of(o.case.family, o.out)
        o.checkpoints = [s for d in dirs for s, _ in list_checkpoints(d / "checkpoints")]
        if o.case.checkpointed and not o.checkpoints:
            o.problems.append("no checkpoint existed at the kill")
        if all((d / "done.json").exists() for d in dirs):
            o.killed = False
        error = self.train(o.case.family, o.out)
        if error:
            o.problems.append(f"rerun failed: {error}")
            return
        ref = self.reference(o.case.family)
        for d, r in zip(dirs, run_dirs_of(o.case.family, ref)):
            o.problems += compare_runs(d, r)

    # -- sweeps ----------------------------------------------------------------------------

    def sweep_reference(self) -> Path:
        if ("sweep",) not in self._refs:
            spec = self.work / "crash-sweep.yaml"
            spec.write_text(SWEEP_SPEC)
            out = self.work / "ref" / "sweep"
            shutil.rmtree(out, ignore_errors=True)
            reply = self._call(op="sweep-reference", spec=str(spec), out=str(out))
            if not reply["ok"]:
                raise RuntimeError(f"the uninterrupted sweep runs failed: {reply['error']}")
            self._refs["sweep",] = out
            self.run_seconds.setdefault("sweep", 2 * reply["seconds"])
        return self._refs["sweep",]

    def _sweep_cmd(self, out: Path) -> list[str]:
        return [sys.executable, "-m", "pglab.cli", "sweep", str(self.work / "crash-sweep.yaml"),
                "--out", str(out), "--backend", "process", "--workers", "2", "--quiet"]

    def kill_sweep(self, rule: str | None, window: float | None = None,
                   orphan_timeout: float = 5.0) -> Outcome:
        """Kill a two-worker ``process`` sweep: at ``rule`` (``NAME[@N][=ACTION][:GLOB]``,
        `pglab.faults`: ``pause`` in a worker, then the test kills the sweep's parent;
        ``kill`` where the process hitting it dies itself) or a random instant within
        ``window`` s of its first checkpoint; then require its pool workers gone within
        ``orphan_timeout`` s, rerun it and compare every run with the reference."""
        ref = self.sweep_reference()
        case = Case("sweep", rule)
        self._n += 1
        out = self.work / "cases" / f"{self._n:04d}-sweep"
        shutil.rmtree(out, ignore_errors=True)
        paused = self.work / f"sweep-{self._n:04d}.paused"
        env = dict(self.env)
        if rule:
            env.update(PGLAB_FAULTS=rule, PGLAB_FAULTS_PAUSED=str(paused))
        o = Outcome(case, out)
        proc = subprocess.Popen(self._sweep_cmd(out), env=env)
        deadline = time.monotonic() + self.timeout
        workers: list[int] = []
        clock = None if rule else self.rng.uniform(0.0, window or self.run_seconds["sweep"])
        started = None
        while time.monotonic() < deadline and proc.poll() is None:
            workers = sorted(set(workers) | {c for c in _children(proc.pid)
                                             if "spawn_main" in _cmdline(c)})
            if rule and paused.exists() and paused.read_text().strip():
                _, o.fired, o.fired_at = paused.read_text().split("\n")[0].split(" ", 2)
                break
            if clock is not None:
                if started is None and any(out.glob("*/*/*/seed=*/checkpoints/step_*")):
                    started = time.monotonic()
                if started is not None and time.monotonic() - started >= clock:
                    o.fired = f"random {clock:.2f}s after the first checkpoint"
                    break
            time.sleep(0.02)
        else:
            if proc.poll() is not None:
                o.fired = f"sweep exited {proc.returncode}"
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        if rule and "=kill" in rule and proc.returncode == -signal.SIGKILL:
            o.fired = _point_name(rule)
        if o.fired is None or o.fired.startswith("sweep exited"):
            o.problems.append(f"the kill did not come ({o.fired})")
        left = _pids_gone(workers, orphan_timeout)
        if left:
            o.problems.append(f"pool workers {left} outlived the sweep by {orphan_timeout} s")
            for pid in left:   # ours: started by the sweep this harness started
                os.kill(pid, signal.SIGKILL)
        o.checkpoints = [int(p.name[5:]) for p in out.glob("*/*/*/seed=*/checkpoints/step_*")]
        rerun = subprocess.run(self._sweep_cmd(out), env=self.env, capture_output=True,
                               text=True, timeout=self.timeout)
        if rerun.returncode != 0:
            o.problems.append(f"rerun exited {rerun.returncode}: "
                              f"{' '.join(rerun.stderr.split())[-600:]}")
            return o
        for r in sorted(ref.glob("*/*/*/seed=*")):
            o.problems += compare_runs(out / r.relative_to(ref), r)
        return o


# ---------------------------------------------------------------------------------------
# the subprocesses


def _serve() -> int:
    """The runner: JSON requests on stdin, one JSON reply per line on the original stdout."""
    from pglab.runtime import configure_cpu
    from pglab.training import train

    configure_cpu()   # what the `pglab` command runs with, so the same programs compile

    replies = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)    # whatever training prints goes to stderr, not into the replies
    for line in sys.stdin:
        req = json.loads(line)
        t = time.perf_counter()
        try:
            if req["op"] == "train":
                train(run_spec(req["family"], req["out"], req["steps"]), quiet=True)
            elif req["op"] == "cli":
                import contextlib
                import io

                from pglab import faults
                from pglab.cli import main
                err = io.StringIO()
                faults.install(faults.parse_rules(req["faults"]))
                try:
                    with contextlib.redirect_stderr(err):
                        code = main(req["argv"])
                finally:
                    faults.install([])
                reply = {"ok": True, "code": code, "stderr": err.getvalue()}
            elif req["op"] == "sweep-reference":
                from pglab.runner import expand, load_sweep
                for g in expand(load_sweep(req["spec"]), req["out"]).groups:
                    for s in g.spec.seeds:
                        train(dataclasses.replace(g.spec, seeds=(s,), cpu=None), quiet=True)
            if req["op"] != "cli":
                reply = {"ok": True, "seconds": time.perf_counter() - t}
        except Exception as e:  # noqa: BLE001 - the harness reports it
            reply = {"ok": False, "error": f"{type(e).__name__}: {e}"}
        replies.write(json.dumps(reply) + "\n")
        replies.flush()
    return 0


def _trial(path: str) -> int:
    """A trial: train the cases of ``path`` in threads until the kill (see the module doc)."""
    from pglab import faults
    from pglab.runtime import configure_cpu
    from pglab.training import train

    configure_cpu()
    plan = json.loads(Path(path).read_text())
    report = os.open(plan["report"], os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    events: queue.SimpleQueue = queue.SimpleQueue()

    def record(line: str) -> None:
        os.write(report, (" ".join(line.split("\n")) + "\n").encode())

    rules, owner = [], {}
    for i, c in enumerate(plan["cases"]):
        if c["rule"]:
            rule = faults.parse_rules(c["rule"])[0]
            rule.action = "pause"
            rule.glob = os.path.join(c["out"], rule.glob or "*")
            rules.append(rule)
            owner[id(rule)] = i
    if plan["clock"] is not None:
        rules.append(faults.Rule("checkpoint.renamed", 1, "note"))
    # One run of each family first, to its end: the threads then share traced programs
    # (started cold together, each would trace every program itself), and gymnasium has
    # imported each env's module (which is not safe from two threads at once).
    for family in dict.fromkeys(c["family"] for c in plan["cases"]):
        warm = Path(plan["report"]).with_suffix(f".warm-{family}")
        train(run_spec(family, warm), quiet=True)
        shutil.rmtree(warm, ignore_errors=True)

    def on_pause(rule, where):
        if rule.action == "note":
            events.put(("clock", None))
            return
        record(f"paused {owner[id(rule)]} {rule.name} {where}")
        events.put(("paused", owner[id(rule)]))

    faults.install(rules, on_pause)

    def work(i: int, c: dict) -> None:
        try:
            time.sleep(c["delay"])
            train(run_spec(c["family"], c["out"]), quiet=True)
            record(f"finished {i}")
        except BaseException as e:  # noqa: BLE001 - reported, then the process is killed
            record(f"error {i} {type(e).__name__}: {e}")
        events.put(("done", i))

    for i, c in enumerate(plan["cases"]):
        threading.Thread(target=work, args=(i, c), daemon=True).start()
    deadline = time.monotonic() + plan["timeout"]
    waiting = len(plan["cases"])
    while waiting:
        try:
            kind, _ = events.get(timeout=max(0.0, deadline - time.monotonic()))
        except queue.Empty:
            record("timeout 0")
            break
        if kind == "clock":
            time.sleep(plan["clock"])
            break
        waiting -= 1
    os.kill(os.getpid(), signal.SIGKILL)
    return 1


if __name__ == "__main__":
    if sys.argv[1:2] == ["serve"]:
        raise SystemExit(_serve())
    if sys.argv[1:2] == ["trial"] and len(sys.argv) == 3:
        raise SystemExit(_trial(sys.argv[2]))
    raise SystemExit("usage: python -m pglab.crashtest serve | trial PLAN.json")
