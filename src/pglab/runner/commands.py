"""`pglab sweep`: expand a sweep spec, print the plan, run it on a backend."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import tyro


@dataclass(frozen=True)
class Sweep:
    """Run a sweep spec: configurations × envs × grids × seeds (see README, "Sweeps")."""

    spec: tyro.conf.Positional[Path]
    """The sweep spec (YAML), e.g. studies/td3_ald.yaml."""
    out: Path | None = None
    """Sweep directory (default sweeps/NAME, or sweeps/NAME-scaleF with --scale F < 1)."""
    scale: float = 1.0
    """Shrink steps, evaluation, seeds and grids by this factor in (0, 1] (rule in the README)."""
    backend: Literal["local", "process", "ray"] = "local"
    """local: in this process, a configuration's grid points and seeds batched together;
    process: a pool of worker processes; ray: Ray tasks (see --max-lanes)."""
    workers: int = 2
    """Worker processes of the process backend."""
    max_lanes: int | None = None
    """Most lanes (seeds × grid points of one configuration and env) one task trains as one
    vmapped batch; each lane keeps its own replay buffer in memory. 1 is one run per task.
    Default: 16 on local, 1 on process and ray."""
    address: str | None = None
    """Ray cluster to join: auto or HOST:PORT (default: start a local Ray instance)."""
    retries: int = 3
    """Times a run whose worker died is resubmitted (process and ray backends)."""
    dry_run: bool = False
    """Print the plan and stop."""
    quiet: bool = False
    """No progress display."""


def default_out(name: str, scale: float) -> Path:
    return Path("sweeps") / (name if scale == 1 else f"{name}-scale{scale:g}")


def plan_lines(plan, backend: str, workers: int, max_lanes: int | None = None) -> list[str]:
    """The plan as `pglab sweep` prints it: the envs, each configuration's grid and runs, a
    warning for runs that would never update (`pglab.settings.idle_warmup`), the cost."""
    from pglab.runner.backends import default_max_lanes
    from pglab.runner.plan import estimate_seconds

    lanes = default_max_lanes(backend) if max_lanes is None else max_lanes
    sw = plan.sweep
    n_envs, n_seeds = len(sw.envs), len(sw.seeds)
    lines = [f"sweep {sw.name!r} (scale {plan.scale:g}) → {plan.out}",
             f"  {len(sw.configs)} configurations × {n_envs} env{'s' * (n_envs != 1)} "
             f"({', '.join(sw.envs)}), seeds {', '.join(map(str, sw.seeds))}; "
             f"{sw.steps:,} steps per run, evaluation every {sw.eval_every:,} steps over "
             f"{sw.eval_episodes} episodes"]
    for c in sw.configs:
        groups = [g for g in plan.groups if g.config == c.name]
        n = len(groups) // n_envs
        runs = sum(len(g.spec.seeds) for g in groups)
        grid = ", ".join(f"{k} ∈ {list(v)}" for k, v in c.grid.items()) or "no grid"
        lines.append(f"  {c.name}: {c.algo}{' preset ' + c.preset if c.preset else ''}, "
                     f"{n} grid point{'s' * (n != 1)} ({grid}) × {n_envs} "
                     f"env{'s' * (n_envs != 1)} × {n_seeds} seed{'s' * (n_seeds != 1)} = "
                     f"{runs:,} run{'s' * (runs != 1)}")
    lines += idle_warmup_lines(plan)
    workers_eff = 1 if backend == "local" else workers
    est = estimate_seconds(plan, workers=workers_eff, per_seed=lanes == 1, max_lanes=lanes)
    when = f"{est / 3600:.1f} h" if est >= 3600 else f"{est / 60:.0f} min"
    lines.append(f"  {plan.n_runs} runs, {plan.env_steps:,} env steps; estimated "
                 f"{when} on this machine with the {backend} backend"
                 + (f" ({workers} workers)" if backend != "local" else ""))
    return lines


def idle_warmup_lines(plan) -> list[str]:
    """One warning per reason a group of the plan's runs would never update, naming the
    configurations and envs it holds for (the envs as "every env" where it is all of them)."""
    from pglab.settings import idle_warmup

    # reason -> configuration -> (envs in plan order, runs)
    idle: dict[str, dict[str, tuple[list[str], int]]] = {}
    for g in plan.groups:
        reason = idle_warmup(g.spec.loop)
        if reason is None:
            continue
        envs, runs = idle.setdefault(reason, {}).get(g.config, ([], 0))
        idle[reason][g.config] = (envs + [g.env] * (g.env not in envs),
                                  runs + len(g.spec.seeds))
    lines = []
    for reason, configs in idle.items():
        who = []
        for config, (envs, runs) in configs.items():
            where = "every env" if len(envs) == len(plan.sweep.envs) else ", ".join(envs)
            who.append(f"{config} on {where} ({runs:,} run{'s' * (runs != 1)})")
        lines.append(f"  warning: {'; '.join(who)}: {reason}")
    return lines


def sweep(cfg: Sweep) -> int:
    from rich.console import Console

    from pglab.runner import expand, load_sweep, run_plan, scaled, write_plan
    from pglab.runner.spec import is_theory_spec

    if cfg.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {cfg.workers}")
    if cfg.max_lanes is not None and cfg.max_lanes < 1:
        raise ValueError(f"--max-lanes must be >= 1, got {cfg.max_lanes}")
    if cfg.retries < 0:
        raise ValueError(f"--retries must be >= 0, got {cfg.retries}")
    if is_theory_spec(cfg.spec):
        return _theory_sweep(cfg)
    spec = scaled(load_sweep(cfg.spec), cfg.scale)
    out = cfg.out or default_out(spec.name, cfg.scale)
    plan = expand(spec, out, cfg.scale)
    console = Console(stderr=True)
    for line in plan_lines(plan, cfg.backend, cfg.workers, cfg.max_lanes):
        console.print(line, highlight=False, soft_wrap=True)
    if cfg.dry_run:
        return 0
    write_plan(plan)
    status = run_plan(plan, cfg.backend, workers=cfg.workers, address=cfg.address,
                      retries=cfg.retries, quiet=cfg.quiet, max_lanes=cfg.max_lanes)
    for i, msg in sorted(status.failed.items()):
        console.print(f"failed: {status.tasks[i].label}: {msg}", highlight=False, soft_wrap=True)
    if status.failed:
        return 1
    console.print(f"sweep complete: {plan.n_runs} runs under {plan.out}; "
                  f"pglab report {plan.out}", highlight=False, soft_wrap=True)
    return 0


def _theory_sweep(cfg: Sweep) -> int:
    """A `kind: theory` spec: the exact lab's methods × MDPs × γ × step sizes, in process
    (the runs are vmapped over step sizes; no backend applies)."""
    from rich.console import Console

    from pglab.theory import study as theory_study

    console = Console(stderr=True)
    if cfg.backend != "local":
        console.print(f"note: {cfg.spec} is a theory study; it runs in this process "
                      f"(--backend {cfg.backend} does not apply)", highlight=False,
                      soft_wrap=True)
    study = theory_study.scaled_theory_study(theory_study.load_theory_study(cfg.spec),
                                             cfg.scale)
    out = cfg.out or default_out(study.name, cfg.scale)
    if cfg.dry_run:
        for line in theory_study.plan_lines(study):
            console.print(line, highlight=False, soft_wrap=True)
        return 0
    theory_study.run_theory_study(study, out, scale=cfg.scale, quiet=cfg.quiet)
    console.print(f"sweep complete under {out}; pglab report {out}", highlight=False,
                  soft_wrap=True)
    return 0
