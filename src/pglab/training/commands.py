"""`pglab train` and `pglab eval`: configs (tyro dataclasses; field docstrings are --help)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import tyro

from pglab.agents import ALGORITHMS, PRESETS
from pglab.hyperparams import SOURCES

# The registries are the one list of names; tyro shows these choices in --help.
AlgoName = Literal[tuple(ALGORITHMS)]  # type: ignore[valid-type]
PresetName = Literal[tuple(PRESETS)]  # type: ignore[valid-type]
HyperparamsName = Literal[tuple(SOURCES)]  # type: ignore[valid-type]


@dataclass(frozen=True)
class Train:
    """Train a deep agent; writes one run directory per seed (see README, "Run directories")."""

    algo: AlgoName | None = None
    """Algorithm (required unless --resume)."""
    env: str | None = None
    """Gymnasium env id, e.g. HalfCheetah-v5 (required unless --resume)."""
    out: Path | None = None
    """Run directory (required); with several seeds each goes to OUT/seed=S/."""
    steps: int | None = None
    """Env steps per seed (default 1 000 000)."""
    seed: int | None = None
    """One seed (default 0)."""
    seeds: tuple[int, ...] = ()
    """Several seeds, trained as one vmapped batch per process: with --cpu auto and several allowed CPUs, contiguous groups of them, one process per CPU (not with Python callbacks); otherwise all in one process. Same run directories either way; a seed's numbers differ between the two only by the rounding of batched kernels (another batch size)."""
    preset: PresetName | None = None
    """TD3-ALD paper configuration: a, b (with --algo td3) or c, d, e (with --algo td3-ald)."""
    hyperparams: HyperparamsName | None = None
    """Start from tuned settings for this algo and env (zoo: rl-baselines3-zoo's, for ppo, td3 and sac on MuJoCo and classic-control tasks; README lists them), applied before --config and --set, and recorded in config.json."""
    config: Path | None = None
    """YAML file of settings: agent and loop fields (flat or under agent:/loop:), and any of algo, env, preset, hyperparams, steps, seeds."""
    # Repeatable: `--set a=1 --set b=2` adds up as `--set a=1 b=2` does (a plain tuple
    # option would keep only the last flag's values, silently).
    set: tyro.conf.UseAppendAction[tuple[tuple[str, ...], ...]] = ()
    """Overrides key=value, applied after --config, e.g. --set tau=0.001 actor_hidden=[64,64]; repeatable, later ones win."""
    eval_every: int | None = None
    """Env steps between evaluations (default 10 000)."""
    eval_episodes: int | None = None
    """Episodes per evaluation (default 10)."""
    resume: bool = False
    """Continue the run(s) in --out with the options they were started with (--steps may grow)."""
    quiet: bool = False
    """No progress bar."""
    tensorboard: bool = False
    """Also write TensorBoard scalars to RUN/tensorboard/ (pip install 'pglab[tensorboard]')."""
    wandb: str | None = None
    """Also log to this Weights & Biases project: one W&B run per run directory (config.json as its config, the train.csv and eval.csv rows against the env step, the --video-every videos); a resumed run resumes its W&B run (RUN/wandb.json). W&B's own settings apply (WANDB_MODE=offline, WANDB_DIR). With --resume, default: the project the run was started with. Needs pip install 'pglab[wandb]'."""
    wandb_group: str | None = None
    """W&B group of the runs (default: the --out directory when it holds several seeds)."""
    video_every: int | None = None
    """Film the first episode of every N-th evaluation (the first one included) to RUN/videos/step_NNNNNNNNN.mp4, and to W&B with --wandb. With --resume, default: as the run was started. Needs pip install 'pglab[video]' (and an env that renders rgb_array frames)."""
    cpu: str = "auto"
    """CPUs for training: auto (several --seeds and several allowed CPUs: one process per CPU, each training a contiguous group of the seeds pinned to its CPU; else the least busy CPU), one (one process on the least busy CPU only; use it when several trainings share the machine), none (unpinned; ~40% slower here), a CPU index N, or N,M (TD3/TD3-ALD: envs on M while critic-only updates run on N; slower than one CPU on the machine pglab was measured on, see benchmarks/RESULTS.md). auto's groups give each seed the numbers of one process up to the rounding of batched kernels."""


