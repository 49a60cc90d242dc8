"""pglab's public Python API: train, load a trained policy, evaluate it.

    import pglab

    runs = pglab.train("td3", "Pendulum-v1", steps=5_000, seeds=[0, 1], out="runs/pendulum")
    policy = pglab.load_policy(runs[0].dir)
    action = policy(obs)                       # numpy in, numpy out, deterministic
    stats = pglab.evaluate(policy, "Pendulum-v1", episodes=10, seed=100)

`pglab train` and `pglab eval` are thin layers over these functions: the same options give
the same run directories (README, "Python API").
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from pglab.policy import DeterministicPredict, flatten_structured
from pglab.training.run import Run

__all__ = ["ConfigError", "Run", "Policy", "train", "load_policy", "evaluate",
           "list_algorithms", "list_presets", "default_config"]


class ConfigError(ValueError):
    """A configuration pglab cannot run: the message names the field and the allowed range."""


def list_algorithms() -> list[str]:
    """The names `train` accepts (``--algo``)."""
    from pglab.agents import ALGORITHMS

    return list(ALGORITHMS)


def list_presets() -> dict[str, str]:
    """The TD3-ALD paper's configurations: preset name → "algo: summary"."""
    from pglab.agents import PRESETS

    return {k: f"{p.algo}: {p.summary}" for k, p in PRESETS.items()}


def default_config(algo: str, preset: str | None = None) -> dict[str, dict]:
    """The defaults of ``algo`` (with ``preset`` applied): ``{"agent": {...}, "loop": {...}}``,
    every field `train`'s ``config`` accepts."""
    from pglab.agents import agent_config
    from pglab.config import config_to_dict
    from pglab.training.spec import default_loop_config

    try:
        agent = agent_config(algo, preset)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    return {"agent": config_to_dict(agent), "loop": config_to_dict(default_loop_config(algo))}


def run_spec(spec: Any, *, quiet: bool = False,
             callbacks: Iterable[Callable[[dict], bool | None]] = ()) -> list[Run]:
    """Train a built `RunSpec` (resuming or skipping finished seeds) and return its runs."""
    from pglab.training import train as run_training
    from pglab.training.spec import run_dirs

    callbacks = tuple(callbacks)
    if callbacks:
        spec = dataclasses.replace(spec, callbacks=callbacks)
    run_training(spec, quiet=quiet)
    return [Run(Path(d), int(s)) for d, s in zip(run_dirs(spec), spec.seeds)]


