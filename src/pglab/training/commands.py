"""`pglab train` and `pglab eval`: configs (tyro dataclasses; field docstrings are --help)."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import tyro
import yaml

from pglab.config import apply_overrides, parse_assignments
from pglab.runtime import parse_cpu

AlgoName = Literal["ddpg", "td3", "sac", "td3-ald", "reinforce", "a2c", "npg", "trpo", "ppo",
                   "ppo-kl"]
PresetName = Literal["a", "b", "c", "d", "e"]


@dataclass(frozen=True)
class Train:
    """Train a deep agent; writes one run directory per seed (see README, "Run directories")."""

    algo: AlgoName | None = None
    """Algorithm (required unless --resume)."""
    env: str | None = None
    """Gymnasium env id, e.g. HalfCheetah-v5 (required unless --resume)."""
    out: Path | None = None
    """Run directory; with several seeds each goes to OUT/seed=S/."""
    steps: int | None = None
    """Env steps per seed (default 1 000 000)."""
    seed: int | None = None
    """One seed (default 0)."""
    seeds: tuple[int, ...] = ()
    """Several seeds, trained as one vmapped batch per process: with --cpu auto and several allowed CPUs, contiguous groups of them, one process per CPU (not with Python callbacks); otherwise all in one process. Same run directories either way; a seed's numbers differ between the two only by the rounding of batched kernels (another batch size)."""
    preset: PresetName | None = None
    """TD3-ALD paper configuration: a, b (with --algo td3) or c, d, e (with --algo td3-ald)."""
    config: Path | None = None
    """YAML file of settings: agent and loop fields (flat or under agent:/loop:), and any of algo, env, preset, steps, seeds."""
    set: tuple[str, ...] = ()
    """Overrides key=value, applied after --config, e.g. --set tau=0.001 actor_hidden=[64,64]."""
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
    cpu: str = "auto"
    """CPUs for training: auto (several --seeds and several allowed CPUs: one process per CPU, each training a contiguous group of the seeds pinned to its CPU; else the least busy CPU, plus an idle second one that steps the envs while TD3's critic-only updates run), one (one process on the least busy CPU only; use it when several trainings share the machine), none (unpinned; ~40% slower here), a CPU index N, or N,M (updates on N, envs on M). auto's groups give each seed the numbers of one process up to the rounding of batched kernels."""


def _load_yaml(path: Path) -> dict:
    try:
        text = path.read_text()
    except OSError as e:
        raise ValueError(f"--config {path}: cannot read ({e.strerror})") from None
    try:
        data = yaml.safe_load(text) or {}
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ValueError(f"--config {path}: invalid YAML{where}: "
                         f"{getattr(e, 'problem', e)}") from None
    if not isinstance(data, dict):
        raise ValueError(f"--config {path}: expected a mapping of settings, got "
                         f"{type(data).__name__}")
    return data


_TOP = ("algo", "env", "preset", "steps", "seed", "seeds")


def _split_settings(settings: dict, agent_cfg: Any, loop_cfg: Any) -> tuple[dict, dict]:
    agent_fields = {f.name for f in dataclasses.fields(agent_cfg)}
    loop_fields = {f.name for f in dataclasses.fields(loop_cfg)}
    agent, loop = {}, {}
    for key, value in settings.items():
        if key in ("agent", "loop") and isinstance(value, dict):
            (agent if key == "agent" else loop).update(value)
            continue
        section, _, name = key.rpartition(".")
        if section == "agent" or (not section and name in agent_fields):
            agent[name] = value
        elif section == "loop" or (not section and name in loop_fields):
            loop[name] = value
        else:
            # Unknown: let apply_overrides name the closest field of either config.
            agent[key] = value
    return agent, loop


def resolve_configs(algo: str, preset: str | None, layers: list[tuple[str, dict]]
                    ) -> tuple[Any, Any]:
    """The validated (agent, loop) configs of ``algo``/``preset`` with each layer of settings
    applied in turn; a layer is (source name for messages, {key: value}) with flat keys,
    ``agent.``/``loop.`` prefixes or ``agent:``/``loop:`` sub-mappings."""
    from pglab.agents import agent_config
    from pglab.training.offpolicy import default_loop_config

    agent = agent_config(algo, preset)
    loop = default_loop_config(algo)
    for source, settings in layers:
        a, l = _split_settings(settings, agent, loop)
        try:
            agent = apply_overrides(agent, a, source=source)
        except ValueError as e:
            if "unknown key" in str(e) and a:
                loop_names = {f.name for f in dataclasses.fields(loop)}
                raise ValueError(f"{e} (loop settings: {', '.join(sorted(loop_names))})") \
                    from None
            raise
        loop = apply_overrides(loop, l, source=source)
    return agent, loop


