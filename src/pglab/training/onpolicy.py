"""The on-policy host loop: rollouts from vector envs, one compiled update per rollout.

Each seed has its own gymnasium vector env of ``n_envs`` sub-envs (SAME_STEP autoreset, see
`pglab.envs.vector`), its own observation normaliser and reward scaler, and its own
evaluation env. Per env step the host makes *one* call to a jitted, seed-vmapped sampler
for every seed's actions, then steps every seed's vector env; after ``n_steps`` steps the
rollouts of all seeds go to *one* jitted, seed-vmapped update. Seed s of a multi-seed run
follows the same path as a single-seed run of s up to the rounding of batched kernels.

Evaluation (the protocol of `pglab.training.evaluation`) and checkpoints happen at rollout
boundaries: the first boundary at or after each multiple of ``eval_every`` (and at step 0
and at the end); the ``step`` written is the env step count per seed at that boundary.
A checkpoint holds the agent state, the normalisers, the episode accumulators and (with
``sync`` vectorisation) exact snapshots of every sub-env, so a resumed run continues
bit-identically. ``async`` sub-envs live in other processes and cannot be snapshotted: a
resume starts fresh, deterministically seeded episodes (counted in ``episodes``).
"""

from __future__ import annotations

import collections
import functools
import math
from pathlib import Path
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.wrappers import FlattenObservation

from pglab.agents import ALGORITHMS
from pglab.agents.onpolicy import ActionSpec
from pglab.data import ObsNormalizer, RewardScaler
from pglab.envs import make_env, make_vec_env, policy_spec, true_next_obs
from pglab.envs.state import env_state, restore_env_state
from pglab.envs.vector import one_hot_observations
from pglab.progress import training_progress
from pglab.runtime import pinned
from pglab.training.checkpoint import CheckpointError
from pglab.training.group import (Member, RunGroup, checkpoint_files, host_metrics, index_lane,
                                  key_codec, load_checkpoints, require_tensorboard,
                                  spaces_record, train_pending)
from pglab.training.rundir import EVAL_COLUMNS, ONPOLICY_TRAIN_COLUMNS, CSVLog
from pglab.training.spec import RunSpec, run_dirs

__all__ = ["train", "programs", "rollout_boundary", "OnPolicyPrograms", "Lane", "OnPolicyGroup"]


# ---------------------------------------------------------------------------------------
# compiled programs


class OnPolicyPrograms:
    """Jitted, seed-vmapped init / sample / act / update of one on-policy agent.

    The loop holds raw states (typed PRNG keys replaced by key data, see
    `pglab.training.offpolicy.Programs`). ``sample`` takes only the policy parameters and the
    key, since it runs every env step and the rest of the state (value net, optimiser) is
    not needed for it.
    """

    def __init__(self, algo: str, cfg: Any, obs_dim: int, action: ActionSpec):
        agent = ALGORITHMS[algo].make(cfg, obs_dim, action)
        self.agent = agent
        raw, typed = key_codec(agent.init)
        self.raw, self.typed = raw, typed
        self.init = jax.jit(jax.vmap(lambda seed: raw(agent.init(jax.random.key(seed)))))
        self.act = jax.jit(jax.vmap(lambda state, obs: agent.act(typed(state), obs)))

        @functools.partial(jax.jit, donate_argnums=1)
        def sample(policy_params, key_data, obs):
            def one(p, k, o):
                state, action = agent.explore({"policy": p, "key": jax.random.wrap_key_data(k)},
                                              o)
                return jax.random.key_data(state["key"]), action
            return jax.vmap(one)(policy_params, key_data, obs)

        @functools.partial(jax.jit, donate_argnums=0)
        def update(states, rollout, lr_fraction):
            def one(state, rollout):
                state, metrics = agent.update(typed(state), rollout, lr_fraction)
                return raw(state), metrics
            return jax.vmap(one)(states, rollout)

        self.sample, self.update = sample, update

    def init_states(self, seeds: Sequence[int], configs: Sequence[Any] | None = None) -> Any:
        """Fresh raw states of ``seeds``, stacked (on-policy agents trace no hyperparameters,
        so ``configs`` must be the shared config, as in `offpolicy.Programs.init_states`)."""
        del configs
        return self.init(jnp.asarray(seeds, jnp.uint32))


@functools.lru_cache(maxsize=8)

