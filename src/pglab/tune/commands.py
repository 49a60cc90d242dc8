"""`pglab tune`: search a configuration's hyperparameters with Optuna."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import tyro


@dataclass(frozen=True)
class Tune:
    """Search hyperparameters with Optuna: every trial is a run directory per env and seed
    under OUT/trial=K/ (see README, "Hyperparameter search")."""

    spec: tyro.conf.Positional[Path]
    """The tune spec (YAML; format in pglab/tune/spec.py), e.g. studies/tune_ppo_cartpole.yaml."""
    trials: int
    """Trials the study holds when done (every state but enqueued counts; a rerun adds only
    the missing ones and first resumes an interrupted trial)."""
    sampler: Literal["tpe", "random", "grid"] = "tpe"
    """Optuna's sampler: TPE, uniform random, or the grid of a finite search space."""
    pruner: Literal["median", "halving", "none"] = "median"
    """Stop trials early: median (below the median of earlier trials at the same step),
    halving (successive halving) or none."""
    workers: int = 1
    """Trials run at once, each worker a process pinned to its own CPU."""
    storage: str | None = None
    """Optuna RDB storage URL, e.g. postgresql://user@host/db for several machines (default:
    sqlite in OUT/study.db)."""
    out: Path | None = None
    """Tune directory (default tunes/NAME)."""
    seed: int = 0
    """Seed of the sampler (mixed with the trial count, so a rerun draws new points)."""
    quiet: bool = False
    """No progress bars."""


def tune(cfg: Tune) -> int:
    import sys

    from pglab.settings import idle_warmup
    from pglab.tune import study as tune_study
    from pglab.tune.spec import load_tune

    optuna = tune_study.require_optuna()
    if cfg.trials < 1:
        raise ValueError(f"--trials must be >= 1, got {cfg.trials}")
    if cfg.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {cfg.workers}")
    spec = load_tune(cfg.spec)
    trials = cfg.trials
    if cfg.sampler == "grid":   # a continuous dimension is refused here, before OUT exists
        trials = min(trials, len(tune_study.grid_points(spec)))
    out = cfg.out or Path("tunes") / spec.name
    # Optuna logs every trial at INFO; pglab prints its own line per trial.
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = tune_study.prepare(spec, out, cfg.storage)
    opened = tune_study.open_study(spec, storage, cfg.sampler, cfg.pruner, cfg.seed)
    study = opened[0]
    tune_study.check_study(spec, study)
    if cfg.sampler == "grid":
        tune_study.enqueue_grid(study, spec)
    tune_study.study_reference(spec, study)
    c, sw = spec.config, spec.sweep
    begun = tuple(s for s in optuna.trial.TrialState if s != optuna.trial.TrialState.WAITING)
    print(f"tune {spec.name!r} → {out}: {c.algo}{' preset ' + c.preset if c.preset else ''}"
          f"{' hyperparams ' + c.hyperparams if c.hyperparams else ''} on "
          f"{', '.join(sw.envs)}, seeds {', '.join(map(str, sw.seeds))}, {sw.steps:,} steps; "
          f"search {', '.join(p.name for p in spec.search)}; {trials} trials "
          f"({len(study.get_trials(deepcopy=False, states=begun))} begun), sampler "
          f"{cfg.sampler}, "
          f"pruner {cfg.pruner}, {cfg.workers} worker{'s' * (cfg.workers != 1)}",
          file=sys.stderr, flush=True)
    _, loop = spec.resolve({}, sw.envs[0])
    idle = idle_warmup(loop)
    if idle is not None:
        print(f"  warning: {idle}", file=sys.stderr)
    worker = tune_study.Worker(str(cfg.spec), str(out), storage, trials, cfg.sampler,
                               cfg.pruner, cfg.seed, 0, "auto", cfg.quiet)
    tune_study.run_workers(worker, cfg.workers, spec, opened)
    done = [t for t in study.get_trials(deepcopy=False)
            if t.state == optuna.trial.TrialState.COMPLETE]
    if done:
        best = study.best_trial
        params = ", ".join(f"{k}={v!r}" for k, v in best.params.items())
        print(f"best: trial {best.number}, value {best.value:.6g} ({params}); "
              f"pglab report {out}", file=sys.stderr)
    else:
        print(f"no trial completed; pglab report {out}", file=sys.stderr)
    return 0