def build_spec(cfg: Train, settings: dict | None = None):
    """Resolve CLI options, YAML, ``settings`` (the Python API's ``config`` dict) and --set
    into a validated `RunSpec`."""
    from pglab.training.offpolicy import RunSpec

    if cfg.resume:
        return resume_spec(cfg)
    file_settings = _load_yaml(cfg.config) if cfg.config else {}
    file_settings.update(settings or {})
    top = {k: file_settings.pop(k) for k in _TOP if k in file_settings}
    algo = cfg.algo or top.get("algo")
    env = cfg.env or top.get("env")
    preset = cfg.preset or top.get("preset")
    if algo is None:
        raise ValueError("--algo is required (ddpg, td3, sac, td3-ald, reinforce, a2c, npg, "
                         "trpo, ppo or ppo-kl)")
    if env is None:
        raise ValueError("--env is required, e.g. --env HalfCheetah-v5")
    if cfg.out is None:
        raise ValueError("--out is required: the run directory to write")
    if cfg.seed is not None and cfg.seeds:
        raise ValueError("give either --seed S or --seeds S1 S2 ..., not both")
    seeds = tuple(cfg.seeds) if cfg.seeds else (
        (cfg.seed,) if cfg.seed is not None else tuple(np.atleast_1d(top.get("seeds", top.get(
            "seed", 0))).tolist()))
    agent, loop = resolve_configs(algo, preset, [("--config" if cfg.config else "config",
                                                  file_settings),
                                                 ("--set", parse_assignments(cfg.set))])
    loop_changes = {k: v for k, v in (("steps", cfg.steps or top.get("steps")),
                                      ("eval_every", cfg.eval_every),
                                      ("eval_episodes", cfg.eval_episodes)) if v is not None}
    loop = apply_overrides(loop, loop_changes, source="option")
    return RunSpec(algo=algo, env_id=env, seeds=seeds, out=cfg.out, agent=agent, loop=loop,
                   preset=preset, tensorboard=cfg.tensorboard, cpu=parse_cpu(cfg.cpu))


def resume_spec(cfg: Train):
    from pglab.agents import agent_config
    from pglab.training.offpolicy import RunSpec, default_loop_config
    from pglab.training.rundir import read_json

    if cfg.out is None:
        raise ValueError("--resume needs --out, the run directory to continue")
    out = Path(cfg.out)
    if (out / "config.json").exists():
        configs, seed_dirs = [read_json(out / "config.json")], False
    else:
        configs = [read_json(p) for p in sorted(out.glob("seed=*/config.json"))]
        seed_dirs = True
    if not configs:
        raise ValueError(f"--resume: {out} holds no run (no config.json, no seed=*/config.json)")
    first = configs[0]
    base = agent_config(first["algo"], first.get("preset"))
    agent = apply_overrides(base, first["agent"], source=f"{out}/config.json")
    loop = apply_overrides(default_loop_config(first["algo"]), {**first["loop"], "steps": cfg.steps or first["steps"]},
                           source=f"{out}/config.json")
    seeds = tuple(sorted(int(c["seed"]) for c in configs))
    return RunSpec(algo=first["algo"], env_id=first["env_id"], seeds=seeds, out=out,
                   agent=agent, loop=loop, preset=first.get("preset"), seed_dirs=seed_dirs,
                   tensorboard=cfg.tensorboard, cpu=parse_cpu(cfg.cpu))


def train(cfg: Train) -> int:
    from rich.console import Console

    from pglab.api import run_spec

    console = Console(stderr=True)
    for run in run_spec(build_spec(cfg), quiet=cfg.quiet):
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


def load_agent_state(progs: Any, ckpt: Path) -> Any:
    """The checkpointed agent state of one seed, as a batch of one raw state."""
    import jax

    from pglab.training.checkpoint import load_pytree

    template = progs.init_states([0])
    state, _ = load_pytree(progs.typed(jax.tree_util.tree_map(lambda x: x[0], template)),
                           ckpt / "agent.npz")
    return jax.tree_util.tree_map(lambda x: x[None], progs.raw(state))


def evaluate_run(cfg: Eval) -> int:
    from pglab.api import evaluate, load_policy
    from pglab.envs import make_env

    if cfg.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {cfg.episodes}")
    policy = load_policy(cfg.run_dir)
    spec = resume_spec(Train(out=cfg.run_dir, resume=True, cpu="none"))
    if cfg.video is not None:
        try:
            import imageio.v2 as imageio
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
        writer = imageio.get_writer(str(cfg.video), fps=env.metadata.get("render_fps", 30))
        for frame in frames:
            writer.append_data(frame)
        writer.close()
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