def rollout_boundary(trainer: Any, step: int, prev: int, final: bool, iterations: int) -> bool:
    """What both on-policy loops (host, and `pglab.training.compiled`) do after the rollouts
    ending at env step ``step`` (the previous boundary at ``prev``): evaluate and checkpoint
    at the first boundary past each multiple of their intervals (and at the end), then
    checkpoint and finish the seeds a callback stopped. ``trainer`` has ``loop``, ``run``
    (its `RunGroup`), ``evaluate(step)`` and ``checkpoint(step, only=None)``. Returns
    whether every seed has stopped."""
    loop, run = trainer.loop, trainer.run
    if final or step // loop.eval_every > prev // loop.eval_every:
        trainer.evaluate(step)
    checkpointed = final or step // loop.checkpoint_interval > prev // loop.checkpoint_interval
    if checkpointed:
        trainer.checkpoint(step)
    newly = run.stops.newly_stopped()
    if newly:   # a callback stopped these seeds: checkpoint and finish them
        if not checkpointed:
            trainer.checkpoint(step, newly)
        run.finish_early(newly, step, iterations=iterations)
    return run.stops.all_stopped()


def programs(algo: str, cfg: Any, obs_dim: int, action: ActionSpec) -> OnPolicyPrograms:
    return OnPolicyPrograms(algo, cfg, obs_dim, action)


# ---------------------------------------------------------------------------------------
# per-seed host state


class Lane:
    """One seed: its vector env, normalisers, evaluation env, episode statistics and logs."""

    def __init__(self, spec: RunSpec, seed: int, run_dir: Path, pspec, one_hot: bool):
        cfg, loop = spec.agent, spec.loop
        self.seed, self.run_dir, self.pspec = seed, run_dir, pspec
        self.n_envs = cfg.n_envs
        self.vec = make_vec_env(spec.env_id, cfg.n_envs, vectorization=loop.vectorization,
                                max_episode_steps=loop.max_episode_steps, one_hot=one_hot)
        self.eval_env = make_env(spec.env_id, seed + loop.eval_seed_offset,
                                 max_episode_steps=loop.max_episode_steps,
                                 render_mode=spec.eval_render_mode)
        if one_hot:
            self.eval_env = FlattenObservation(self.eval_env)
        self.obs_norm = ObsNormalizer(pspec.obs_dim, cfg.obs_clip, cfg.on("obs_normalization"))
        self.reward_scaler = RewardScaler(cfg.n_envs, cfg.gamma, cfg.reward_clip,
                                          cfg.on("reward_scaling"))
        raw_obs, _ = self.vec.reset(seed=seed)
        self.obs_norm.update(raw_obs)
        self.obs = self.obs_norm(raw_obs)
        self.episode_start = np.ones(cfg.n_envs, bool)
        self.ep_return = np.zeros(cfg.n_envs, np.float64)
        self.ep_length = np.zeros(cfg.n_envs, np.int64)
        self.episodes = 0
        self.recent_returns: collections.deque = collections.deque(maxlen=10)
        self.recent_lengths: collections.deque = collections.deque(maxlen=10)
        self.eval_log = CSVLog(run_dir / "eval.csv", EVAL_COLUMNS)
        self.train_log = CSVLog(run_dir / "train.csv", ONPOLICY_TRAIN_COLUMNS)
        self.act_dtype = self.vec.single_action_space.dtype

    def to_env(self, action: np.ndarray) -> np.ndarray:
        """Clip Gaussian samples into the action box (the log-probs stay those of the
        unclipped samples, as in baselines); Discrete actions pass as indices."""
        if self.pspec.discrete:
            return np.asarray(action, np.int64)
        return np.clip(action, self.pspec.act_low, self.pspec.act_high).astype(self.act_dtype)

    def step(self, action: np.ndarray, t: int, buf: dict[str, np.ndarray]) -> None:
        """Step every sub-env and write row t of this seed's rollout buffers."""
        raw_next, reward, terminated, truncated, info = self.vec.step(self.to_env(action))
        done = terminated | truncated
        final = true_next_obs(raw_next, info, done)
        self.obs_norm.update(raw_next)
        buf["obs"][t] = self.obs
        buf["action"][t] = action
        buf["reward"][t] = self.reward_scaler(reward, done)
        buf["next_obs"][t] = self.obs_norm(final)
        buf["terminated"][t] = terminated
        buf["truncated"][t] = truncated
        buf["episode_start"][t] = self.episode_start
        self.obs = self.obs_norm(raw_next)
        self.episode_start = done
        self.ep_return += reward
        self.ep_length += 1
        for i in np.flatnonzero(done):
            self.episodes += 1
            self.recent_returns.append(float(self.ep_return[i]))
            self.recent_lengths.append(int(self.ep_length[i]))
            self.ep_return[i], self.ep_length[i] = 0.0, 0

    # -- evaluation (pglab.training.evaluation.EvalLane) ------------------------------------

    def prepare_eval(self) -> None:
        pass  # the normaliser is applied by eval_obs and not updated there

    def eval_obs(self, obs: np.ndarray) -> np.ndarray:
        return self.obs_norm(obs)

    # -- checkpoint state of the host side ------------------------------------------------

    def host_state(self) -> dict:
        envs = None
        if hasattr(self.vec, "envs"):
            envs = [env_state(e) for e in self.vec.envs]
            if any(e is None for e in envs):
                envs = None
        return {"obs": self.obs.tolist(), "episode_start": self.episode_start.tolist(),
                "ep_return": self.ep_return.tolist(), "ep_length": self.ep_length.tolist(),
                "episodes": self.episodes, "recent_returns": list(self.recent_returns),
                "recent_lengths": list(self.recent_lengths),
                "obs_norm": self.obs_norm.state_dict(),
                "reward_scaler": self.reward_scaler.state_dict(), "env_states": envs}

    def load_host_state(self, d: dict, step: int) -> None:
        self.episodes = int(d["episodes"])
        self.recent_returns.extend(d["recent_returns"])
        self.recent_lengths.extend(d["recent_lengths"])
        self.obs_norm.load_state_dict(d["obs_norm"])
        self.reward_scaler.load_state_dict(d["reward_scaler"])
        if d["env_states"] is not None and hasattr(self.vec, "envs"):
            for e, s in zip(self.vec.envs, d["env_states"]):
                restore_env_state(e, s)
            self.obs = np.asarray(d["obs"], np.float32)
            self.episode_start = np.asarray(d["episode_start"], bool)
            self.ep_return = np.asarray(d["ep_return"], np.float64)
            self.ep_length = np.asarray(d["ep_length"], np.int64)
        else:
            # Sub-envs that cannot be restored start fresh, deterministically seeded episodes.
            raw_obs, _ = self.vec.reset(seed=int(self.seed * 1_000_003 + step) % 2 ** 31)
            self.obs = self.obs_norm(raw_obs)
            self.episodes += int(np.sum(np.asarray(d["ep_length"]) > 0))

    def close(self) -> None:
        self.vec.close()
        self.eval_env.close()