def train(algo: str, env: str, *, out: str | Path, steps: int | None = None,
          seeds: Sequence[int] | None = None, preset: str | None = None,
          hyperparams: str | None = None,
          config: Mapping[str, Any] | str | Path | None = None,
          eval_every: int | None = None, eval_episodes: int | None = None,
          callbacks: Iterable[Callable[[dict], bool | None]] = (), quiet: bool = False,
          tensorboard: bool = False, cpu: str = "auto",
          wandb: str | Mapping[str, Any] | None = None, video_every: int | None = None
          ) -> list[Run]:
    """Train ``algo`` on ``env`` for each seed; what ``pglab train`` does with these options.

    Args:
        algo: one of `list_algorithms()`.
        env: a gymnasium env id, e.g. ``"Hopper-v5"``, or a JAX-native ``jax:`` id, e.g.
            ``"jax:phys2d/CartPole-v1"``, on which an on-policy algorithm trains on the
            compiled loop (`pglab.training.compiled`; README, "JAX-native envs").
        out: the run directory; with several seeds each goes to ``out/seed=S/``.
        steps: env steps per seed (default 1 000 000).
        seeds: the seeds, trained together by one vmapped update (default ``[0]``); with
            ``cpu="auto"`` on several allowed CPUs, as per-core groups of such batches, one
            process each (same run directories).
        preset: a TD3-ALD paper configuration (`list_presets()`).
        hyperparams: ``"zoo"`` starts from the tuned settings of ``algo`` on ``env``
            (``--hyperparams``; `pglab.hyperparams`: rl-baselines3-zoo's, for ppo, td3 and
            sac), applied before ``config``; ``config.json`` records it.
        config: agent and loop settings — a dict (flat keys, ``agent.x``/``loop.x`` keys or
            ``agent:``/``loop:`` sub-mappings; `default_config` lists them) or the path of
            a YAML file of the same (``--config``).
        eval_every: evaluate every this many env steps (default 10 000).
        eval_episodes: episodes per evaluation (default 10).
        callbacks: callables ``f(event) -> bool | None`` told of each evaluation and log
            row: ``event = {"kind": "eval" | "log", "step", "row", "run"}``; returning True
            stops that seed's run cleanly (checkpoint, and ``done.json`` with
            ``stopped_early: true``, which a rerun leaves alone). Callbacks keep the
            training in this process (no per-core seed groups).
        quiet: no progress bar.
        tensorboard: also write TensorBoard scalars.
        wandb: also log to Weights & Biases (``--wandb``): a project name, or
            ``{"project": ..., "group": ...}``; one W&B run per seed, resumed with the run.
        video_every: film the first episode of every N-th evaluation to RUN/videos/
            (``--video-every``).
        cpu: CPU placement (``--cpu``: auto, one, none, N or N,M).

    Returns:
        One `Run` per seed, in seed order. A finished run is not retrained; an interrupted
        one resumes from its newest checkpoint.

    Raises:
        ConfigError: an invalid setting; the message names the field and allowed range.
    """
    import warnings

    from pglab.settings import build_run_spec, idle_warmup

    file, settings = (config, None) if isinstance(config, (str, Path)) else (None, config)
    try:
        spec = build_run_spec(algo, env, out=Path(out), steps=steps,
                              seeds=tuple(int(s) for s in seeds) if seeds is not None else (),
                              preset=preset, config_file=file, config=settings,
                              eval_every=eval_every, eval_episodes=eval_episodes,
                              tensorboard=tensorboard, cpu=cpu, hyperparams=hyperparams,
                              wandb=wandb, video_every=video_every)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    idle = idle_warmup(spec.loop)
    if idle is not None:
        warnings.warn(f"pglab.train({algo!r}, {env!r}): {idle}", stacklevel=2)
    return run_spec(spec, quiet=quiet, callbacks=callbacks)


# --------------------------------------------------------------------------- policies


class Policy(DeterministicPredict):
    """A trained policy: the run's noiseless actor with its observation normalisation and
    action rescaling, exactly as evaluation applies them.

    ``policy(obs)`` takes one observation ``[o]`` or a batch ``[B, o]`` (numpy) and returns
    the action(s) in the env's action space, one jitted call per batch. For an env with a
    Dict or Tuple observation space it takes the env's own observations (a mapping or a
    tuple, one or a vector env's batch) or the flat vector (`pglab.policy`, "Structured
    observations").
    """

    def __init__(self, run_dir: Path, step: int, algo: str, env_id: str, discrete: bool,
                 act: Callable[[np.ndarray], np.ndarray], preprocess, postprocess,
                 one_hot: tuple[int, int] | None = None, flatten: dict | None = None):
        self.run_dir, self.step, self.algo, self.env_id = run_dir, step, algo, env_id
        self.discrete = discrete
        self._act, self._pre, self._post = act, preprocess, postprocess
        # Discrete(n, start) observations are fed one-hot, as the on-policy loop does, and
        # Dict/Tuple ones flattened as the loops' envs flatten them.
        self._one_hot, self._flatten = one_hot, flatten

    def __call__(self, obs: Any) -> np.ndarray:
        structured = flatten_structured(self._flatten, obs)
        if structured is not None:
            batch, single = structured
        elif self._one_hot is not None:
            x = np.asarray(obs, np.int64)
            single = x.ndim == 0
            n, start = self._one_hot
            batch = np.eye(n)[np.atleast_1d(x) - start]
        else:
            x = np.asarray(obs, np.float64)
            single = x.ndim == 1
            batch = np.atleast_2d(x)
        out = self._post(self._act(self._pre(batch)))
        return out[0] if single else out

    def __repr__(self) -> str:
        return f"Policy({self.algo} on {self.env_id}, {self.run_dir} @ step {self.step})"


