"""Running a tune spec as an Optuna study whose trials are pglab run directories.

A tune directory (a contract read by `pglab report`)::

    OUT/tune.json                 kind "tune", the study's name, its storage URL (null:
                                  OUT/study.db) and the spec's identity
    OUT/tune.yaml                 the spec as given
    OUT/study.db                  the study (Optuna's RDB storage, SQLite) unless --storage
    OUT/lock                      held while a process claims or asks a trial
    OUT/trial=K/params.json       trial K's number and parameters
    OUT/trial=K/lock              held by the process running trial K
    OUT/trial=K/<env>/seed=S/     one normal run directory per env and seed

A trial trains its seeds as one vmapped batch per env (`pglab.api.run_spec`), the envs one
after another. After every evaluation all seeds have reached, the trial reports its running
value (the objective so far, `Objective`) to Optuna at step ``i·steps + t`` of env ``i``
(``t`` the evaluation's multiple of ``every``, so trials whose rollouts differ still report
at the same steps) and asks the pruner; a pruned trial's runs stop there through their
callback (done.json ``stopped_early``) and the trial is told PRUNED.

Resuming: every trial holds ``OUT/trial=K/lock`` (an ``flock``, released by the kernel when
its holder dies) while it runs. A process that starts takes, under ``OUT/lock``, a RUNNING
trial of this directory whose lock nobody holds — its process died — and continues it as
the same Optuna trial (same number, same parameters, the reported steps kept): its run
directories resume from their checkpoints (`pglab.training`), so no step is duplicated.
Only when there is none does it ask Optuna for a new trial (an enqueued one first), while
the study holds fewer than ``--trials`` begun trials (every state but WAITING counts, so a
rerun never adds more).
"""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import socket
import sys
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Sequence

from pglab.io import atomic_write
from pglab.tune.spec import RANDOM, SpecError, TuneSpec

__all__ = ["require_optuna", "SAMPLERS", "PRUNERS", "TUNE_NAME", "default_storage",
           "is_tune_dir", "read_tune_json", "open_study", "prepare", "run_workers",
           "grid_points", "enqueue_grid", "seed_score", "env_score", "combine", "random_score", "trial_dir", "Reporter"]

SAMPLERS = ("tpe", "random", "grid")
PRUNERS = ("median", "halving", "none")
TUNE_NAME = "tune.json"
DB_NAME = "study.db"


def require_optuna() -> Any:
    """The optuna module, or the error that names the extra to install."""
    try:
        import optuna
    except ImportError:
        raise ValueError("pglab tune (and pglab report on a tune directory) needs Optuna: "
                         "pip install 'pglab[tune]' (optuna, with SQLAlchemy for its study "
                         "database); pglab sweep runs grids without it") from None
    return optuna


def default_storage(out: Path) -> str:
    """The SQLite file in ``out`` as an SQLAlchemy URL (absolute, so workers agree)."""
    return f"sqlite:///{(Path(out).resolve() / DB_NAME)}"


def shown_storage(url: str) -> str:
    """``url`` with its password (if any) masked, as tune.json records it."""
    try:
        from sqlalchemy.engine import make_url
        return make_url(url).render_as_string(hide_password=True)
    except Exception:  # noqa: BLE001 - an URL SQLAlchemy cannot parse fails later, clearly
        return url


def trial_dir(out: Path, number: int) -> Path:
    return Path(out) / f"trial={number}"


def is_tune_dir(path: str | Path) -> bool:
    return (Path(path) / TUNE_NAME).is_file()


def read_tune_json(out: str | Path) -> dict:
    path = Path(out) / TUNE_NAME
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise SpecError(f"{path}: unreadable ({e}); move it away or choose another --out"
                        ) from None
    if data.get("kind") != "tune":
        raise SpecError(f"{path} does not describe a tune directory")
    return data


def _storage(url: str) -> Any:
    optuna = require_optuna()
    kwargs = {}
    if url.startswith("sqlite"):
        # Several workers write one SQLite file: wait for its lock rather than fail.
        kwargs["engine_kwargs"] = {"connect_args": {"timeout": 120}}
    return optuna.storages.RDBStorage(url, **kwargs)


