"""The off-policy host loop: N seeds of one config in one process, one compiled update.

Per env step the host steps every seed's env, stores the transitions in each seed's replay
buffer, samples one minibatch per seed, and makes *one* call to a jitted, seed-vmapped
program that updates every agent and returns each seed's next collection action. All
randomness is per seed (agent keys, replay sampling, action noise, warm-up actions, env),
so seed s of a multi-seed run follows the same path as a single-seed run of s; only the
floating-point rounding of batched vs unbatched kernels can differ.

Order within a step (Fujimoto et al.'s `main.py`): act (uniformly random for the first
``random_steps`` steps, by default ``learning_starts``), step the env, store, then train
once ``t >= learning_starts``.
Evaluations run every ``eval_every`` steps (and at step 0) on separate envs whose episodes
are seeded with ``seed + eval_seed_offset`` at each evaluation, with the noiseless policy.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import functools
import json
import math
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from pglab.agents import ALGORITHMS, agent_config
from pglab.config import check_int, config_to_dict
from pglab.data import ReplayBuffer
from pglab.envs import (continuous_spec, freeze_obs_normalization, make_env,
                        obs_normalization_state, set_obs_normalization_state)
from pglab.exploration import rng_from_json, rng_state_to_json
from pglab.io import atomic_write
from pglab.progress import training_progress
from pglab.runtime import TrainingCPUs, training_cpus
from pglab.training.evaluation import evaluate
from pglab.training.checkpoint import (CheckpointError, load_pytree, resume_steps,
                                       save_pytree, tidy_checkpoints)
from pglab.training.lock import RunLocked
from pglab.training.callbacks import Stops, run_summary
from pglab.training.update_thread import Pending, update_calls
from pglab.training.rundir import (EVAL_COLUMNS, TRAIN_COLUMNS, CSVLog, claim_run_dir,
                                   read_json, save_checkpoint, versions, write_done)

__all__ = ["LoopConfig", "RunSpec", "TrainingDiverged", "train", "train_batch", "batch_key",
           "run_dirs", "evaluate"]


@dataclass(frozen=True)
class RunProtocol:
    """What every training loop shares: the budget, the evaluation protocol (the TD3-ALD
    paper's: every 10 000 steps over 10 episodes) and checkpointing."""

    steps: int = 1_000_000
    """Env steps per seed."""
    eval_every: int = 10_000
    """Env steps between evaluations (TD3-ALD paper: 10 000)."""
    eval_episodes: int = 10
    """Episodes per evaluation (TD3-ALD paper: 10)."""
    eval_seed_offset: int = 100
    """Evaluation episodes are seeded with seed + this (TD3's main.py uses 100)."""
    checkpoint_every: int = 0
    """Env steps between checkpoints; 0 means at every evaluation."""
    keep_checkpoints: int = 2
    """Newest checkpoints kept per run directory."""
    max_episode_steps: int | None = None
    """Override the env's time limit."""

    def __post_init__(self):
        check_int("steps", self.steps, 1)
        check_int("eval_every", self.eval_every, 1)
        check_int("eval_episodes", self.eval_episodes, 1)
        check_int("eval_seed_offset", self.eval_seed_offset, 0)
        check_int("checkpoint_every", self.checkpoint_every, 0)
        check_int("keep_checkpoints", self.keep_checkpoints, 1)
        if self.max_episode_steps is not None:
            check_int("max_episode_steps", self.max_episode_steps, 1)

    @property
    def checkpoint_interval(self) -> int:
        return self.checkpoint_every or self.eval_every


@dataclass(frozen=True)
class LoopConfig(RunProtocol):
    """Settings of the off-policy loop. Defaults: the TD3-ALD paper's evaluation protocol and
    the TD3 paper's loop (10 000 random warm-up steps as for HalfCheetah/Ant, 1e6 replay, one
    update per env step)."""

    learning_starts: int = 10_000
    """No updates for this many steps (TD3: 10k; 1k on small tasks)."""
    random_steps: int | None = None
    """Uniformly random actions for this many steps, then the (noisy) policy; None means
    learning_starts, TD3's coupling. 0: the policy acts from the first step, as in OpenAI
    Baselines' DDPG (no random warm-up)."""
    buffer_size: int = 1_000_000
    """Replay capacity in transitions."""
    train_freq: int = 1
    """Env steps between update phases."""
    gradient_steps: int = 1
    """Updates per update phase."""
    log_every: int = 1_000
    """Env steps between train.csv rows."""
    normalize_obs: bool = False
    """Running observation normalisation (gymnasium NormalizeObservation)."""

    def __post_init__(self):
        super().__post_init__()
        check_int("learning_starts", self.learning_starts, 0)
        if self.random_steps is not None:
            check_int("random_steps", self.random_steps, 0)
        check_int("buffer_size", self.buffer_size, 1)
        check_int("train_freq", self.train_freq, 1)
        check_int("gradient_steps", self.gradient_steps, 1)
        check_int("log_every", self.log_every, 1)

    @property
    def random_action_steps(self) -> int:
        return self.learning_starts if self.random_steps is None else self.random_steps


@dataclass(frozen=True)
class RunSpec:
    """One config on one env for one or more seeds."""

    algo: str
    env_id: str
    seeds: tuple[int, ...]
    out: Path
    agent: Any = None
    loop: Any = None
    """`LoopConfig` (off-policy) or `pglab.training.onpolicy.OnPolicyLoopConfig`; None: the
    family's defaults."""
    preset: str | None = None
    seed_dirs: bool | None = None
    """Put each seed in out/seed=S/; None means exactly when there are several seeds."""
    tensorboard: bool = False
    """Also write TensorBoard scalars to RUN/tensorboard/ (needs pip install 'pglab[tensorboard]')."""
    cpu: int | str | tuple[int, int] | None = "auto"
    """CPUs while training (see `pglab.runtime.training_cpus`): "auto" (the least busy CPU,
    plus an idle second one for the envs when the agent has critic-only updates), "one",
    "none"/None, a CPU index, or an (update, host) pair."""
    callbacks: tuple = ()
    """Callables told of each evaluation and log row (`pglab.training.callbacks`); True
    from one stops that seed's run cleanly. Not part of the run's identity."""

    def __post_init__(self):
        if self.algo not in ALGORITHMS:
            raise ValueError(f"unknown algorithm {self.algo!r}; choose one of "
                             f"{', '.join(ALGORITHMS)}")
        if not self.seeds:
            raise ValueError("seeds must name at least one seed")
        for s in self.seeds:
            check_int("seed", s, 0, 2 ** 31 - 1)
        if len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"seeds must be distinct, got {list(self.seeds)}")
        if self.agent is None:
            object.__setattr__(self, "agent", agent_config(self.algo, self.preset))
        if self.loop is None:
            object.__setattr__(self, "loop", default_loop_config(self.algo))
        object.__setattr__(self, "out", Path(self.out))

    def config_json(self, seed: int) -> dict:
        return {"algo": self.algo, "preset": self.preset, "env_id": self.env_id, "seed": seed,
                "steps": self.loop.steps, "agent": config_to_dict(self.agent),
                "loop": {k: v for k, v in config_to_dict(self.loop).items() if k != "steps"},
                "agent_type": type(self.agent).__name__, "versions": versions(),
                "created": datetime.now(timezone.utc).isoformat(timespec="seconds")}


