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
import json
import math
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.wrappers import FlattenObservation

from pglab.agents import ALGORITHMS
from pglab.agents.onpolicy import ActionSpec
from pglab.config import check_choice
from pglab.data import ObsNormalizer, RewardScaler
from pglab.envs import make_env, make_vec_env, policy_spec, true_next_obs
from pglab.envs.vector import VECTORIZATION, one_hot_observations
from pglab.io import atomic_write
from pglab.progress import training_progress
from pglab.runtime import pinned
from pglab.training.checkpoint import CheckpointError, load_pytree, save_pytree
from pglab.training.evaluation import evaluate
from pglab.training.offpolicy import (RunProtocol, RunSpec, TrainingDiverged, index_lane,
                                      key_codec, run_dirs, stack_lanes, tensorboard_writers,
                                      train_pending)
from pglab.training.callbacks import Stops, run_summary
from pglab.training.rundir import (EVAL_COLUMNS, ONPOLICY_TRAIN_COLUMNS, CSVLog, read_json,
                                   save_checkpoint, write_done)

__all__ = ["OnPolicyLoopConfig", "train", "programs"]


@dataclass(frozen=True)
class OnPolicyLoopConfig(RunProtocol):
    """Settings of the on-policy loop (rollout sizes are the agent's: n_envs, n_steps); the
    budget is rounded up to whole rollouts and evaluations happen at rollout boundaries."""

    vectorization: str = "sync"
    """sync (one process, exact resume) or async (a subprocess per sub-env)."""

    def __post_init__(self):
        super().__post_init__()
        check_choice("vectorization", self.vectorization, VECTORIZATION)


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
                                 max_episode_steps=loop.max_episode_steps)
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
        from pglab.envs.state import env_state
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
        from pglab.envs.state import restore_env_state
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


def _buffers(n_lanes: int, cfg: Any, pspec) -> dict[str, np.ndarray]:
    t, e, o = cfg.n_steps, cfg.n_envs, pspec.obs_dim
    action_shape = (n_lanes, t, e) if pspec.discrete else (n_lanes, t, e, pspec.act_dim)
    return {"obs": np.zeros((n_lanes, t, e, o), np.float32),
            "action": np.zeros(action_shape, np.int32 if pspec.discrete else np.float32),
            "reward": np.zeros((n_lanes, t, e), np.float32),
            "next_obs": np.zeros((n_lanes, t, e, o), np.float32),
            "terminated": np.zeros((n_lanes, t, e), bool),
            "truncated": np.zeros((n_lanes, t, e), bool),
            "episode_start": np.zeros((n_lanes, t, e), bool)}


def _check_finite(metrics: dict, step: int, lanes: Sequence[Lane]) -> None:
    for name, values in metrics.items():
        for i, lane in enumerate(lanes):
            if not np.isfinite(values[i]):
                raise TrainingDiverged(
                    f"{name} became {values[i]} at step {step} for seed {lane.seed} "
                    f"({lane.run_dir}); the run stopped and its last checkpoint is kept. "
                    f"Lower the learning rate or max_kl, check the env's reward scale, or "
                    f"resume with other settings in a new --out")


# ---------------------------------------------------------------------------------------
# the loop


def train(spec: RunSpec, quiet: bool = False) -> list[dict]:
    """Train every seed of ``spec`` to ``spec.loop.steps``, resuming what exists on disk.
    Returns one summary per seed (the contents of its done.json)."""
    with pinned(spec.cpu):
        return _train(spec, quiet)


def _train(spec: RunSpec, quiet: bool) -> list[dict]:
    dirs = run_dirs(spec)
    if spec.tensorboard:
        tensorboard_writers([])
    probe = make_env(spec.env_id, spec.seeds[0], max_episode_steps=spec.loop.max_episode_steps)
    one_hot = one_hot_observations(probe)
    pspec = policy_spec(FlattenObservation(probe) if one_hot else probe, spec.algo.upper())
    probe.close()
    return train_pending([(spec, dirs)], lambda members, start: _train_group(
        spec, [(seed, d) for _, seed, d in members], start, pspec, one_hot, quiet))[0]