def make_sampler(name: str, tune: TuneSpec, seed: int) -> Any:
    """Optuna's sampler ``name``. For ``grid`` the points themselves are enqueued
    (`enqueue_grid`): Optuna's GridSampler stops an ``optimize`` loop when its grid is done,
    which under ask-and-tell is an error; the sampler returned then only checks that the
    space is finite (uniform random, for a trial asked beyond the grid)."""
    optuna = require_optuna()
    if name == "tpe":
        return optuna.samplers.TPESampler(seed=seed)
    if name == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    if name == "grid":
        grid_points(tune)
        return optuna.samplers.RandomSampler(seed=seed)
    raise ValueError(f"--sampler must be one of {', '.join(SAMPLERS)}, got {name!r}")


def grid_points(tune: TuneSpec) -> list[dict]:
    """Every point of a finite search space, in the spec's order (the last entry varies
    fastest); a continuous dimension is refused."""
    import itertools

    values = {}
    for p in tune.search:
        v = p.grid_values()
        if v is None:
            raise ValueError(f"--sampler grid needs a finite search space: search.{p.name} "
                             f"is a continuous float range; give it a step or choices")
        values[p.name] = v
    return [dict(zip(values, point)) for point in itertools.product(*values.values())]


def enqueue_grid(study: Any, tune: TuneSpec) -> int:
    """Enqueue each grid point the study does not hold yet; returns the grid's size."""
    points = grid_points(tune)
    for point in points:
        study.enqueue_trial(point, skip_if_exists=True)
    return len(points)


def make_pruner(name: str, tune: TuneSpec) -> Any:
    optuna = require_optuna()
    if name == "median":
        warmup = tune.sweep.eval_every if tune.warmup_steps is None else tune.warmup_steps
        return optuna.pruners.MedianPruner(n_startup_trials=tune.startup_trials,
                                           n_warmup_steps=warmup)
    if name == "halving":
        return optuna.pruners.SuccessiveHalvingPruner()
    if name == "none":
        return optuna.pruners.NopPruner()
    raise ValueError(f"--pruner must be one of {', '.join(PRUNERS)}, got {name!r}")


def open_study(tune: TuneSpec, storage_url: str, sampler: str = "tpe", pruner: str = "none",
               seed: int = 0, worker: int = 0) -> tuple[Any, Any]:
    """The study of ``tune`` in ``storage_url`` (created if missing) and its storage. The
    sampler's seed
    mixes ``seed``, the trials the study already holds and ``worker``, so a rerun or a
    second worker does not replay the first one's random draws."""
    import numpy as np

    optuna = require_optuna()
    storage = _storage(storage_url)
    study = optuna.create_study(storage=storage, study_name=tune.name, direction="maximize",
                                load_if_exists=True, pruner=make_pruner(pruner, tune))
    n = len(study.get_trials(deepcopy=False))
    mixed = int(np.random.SeedSequence([seed, n, worker]).generate_state(1)[0])
    study.sampler = make_sampler(sampler, tune, mixed)
    return study, storage


# ---------------------------------------------------------------------------------------
# the objective


def seed_score(rows: Sequence[dict], last_k: int, upto: int | None = None) -> float:
    """The mean ``return_mean`` of the last ``last_k`` eval.csv rows (up to step ``upto``);
    NaN where there are none."""
    values = [r["return_mean"] for r in rows if upto is None or r["step"] <= upto]
    values = [float(v) for v in values[-last_k:] if v is not None]
    return float(sum(values) / len(values)) if values else math.nan


def env_score(runs: Sequence[Any], last_k: int, upto: int | None = None) -> float:
    """A trial's score on one env: the mean over its seeds (`pglab.Run`s) of `seed_score`."""
    scores = [seed_score(r.evaluations, last_k, upto) for r in runs]
    return float(sum(scores) / len(scores))


def combine(scores: dict[str, float], reference: dict[str, Sequence[float]] | None
            ) -> float:
    """The trial's value: the one env's score, or the mean over envs of each score mapped
    to ``(score - low) / (high - low)`` by its reference range."""
    if not reference:
        (value,) = scores.values()
        return float(value)
    z = [(s - reference[e][0]) / (reference[e][1] - reference[e][0]) for e, s in scores.items()]
    return float(sum(z) / len(z))


def random_score(env: str, loop: Any, episodes: int, seed: int = 0) -> float:
    """The mean return of uniformly random actions on ``env`` (with the loop's time limit)
    over ``episodes`` episodes; the reference ``low`` of `pglab.tune.spec`'s ``random``."""
    from pglab.api import evaluate
    from pglab.envs import make_env

    made = make_env(env, max_episode_steps=loop.max_episode_steps)
    made.action_space.seed(seed)
    try:
        return evaluate(lambda obs: made.action_space.sample(), made, episodes, seed)["mean"]
    finally:
        made.close()