def default_loop_config(algo: str) -> Any:
    if ALGORITHMS[algo].family == "on-policy":
        from pglab.training.onpolicy import OnPolicyLoopConfig
        return OnPolicyLoopConfig()
    return LoopConfig()


class TrainingDiverged(ValueError):
    """A loss or Q-value became NaN or infinite."""


def run_dirs(spec: RunSpec) -> list[Path]:
    """The run directory of each seed: ``out`` alone, or ``out/seed=S`` for several seeds."""
    per_seed = len(spec.seeds) > 1 if spec.seed_dirs is None else spec.seed_dirs
    return [spec.out / f"seed={s}" if per_seed else spec.out for s in spec.seeds]


# ---------------------------------------------------------------------------------------
# compiled programs, shared by every run of the same agent config and dimensions


def key_codec(init) -> tuple[Any, Any]:
    """(raw, typed): swap every typed PRNG key of ``init``'s state for its key data and back."""
    shapes = jax.eval_shape(init, jax.random.key(0))
    leaves, treedef = jax.tree_util.tree_flatten(shapes)
    is_key = [jnp.issubdtype(x.dtype, jax.dtypes.prng_key) for x in leaves]
    impls = [jax.random.key_impl(jax.random.key(0)) if k else None for k in is_key]

    def raw(tree):
        return jax.tree_util.tree_unflatten(treedef, [
            jax.random.key_data(x) if k else x
            for x, k in zip(treedef.flatten_up_to(tree), is_key)])

    def typed(tree):
        return jax.tree_util.tree_unflatten(treedef, [
            jax.random.wrap_key_data(x, impl=impl) if k else x
            for x, k, impl in zip(treedef.flatten_up_to(tree), is_key, impls)])

    return raw, typed