def _train_group(spec: RunSpec, members: list[tuple[int, Path]], start: int, pspec,
                 one_hot: bool, quiet: bool) -> list[dict]:
    cfg, loop = spec.agent, spec.loop
    action = ActionSpec(pspec.discrete, pspec.act_dim)
    progs = programs(spec.algo, cfg, pspec.obs_dim, action)
    lanes = [Lane(spec, seed, d, pspec, one_hot) for seed, d in members]
    stops = Stops([spec.callbacks] * len(lanes), [(d, seed) for seed, d in members])
    states = progs.init_states([lane.seed for lane in lanes])
    elapsed0 = 0.0
    batch = cfg.batch_size
    if start % batch:
        raise CheckpointError(f"checkpoint step {start} is not a whole number of rollouts of "
                              f"{batch} steps; it was written with another n_steps or n_envs")
    if start == 0:
        # A run killed before its first checkpoint starts over: drop the rows it wrote.
        for lane in lanes:
            lane.eval_log.truncate_after(-1)
            lane.train_log.truncate_after(-1)
    if start > 0:
        template = progs.typed(index_lane(states, 0))
        loaded = []
        for lane in lanes:
            ckpt = lane.run_dir / "checkpoints" / f"step_{start:09d}"
            state, _ = load_pytree(template, ckpt / "agent.npz")
            try:
                host = json.loads((ckpt / "loop.json").read_text())
                lane.load_host_state(host, start)
            except (OSError, ValueError, KeyError, TypeError) as e:
                raise CheckpointError(f"{ckpt}: damaged checkpoint ({e})") from e
            lane.eval_log.truncate_after(start)
            lane.train_log.truncate_after(start)
            loaded.append(progs.raw(state))
            elapsed0 = float(host["wall_time"])
        states = stack_lanes(loaded)
    t_start = time.perf_counter()

    def wall() -> float:
        return elapsed0 + time.perf_counter() - t_start

    writers = tensorboard_writers(lanes) if spec.tensorboard else [None] * len(lanes)
    last_eval = ["–"]

    def do_eval(step: int) -> None:
        results = evaluate(progs.act, states, lanes, loop.eval_episodes, loop.eval_seed_offset)
        for i, (lane, w, (mean, std, length)) in enumerate(zip(lanes, writers, results)):
            if not stops.live(i, step):
                continue
            row = {"step": step, "return_mean": mean, "return_std": std,
                   "episode_length_mean": length, "wall_time": wall()}
            lane.eval_log.append(row)
            stops.emit(i, "eval", step, row)
            if w is not None:
                w.add_scalar("eval/return_mean", mean, step)
                w.add_scalar("eval/episode_length_mean", length, step)
                w.flush()
        last_eval[0] = f"{np.mean([r[0] for r in results]):.1f}"

    def do_checkpoint(step: int, only: Sequence[int] | None = None) -> None:
        for i, lane in enumerate(lanes):
            if not stops.live(i, step) or (only is not None and i not in only):
                continue
            host = {**lane.host_state(), "step": step, "wall_time": wall()}
            state_i = progs.typed(index_lane(states, i))
            save_checkpoint(lane.run_dir, step, {
                "agent.npz": lambda p, s=state_i: save_pytree(s, p, {"step": step}),
                "loop.json": lambda p, h=host: atomic_write(p, json.dumps(h)),
            }, loop.keep_checkpoints, (lane.eval_log, lane.train_log))

    if start == 0:
        do_eval(0)
    n_iterations = math.ceil(loop.steps / batch)
    total = n_iterations * batch
    bufs = _buffers(len(lanes), cfg, pspec)
    lane_bufs = [{k: v[i] for k, v in bufs.items()} for i in range(len(lanes))]
    rate_mark = [start, time.perf_counter()]
    desc = f"{spec.algo} {spec.env_id} seeds {','.join(str(lane.seed) for lane in lanes)}"
    with training_progress(desc, total, start, quiet) as progress:
        for it in range(start // batch, n_iterations):
            keys = states["key"]
            for t in range(cfg.n_steps):
                # numpy straight into jit: jnp.asarray would be an eager op per step
                # (~100 µs in jax 0.10, a third of a 1-env step).
                obs = np.stack([lane.obs for lane in lanes])
                keys, actions = progs.sample(states["policy"], keys, obs)
                actions = np.asarray(actions)
                for i, lane in enumerate(lanes):
                    lane.step(actions[i], t, lane_bufs[i])
            states = {**states, "key": keys}
            rollout = {k: jnp.asarray(v) for k, v in bufs.items()}
            fraction = 1.0 - it / n_iterations if cfg.on("lr_annealing") else 1.0
            states, metrics = progs.update(states, rollout, jnp.float32(fraction))
            step = (it + 1) * batch
            host = {k: np.asarray(v, np.float64) for k, v in jax.device_get(metrics).items()}
            _check_finite(host, step, lanes)
            now = time.perf_counter()
            rate = (step - rate_mark[0]) / max(now - rate_mark[1], 1e-9)
            rate_mark[:] = [step, now]
            for i, lane in enumerate(lanes):
                row = {"step": step, "iteration": it + 1, "episodes": lane.episodes,
                       "episode_return_mean": float(np.mean(lane.recent_returns))
                       if lane.recent_returns else None,
                       "episode_length_mean": float(np.mean(lane.recent_lengths))
                       if lane.recent_lengths else None,
                       "steps_per_second": rate, "wall_time": wall()}
                row.update({k: float(v[i]) for k, v in host.items()
                            if k in ONPOLICY_TRAIN_COLUMNS})
                if not stops.live(i, step):
                    continue
                lane.train_log.append(row)
                stops.emit(i, "log", step, row)
                if writers[i] is not None:
                    for k, v in row.items():
                        if k != "step" and v is not None:
                            writers[i].add_scalar(f"train/{k}", v, step)
            prev = step - batch
            final = it == n_iterations - 1
            if final or step // loop.eval_every > prev // loop.eval_every:
                do_eval(step)
            checkpointed = final or \
                step // loop.checkpoint_interval > prev // loop.checkpoint_interval
            if checkpointed:
                do_checkpoint(step)
            newly = stops.newly_stopped()
            if newly and not checkpointed:
                do_checkpoint(step, newly)
            for i in newly:
                write_done(lanes[i].run_dir, run_summary(lanes[i], step, wall(),
                                                         stopped_early=True, iterations=it + 1))
            progress(step, eval=last_eval[0])
            if stops.all_stopped():
                break
    summaries = []
    for i, lane in enumerate(lanes):
        if stops.stopped[i] is not None:
            summary = read_json(lane.run_dir / "done.json")
        else:
            summary = run_summary(lane, total, wall(), iterations=n_iterations)
            write_done(lane.run_dir, summary)
        if writers[i] is not None:
            writers[i].close()
        lane.close()
        summaries.append(summary)
    return summaries