def rollout_buffers(n_lanes: int, cfg: Any, pspec) -> dict[str, np.ndarray]:
    t, e, o = cfg.n_steps, cfg.n_envs, pspec.obs_dim
    action_shape = (n_lanes, t, e) if pspec.discrete else (n_lanes, t, e, pspec.act_dim)
    return {"obs": np.zeros((n_lanes, t, e, o), np.float32),
            "action": np.zeros(action_shape, np.int32 if pspec.discrete else np.float32),
            "reward": np.zeros((n_lanes, t, e), np.float32),
            "next_obs": np.zeros((n_lanes, t, e, o), np.float32),
            "terminated": np.zeros((n_lanes, t, e), bool),
            "truncated": np.zeros((n_lanes, t, e), bool),
            "episode_start": np.zeros((n_lanes, t, e), bool)}



# ---------------------------------------------------------------------------------------
# the loop


def train(spec: RunSpec, quiet: bool = False) -> list[dict]:
    """Train every seed of ``spec`` to ``spec.loop.steps``, resuming what exists on disk.
    Returns one summary per seed (the contents of its done.json)."""
    with pinned(spec.cpu):
        if spec.tensorboard:
            require_tensorboard()  # a missing extra fails before anything is written
        probe = make_env(spec.env_id, spec.seeds[0],
                         max_episode_steps=spec.loop.max_episode_steps)
        one_hot = None   # (n, start) of a Discrete observation space, fed one-hot
        if one_hot_observations(probe):
            one_hot = (int(probe.observation_space.n), int(probe.observation_space.start))
        pspec = policy_spec(FlattenObservation(probe) if one_hot else probe, spec.algo.upper())
        probe.close()
        return train_pending([(spec, run_dirs(spec))], lambda members, start: OnPolicyGroup(
            members, start, pspec, one_hot).train(quiet))[0]


