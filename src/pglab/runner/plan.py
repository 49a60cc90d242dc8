"""Expanding a sweep into run specs with deterministic directories and stable ids.

A sweep directory (a contract read by `pglab report` and users' scripts)::

    OUT/plan.json                           the expanded plan (below)
    OUT/sweep.yaml                          the spec as given
    OUT/<config>/<env>/<grid point>/seed=S/ one run directory per run (pglab.training)

``plan.json`` holds ``name, kind ("rl"), scale, created, steps, eval_every, eval_episodes,
seeds, envs, configs {name: {algo, preset, grid_keys, summary}}, spec_hash`` and ``runs``:
one entry per run with ``id, config, env, grid, grid_name, seed, run_dir`` (relative to
OUT). A run's ``id`` is a hash of everything that determines its results (algorithm,
env, resolved agent and loop configs, seed), so the same run has the same id in every
sweep and on every machine.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from pglab.config import config_to_dict
from pglab.io import atomic_write, is_temporary
from pglab.runner.spec import SpecError, SweepSpec, grid_name, grid_points, resolve

__all__ = ["Group", "Plan", "Task", "expand", "tasks_of", "write_plan", "estimate_seconds",
           "RATES"]


@dataclass(frozen=True)
class Group:
    """One configuration × env × grid point: its seeds train together (multi-seed path)."""

    config: str
    env: str
    grid: dict
    grid_name: str
    spec: Any
    """A `pglab.training.spec.RunSpec` with every seed, seed directories on."""
    ids: tuple[str, ...]
    """The stable id of each seed's run, in seed order."""

    @property
    def run_dirs(self) -> list[Path]:
        return [self.spec.out / f"seed={s}" for s in self.spec.seeds]


@dataclass(frozen=True)
class Plan:
    sweep: SweepSpec
    out: Path
    scale: float
    groups: tuple[Group, ...]

    @property
    def n_runs(self) -> int:
        return sum(len(g.spec.seeds) for g in self.groups)

    @property
    def env_steps(self) -> int:
        return sum(g.spec.loop.steps * len(g.spec.seeds) for g in self.groups)

    def to_json(self) -> dict:
        sw = self.sweep
        configs = {c.name: {"algo": c.algo, "preset": c.preset, "grid_keys": list(c.grid),
                            "summary": c.summary} for c in sw.configs}
        runs = []
        for g in self.groups:
            for seed, rid in zip(g.spec.seeds, g.ids):
                runs.append({"id": rid, "config": g.config, "env": g.env, "grid": g.grid,
                             "grid_name": g.grid_name, "seed": seed,
                             "run_dir": f"{g.config}/{g.env}/{g.grid_name}/seed={seed}"})
        return {"name": sw.name, "kind": "rl", "scale": self.scale,
                "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                "steps": sw.steps, "eval_every": sw.eval_every,
                "eval_episodes": sw.eval_episodes, "seeds": list(sw.seeds),
                "envs": list(sw.envs), "configs": configs,
                "spec_hash": hashlib.sha256(sw.text.encode()).hexdigest()[:16], "runs": runs}


def run_id(spec: Any, seed: int) -> str:
    ident = {"algo": spec.algo, "env": spec.env_id, "seed": seed,
             "agent": config_to_dict(spec.agent), "loop": config_to_dict(spec.loop)}
    return hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()[:12]


def expand(sweep: SweepSpec, out: str | Path, scale: float = 1.0) -> Plan:
    """Every (configuration, env, grid point) of ``sweep`` as a multi-seed `RunSpec` under
    ``out``. ``scale`` is recorded (the caller passes a sweep already `scaled`)."""
    from pglab.training.spec import RunSpec

    out = Path(out)
    groups = []
    for c in sweep.configs:
        for env in sweep.envs:
            for point in grid_points(c):
                agent, loop = resolve(sweep, c, point, env=env)
                loop = scaled_warmup(loop, scale)
                name = grid_name(point)
                spec = RunSpec(algo=c.algo, env_id=env, seeds=sweep.seeds,
                               out=out / c.name / env / name, agent=agent, loop=loop,
                               preset=c.preset, seed_dirs=True, hyperparams=c.hyperparams,
                               wandb=sweep.wandb)
                groups.append(Group(c.name, env, point, name, spec,
                                    tuple(run_id(spec, s) for s in sweep.seeds)))
    return Plan(sweep, out, scale, tuple(groups))


def scaled_warmup(loop: Any, scale: float) -> Any:
    """An off-policy loop's random warm-up under --scale: min(ls, max(⌈scale·ls⌉,
    ⌈steps/10⌉)), so a shrunk run still learns for most of its (shrunk) steps."""
    ls = getattr(loop, "learning_starts", None)
    if ls is None or scale >= 1:
        return loop

    def shrink(n: int) -> int:
        return min(n, max(math.ceil(scale * n), math.ceil(loop.steps / 10)))

    rs = loop.random_steps
    return dataclasses.replace(loop, learning_starts=shrink(ls),
                               random_steps=None if rs is None else shrink(rs))


def write_plan(plan: Plan) -> None:
    """Claim ``plan.out`` for this plan: write plan.json and sweep.yaml, or check that the
    ones there describe the same runs (a different spec at the same path is refused)."""
    new = plan.to_json()
    old = read_plan(plan.out)
    if old is not None:
        old_ids = {r["id"] for r in old.get("runs", [])}
        new_ids = {r["id"] for r in new["runs"]}
        if old_ids != new_ids or old.get("name") != new["name"]:
            missing, extra = len(old_ids - new_ids), len(new_ids - old_ids)
            raise SpecError(
                f"{plan.out} holds another sweep ({old.get('name')!r}, scale "
                f"{old.get('scale')}): {missing} of its runs are not in this spec and "
                f"{extra} of this spec's runs are not in it; finished runs are kept — "
                f"choose another --out, or rerun with the spec and --scale it was made with")
        return
    create_sweep_dir(plan.out, plan.sweep.text, new)