def study_reference(tune: TuneSpec, study: Any) -> dict[str, list[float]] | None:
    """The study's normalisation ranges per env (several envs): computed once, stored in
    the study's user attributes, and read from there ever after."""
    if tune.objective.reference is None:
        return None
    stored = study.user_attrs.get("reference")
    if stored is not None:
        return stored
    reference = {}
    for env, (low, high) in tune.objective.reference.items():
        if low == RANDOM:
            _, loop = tune.resolve({}, env)
            low = random_score(env, loop, max(10, tune.sweep.eval_episodes))
        if not low < high:
            raise ValueError(f"objective.reference.{env}: random actions score {low:g}, not "
                             f"below the range's high {high:g}; give a higher one")
        reference[env] = [float(low), float(high)]
    study.set_user_attr("reference", reference)
    return reference


# ---------------------------------------------------------------------------------------
# the tune directory


def prepare(tune: TuneSpec, out: Path, storage: str | None) -> str:
    """Claim ``out`` for ``tune`` (tune.yaml, tune.json) or check that it holds this very
    spec's study; returns the storage URL to use."""
    out = Path(out)
    identity = tune.identity_json()
    if is_tune_dir(out):
        old = read_tune_json(out)
        if old.get("identity") != identity:
            raise SpecError(f"{out} holds another tune spec's study ({old.get('name')!r}): "
                            f"its trials would not be this spec's; choose another --out, or "
                            f"rerun with the spec it was made with (copy: {out / 'tune.yaml'})")
        recorded = old["storage"]
        if recorded is None:   # OUT/study.db, wherever OUT now is
            if storage is not None and storage != default_storage(out):
                raise ValueError(f"{out}'s study is in its own {DB_NAME}, not {storage}; "
                                 f"rerun without --storage or choose another --out")
            return default_storage(out)
        if storage is None:
            if "***" in recorded:
                raise ValueError(f"{out}'s study is in {recorded}, whose password is not "
                                 f"stored: give --storage URL again")
            return recorded
        if shown_storage(storage) != recorded:
            raise ValueError(f"{out}'s study is in {recorded}, not {shown_storage(storage)}; "
                             f"rerun with its --storage or choose another --out")
        return storage
    if out.exists() and any(p.name != "tune.yaml" and not p.name.startswith(".")
                            for p in out.iterdir()):
        raise SpecError(f"{out} exists and is not a tune directory (no {TUNE_NAME}); choose "
                        f"an empty or new --out")
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "tune.yaml", tune.sweep.text)
    atomic_write(out / TUNE_NAME, json.dumps({
        "kind": "tune", "name": tune.name, "study_name": tune.name,
        "storage": None if storage is None else shown_storage(storage), "identity": identity,
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds")}, indent=2) + "\n")
    return storage or default_storage(out)


def check_study(tune: TuneSpec, study: Any) -> None:
    """A study of this name made by another spec (a shared --storage) is refused."""
    identity = tune.identity_json()
    stored = study.user_attrs.get("pglab_identity")
    if stored is None:
        study.set_user_attr("pglab_identity", identity)
    elif stored != identity:
        raise SpecError(f"the study {tune.name!r} in this storage was made by another tune "
                        f"spec; rename this spec (name:) or use another --storage")


class _Held:
    """``with _Held(dir):`` the flock of ``dir/lock`` (`pglab.training.lock.RunLock`),
    waiting for it."""

    def __init__(self, path: Path):
        from pglab.training.lock import RunLock
        self.lock = RunLock(path)

    def __enter__(self):
        from pglab.training.lock import RunLocked
        while True:
            try:
                self.lock.acquire()
                return self.lock
            except RunLocked:
                time.sleep(0.05)

    def __exit__(self, *exc):
        self.lock.release()


def claim(study: Any, storage: Any, out: Path, n_trials: int
          ) -> tuple[Any, Any, bool] | None:
    """The next trial for this process and its held lock, and whether it is resumed: an
    orphaned RUNNING trial of ``out`` (its lock free: its process died), else a new one
    while the study holds fewer than ``n_trials``; None when there is nothing left."""
    optuna = require_optuna()
    from pglab.training.lock import RunLock, RunLocked

    with _Held(out):
        running = study.get_trials(deepcopy=False,
                                   states=(optuna.trial.TrialState.RUNNING,))
        for ft in running:
            d = trial_dir(out, ft.number)
            if not (d / "lock").exists():
                continue   # another tune directory's trial (a shared --storage)
            lock = RunLock(d)
            try:
                lock.acquire()
            except RunLocked:
                continue   # a live process runs it
            return _continued(study, storage, ft.number), lock, True
        # Enqueued (WAITING) trials are what ask() hands out first: they count once asked.
        begun = [t for t in study.get_trials(deepcopy=False)
                 if t.state != optuna.trial.TrialState.WAITING]
        if len(begun) >= n_trials:
            return None
        trial = study.ask()
        d = trial_dir(out, trial.number)
        lock = RunLock(d)
        lock.acquire()
        trial.set_user_attr("host", socket.gethostname())
        trial.set_user_attr("dir", d.name)
        return trial, lock, False


def _continued(study: Any, storage: Any, number: int) -> Any:
    """The RUNNING trial ``number`` of ``study`` as an `optuna.trial.Trial` to continue
    (its parameters and reported values are kept; suggesting a parameter again returns its
    value)."""
    optuna = require_optuna()
    study_id = storage.get_study_id_from_name(study.study_name)
    return optuna.trial.Trial(study, storage.get_trial_id_from_study_id_trial_number(
        study_id, number))


def suggest(trial: Any, tune: TuneSpec) -> dict:
    params = {}
    for p in tune.search:
        if p.type == "categorical":
            params[p.name] = trial.suggest_categorical(p.name, list(p.choices))
        elif p.type == "int":
            params[p.name] = trial.suggest_int(p.name, int(p.low), int(p.high),
                                               step=int(p.step or 1), log=p.log)
        else:
            params[p.name] = trial.suggest_float(p.name, float(p.low), float(p.high),
                                                 step=p.step, log=p.log)
    return params


class Reporter:
    """The callback of one env's runs in a trial: once every seed has written the
    evaluation at step t, report the trial's running value at its global step to Optuna and
    stop the runs (True) if the pruner says so."""

    def __init__(self, trial: Any, tune: TuneSpec, runs: Sequence[Any], index: int,
                 prior: dict[str, float], reference: dict | None, reported: set[int]):
        self.trial, self.tune, self.runs, self.index = trial, tune, list(runs), index
        self.prior, self.reference, self.reported = prior, reference, reported
        self.seen: dict[int, set[int]] = {}
        self.pruned = False

    def global_step(self, step: int) -> int:
        sw = self.tune.sweep
        return self.index * sw.steps + min(step // sw.eval_every * sw.eval_every, sw.steps)

    def value(self, step: int) -> float:
        env = self.tune.envs[self.index]
        scores = {**self.prior, env: env_score(self.runs, self.tune.objective.last_k, step)}
        return combine(scores, self.reference)

    def __call__(self, event: dict) -> bool:
        if self.pruned:
            return True
        if event["kind"] != "eval":
            return False
        step = event["step"]
        seen = self.seen.setdefault(step, set())
        seen.add(event["run"].seed)
        if len(seen) < len(self.runs):
            return False
        g = self.global_step(step)
        if g not in self.reported:
            value = self.value(step)
            if math.isfinite(value):
                self.trial.report(value, g)
                self.reported.add(g)
        self.pruned = bool(self.trial.should_prune())
        return self.pruned


@dataclass(frozen=True)
class Worker:
    """What one worker process needs: everything is plain data (it is spawned)."""

    spec_path: str
    out: str
    storage: str
    n_trials: int
    sampler: str
    pruner: str
    seed: int
    index: int
    cpu: Any
    quiet: bool


def run_trial(study: Any, trial: Any, tune: TuneSpec, out: Path, reference: dict | None,
              cpu: Any = "auto", quiet: bool = False) -> str:
    """Train trial ``trial`` to its end and tell Optuna; returns the state's name."""
    optuna = require_optuna()
    from pglab.api import run_spec
    from pglab.training.run import Run
    from pglab.training.spec import RunSpec

    TrialState = optuna.trial.TrialState
    params = suggest(trial, tune)
    d = trial_dir(out, trial.number)
    atomic_write(d / "params.json", json.dumps({"number": trial.number, "params": params},
                                               indent=2) + "\n")
    frozen = next(t for t in study.get_trials(deepcopy=False) if t.number == trial.number)
    reported = set(frozen.intermediate_values)
    c, sw = tune.config, tune.sweep
    scores: dict[str, float] = {}
    try:
        for i, env in enumerate(tune.envs):
            agent, loop = tune.resolve(params, env)
            spec = RunSpec(algo=c.algo, env_id=env, seeds=sw.seeds, out=d / env, agent=agent,
                           loop=loop, preset=c.preset, seed_dirs=True,
                           hyperparams=c.hyperparams, cpu=cpu)
            runs = [Run(spec.out / f"seed={s}", s) for s in sw.seeds]
            reporter = Reporter(trial, tune, runs, i, scores, reference, reported)
            run_spec(spec, quiet=quiet, callbacks=[reporter])
            # Only pruning stops a trial's runs early: a rerun that finds them stopped (the
            # process died before telling Optuna) tells what the reporter had decided.
            if reporter.pruned or any((r.summary or {}).get("stopped_early") for r in runs):
                study.tell(trial, state=TrialState.PRUNED)
                return "pruned"
            scores[env] = env_score(runs, tune.objective.last_k)
    except ValueError as e:   # a diverged or refused configuration: this point fails
        trial.set_user_attr("error", str(e))
        study.tell(trial, state=TrialState.FAIL)
        return "failed"
    trial.set_user_attr("scores", scores)
    value = combine(scores, reference)
    if not math.isfinite(value):
        trial.set_user_attr("error", "no evaluation to score")
        study.tell(trial, state=TrialState.FAIL)
        return "failed"
    study.tell(trial, value)
    return "complete"


def work(w: Worker, tune: TuneSpec | None = None, opened: tuple[Any, Any] | None = None
         ) -> int:
    """One worker's loop: claim, run, tell, until no trial is left; returns trials run.
    ``tune`` and ``opened`` (`open_study`'s study and storage) spare a worker in this
    process reading the spec and connecting again."""
    from pglab.tune.spec import load_tune

    tune = tune or load_tune(w.spec_path)
    out = Path(w.out)
    study, storage = opened or open_study(tune, w.storage, w.sampler, w.pruner, w.seed,
                                          w.index)
    reference = study_reference(tune, study)
    n = 0
    while True:
        got = claim(study, storage, out, w.n_trials)
        if got is None:
            return n
        trial, lock, resumed = got
        try:
            state = run_trial(study, trial, tune, out, reference, w.cpu, w.quiet)
        finally:
            lock.release()
        n += 1
        done = next(t for t in study.get_trials(deepcopy=False) if t.number == trial.number)
        value = f" value {done.value:.6g}" if done.value is not None else ""
        params = ", ".join(f"{k}={v!r}" for k, v in done.params.items())
        print(f"trial {trial.number}{' (resumed)' * resumed}: {state}{value} ({params})",
              file=sys.stderr, flush=True)


def _worker_main(w: Worker, cpu: int | None, parent: int) -> None:
    from pglab.processes import die_with
    from pglab.runtime import configure_cpu

    die_with(parent, parent=True)
    configure_cpu()
    # A fresh process: the `pglab tune` command's settings (Optuna logs at WARNING only).
    optuna = require_optuna()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    if cpu is not None and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {cpu})
    work(w)


def run_workers(w: Worker, workers: int, tune: TuneSpec | None = None,
                opened: tuple[Any, Any] | None = None) -> None:
    """``workers`` == 1: `work` in this process (with ``tune`` and ``opened``, if given);
    more: that many spawned processes, each pinned to its own CPU, sharing the study (a
    killed one's trial is resumed by the next claim). Raises if a worker failed."""
    if workers == 1:
        work(w, tune, opened)
        return
    import dataclasses

    ctx = multiprocessing.get_context("spawn")   # fork + JAX threads can deadlock
    allowed = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else [None]
    procs = []
    for k in range(workers):
        mine = dataclasses.replace(w, index=k, cpu=None)
        p = ctx.Process(target=_worker_main, args=(mine, allowed[k % len(allowed)],
                                                   os.getpid()), name=f"pglab-tune-{k}")
        p.start()
        procs.append(p)
    for p in procs:
        p.join()
    failed = [p for p in procs if p.exitcode != 0]
    if failed:
        raise ValueError(f"{len(failed)} of {workers} tune workers failed (exit codes "
                         f"{', '.join(str(p.exitcode) for p in failed)}); rerun the same "
                         f"command to resume their trials")