class Programs:
    """The jitted, seed-vmapped functions of one agent.

    Between calls the loop holds the *raw* state: every typed PRNG key replaced by its key
    data (uint32). Typed keys are Python-level array wrappers that send each call through
    jit's slow Python path; raw leaves keep the C++ fast path, which is measurable at one
    call per env step. `typed`/`raw` convert for checkpoints and inspection.
    """

    def __init__(self, algo: str, cfg: Any, obs_dim: int, act_dim: int):
        agent = ALGORITHMS[algo].make(cfg, obs_dim, act_dim)
        self.agent = agent
        raw, typed = key_codec(agent.init)
        self.raw, self.typed = raw, typed
        self.init = jax.jit(jax.vmap(
            lambda seed, hyper: raw(agent.init(jax.random.key(seed), hyper))))
        self.act = jax.jit(jax.vmap(lambda state, obs: agent.act(typed(state), obs)))

        o, a = obs_dim, act_dim

        def unpack(packed):
            # Columns of ReplayBuffer.sample_packed: obs | action | reward | next_obs | term.
            return {"obs": packed[..., :o], "action": packed[..., o:o + a],
                    "reward": packed[..., o + a], "next_obs": packed[..., o + a + 1:2 * o + a + 1],
                    "terminated": packed[..., -1] > 0.5}

        def updates(state, batch, actor_flags):
            metrics: dict = {}
            for i, flag in enumerate(actor_flags):
                state, m = agent.update(state, jax.tree_util.tree_map(lambda x: x[i], batch),
                                        flag)
                metrics.update(m)
            return state, metrics

        # States are donated: the loop always replaces them, and reusing their buffers
        # saves an allocation of every parameter and moment per step.
        # `adapt` is traced (a lax.cond outside the seed batch stays a cond), so parameter
        # noise adds no compiled variants; `actor_flags` is static: it changes the work.
        @functools.partial(jax.jit, static_argnames=("actor_flags",), donate_argnums=0)
        def step(states, packed, next_obs, done, actor_flags: tuple[bool, ...], adapt):
            batch = None if packed is None else unpack(packed)

            def one(state, batch, obs, done, adapt, any_done):
                state, metrics = updates(typed(state), batch, actor_flags)
                if agent.uses_param_noise and batch is not None:
                    state = jax.lax.cond(
                        adapt, lambda s: agent.adapt_exploration(s, batch["obs"][0])[0],
                        lambda s: s, state)
                    metrics.update(agent.exploration_metrics(state))
                if agent.uses_param_noise:
                    # Drawing a perturbation costs a full actor's worth of normals: only on
                    # steps where some seed's episode ended (an unbatched predicate).
                    state = jax.lax.cond(any_done, lambda s: agent.on_episode_start(s, done),
                                         lambda s: s, state)
                state, action = agent.explore(state, obs)
                return raw(state), action, metrics
            return jax.vmap(one, in_axes=(0, 0, 0, 0, None, None))(
                states, batch, next_obs, done, adapt, jnp.any(done))

        self.step = step

        # The split form of a critic-only step (`Agent.critic_step_keeps_policy`): the next
        # collection action first, from a state the update leaves unchanged in every field
        # `explore` reads, then the update alone, which the loop may run on its update
        # thread while the host steps the envs with that action (`update_thread`).
        self.explore_action = jax.jit(jax.vmap(
            lambda state, obs: agent.explore(typed(state), obs)[1]))

        @functools.partial(jax.jit, static_argnames=("actor_flags",), donate_argnums=0)
        def critic_step(states, packed, actor_flags: tuple[bool, ...]):
            assert not any(actor_flags)

            def one(state, batch):
                state, metrics = updates(typed(state), batch, actor_flags)
                metrics.update(agent.exploration_metrics(state))
                return raw(state), metrics
            return jax.vmap(one)(states, unpack(packed))

        self.critic_step = critic_step

    def init_states(self, seeds: Sequence[int], configs: Sequence[Any] | None = None) -> Any:
        """Fresh raw states of seeds[i] with configs[i]'s traced hyperparameters (default:
        the shared config's), stacked."""
        configs = [self.agent.config] * len(seeds) if configs is None else configs
        hyper = stack_lanes([self.agent.hyper(c) for c in configs])
        return self.init(jnp.asarray(seeds, jnp.uint32), hyper)