def run_spec_of(cfg: Train) -> Any:
    """The validated `RunSpec` of ``pglab train``'s options (`pglab.settings`)."""
    from pglab.settings import build_run_spec, resume_run_spec

    if cfg.resume:
        return resume_run_spec(cfg.out, steps=cfg.steps, tensorboard=cfg.tensorboard,
                               cpu=cfg.cpu, wandb=cfg.wandb, wandb_group=cfg.wandb_group,
                               video_every=cfg.video_every)
    return build_run_spec(cfg.algo, cfg.env, out=cfg.out, steps=cfg.steps, seed=cfg.seed,
                          seeds=cfg.seeds, preset=cfg.preset, config_file=cfg.config,
                          assignments=tuple(a for group in cfg.set for a in group), eval_every=cfg.eval_every,
                          eval_episodes=cfg.eval_episodes, tensorboard=cfg.tensorboard,
                          cpu=cfg.cpu, hyperparams=cfg.hyperparams, wandb=cfg.wandb,
                          wandb_group=cfg.wandb_group, video_every=cfg.video_every)


def train(cfg: Train) -> int:
    from rich.console import Console

    from pglab.api import run_spec
    from pglab.settings import idle_warmup

    console = Console(stderr=True)
    spec = run_spec_of(cfg)
    idle = idle_warmup(spec.loop)
    if idle is not None:
        console.print(f"pglab train: warning: {idle}", highlight=False, markup=False,
                      soft_wrap=True)
    for run in run_spec(spec, quiet=cfg.quiet):
        s = run.summary or {}
        console.print(f"{run.dir}: step {s.get('step')}, final eval return "
                      f"{s.get('final_return_mean', float('nan')):.2f}", highlight=False)
    return 0


@dataclass(frozen=True)
class Eval:
    """Evaluate the newest checkpoint of a run directory with the noiseless policy."""

    run_dir: tyro.conf.Positional[Path]
    """A run directory written by `pglab train` (the one holding config.json)."""
    episodes: int = 10
    """Episodes to run."""
    seed: int | None = None
    """Seed of the first episode (default: the run's seed + its eval_seed_offset)."""
    video: Path | None = None
    """Also write an MP4 of the first episode (needs pip install 'pglab[video]')."""
    json: bool = False
    """Print the result as JSON."""


def evaluate_run(cfg: Eval) -> int:
    from pglab.api import evaluate, load_policy
    from pglab.envs import make_env
    from pglab.settings import resume_run_spec

    if cfg.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {cfg.episodes}")
    policy = load_policy(cfg.run_dir)
    spec = resume_run_spec(cfg.run_dir, cpu="none")
    if cfg.video is not None:
        try:
            import imageio_ffmpeg  # noqa: F401 - pglab.training.tracking.write_video's
        except ImportError:
            raise ValueError("--video needs the rendering extra: pip install 'pglab[video]' "
                             "(imageio with ffmpeg)") from None
    env = make_env(spec.env_id, max_episode_steps=spec.loop.max_episode_steps,
                   render_mode="rgb_array" if cfg.video else None)
    seed = spec.seeds[0] + spec.loop.eval_seed_offset if cfg.seed is None else cfg.seed
    frames: list | None = [] if cfg.video else None
    try:
        stats = evaluate(policy, env, cfg.episodes, seed=seed, frames=frames)
    except Exception as e:  # noqa: BLE001 - a renderer failure is reported in one line
        if cfg.video is None:
            raise
        raise ValueError(f"rendering {spec.env_id} failed ({e}); MuJoCo needs an OpenGL "
                         f"backend: set MUJOCO_GL=egl or MUJOCO_GL=osmesa") from None
    finally:
        env.close()
    if cfg.video is not None:
        from pglab.training.tracking import write_video

        write_video(cfg.video, frames, env.metadata.get("render_fps") or 30)
    result = {"run_dir": str(cfg.run_dir), "checkpoint_step": policy.step,
              "episodes": cfg.episodes, "return_mean": stats["mean"],
              "return_std": stats["std"],
              "episode_length_mean": float(np.mean(stats["lengths"])),
              "returns": stats["returns"]}
    if cfg.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"{cfg.run_dir} @ step {policy.step}: return {result['return_mean']:.2f} ± "
              f"{result['return_std']:.2f} over {cfg.episodes} episodes "
              f"(mean length {result['episode_length_mean']:.1f})")
    return 0