def _checkpoint(run_dir: Path, step: int | None) -> tuple[int, Path]:
    from pglab.training.checkpoint import list_checkpoints

    found = list_checkpoints(run_dir / "checkpoints")
    if not found:
        raise ValueError(f"{run_dir} has no complete checkpoint yet")
    if step is None:
        return found[-1]
    for s, p in found:
        if s == step:
            return s, p
    raise ValueError(f"{run_dir} has no checkpoint at step {step}; it has "
                     f"{', '.join(str(s) for s, _ in found)}")


def _agent_state(progs: Any, ckpt: Path) -> Any:
    """The checkpointed agent state of one seed, as a batch of one raw state."""
    import jax

    from pglab.training.checkpoint import load_pytree

    template = progs.init_states([0])
    state, _ = load_pytree(progs.typed(jax.tree_util.tree_map(lambda x: x[0], template)),
                           ckpt / "agent.npz")
    return jax.tree_util.tree_map(lambda x: x[None], progs.raw(state))


def load_policy(run_dir: str | Path, step: int | None = None) -> Policy:
    """The noiseless policy of a run directory's newest checkpoint (or the one at ``step``).

    Raises:
        ValueError: not a run directory (a multi-seed ``out`` names its ``seed=S`` dirs), no
            checkpoint, or no checkpoint at ``step``.
    """
    import jax.numpy as jnp

    from pglab.agents import ALGORITHMS
    from pglab.settings import resume_run_spec
    from pglab.training.rundir import read_json

    run_dir = Path(run_dir)
    if not (run_dir / "config.json").exists():
        seeds = sorted(p.parent.name for p in run_dir.glob("seed=*/config.json"))
        if seeds:
            raise ValueError(f"{run_dir} holds several seeds ({', '.join(seeds)}); load one "
                             f"of its seed=S directories")
        raise ValueError(f"{run_dir} is not a pglab run directory (no config.json)")
    spec = resume_run_spec(run_dir, cpu="none")
    step, ckpt = _checkpoint(run_dir, step)
    host = read_json(ckpt / "loop.json")
    if ALGORITHMS[spec.algo].family == "on-policy":
        return _onpolicy(spec, run_dir, step, ckpt, host)
    from pglab.data import ObsNormalizer
    from pglab.data.normalize import norm_from_json
    from pglab.training.offpolicy import programs

    spaces = _spaces(run_dir, spec)
    dtype = np.dtype(spaces["action_dtype"])
    progs = programs(spec.algo, spec.agent, spaces["obs_dim"], spaces["act_dim"])
    states = _agent_state(progs, ckpt)
    norm = None
    if host.get("obs_normalization"):   # frozen, as the evaluation envs use it
        norm = ObsNormalizer.wrapper_compatible(spaces["obs_dim"])
        norm.set_moments(norm_from_json(host["obs_normalization"]))
    low = np.asarray(spaces["act_low"], np.float64)
    half = (np.asarray(spaces["act_high"], np.float64) - low) / 2

    def pre(obs: np.ndarray) -> np.ndarray:
        return np.asarray(obs, np.float32) if norm is None else norm(obs)

    def act(obs: np.ndarray) -> np.ndarray:
        return np.asarray(progs.act(states, jnp.asarray(obs[None])))[0]

    def post(a: np.ndarray) -> np.ndarray:
        return (low + (a.astype(np.float64) + 1.0) * half).astype(dtype)

    return Policy(run_dir, step, spec.algo, spec.env_id, False, act, pre, post,
                  flatten=spaces.get("flatten"))