def programs(algo: str, cfg: Any, obs_dim: int, act_dim: int) -> Programs:
    """The compiled programs for ``cfg``, shared by every config that differs from it only in
    the agent's traced fields (a sweep's grid points): their values live in the state."""
    return _programs(algo, shared_config(algo, cfg), obs_dim, act_dim)


def shared_config(algo: str, cfg: Any) -> Any:
    """``cfg`` with its traced fields reset to the algorithm's defaults."""
    entry = ALGORITHMS[algo]
    default = entry.default_config()
    return dataclasses.replace(cfg, **{f: getattr(default, f) for f in entry.traced})


@functools.lru_cache(maxsize=8)
def _programs(algo: str, cfg: Any, obs_dim: int, act_dim: int) -> Programs:
    return Programs(algo, cfg, obs_dim, act_dim)


def index_lane(tree: Any, i: int) -> Any:
    return jax.tree_util.tree_map(lambda x: x[i], tree)


def stack_lanes(trees: Sequence[Any]) -> Any:
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *trees)


# ---------------------------------------------------------------------------------------
# per-seed host state


class Lane:
    """What the host keeps for one seed: envs, buffer, noise, counters, logs."""

    def __init__(self, spec: RunSpec, seed: int, run_dir: Path, agent):
        loop = spec.loop
        self.seed, self.run_dir = seed, run_dir
        self.env = make_env(spec.env_id, seed, normalize_obs=loop.normalize_obs,
                            max_episode_steps=loop.max_episode_steps)
        self.spec = continuous_spec(self.env, spec.algo.upper())
        self.eval_env = make_env(spec.env_id, seed + loop.eval_seed_offset,
                                 normalize_obs=loop.normalize_obs,
                                 max_episode_steps=loop.max_episode_steps)
        self.buffer = ReplayBuffer(self.spec.obs_dim, self.spec.act_dim,
                                   loop.buffer_size, seed=seed)
        self.noise = agent.action_noise(seed + 1, spec.agent)
        self.rng = np.random.default_rng([seed, 2])   # warm-up actions
        self.obs, _ = self.env.reset(seed=seed)
        self.episodes = 0
        self.recent_returns: collections.deque = collections.deque(maxlen=10)
        self.recent_lengths: collections.deque = collections.deque(maxlen=10)
        self.low = self.spec.act_low.astype(np.float64)
        self.half_range = (self.spec.act_high.astype(np.float64) - self.low) / 2.0
        self.eval_log = CSVLog(run_dir / "eval.csv", EVAL_COLUMNS)
        self.train_log = CSVLog(run_dir / "train.csv", TRAIN_COLUMNS)
        self.resumed_fresh_episode = False

    def to_env(self, action: np.ndarray) -> np.ndarray:
        return (self.low + (action.astype(np.float64) + 1.0) * self.half_range).astype(
            self.env.action_space.dtype)

    def step(self, action: np.ndarray) -> bool:
        """Step with a normalised action, store the transition; True if an episode ended."""
        next_obs, reward, terminated, truncated, info = self.env.step(self.to_env(action))
        self.buffer.add(self.obs, action, reward, next_obs, terminated, truncated)
        if terminated or truncated:
            self.episodes += 1
            if "episode" in info:
                self.recent_returns.append(float(info["episode"]["r"]))
                self.recent_lengths.append(int(info["episode"]["l"]))
            self.obs, _ = self.env.reset()
            if self.noise is not None:
                self.noise.reset()
            return True
        self.obs = next_obs
        return False

    def prepare_eval(self) -> None:
        """Give the evaluation env the training env's normalisation statistics, frozen."""
        norm = obs_normalization_state(self.env)
        if norm is not None:
            set_obs_normalization_state(self.eval_env, norm)
            freeze_obs_normalization(self.eval_env, True)

    @staticmethod
    def eval_obs(obs: np.ndarray) -> np.ndarray:
        return obs  # the eval env's own wrapper normalises

    # -- checkpoint state of the host side ------------------------------------------------

    def host_state(self) -> dict:
        from pglab.envs.state import env_state
        noise = None
        if self.noise is not None:
            noise = {k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v)
                     for k, v in self.noise.state_dict().items()}
        return {"obs": np.asarray(self.obs, np.float64).tolist(), "episodes": self.episodes,
                "recent_returns": list(self.recent_returns),
                "recent_lengths": list(self.recent_lengths),
                "warmup_rng": rng_state_to_json(self.rng), "noise": noise,
                "env_state": env_state(self.env),
                "obs_normalization": norm_to_json(obs_normalization_state(self.env))}

    def load_host_state(self, d: dict, step: int) -> None:
        from pglab.envs.state import restore_env_state
        self.episodes = int(d["episodes"])
        self.recent_returns.extend(d["recent_returns"])
        self.recent_lengths.extend(d["recent_lengths"])
        self.rng = rng_from_json(d["warmup_rng"])
        if self.noise is not None and d["noise"] is not None:
            self.noise.load_state_dict({k: (np.asarray(v) if isinstance(v, list) else v)
                                        for k, v in d["noise"].items()})
        if d["obs_normalization"] is not None:
            set_obs_normalization_state(self.env, norm_from_json(d["obs_normalization"]))
        if d["env_state"] is not None:
            restore_env_state(self.env, d["env_state"])
            self.obs = np.asarray(d["obs"], dtype=self.env.observation_space.dtype)
        else:
            # The env cannot be restored mid-episode: start a fresh, deterministically seeded
            # episode. The stored transitions and the agent are exact; only the unfinished
            # episode is lost (recorded in the run's train.csv as a jump in `episodes`).
            self.obs, _ = self.env.reset(seed=int(self.seed * 1_000_003 + step) % 2 ** 31)
            if self.noise is not None:
                self.noise.reset()
            self.resumed_fresh_episode = True


