"""The off-policy host loop: N seeds of one config in one process, one compiled update.

Per vector step the host steps every seed's ``n_envs`` envs (`LoopConfig.n_envs`, a sync
vector env with SAME_STEP autoreset: an ended episode's transition keeps its real last
observation, so a truncated one bootstraps from it), stores their transitions in each
seed's replay buffer, samples ``gradient_steps`` minibatches per seed, and makes *one*
call to a jitted, seed-vmapped program that updates every agent and returns each seed's
next collection actions. The update-to-data ratio is ``gradient_steps / n_envs`` updates
per env step; the default, one env and one update, is Fujimoto et al.'s loop (and, to the
bit, this loop's numbers before n_envs existed). All randomness is per seed (agent keys,
replay sampling, action noise, warm-up actions, envs), so seed s of a multi-seed run
follows the same path as a single-seed run of s; only the floating-point rounding of
batched vs unbatched kernels can differ.

Order within a vector step (Fujimoto et al.'s `main.py`): act (uniformly random while the
step's first env step is below ``random_steps``, by default ``learning_starts``), step the
envs, store, then train once the step's last transition has index ``>= learning_starts``
(`OffPolicyGroup.step`). Budgets, warm-up and intervals count env steps; the budget rounds
up to whole vector steps, and a log row, evaluation or checkpoint happens at the vector
step that reaches a multiple of its interval.
Evaluations run every ``eval_every`` steps (and at step 0) on separate envs whose episodes
are seeded with ``seed + eval_seed_offset`` at each evaluation, with the noiseless policy.
Where the jitted calls run (one CPU, or an update thread beside the envs) is
`pglab.training.update_thread`'s business; the numbers are the same either way.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
from pathlib import Path
from typing import Any, Sequence

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.vector import AutoresetMode

from pglab.agents import ALGORITHMS
from pglab.data import ObsNormalizer, ReplayBuffer
from pglab.data.normalize import norm_from_json, norm_to_json
from pglab.envs import continuous_spec, make_env
from pglab.envs.state import env_state, restore_env_state
from pglab.envs.vector import true_next_obs
from pglab.exploration import rng_from_json, rng_state_to_json
from pglab.progress import training_progress
from pglab.training.checkpoint import CheckpointError
from pglab.training.group import (Member, RunGroup, checkpoint_files, host_metrics, index_lane,
                                  key_codec, load_checkpoints, require_tensorboard,
                                  spaces_record, stack_lanes, train_pending)
from pglab.training.rundir import EVAL_COLUMNS, TRAIN_COLUMNS, CSVLog
from pglab.training.spec import RunSpec, run_dirs
from pglab.training.update_thread import Updates, placed_updates

__all__ = ["train", "train_batch", "batch_key", "programs", "Programs", "shared_config",
           "Lane", "SubEnvNoise", "OffPolicyGroup"]


# ---------------------------------------------------------------------------------------
# compiled programs, shared by every run of the same agent config and dimensions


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
        # `explore` reads, then the update alone, which the loop may run beside the host
        # stepping the envs with that action (`pglab.training.update_thread.Updates.begin`).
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


# ---------------------------------------------------------------------------------------
# per-seed host state


class SubEnvNoise:
    """A lane's action noise: one process per sub-env (OU noise remembers its episode, so
    each sub-env's restarts with that sub-env's episodes)."""

    def __init__(self, processes: list):
        self.processes = processes

    @property
    def sigma(self) -> np.ndarray:
        return self.processes[0].sigma   # every sub-env follows the lane's config

    def sample(self) -> np.ndarray:
        """One noise vector per sub-env, [n_envs, act_dim]."""
        return np.stack([p.sample() for p in self.processes])

    def reset(self, i: int) -> None:
        self.processes[i].reset()

    def state_dict(self) -> list[dict]:
        return [{k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v)
                 for k, v in p.state_dict().items()} for p in self.processes]

    def load_state_dict(self, states: list[dict]) -> None:
        for p, d in zip(self.processes, states, strict=True):
            p.load_state_dict({k: (np.asarray(v) if isinstance(v, list) else v)
                               for k, v in d.items()})


class Lane:
    """What the host keeps for one seed: its ``n_envs`` envs (a SAME_STEP vector env of
    `make_env` envs), normaliser, buffer, noise, counters, logs. Observations and actions
    carry a sub-env axis, [n_envs, ...]."""

    def __init__(self, spec: RunSpec, seed: int, run_dir: Path, agent):
        loop = spec.loop
        self.seed, self.run_dir, self.n_envs = seed, run_dir, loop.n_envs
        # Sub-env i is make_env(env_id, seed + i), wrappers and all, reset with seed + i
        # (gymnasium's vector seeding): sub-env 0 is exactly a one-env run's env, and each
        # snapshots as one (`pglab.envs.state`). SAME_STEP: `true_next_obs` (as on-policy).
        self.vec = gymnasium.vector.SyncVectorEnv(
            [functools.partial(make_env, spec.env_id, seed + i,
                               max_episode_steps=loop.max_episode_steps)
             for i in range(self.n_envs)], autoreset_mode=AutoresetMode.SAME_STEP)
        self.spec = continuous_spec(self.vec.envs[0], spec.algo.upper())
        self.eval_env = make_env(spec.env_id, seed + loop.eval_seed_offset,
                                 max_episode_steps=loop.max_episode_steps,
                                 render_mode=spec.eval_render_mode)
        # Updated on every observation the envs return (resets too), as gymnasium's
        # NormalizeObservation was; None: raw observations.
        self.obs_norm = ObsNormalizer.wrapper_compatible(self.spec.obs_dim) \
            if loop.normalize_obs else None
        self.buffer = ReplayBuffer(self.spec.obs_dim, self.spec.act_dim,
                                   loop.buffer_size, seed=seed)
        # Sub-env 0's noise is seeded as a one-env run's; sub-env i's with [seed, 1, i], a
        # stream no other seed, sub-env or generator of the loop draws.
        noise = [agent.action_noise(seed + 1 if i == 0 else [seed, 1, i], spec.agent)
                 for i in range(self.n_envs)]
        self.noise = None if noise[0] is None else SubEnvNoise(noise)
        self.rng = np.random.default_rng([seed, 2])   # warm-up actions
        self.obs = self.observe(self.vec.reset(seed=seed)[0])
        self.episodes = 0
        self.recent_returns: collections.deque = collections.deque(maxlen=10)
        self.recent_lengths: collections.deque = collections.deque(maxlen=10)
        self.low = self.spec.act_low.astype(np.float64)
        self.half_range = (self.spec.act_high.astype(np.float64) - self.low) / 2.0
        self.act_dtype = self.vec.single_action_space.dtype
        self.eval_log = CSVLog(run_dir / "eval.csv", EVAL_COLUMNS)
        self.train_log = CSVLog(run_dir / "train.csv", TRAIN_COLUMNS)
        self.resumed_fresh_episode = False

    def observe(self, raw: np.ndarray) -> np.ndarray:
        """Observations the envs returned, [k, obs_dim], as the agent and the buffer see
        them."""
        if self.obs_norm is None:
            return raw
        self.obs_norm.update(raw)
        return self.obs_norm(raw)

    def to_env(self, action: np.ndarray) -> np.ndarray:
        return (self.low + (action.astype(np.float64) + 1.0) * self.half_range).astype(
            self.act_dtype)

    def random_actions(self) -> np.ndarray:
        """Uniform warm-up actions, [n_envs, act_dim] (a one-env run draws the same row)."""
        return self.rng.uniform(-1.0, 1.0, (self.n_envs, self.spec.act_dim))

    def step(self, action: np.ndarray) -> np.ndarray:
        """Step every sub-env with normalised actions [n_envs, act_dim] and store the n_envs
        transitions, in sub-env order; returns which sub-envs' episodes ended ([n_envs]:
        those have been reset, and their next action starts a new episode)."""
        raw_next, reward, terminated, truncated, info = self.vec.step(self.to_env(action))
        done = terminated | truncated
        # An ended episode's real last observation, not the next episode's first: a
        # truncated episode bootstraps from it (SAME_STEP autoreset keeps it in info).
        next_obs = self.observe(true_next_obs(raw_next, info, done))
        self.buffer.add_batch(self.obs, action, reward, next_obs, terminated, truncated)
        if done.any():
            final = info["final_info"]
            for i in np.flatnonzero(done):
                self.episodes += 1
                if "episode" in final and final["_episode"][i]:
                    self.recent_returns.append(float(final["episode"]["r"][i]))
                    self.recent_lengths.append(int(final["episode"]["l"][i]))
                if self.noise is not None:
                    self.noise.reset(i)
            next_obs = np.array(next_obs, copy=True)
            next_obs[done] = self.observe(raw_next[done])   # the new episodes' first
        self.obs = next_obs
        return done

    # -- evaluation (pglab.training.evaluation.EvalLane) ------------------------------------

    def prepare_eval(self) -> None:
        pass  # the normaliser is applied by eval_obs and not updated there

    def eval_obs(self, obs: np.ndarray) -> np.ndarray:
        return obs if self.obs_norm is None else self.obs_norm(obs)

    # -- checkpoint state of the host side ------------------------------------------------

    def host_state(self) -> dict:
        envs = [env_state(e) for e in self.vec.envs]
        return {"obs": np.asarray(self.obs, np.float64).tolist(), "episodes": self.episodes,
                "recent_returns": list(self.recent_returns),
                "recent_lengths": list(self.recent_lengths),
                "warmup_rng": rng_state_to_json(self.rng),
                "noise": None if self.noise is None else self.noise.state_dict(),
                "env_states": None if any(e is None for e in envs) else envs,
                "obs_normalization": None if self.obs_norm is None
                else norm_to_json(self.obs_norm.moments())}

    def load_host_state(self, d: dict, step: int) -> None:
        """Restore `host_state`'s ``d``, or a checkpoint from before n_envs (one env, its
        ``env_state``, ``noise`` and ``obs`` unbatched)."""
        self.episodes = int(d["episodes"])
        self.recent_returns.extend(d["recent_returns"])
        self.recent_lengths.extend(d["recent_lengths"])
        self.rng = rng_from_json(d["warmup_rng"])
        noise = d["noise"]
        if self.noise is not None and noise is not None:
            self.noise.load_state_dict(noise if isinstance(noise, list) else [noise])
        if self.obs_norm is not None and d["obs_normalization"] is not None:
            self.obs_norm.set_moments(norm_from_json(d["obs_normalization"]))
        envs = d["env_states"] if "env_states" in d else \
            None if d["env_state"] is None else [d["env_state"]]
        if envs is not None:
            for e, st in zip(self.vec.envs, envs, strict=True):
                restore_env_state(e, st)
            self.obs = np.asarray(d["obs"], dtype=self.obs.dtype).reshape(self.obs.shape)
        else:
            # Some env cannot be restored mid-episode: start fresh, deterministically seeded
            # episodes. The stored transitions and the agent are exact; only the unfinished
            # episodes are lost (recorded in the run's train.csv as a jump in `episodes`).
            self.obs = self.observe(
                self.vec.reset(seed=int(self.seed * 1_000_003 + step) % 2 ** 31)[0])
            if self.noise is not None:
                for i in range(self.n_envs):
                    self.noise.reset(i)
            self.resumed_fresh_episode = True

    def close(self) -> None:
        self.vec.close()
        self.eval_env.close()


# ---------------------------------------------------------------------------------------
# the loop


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
    spec = specs[0]
    critic_only = ALGORITHMS[spec.algo].critic_only_updates(spec.agent)
    with placed_updates(spec.cpu, critic_only) as updates:
        if spec.tensorboard:
            require_tensorboard()  # a missing extra fails before anything is written
        # Validate the env and the agent before any run directory is created.
        probe = make_env(spec.env_id, spec.seeds[0])
        env_spec = continuous_spec(probe, spec.algo.upper())
        probe.close()
        return train_pending([(s, run_dirs(s)) for s in specs], lambda members, start:
                             OffPolicyGroup(members, start, env_spec, updates).train(quiet))


def reaches(t: int, n: int, every: int) -> bool:
    """Whether env steps (t, n] pass a multiple of ``every`` (with one env: n % every == 0)."""
    return n // every > t // every


class OffPolicyGroup:
    """Lanes resumed from the same step, trained together: the agents' stacked states, the
    next collection actions, and the update in flight (`Updates`)."""

    def __init__(self, members: list[Member], start: int, env_spec, updates: Updates):
        spec = members[0][0]   # loop, env and shared config are common to the batch
        self.spec, self.loop, self.start = spec, spec.loop, start
        self.n_specs = len({id(s) for s, _, _ in members})
        self.progs = programs(spec.algo, spec.agent, env_spec.obs_dim, env_spec.act_dim)
        self.agent = self.progs.agent
        self.updates = updates
        self.lanes = [Lane(s, seed, d, self.agent) for s, seed, d in members]
        spaces = spaces_record(env_spec.obs_dim, env_spec.act_dim, False, env_spec.act_low,
                               env_spec.act_high, self.lanes[0].act_dtype,
                               flatten=env_spec.flatten)
        self.run = RunGroup(self.lanes, [s.callbacks for s, _, _ in members], self.loop,
                            spec.tensorboard, "Lower the learning rates, check the env's "
                            "reward scale", spaces)
        self.states = self.progs.init_states([lane.seed for lane in self.lanes],
                                             [s.agent for s, _, _ in members])
        self.update_count = 0
        # each lane's next policy actions, [lanes, n_envs, act_dim]
        self.pending_action: np.ndarray | None = None
        self.metrics: dict[str, Any] = {}               # of the latest update
        n_lanes, g, batch_size = len(self.lanes), self.loop.gradient_steps, \
            spec.agent.batch_size
        n = self.n_envs = self.loop.n_envs
        self.done = np.zeros((n_lanes, n), bool)        # which sub-envs' episodes just ended
        # Env steps: the budget in whole vector steps of n_envs; the first vector step whose
        # last transition has index >= learning_starts trains (with n_envs = 1: t >= it).
        self.total_steps = -(-self.loop.steps // n) * n
        self.first_update = -(-max(self.loop.learning_starts - n + 1, 0) // n)
        # Two minibatch arrays, used in turn: an update may still be reading one while the
        # host samples the next into the other.
        self.packed_pair = [np.empty((n_lanes, g * batch_size,
                                      self.lanes[0].buffer.packed_width()), np.float32)
                            for _ in range(2)]
        self.random_steps = self.loop.random_action_steps
        self.act_dim = env_spec.act_dim
        if start > 0:
            self.resume(start)
        else:
            self.run.truncate(0)

    def resume(self, start: int) -> None:
        """Continue from every lane's checkpoint at ``start``."""
        if start % self.n_envs:
            raise CheckpointError(f"checkpoint step {start} is not a whole number of vector "
                                  f"steps of n_envs={self.n_envs}")

        def restore(lane: Lane, ckpt: Path, host: dict) -> None:
            try:
                lane.buffer = ReplayBuffer.load(ckpt / "replay.npz")
            except (OSError, ValueError, KeyError) as e:
                raise CheckpointError(f"{ckpt}: damaged checkpoint ({e})") from e
            lane.load_host_state(host, start)

        self.states, hosts = load_checkpoints(self.progs, self.states, self.lanes, start,
                                              restore)
        self.run.truncate(start)
        self.update_count = int(hosts[0]["update_count"])
        if hosts[0]["pending_action"] is not None:
            self.pending_action = np.asarray([h["pending_action"] for h in hosts], np.float32
                                             ).reshape(len(self.lanes), self.n_envs, -1)
            if any(lane.resumed_fresh_episode for lane in self.lanes):
                self.act_afresh()   # the stored actions were for the lost episodes
        self.run.start_clock(start, float(hosts[0]["wall_time"]))

    def act_afresh(self) -> None:
        """The policy's actions for observations that start episodes (no update)."""
        self.states, action, _ = self.progs.step(self.states, None, self.agent_obs(),
                                                 np.ones(len(self.lanes), bool), (),
                                                 np.bool_(False))
        self.pending_action = self.host_actions(action)

    def agent_obs(self) -> np.ndarray:
        """Every lane's observations as the programs take them: [lanes, n_envs, obs_dim],
        or [lanes, obs_dim] with one env (the shapes, kernels and numbers of a one-env
        loop)."""
        obs = np.stack([lane.obs for lane in self.lanes]).astype(np.float32)
        return obs[:, 0] if self.n_envs == 1 else obs

    def host_actions(self, action: Any) -> np.ndarray:
        """The programs' actions as [lanes, n_envs, act_dim]."""
        return np.asarray(action).reshape(len(self.lanes), self.n_envs, self.act_dim)

    # -- the algorithm box ------------------------------------------------------------------

    def collect(self, t: int) -> np.ndarray:
        """Each lane's actions [n_envs, act_dim] for the vector step from env step ``t``:
        uniform during warm-up, else the policy's (computed by the previous update) plus the
        lane's action noise."""
        if t < self.random_steps or self.pending_action is None:
            return np.stack([lane.random_actions() for lane in self.lanes]).astype(np.float32)
        actions = self.pending_action
        if self.lanes[0].noise is not None:
            actions = np.clip(actions + np.stack([lane.noise.sample() for lane in self.lanes]),
                              -1.0, 1.0).astype(np.float32)
        return actions

    def step(self, t: int) -> None:
        """The vector step of every lane from env step ``t`` (env steps t to t + n_envs - 1):
        collect → store (in `Lane.step`) → ``gradient_steps`` updates, every ``train_freq``
        vector steps once learning has started."""
        actions = self.collect(t)
        done = self.done
        for i, lane in enumerate(self.lanes):
            done[i] = lane.step(actions[i])
        v = t // self.n_envs - self.first_update
        train_now = v >= 0 and v % self.loop.train_freq == 0
        if train_now or (self.random_steps <= t + self.n_envs < self.total_steps):
            self.update(t, train_now)

    def update(self, t: int, train_now: bool) -> None:
        """Train on fresh minibatches (if ``train_now``) and get the next policy actions."""
        agent, progs, lanes = self.agent, self.progs, self.lanes
        flags: tuple[bool, ...] = ()
        batch = None
        adapt = False
        if train_now:
            g, batch_size = self.loop.gradient_steps, self.spec.agent.batch_size
            flags = tuple((self.update_count + k + 1) % agent.policy_delay == 0
                          for k in range(g))
            packed = self.packed_pair[t % 2]
            for i, lane in enumerate(lanes):
                lane.buffer.sample_packed(g * batch_size, out=packed[i])
            batch = packed.reshape(len(lanes), g, batch_size, -1)
            # every adapt_every env steps (at the vector step that reaches a multiple)
            adapt = agent.uses_param_noise and \
                (t + self.n_envs) // agent.adapt_every > t // agent.adapt_every
            self.update_count += g
        # numpy, not jnp.asarray: jit converts numpy arguments on its C++ path,
        # while jnp.asarray is an eager op (~100 µs in jax 0.10) — per env step.
        next_obs = self.agent_obs()
        self.settle()
        if train_now and agent.critic_step_keeps_policy and not any(flags) and not (
                agent.uses_param_noise and (adapt or self.done.any())):
            # The update leaves the policy as it is: act first, and let the update run
            # while the host steps the envs with that action.
            self.pending_action = self.host_actions(progs.explore_action(self.states,
                                                                         next_obs))
            self.updates.begin(progs.critic_step, self.states, batch, flags)
        else:
            # A lane's parameter-noise perturbation (one per seed) is redrawn when any of
            # its sub-envs starts an episode.
            self.states, action, metrics = self.updates.run(
                progs.step, self.states, batch, next_obs, self.done.any(axis=1), flags,
                np.bool_(adapt))
            self.pending_action = self.host_actions(action)
            self.metrics.update(metrics)

    def settle(self) -> None:
        """Take in the update in flight, if any."""
        finished = self.updates.settle()
        if finished is not None:
            self.states, metrics = finished
            self.metrics.update(metrics)

    def log(self, step: int) -> None:
        def noise_sigma(i: int) -> dict:
            noise = self.lanes[i].noise
            return {} if noise is None else {"action_noise_sigma": float(np.mean(noise.sigma))}
        self.run.log(step, host_metrics(self.metrics), noise_sigma)

    def evaluate(self, step: int) -> None:
        self.run.evaluate(step, self.progs.act, self.states)

    def checkpoint(self, step: int, only: Sequence[int] | None = None) -> None:
        # Never persist a diverged state: a resume would only diverge again.
        self.run.check_finite(host_metrics(self.metrics), step)
        pending, wall = self.pending_action, self.run.wall()

        def files(i: int) -> dict:
            lane = self.lanes[i]
            host = {**lane.host_state(), "step": step, "update_count": self.update_count,
                    "wall_time": wall,
                    "pending_action": None if pending is None else pending[i].tolist()}
            return checkpoint_files(self.progs.typed(index_lane(self.states, i)), step, host,
                                    {"replay.npz": lane.buffer.save})
        self.run.checkpoint(step, files, only)

    def train(self, quiet: bool) -> list[dict]:
        """Step to the budget, logging, evaluating and checkpointing on schedule; returns
        each lane's summary."""
        loop, run, stops, start = self.loop, self.run, self.run.stops, self.start
        if start == 0:
            self.evaluate(0)
        if self.pending_action is None and start >= self.random_steps:
            self.act_afresh()   # no random warm-up: the policy chooses the very first action
        seeds = ",".join(str(lane.seed) for lane in self.lanes)
        desc = f"{self.spec.algo} {self.spec.env_id} seeds {seeds}"
        if self.n_specs > 1:
            desc = f"{self.spec.algo} {self.spec.env_id} {len(self.lanes)} lanes"
        total, n_envs = self.total_steps, self.n_envs
        with training_progress(desc, total, start, quiet) as progress:
            for t in range(start, total, n_envs):
                self.step(t)
                n = t + n_envs
                log_now, eval_now = reaches(t, n, loop.log_every), reaches(t, n, loop.eval_every)
                checkpoint_now = reaches(t, n, loop.checkpoint_interval)
                last = n == total
                if log_now or eval_now or checkpoint_now or last:
                    self.settle()
                if log_now or last:
                    self.log(n)
                if eval_now or last:
                    self.evaluate(n)
                if checkpoint_now or last:
                    self.checkpoint(n)
                newly = stops.newly_stopped()
                if newly:   # a callback stopped these lanes at n: checkpoint and finish them
                    if not (checkpoint_now or last):
                        self.checkpoint(n, newly)
                    run.finish_early(newly, n, update_count=self.update_count)
                progress(n, eval=run.last_eval)
                if stops.all_stopped():
                    break
        summaries = run.finish(total, update_count=self.update_count)
        for lane in self.lanes:
            lane.close()
        return summaries