def _onpolicy(spec: Any, run_dir: Path, step: int, ckpt: Path, host: dict) -> Policy:
    import jax.numpy as jnp

    from pglab.agents.onpolicy import ActionSpec
    from pglab.data import ObsNormalizer
    from pglab.training.onpolicy import programs

    spaces = _spaces(run_dir, spec)
    discrete, dtype = spaces["discrete"], np.dtype(spaces["action_dtype"])
    one_hot = None if spaces["one_hot"] is None else tuple(spaces["one_hot"])
    if not discrete:
        low, high = (np.asarray(spaces[k], np.float32) for k in ("act_low", "act_high"))
    progs = programs(spec.algo, spec.agent, spaces["obs_dim"],
                     ActionSpec(discrete, spaces["act_dim"]))
    states = _agent_state(progs, ckpt)
    norm = ObsNormalizer(spaces["obs_dim"], spec.agent.obs_clip,
                         spec.agent.on("obs_normalization"))
    norm.load_state_dict(host["obs_norm"])

    def pre(obs: np.ndarray) -> np.ndarray:
        return np.asarray(norm(obs.astype(np.float32)), np.float32)

    def act(obs: np.ndarray) -> np.ndarray:
        return np.asarray(progs.act(states, jnp.asarray(obs[None])))[0]

    def post(a: np.ndarray) -> np.ndarray:
        if discrete:
            return a.astype(np.int64)
        return np.clip(a, low, high).astype(dtype)

    return Policy(run_dir, step, spec.algo, spec.env_id, discrete, act, pre, post, one_hot,
                  spaces.get("flatten"))


def _spaces(run_dir: Path, spec: Any) -> dict:
    """The run's ``spaces.json``; a run started before pglab wrote it has its env made once
    to read the same facts."""
    from pglab.training.group import SPACES_NAME, spaces_record
    from pglab.training.rundir import read_json

    if (run_dir / SPACES_NAME).exists():
        return read_json(run_dir / SPACES_NAME)
    from gymnasium.wrappers import FlattenObservation

    from pglab.envs import make_env, policy_spec
    from pglab.envs.vector import one_hot_observations

    env = make_env(spec.env_id, max_episode_steps=spec.loop.max_episode_steps)
    one_hot = None
    if one_hot_observations(env):
        one_hot = (int(env.observation_space.n), int(env.observation_space.start))
        env = FlattenObservation(env)
    p = policy_spec(env, spec.algo.upper())
    dtype = env.action_space.dtype
    env.close()
    return spaces_record(p.obs_dim, p.act_dim, p.discrete, p.act_low, p.act_high, dtype,
                         one_hot, p.flatten)


def evaluate(policy: Policy | Callable[[np.ndarray], Any], env: str | Any, episodes: int = 10,
             seed: int | None = None, frames: list | None = None) -> dict[str, Any]:
    """Run ``episodes`` episodes of ``policy`` and return their statistics.

    Args:
        policy: a `Policy` (or any callable obs → action).
        env: a gymnasium env id (made as pglab's evaluation envs are) or an env instance.
        episodes: ≥ 1.
        seed: seed of the first episode's reset (later episodes continue its generator);
            None: unseeded.
        frames: if a list, the first episode's ``env.render()`` frames are appended to it
            (the env must have a render mode).

    Returns:
        ``{"mean", "std", "lengths", "returns", "episodes"}`` (``std`` over episodes, ddof 0).
    """
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    owned = isinstance(env, str)
    if owned:
        from pglab.envs import make_env

        max_steps = None
        if isinstance(policy, Policy):
            from pglab.training.rundir import read_json

            max_steps = read_json(policy.run_dir / "config.json")["loop"].get(
                "max_episode_steps")
        env = make_env(env, max_episode_steps=max_steps)
    returns, lengths = [], []
    try:
        obs, _ = env.reset(seed=seed)
        for ep in range(episodes):
            total, length, done = 0.0, 0, False
            while not done:
                if frames is not None and ep == 0:
                    frames.append(env.render())
                action = policy(obs)
                if isinstance(policy, Policy) and policy.discrete:
                    action = int(action)
                obs, r, term, trunc, _ = env.step(action)
                total += float(r)
                length += 1
                done = bool(term or trunc)
            returns.append(total)
            lengths.append(length)
            obs, _ = env.reset()
    finally:
        if owned:
            env.close()
    return {"mean": float(np.mean(returns)), "std": float(np.std(returns)),
            "lengths": lengths, "returns": returns, "episodes": episodes}