def norm_to_json(state: dict | None) -> dict | None:
    if state is None:
        return None
    return {k: {"dtype": str(np.asarray(v).dtype), "value": np.asarray(v).tolist()}
            for k, v in state.items()}


def norm_from_json(d: dict) -> dict:
    return {k: np.asarray(v["value"], dtype=v["dtype"]) for k, v in d.items()}


# ---------------------------------------------------------------------------------------
# evaluation


# ---------------------------------------------------------------------------------------
# the loop


def _check_finite(metrics: dict, step: int, lanes: Sequence[Lane]) -> None:
    for name, values in metrics.items():
        values = np.asarray(values)
        for i, lane in enumerate(lanes):
            if not np.isfinite(values[i]):
                raise TrainingDiverged(
                    f"{name} became {values[i]} at step {step} for seed {lane.seed} "
                    f"({lane.run_dir}); the run stopped and its last checkpoint is kept. "
                    f"Lower the learning rates, check the env's reward scale, or resume "
                    f"with other settings in a new --out")


def tensorboard_writers(lanes: Sequence[Lane]) -> list:
    try:
        from tensorboardX import SummaryWriter
    except ImportError:
        raise ValueError("--tensorboard needs the TensorBoard extra: pip install "
                         "'pglab[tensorboard]' (tensorboardX); CSV logs are always written"
                         ) from None
    return [SummaryWriter(str(lane.run_dir / "tensorboard")) for lane in lanes]


def train(spec: RunSpec, quiet: bool = False) -> list[dict]:
    """Train every seed of ``spec`` to ``spec.loop.steps``, resuming what exists on disk.

    Returns one summary per seed (the contents of its done.json).
    """
    return train_batch([spec], quiet)[0]


def batch_key(spec: RunSpec) -> tuple:
    """Specs with equal keys can train as one batch: same algorithm, env, loop and compiled
    programs (their agent configs differ at most in the traced fields)."""
    return (spec.algo, spec.env_id, spec.loop, shared_config(spec.algo, spec.agent),
            spec.tensorboard, spec.cpu)


def train_batch(specs: Sequence[RunSpec], quiet: bool = False) -> list[list[dict]]:
    """Train several specs as one vmapped batch of lanes (seeds × specs), one compiled step.

    The specs must share a `batch_key`; a sweep passes the grid points of one configuration
    and env. Each lane follows its own config, seed and run directory exactly as a separate
    run would (up to the rounding of batched kernels). Returns each spec's summaries.
    """
    if not specs:
        return []
    keys = {batch_key(s) for s in specs}
    if len(keys) > 1:
        raise ValueError("train_batch needs specs that differ only in traced agent fields "
                         f"({', '.join(ALGORITHMS[specs[0].algo].traced) or 'none'}) and "
                         "their seeds and directories")
    cpu = specs[0].cpu
    if cpu == "auto" and not ALGORITHMS[specs[0].algo].host_overlap(specs[0].agent):
        cpu = "one"   # no update runs beside the envs: a second CPU would only add hand-offs
    with training_cpus(cpu) as cpus:
        return _train(list(specs), quiet, cpus)