def read_plan(out: Path) -> dict | None:
    """``out/plan.json``, or None where there is none; an unreadable one is a `SpecError`."""
    path = Path(out) / "plan.json"
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise SpecError(f"{path}: unreadable plan ({e}); move it away or choose another "
                        f"--out") from None


def create_sweep_dir(out: Path, spec_text: str, plan_json: dict) -> None:
    """Make ``out`` a sweep directory (sweep.yaml, then plan.json); one holding anything
    else is refused, so nothing of it is touched.

    A claim killed half-way is finished instead: the temporary files of its atomic writes
    are removed, and a lone sweep.yaml holding this very spec is the first of its two
    writes."""
    out = Path(out)
    if out.exists():
        entries = list(out.iterdir())
        half_made = [p for p in entries if p.is_file() and (
            is_temporary(p.name, "sweep.yaml") or is_temporary(p.name, "plan.json"))]
        rest = [p for p in entries if p not in half_made]
        own_spec = len(rest) == 1 and rest[0].name == "sweep.yaml" and rest[0].is_file() \
            and rest[0].read_text() == spec_text
        if rest and not own_spec:
            raise SpecError(f"{out} exists and is not a sweep directory (no plan.json); "
                            f"choose an empty or new --out")
        for p in half_made:
            p.unlink()
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "sweep.yaml", spec_text)
    atomic_write(out / "plan.json", json.dumps(plan_json, indent=2) + "\n")


# ---------------------------------------------------------------------------------------
# work units: what a backend runs


@dataclass(frozen=True)
class Task:
    """A unit of work: RunSpecs trained as one batch (see `pglab.training.train_batch`) and
    their run directories."""

    specs: tuple[Any, ...]
    run_dirs: tuple[Path, ...]
    steps: int

    @property
    def label(self) -> str:
        s = self.specs[0]
        points = s.out.name if len(self.specs) == 1 else f"{len(self.specs)} grid points"
        return f"{s.out.parent.parent.name}/{s.env_id}/{points} seeds " \
               f"{','.join(map(str, s.seeds))}"


def tasks_of(plan: Plan, per_seed: bool, max_lanes: int = 1) -> list[Task]:
    """The plan's work units: one per seed (``per_seed``), or batches of grid points of one
    configuration and env that share compiled programs, up to ``max_lanes`` lanes (seeds ×
    grid points) each; a group with more seeds than that is a batch of its own."""
    from pglab.training.offpolicy import batch_key

    out = []
    if per_seed:
        for g in plan.groups:
            for seed in g.spec.seeds:
                spec = dataclasses.replace(g.spec, seeds=(seed,))
                out.append(Task((spec,), (g.spec.out / f"seed={seed}",), g.spec.loop.steps))
        return out
    batches: dict[tuple, list] = {}
    for g in plan.groups:
        key = (g.config, g.env, batch_key(g.spec))
        open_batch = batches.get(key)
        lanes = len(g.spec.seeds)
        if open_batch is None or sum(len(x.spec.seeds) for x in open_batch) + lanes > max_lanes:
            open_batch = batches[key] = []
            out.append(open_batch)
        open_batch.append(g)
    return [Task(tuple(g.spec for g in b), tuple(d for g in b for d in g.run_dirs),
                 b[0].spec.loop.steps) for b in out]



# Per-seed env steps per second measured on this project's 2-core machine (benchmarks/
# RESULTS.md), updates included, evaluation excluded; (64, 64) networks. Keys: (family,
# seeds trained together); the nearest smaller seed count is used for others.
RATES = {("off-policy", 1): 900.0, ("off-policy", 5): 300.0,
         ("on-policy", 1): 2500.0, ("on-policy", 5): 1200.0}
EVAL_STEPS_PER_SECOND = 4000.0
# Compiling a group's programs (each configuration and grid point compiles its own).
COMPILE_SECONDS = {"off-policy": 30.0, "on-policy": 15.0}


def estimate_seconds(plan: Plan, workers: int = 1, per_seed: bool = False,
                     max_lanes: int = 16) -> float:
    """Rough wall time of the plan on this machine: training steps at the measured rates of
    each work unit's lane count, evaluation episodes at their time limits and a compile per
    work unit (see `tasks_of`), spread over ``workers`` processes."""
    from pglab.agents import ALGORITHMS
    from pglab.envs import make_env

    limits: dict[str, int] = {}
    total = 0.0
    for task in tasks_of(plan, per_seed, max_lanes):
        spec = task.specs[0]
        fam = ALGORITHMS[spec.algo].family
        lanes = len(task.run_dirs)
        key = max((k for k in RATES if k[0] == fam and k[1] <= lanes), key=lambda k: k[1])
        if spec.env_id not in limits:
            try:
                env = make_env(spec.env_id)
                limits[spec.env_id] = int(env.spec.max_episode_steps or 1000)
                env.close()
            except ValueError:
                limits[spec.env_id] = 1000
        loop = spec.loop
        evals = math.ceil(loop.steps / loop.eval_every) + 1
        eval_steps = evals * loop.eval_episodes * limits[spec.env_id] * lanes
        total += loop.steps / RATES[key] + eval_steps / EVAL_STEPS_PER_SECOND + \
            COMPILE_SECONDS[fam]
    return total / max(1, workers)