class OnPolicyGroup:
    """Lanes resumed from the same rollout boundary, trained together: the agents' stacked
    states and the rollout buffers of every lane."""

    def __init__(self, members: list[Member], start: int, pspec,
                 one_hot: tuple[int, int] | None):
        spec = members[0][0]
        self.spec, self.cfg, self.loop, self.start = spec, spec.agent, spec.loop, start
        self.batch = self.cfg.batch_size   # env steps per rollout and seed
        if start % self.batch:
            raise CheckpointError(f"checkpoint step {start} is not a whole number of rollouts "
                                  f"of {self.batch} steps; it was written with another n_steps "
                                  f"or n_envs")
        self.progs = programs(spec.algo, self.cfg, pspec.obs_dim,
                              ActionSpec(pspec.discrete, pspec.act_dim))
        self.lanes = [Lane(spec, seed, d, pspec, one_hot is not None) for _, seed, d in members]
        spaces = spaces_record(pspec.obs_dim, pspec.act_dim, pspec.discrete, pspec.act_low,
                               pspec.act_high, self.lanes[0].act_dtype, one_hot, pspec.flatten)
        self.run = RunGroup(self.lanes, [spec.callbacks] * len(self.lanes), self.loop,
                            spec.tensorboard, "Lower the learning rate or max_kl, check the "
                            "env's reward scale", spaces)
        self.states = self.progs.init_states([lane.seed for lane in self.lanes])
        self.n_iterations = math.ceil(self.loop.steps / self.batch)
        self.bufs = rollout_buffers(len(self.lanes), self.cfg, pspec)
        self.lane_bufs = [{k: v[i] for k, v in self.bufs.items()}
                          for i in range(len(self.lanes))]
        if start > 0:
            self.resume(start)
        else:
            self.run.truncate(0)

    def resume(self, start: int) -> None:
        """Continue from every lane's checkpoint at ``start``."""
        def restore(lane: Lane, ckpt: Path, host: dict) -> None:
            try:
                lane.load_host_state(host, start)
            except (OSError, ValueError, KeyError, TypeError) as e:
                raise CheckpointError(f"{ckpt}: damaged checkpoint ({e})") from e

        self.states, hosts = load_checkpoints(self.progs, self.states, self.lanes, start,
                                              restore)
        self.run.truncate(start)
        self.run.start_clock(start, float(hosts[-1]["wall_time"]))

    # -- the algorithm box ------------------------------------------------------------------

    def collect(self) -> None:
        """One rollout of ``n_steps`` steps of every lane's sub-envs into the buffers."""
        progs, lanes, lane_bufs = self.progs, self.lanes, self.lane_bufs
        keys = self.states["key"]
        for t in range(self.cfg.n_steps):
            # numpy straight into jit: jnp.asarray would be an eager op per step
            # (~100 µs in jax 0.10, a third of a 1-env step).
            obs = np.stack([lane.obs for lane in lanes])
            keys, actions = progs.sample(self.states["policy"], keys, obs)
            actions = np.asarray(actions)
            for i, lane in enumerate(lanes):
                lane.step(actions[i], t, lane_bufs[i])
        self.states = {**self.states, "key": keys}

    def update(self, it: int) -> dict[str, np.ndarray]:
        """One update of every agent on its lane's rollout; returns the metrics."""
        rollout = {k: jnp.asarray(v) for k, v in self.bufs.items()}
        fraction = 1.0 - it / self.n_iterations if self.cfg.on("lr_annealing") else 1.0
        self.states, metrics = self.progs.update(self.states, rollout, jnp.float32(fraction))
        return host_metrics(metrics)

    def evaluate(self, step: int) -> None:
        self.run.evaluate(step, self.progs.act, self.states)

    def checkpoint(self, step: int, only: Sequence[int] | None = None) -> None:
        def files(i: int) -> dict:
            host = {**self.lanes[i].host_state(), "step": step, "wall_time": self.run.wall()}
            return checkpoint_files(self.progs.typed(index_lane(self.states, i)), step, host)
        self.run.checkpoint(step, files, only)

    def train(self, quiet: bool) -> list[dict]:
        """Rollout → update → log, evaluating and checkpointing at the first rollout boundary
        past each multiple of their intervals; returns each lane's summary."""
        run, batch = self.run, self.batch
        if self.start == 0:
            self.evaluate(0)
        total = self.n_iterations * batch
        seeds = ",".join(str(lane.seed) for lane in self.lanes)
        desc = f"{self.spec.algo} {self.spec.env_id} seeds {seeds}"
        with training_progress(desc, total, self.start, quiet) as progress:
            for it in range(self.start // batch, self.n_iterations):
                self.collect()
                metrics = self.update(it)
                step, prev = (it + 1) * batch, it * batch
                run.log(step, metrics, iteration=it + 1)
                done = rollout_boundary(self, step, prev, it == self.n_iterations - 1, it + 1)
                progress(step, eval=run.last_eval)
                if done:
                    break
        summaries = run.finish(total, iterations=self.n_iterations)
        for lane in self.lanes:
            lane.close()
        return summaries