def _train(specs: list[RunSpec], quiet: bool, cpus: TrainingCPUs) -> list[list[dict]]:
    spec = specs[0]
    if spec.tensorboard:
        tensorboard_writers([])  # a missing extra fails before anything is written
    # Validate the env and the agent before any run directory is created.
    probe = make_env(spec.env_id, spec.seeds[0])
    env_spec = continuous_spec(probe, spec.algo.upper())
    probe.close()
    with update_calls(cpus) as call:
        return train_pending([(s, run_dirs(s)) for s in specs], lambda members, start:
                             _train_group(members, start, env_spec, quiet, call))


Member = tuple[Any, int, Path]
"""(spec, seed, run directory) of one lane."""


def train_pending(entries: Sequence[tuple[Any, list[Path]]],
                  train_group: Callable[[list[Member], int], list[dict]]
                  ) -> list[list[dict]]:
    """Claim every run directory of every (spec, dirs) entry (`claim_run_dir`: its lock is
    held until training ends), skip the finished ones, and train the rest with
    ``train_group(members, start)`` from the verified checkpoint `resume_steps` picks: lanes
    resumed from the same step train together (one vmapped group), different steps as
    separate groups. A run that another process is training is left to it: the others
    train, then `RunLocked` names it. Returns each entry's summaries, one per seed, in seed
    order."""
    summaries: dict[tuple[int, int], dict] = {}
    groups: dict[int, list[Member]] = collections.defaultdict(list)
    owner: dict[Path, int] = {}
    pending: list[Member] = []
    locked: list[str] = []
    with contextlib.ExitStack() as held:
        for e, (spec, dirs) in enumerate(entries):
            for seed, d in zip(spec.seeds, dirs):
                try:
                    status = held.enter_context(claim_run_dir(d, spec.config_json(seed)))
                except RunLocked as err:
                    locked.append(str(err))
                    continue
                if status == "done":
                    summaries[e, seed] = read_json(d / "done.json")
                    continue
                pending.append((spec, seed, d))
                owner[d] = e
        starts = resume_steps([d / "checkpoints" for _, _, d in pending])
        for member, start in zip(pending, starts):
            run_spec, _, d = member
            tidy_checkpoints(d / "checkpoints", start, run_spec.loop.keep_checkpoints)
            groups[start].append(member)
        for start in sorted(groups):
            members = groups[start]
            for (_, seed, d), summary in zip(members, train_group(members, start)):
                summaries[owner[d], seed] = summary
    if locked:
        raise RunLocked("; ".join(locked))
    return [[summaries[e, s] for s in spec.seeds] for e, (spec, _) in enumerate(entries)]


def _train_group(members: list[Member], start: int, env_spec, quiet: bool,
                 call: Callable[..., Pending]) -> list[dict]:
    spec = members[0][0]   # loop, env and shared config are common to the batch
    loop = spec.loop
    progs = programs(spec.algo, spec.agent, env_spec.obs_dim, env_spec.act_dim)
    agent = progs.agent
    lanes = [Lane(s, seed, d, agent) for s, seed, d in members]
    stops = Stops([s.callbacks for s, _, _ in members], [(d, seed) for _, seed, d in members])
    states = progs.init_states([lane.seed for lane in lanes], [s.agent for s, _, _ in members])
    update_count, elapsed0 = 0, 0.0
    pending_action = None
    if start == 0:
        # A run killed before its first checkpoint starts over: drop the rows it wrote.
        for lane in lanes:
            lane.eval_log.truncate_after(-1)
            lane.train_log.truncate_after(-1)
    if start > 0:
        template = progs.typed(index_lane(states, 0))
        loaded, metas = [], []
        for lane in lanes:
            ckpt = lane.run_dir / "checkpoints" / f"step_{start:09d}"
            state, meta = load_pytree(template, ckpt / "agent.npz")
            try:
                lane.buffer = ReplayBuffer.load(ckpt / "replay.npz")
                host = json.loads((ckpt / "loop.json").read_text())
            except (OSError, ValueError, KeyError) as e:
                raise CheckpointError(f"{ckpt}: damaged checkpoint ({e})") from e
            lane.load_host_state(host, start)
            lane.eval_log.truncate_after(start)
            lane.train_log.truncate_after(start)
            loaded.append(progs.raw(state))
            metas.append(host)
        states = stack_lanes(loaded)
        update_count = int(metas[0]["update_count"])
        elapsed0 = float(metas[0]["wall_time"])
        if metas[0]["pending_action"] is not None:
            pending_action = np.asarray([m["pending_action"] for m in metas], np.float32)
        if pending_action is not None and any(lane.resumed_fresh_episode for lane in lanes):
            # The stored actions were for observations of the lost episodes.
            fresh = jnp.asarray(np.stack([lane.obs for lane in lanes]), jnp.float32)
            states, action, _ = progs.step(states, None, fresh,
                                           jnp.ones(len(lanes), bool), (), np.bool_(False))
            pending_action = np.asarray(action)
    t_start = time.perf_counter()

    def wall() -> float:
        return elapsed0 + time.perf_counter() - t_start

    last_metrics: dict[str, Any] = {}
    last_eval = ["–"]
    writers = tensorboard_writers(lanes) if spec.tensorboard else [None] * len(lanes)

    def do_eval(step: int) -> None:
        results = evaluate(progs.act, states, lanes, loop.eval_episodes, loop.eval_seed_offset)
        for i, (lane, (mean, std, length)) in enumerate(zip(lanes, results)):
            if stops.live(i, step):
                row = {"step": step, "return_mean": mean, "return_std": std,
                       "episode_length_mean": length, "wall_time": wall()}
                lane.eval_log.append(row)
                stops.emit(i, "eval", step, row)
        for i, (w, (mean, _, length)) in enumerate(zip(writers, results)):
            if w is not None and stops.live(i, step):
                w.add_scalar("eval/return_mean", mean, step)
                w.add_scalar("eval/episode_length_mean", length, step)
                w.flush()
        last_eval[0] = f"{np.mean([r[0] for r in results]):.1f}"

    log_mark = [start, time.perf_counter()]

    def do_log(step: int) -> None:
        host = {k: np.asarray(v) for k, v in jax.device_get(last_metrics).items()}
        _check_finite(host, step, lanes)
        now = time.perf_counter()
        rate = (step - log_mark[0]) / max(now - log_mark[1], 1e-9)
        log_mark[:] = [step, now]
        for i, lane in enumerate(lanes):
            row = {"step": step, "episodes": lane.episodes,
                   "episode_return_mean": float(np.mean(lane.recent_returns))
                   if lane.recent_returns else None,
                   "episode_length_mean": float(np.mean(lane.recent_lengths))
                   if lane.recent_lengths else None,
                   "steps_per_second": rate, "wall_time": wall()}
            if lane.noise is not None:
                row["action_noise_sigma"] = float(np.mean(lane.noise.sigma))
            for k, v in host.items():
                if k in TRAIN_COLUMNS:
                    row[k] = float(v[i])
            if not stops.live(i, step):
                continue
            lane.train_log.append(row)
            stops.emit(i, "log", step, row)
            if writers[i] is not None:
                for k, v in row.items():
                    if k != "step" and v is not None:
                        writers[i].add_scalar(f"train/{k}", v, step)
    def do_checkpoint(step: int, only: Sequence[int] | None = None) -> None:
        # Never persist a diverged state: a resume would only diverge again.
        _check_finite({k: np.asarray(v) for k, v in jax.device_get(last_metrics).items()},
                      step, lanes)
        pend = pending_action
        for i, lane in enumerate(lanes):
            if not stops.live(i, step) or (only is not None and i not in only):
                continue
            host = {**lane.host_state(), "step": step, "update_count": update_count,
                    "wall_time": wall(),
                    "pending_action": None if pend is None else pend[i].tolist()}
            state_i = progs.typed(index_lane(states, i))
            save_checkpoint(lane.run_dir, step, {
                "agent.npz": lambda p, s=state_i: save_pytree(s, p, {"step": step}),
                "replay.npz": lane.buffer.save,
                "loop.json": lambda p, h=host: atomic_write(p, json.dumps(h)),
            }, loop.keep_checkpoints, (lane.eval_log, lane.train_log))

    if start == 0:
        do_eval(0)
    n_lanes, act_dim = len(lanes), env_spec.act_dim
    random_steps = loop.random_action_steps
    if pending_action is None and start >= random_steps:
        # No random warm-up: the policy chooses the very first action (of a fresh episode).
        obs0 = np.stack([lane.obs for lane in lanes]).astype(np.float32)
        states, action, _ = progs.step(states, None, obs0, np.ones(len(lanes), bool), (),
                                       np.bool_(False))
        pending_action = np.asarray(action)
    done_mask = np.zeros(n_lanes, bool)
    g, batch_size = loop.gradient_steps, spec.agent.batch_size
    # Two minibatch arrays, used in turn: an update may still be reading one while the host
    # samples the next into the other.
    packed_pair = [np.empty((n_lanes, g * batch_size, lanes[0].buffer.packed_width()),
                            np.float32) for _ in range(2)]
    in_flight: Pending | None = None   # a critic-only update running while the host steps

    def settle() -> None:
        nonlocal states, in_flight
        if in_flight is not None:
            states, metrics = in_flight.result()
            in_flight = None
            last_metrics.update(metrics)

    desc = f"{spec.algo} {spec.env_id} seeds {','.join(str(lane.seed) for lane in lanes)}"
    if len({id(s) for s, _, _ in members}) > 1:
        desc = f"{spec.algo} {spec.env_id} {len(lanes)} lanes"
    with training_progress(desc, loop.steps, start, quiet) as progress:
        for t in range(start, loop.steps):
            if t < random_steps or pending_action is None:
                actions = np.stack([lane.rng.uniform(-1.0, 1.0, act_dim) for lane in lanes]
                                   ).astype(np.float32)
            else:
                actions = pending_action
                if lanes[0].noise is not None:
                    actions = np.clip(actions + np.stack([lane.noise.sample() for lane in lanes]),
                                      -1.0, 1.0).astype(np.float32)
            for i, lane in enumerate(lanes):
                done_mask[i] = lane.step(actions[i])
            n = t + 1
            train_now = t >= loop.learning_starts and (t - loop.learning_starts) % \
                loop.train_freq == 0
            if train_now or (random_steps <= n < loop.steps):
                flags: tuple[bool, ...] = ()
                batch = None
                adapt = False
                if train_now:
                    flags = tuple((update_count + k + 1) % agent.policy_delay == 0
                                  for k in range(g))
                    packed = packed_pair[t % 2]
                    for i, lane in enumerate(lanes):
                        lane.buffer.sample_packed(g * batch_size, out=packed[i])
                    batch = packed.reshape(n_lanes, g, batch_size, -1)
                    adapt = agent.uses_param_noise and n % agent.adapt_every == 0
                    update_count += g
                # numpy, not jnp.asarray: jit converts numpy arguments on its C++ path,
                # while jnp.asarray is an eager op (~100 µs in jax 0.10) — per env step.
                next_obs = np.stack([lane.obs for lane in lanes]).astype(np.float32)
                settle()
                if train_now and agent.critic_step_keeps_policy and not any(flags) and not (
                        agent.uses_param_noise and (adapt or done_mask.any())):
                    # The update leaves the policy as it is: act first, and let the update
                    # run while the host steps the envs with that action.
                    pending_action = np.asarray(progs.explore_action(states, next_obs))
                    in_flight = call(progs.critic_step, states, batch, flags)
                else:
                    states, action, metrics = call(progs.step, states, batch, next_obs,
                                                   done_mask, flags, np.bool_(adapt)).result()
                    pending_action = np.asarray(action)
                    last_metrics.update(metrics)
            log_now, eval_now = n % loop.log_every == 0, n % loop.eval_every == 0
            checkpoint_now = n % loop.checkpoint_interval == 0
            if log_now or eval_now or checkpoint_now or n == loop.steps:
                settle()
            if log_now or n == loop.steps:
                do_log(n)
            if eval_now or n == loop.steps:
                do_eval(n)
            if checkpoint_now or n == loop.steps:
                do_checkpoint(n)
            newly = stops.newly_stopped()
            if newly and not (checkpoint_now or n == loop.steps):
                do_checkpoint(n, newly)
            for i in newly:
                write_done(lanes[i].run_dir, run_summary(
                    lanes[i], n, wall(), stopped_early=True, update_count=update_count))
            progress(n, eval=last_eval[0])
            if stops.all_stopped():
                break
    summaries = []
    for i, lane in enumerate(lanes):
        if stops.stopped[i] is not None:
            summary = read_json(lane.run_dir / "done.json")
        else:
            summary = run_summary(lane, loop.steps, wall(), update_count=update_count)
            write_done(lane.run_dir, summary)
        if writers[lanes.index(lane)] is not None:
            writers[lanes.index(lane)].close()
        lane.env.close()
        lane.eval_env.close()
        summaries.append(summary)
    return summaries

