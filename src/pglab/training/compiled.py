"""The compiled on-policy loop: functional envs and the agent in one XLA program.

For a ``jax:`` env id (`pglab.envs.functional`) the whole of training between two
evaluations or checkpoints is one jitted program: a loop over rollouts whose body, for
every seed at once (``jax.vmap``: one program trains all seeds of a run group), collects
``n_steps`` steps of ``n_envs`` vmapped functional envs in a ``lax.scan`` and hands the
rollout to the agent's own ``update`` — the same `pglab.agents.onpolicy.OnPolicyAgent`
functions the host loop `pglab.training.onpolicy` calls, so no algorithm exists twice.
Between chunks the host writes what the host loop writes, through the same
`pglab.training.group.RunGroup`: train.csv rows (one per rollout, same columns, NaN check,
callbacks, TensorBoard), eval.csv rows, checkpoints, done.json and the progress bar.

It reproduces the host loop on the same functional env (`FunctionalHostEnv` in a
SAME_STEP vector env), step for step:

* Keys. Sub-env i of seed s starts from ``PRNGKey(s + i)`` and, as ``FunctionalJaxEnv``
  does, splits one key off its stream for every reset and step; an episode end resets the
  sub-env at once (SAME_STEP autoreset) with the next key. The agent's key is split once
  per env step by ``explore``, as the host's sampler does. Evaluation episodes of seed s
  run on their own stream from ``PRNGKey(s + eval_seed_offset)``, reseeded at every
  evaluation (the protocol of `pglab.training.evaluation`), with the noiseless ``act``.
* Truncation. A sub-env's episode is cut after ``max_episode_steps`` steps (the loop's
  setting, which replaces the env's time limit as gymnasium's ``TimeLimit`` does, or that
  limit; a finite MDP's horizon applies either way); the
  rollout keeps ``terminated`` and ``truncated`` apart and ``next_obs`` holds the true
  last observation, so GAE bootstraps a cut episode from V(s_T) as in the host loop.
* The learning-rate fractions are computed on the host as the host loop computes them,
  and the agent states start from the host loop's own init program, seed by seed.

So with observation normalisation and reward scaling off, and an env computing in
float32 (``jax:phys2d/CartPole-v1``), the collected transitions are identical and the
learning curves agree to the rounding of XLA's fusion of the update (tests/training/
test_compiled_onpolicy.py); with them on, and on the float64 LQR, to float32 rounding
(checked by hand on phys2d/Pendulum-v0, pglab/LQR-v0, pglab/TwoState-v0). What differs by
design: the running moments of observation
normalisation and reward scaling, and the episode returns summed for the logs, are float32
here (float64 in the host loop), since JAX computes in float32 unless x64 is enabled; the
train.csv rows of one chunk are written after it, so they share its wall time and its
steps per second; ``vectorization`` has no meaning (the envs are vmapped); a finite MDP
with masked actions is refused (`check_compilable`).

Callbacks see every row as in the host loop; since one may stop its seed after any
rollout, a run with callbacks runs chunks of one rollout (the same compiled program).

A checkpoint holds the complete carry of each seed: the agent state (agent.npz, as the
host loop writes it), the env carry (env.npz: every sub-env's functional state and key,
step count, current observation, episode accumulators, the recent episodes of train.csv,
the normalisers' moments) and loop.json (the observation moments in the host loop's
format, which `pglab.load_policy` and `pglab export` read), so a resumed run continues
bit-identically.

References:
    Lu, C. et al. (2022), "Discovered Policy Optimisation", NeurIPS (PureJaxRL: env,
    agent and training loop in one compiled program, vmapped over seeds).
"""

from __future__ import annotations

import collections
import functools
import math
import time
from pathlib import Path
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.wrappers import FlattenObservation

from pglab.agents import ALGORITHMS
from pglab.agents.onpolicy import ActionSpec
from pglab.envs import make_env, policy_spec
from pglab.envs.functional import (JAX_PREFIX, FiniteMDPFunctional, ParamsFuncEnv,
                                   functional_reset, functional_step)
from pglab.envs.make import make_functional_env
from pglab.envs.vector import one_hot_observations
from pglab.progress import training_progress
from pglab.runtime import pinned
from pglab.training.checkpoint import CheckpointError, load_pytree, save_pytree
from pglab.training.group import (Member, RunGroup, checkpoint_files, host_metrics, index_lane,
                                  load_checkpoints, require_tensorboard,
                                  spaces_record, stack_lanes, train_pending)
from pglab.training.rundir import EVAL_COLUMNS, ONPOLICY_TRAIN_COLUMNS, CSVLog
from pglab.training.onpolicy import programs as onpolicy_programs, rollout_boundary
from pglab.training.spec import RunSpec, run_dirs

__all__ = ["uses_compiled_loop", "train", "CompiledOnPolicy", "compiled_programs",
           "chunk_schedule", "RECENT", "LOOP_NAME"]

RECENT = 10
"""Episodes averaged in train.csv's episode_return_mean / episode_length_mean (the host
loop's deques)."""
LOOP_NAME = "compiled"
"""loop.json's ``loop``: a checkpoint of this loop (the host loop's have no env.npz)."""
_EPS = 1e-8          # the normalisers' ε (pglab.data.normalize)
_COUNT0 = 1e-4       # RunningMeanStd's initial count


def uses_compiled_loop(spec: Any) -> bool:
    """Whether ``spec`` trains on the compiled loop: an on-policy algorithm on a ``jax:``
    env id (off-policy algorithms on ``jax:`` ids use the host loop on the host view)."""
    return ALGORITHMS[spec.algo].family == "on-policy" and spec.env_id.startswith(JAX_PREFIX)


# ---------------------------------------------------------------------------------------
# running moments in JAX (the numbers of pglab.data.normalize, in float32)


def moments_init(shape: tuple[int, ...]) -> dict:
    """gymnasium's ``RunningMeanStd`` start: mean 0, variance 1, count 1e-4 (``n`` counts
    the samples; the count is n + 1e-4)."""
    return {"mean": jnp.zeros(shape, jnp.float32), "var": jnp.ones(shape, jnp.float32),
            "n": jnp.zeros((), jnp.int32)}


def moments_update(m: dict, x: jax.Array) -> dict:
    """Add a batch x [B, ...] (``RunningMeanStd.update``: Chan et al.'s parallel update)."""
    b = x.shape[0]
    mean, var = x.mean(axis=0), x.var(axis=0)
    count = m["n"].astype(jnp.float32) + _COUNT0
    total = count + b
    delta = mean - m["mean"]
    new_mean = m["mean"] + delta * b / total
    m2 = m["var"] * count + var * b + jnp.square(delta) * count * b / total
    return {"mean": new_mean, "var": m2 / total, "n": m["n"] + b}


def moments_json(m: dict) -> dict:
    """One seed's moments in the format of `pglab.data.ObsNormalizer.state_dict`."""
    m = jax.device_get(m)
    return {"mean": np.asarray(m["mean"], np.float64).tolist(),
            "var": np.asarray(m["var"], np.float64).tolist(),
            "count": float(np.float64(m["n"]) + _COUNT0)}


# ---------------------------------------------------------------------------------------
# the compiled programs


class CompiledOnPolicy:
    """Jitted, seed-vmapped init / train-chunk / evaluate of one on-policy agent
    on one functional env.

    States are raw (typed keys as key data, `pglab.training.group.key_codec`) and stacked
    over seeds: ``states`` (the agent's) and ``carries`` (the envs', `_init_env`).
    ``chunk(states, carries, fractions [K], n)`` trains ``n`` ≤ K rollouts (K =
    ``max_chunk``, one compiled program for every chunk length) and returns the new states
    and carries, per rollout the update's metrics and the episode statistics train.csv
    shows, and the last rollout (the loop drops it; a test compares it with the host
    loop's, without compiling a program of its own for it).
    """

    def __init__(self, algo: str, cfg: Any, env_id: str, max_episode_steps: int | None,
                 max_chunk: int, eval_episodes: int):
        self.algo, self.cfg, self.env_id = algo, cfg, env_id
        self.max_chunk, self.eval_episodes = int(max_chunk), int(eval_episodes)
        probe = make_env(env_id, max_episode_steps=max_episode_steps)
        self.one_hot = None   # (n, start) of a Discrete observation space, fed one-hot
        if one_hot_observations(probe):
            self.one_hot = (int(probe.observation_space.n), int(probe.observation_space.start))
        self.pspec = policy_spec(FlattenObservation(probe) if self.one_hot else probe,
                                 algo.upper())
        self.action_dtype = probe.action_space.dtype
        probe.close()
        fenv = make_functional_env(env_id)
        self.env = fenv.env
        check_compilable(self.env, env_id, algo)
        # As in the host env: the loop's limit replaces the registered one (gymnasium's
        # TimeLimit), a finite MDP's own horizon applies either way.
        self.limit = fenv.max_episode_steps
        if max_episode_steps is not None:
            limits = [max_episode_steps, getattr(self.env, "horizon", None)]
            self.limit = min(n for n in limits if n is not None)
        # gymnasium's envs take no params (their defaults are constants of their own).
        self.params = self.env.default_params if isinstance(self.env, ParamsFuncEnv) else None
        # The host loop's programs: the same agent, and its init for the agent states.
        self.host = onpolicy_programs(algo, cfg, self.pspec.obs_dim,
                                      ActionSpec(self.pspec.discrete, self.pspec.act_dim))
        self.agent, self.raw, self.typed = self.host.agent, self.host.raw, self.host.typed
        self.obs_norm_on = cfg.on("obs_normalization")
        self.reward_scaling_on = cfg.on("reward_scaling")

        agent, raw, typed = self.agent, self.raw, self.typed
        self.init_envs = jax.jit(jax.vmap(self._init_env))

        def iteration(state, carry, fraction):
            key, carry, rollout = self._collect(state["policy"], state["key"], carry)
            new_state, metrics = agent.update(typed({**state, "key": key}), rollout, fraction)
            stats = {"metrics": metrics, **self._episode_stats(carry)}
            return raw(new_state), carry, stats, rollout

        lanes_iteration = jax.vmap(iteration, in_axes=(0, 0, None))

        @functools.partial(jax.jit, donate_argnums=(0, 1))
        def chunk(states, carries, fractions, n):
            _, _, shapes, rollout = jax.eval_shape(lanes_iteration, states, carries,
                                                   fractions[0])
            zeros = lambda lead: lambda s: jnp.zeros(lead + s.shape, s.dtype)
            outs = jax.tree.map(zeros((self.max_chunk,)), shapes)

            def body(i, c):
                states, carries, outs, _ = c
                states, carries, out, rollout = lanes_iteration(states, carries, fractions[i])
                outs = jax.tree.map(lambda buf, v: buf.at[i].set(v), outs, out)
                return states, carries, outs, rollout

            return jax.lax.fori_loop(0, n, body, (states, carries, outs,
                                                  jax.tree.map(zeros(()), rollout)))

        self.chunk = chunk
        self.evaluate = jax.jit(jax.vmap(self._evaluate_lane))

    # -- the env side of one seed -------------------------------------------------------

    def _features(self, obs: jax.Array) -> jax.Array:
        """An env observation as a float32 feature vector (one-hot for Discrete)."""
        if self.one_hot is not None:
            n, start = self.one_hot
            return jax.nn.one_hot(obs - start, n, dtype=jnp.float32)
        return jnp.asarray(obs, jnp.float32).reshape(self.pspec.obs_dim)

    def _normalized(self, m: dict, x: jax.Array) -> jax.Array:
        if not self.obs_norm_on:
            return x
        z = (x - m["mean"]) / jnp.sqrt(m["var"] + _EPS)
        return jnp.clip(z, -self.cfg.obs_clip, self.cfg.obs_clip)

    def _to_env(self, action: jax.Array) -> jax.Array:
        """The host loop's ``Lane.to_env``: Gaussian samples clipped into the box."""
        if self.pspec.discrete:
            return action
        return jnp.clip(action, jnp.asarray(self.pspec.act_low, jnp.float32),
                        jnp.asarray(self.pspec.act_high, jnp.float32))

    def _reset(self, rng: jax.Array) -> tuple:
        """``FunctionalHostEnv.reset``: split one key off the stream, start an episode."""
        key, rng = jax.random.split(rng)
        state, obs, _ = functional_reset(self.env, key, self.params)
        return state, rng, self._features(obs)

    def _env_step(self, state: Any, rng: jax.Array, t: jax.Array, action: jax.Array
                  ) -> tuple:
        """One sub-env step with SAME_STEP autoreset: (state, rng, t, final obs, next obs,
        reward, terminated, truncated); the next obs is the reset's where the episode
        ended."""
        key, rng = jax.random.split(rng)
        state, obs, reward, terminated, _ = functional_step(self.env, state, action, key,
                                                            self.params)
        t = t + 1
        truncated = jnp.asarray(False) if self.limit is None else t >= self.limit
        terminated = jnp.asarray(terminated, bool)
        done = terminated | truncated
        final = self._features(obs)
        r_state, r_rng, r_obs = self._reset(rng)
        pick = lambda a, b: jax.tree.map(lambda x, y: jnp.where(done, x, y), a, b)
        state, rng = pick(r_state, state), pick(r_rng, rng)
        return (state, rng, jnp.where(done, 0, t), final, jnp.where(done, r_obs, final),
                jnp.asarray(reward, jnp.float32), terminated, truncated)

    def init_states(self, seeds: Sequence[int]) -> tuple[Any, Any]:
        """Fresh (agent states, env carries) of ``seeds``, stacked. The agent states are
        the host loop's, seed by seed (one compiled init whatever the number of seeds)."""
        env_keys = np.stack([np.stack([np.asarray(jax.random.PRNGKey(s + i))
                                       for i in range(self.cfg.n_envs)]) for s in seeds])
        states = [self.host.init_states([s]) for s in seeds]
        states = jax.tree.map(lambda *xs: jnp.concatenate(xs), *states)
        return states, self.init_envs(jnp.asarray(env_keys))

    def eval_returns(self, states: Any, carries: Any, seeds: Sequence[int]
                     ) -> list[tuple[float, float, float]]:
        """Evaluate every seed (``seeds``: seed + eval_seed_offset each): per seed (return
        mean, return std, episode length mean), as `pglab.training.evaluation` gives them."""
        keys = np.stack([np.asarray(jax.random.PRNGKey(s)) for s in seeds])
        returns, lengths = jax.device_get(self.evaluate(states, carries["obs_moments"],
                                                        jnp.asarray(keys)))
        return [(float(np.mean(r.astype(np.float64))), float(np.std(r.astype(np.float64))),
                 float(np.mean(ln))) for r, ln in zip(returns, lengths)]

    def _init_env(self, env_keys: jax.Array) -> dict:
        """The env carry of a fresh run of one seed s: the host loop's ``vec.reset(seed=s)``
        (``env_keys`` [E]: sub-env i from PRNGKey(s + i)) and its first update of the
        observation moments."""
        e = self.cfg.n_envs
        states, rngs, obs = jax.vmap(self._reset)(env_keys)
        obs_m = moments_init((self.pspec.obs_dim,))
        if self.obs_norm_on:
            obs_m = moments_update(obs_m, obs)
        carry = {
            "env": states, "rng": rngs, "t": jnp.zeros(e, jnp.int32),
            "obs": self._normalized(obs_m, obs), "episode_start": jnp.ones(e, bool),
            "ep_return": jnp.zeros(e, jnp.float32), "ep_length": jnp.zeros(e, jnp.int32),
            "episodes": jnp.zeros((), jnp.int32),
            "recent_returns": jnp.zeros(RECENT, jnp.float32),
            "recent_lengths": jnp.zeros(RECENT, jnp.int32),
            "obs_moments": obs_m, "ret_moments": moments_init(()),
            "ret": jnp.zeros(e, jnp.float32)}
        return carry

    def _scaled(self, carry: dict, reward: jax.Array, done: jax.Array) -> tuple:
        """`pglab.data.RewardScaler`: r / √(Var[R] + ε) clipped, R the running discounted
        return, reset after an episode end."""
        if not self.reward_scaling_on:
            return reward, carry
        ret = carry["ret"] * self.cfg.gamma + reward
        m = moments_update(carry["ret_moments"], ret)
        scaled = jnp.clip(reward / jnp.sqrt(m["var"] + _EPS), -self.cfg.reward_clip,
                          self.cfg.reward_clip)
        return scaled, {**carry, "ret_moments": m, "ret": jnp.where(done, 0.0, ret)}

    def _record_episodes(self, carry: dict, done: jax.Array) -> dict:
        """Append the episodes that ended this step, in sub-env order, to the ring of the
        last `RECENT` (the host loop's deques), and count them."""
        order = jnp.cumsum(done) - 1                       # rank among this step's ends
        n_done = done.sum()
        keep = done & (order >= n_done - RECENT)           # only the last RECENT matter
        slot = jnp.where(keep, (carry["episodes"] + order) % RECENT, RECENT)  # RECENT: drop
        returns = carry["recent_returns"].at[slot].set(carry["ep_return"], mode="drop")
        lengths = carry["recent_lengths"].at[slot].set(carry["ep_length"], mode="drop")
        return {**carry, "recent_returns": returns, "recent_lengths": lengths,
                "episodes": carry["episodes"] + n_done.astype(jnp.int32),
                "ep_return": jnp.where(done, 0.0, carry["ep_return"]),
                "ep_length": jnp.where(done, 0, carry["ep_length"])}

    def _collect(self, policy: jax.Array, agent_key: jax.Array, carry: dict) -> tuple:
        """One rollout of one seed with the policy parameters ``policy`` (the host loop's
        ``collect`` and ``Lane.step``): the advanced agent key (key data), the carry and
        the rollout [T, E] (`pglab.agents.onpolicy`'s layout)."""

        def step(c, _):
            key, carry, params = c
            state, action = self.agent.explore(
                {"policy": params, "key": jax.random.wrap_key_data(key)}, carry["obs"])
            key = jax.random.key_data(state["key"])
            env, rng, t, final, nxt, reward, term, trunc = jax.vmap(self._env_step)(
                carry["env"], carry["rng"], carry["t"], self._to_env(action))
            done = term | trunc
            obs_m = carry["obs_moments"]
            if self.obs_norm_on:
                obs_m = moments_update(obs_m, nxt)
            scaled, carry = self._scaled(carry, reward, done)
            row = {"obs": carry["obs"], "action": action, "reward": scaled,
                   "next_obs": self._normalized(obs_m, final), "terminated": term,
                   "truncated": trunc, "episode_start": carry["episode_start"]}
            carry = {**carry, "env": env, "rng": rng, "t": t, "obs_moments": obs_m,
                     "obs": self._normalized(obs_m, nxt), "episode_start": done,
                     "ep_return": carry["ep_return"] + reward,
                     "ep_length": carry["ep_length"] + 1}
            return (key, self._record_episodes(carry, done), params), row

        (key, carry, _), rollout = jax.lax.scan(step, (agent_key, carry, policy),
                                                length=self.cfg.n_steps)
        return key, carry, rollout

    def _episode_stats(self, carry: dict) -> dict:
        return {k: carry[k] for k in ("episodes", "recent_returns", "recent_lengths")}

    def _evaluate_lane(self, state: Any, obs_m: dict, rng: jax.Array) -> tuple:
        """`pglab.training.evaluation.evaluate` for one seed: ``eval_episodes`` episodes of
        the noiseless policy on the key stream ``rng`` (PRNGKey(seed + eval_seed_offset)),
        the observations normalised with the moments ``obs_m`` (not updated); returns and
        lengths [episodes]."""
        episodes, limit = self.eval_episodes, self.limit
        typed = self.typed(state)
        env_state, rng, obs = self._reset(rng)

        def cond(c):
            return c["k"] < episodes

        def body(c):
            action = self.agent.act(typed, self._normalized(obs_m, c["obs"]))
            key, rng = jax.random.split(c["rng"])
            env_state, o, reward, term, _ = functional_step(
                self.env, c["env"], self._to_env(action), key, self.params)
            t = c["t"] + 1
            done = jnp.asarray(term, bool) | (False if limit is None else t >= limit)
            ep_ret = c["ep_return"] + jnp.asarray(reward, jnp.float32)
            k = c["k"]
            returns = jnp.where(done, c["returns"].at[k].set(ep_ret, mode="drop"),
                                c["returns"])
            lengths = jnp.where(done, c["lengths"].at[k].set(t, mode="drop"), c["lengths"])
            r_state, r_rng, r_obs = self._reset(rng)
            # the host resets after every episode but the last (its stream is reseeded next time)
            again = done & (k + 1 < episodes)
            pick = lambda a, b: jax.tree.map(lambda x, y: jnp.where(again, x, y), a, b)
            return {"env": pick(r_state, env_state), "rng": pick(r_rng, rng),
                    "obs": jnp.where(again, r_obs, self._features(o)),
                    "t": jnp.where(done, 0, t), "ep_return": jnp.where(done, 0.0, ep_ret),
                    "k": k + done.astype(jnp.int32), "returns": returns, "lengths": lengths}

        c = jax.lax.while_loop(cond, body, {
            "env": env_state, "rng": rng, "obs": obs, "t": jnp.zeros((), jnp.int32),
            "ep_return": jnp.zeros((), jnp.float32), "k": jnp.zeros((), jnp.int32),
            "returns": jnp.zeros(episodes, jnp.float32),
            "lengths": jnp.zeros(episodes, jnp.int32)})
        return c["returns"], c["lengths"]


def check_compilable(env: Any, env_id: str, algo: str) -> None:
    """Refuse what a compiled step cannot do: under jit nothing can refuse an action, so a
    finite MDP with masked actions (which the on-policy agents do not know of; the host
    env refuses them) cannot be trained here."""
    if isinstance(env, FiniteMDPFunctional) and not np.all(np.asarray(env.default_params.mask)):
        raise ValueError(f"{env_id!r} masks some actions; {algo} samples from every action "
                         f"and the compiled loop cannot refuse a masked one under jit. Train "
                         f"it on an MDP whose actions are all allowed in every state.")


@functools.lru_cache(maxsize=8)
def compiled_programs(algo: str, cfg: Any, env_id: str, max_episode_steps: int | None,
                      max_chunk: int, eval_episodes: int) -> CompiledOnPolicy:
    """The `CompiledOnPolicy` of these settings, built once per process."""
    return CompiledOnPolicy(algo, cfg, env_id, max_episode_steps, max_chunk, eval_episodes)


def chunk_schedule(n_iterations: int, batch: int, protocol: Any) -> list[int]:
    """The rollouts (0-based) after which the host loop evaluates or checkpoints: the first
    rollout boundary at or past each multiple of ``eval_every`` and of the checkpoint
    interval, and the last rollout. A chunk ends at each."""
    ends = []
    for it in range(n_iterations):
        step, prev = (it + 1) * batch, it * batch
        if it == n_iterations - 1 or any(step // k > prev // k for k in (
                protocol.eval_every, protocol.checkpoint_interval)):
            ends.append(it)
    return ends


def _longest_chunk(ends: Sequence[int], first: int) -> int:
    return max(e - s for s, e in zip([first - 1] + list(ends[:-1]), ends)) if ends else 1


# ---------------------------------------------------------------------------------------
# per-seed host side


class Lane:
    """One seed's run directory, logs and the episode statistics of its last logged row
    (what `pglab.training.group.RunGroup` reads); its env lives in the compiled carry."""

    def __init__(self, seed: int, run_dir: Path):
        self.seed, self.run_dir = seed, run_dir
        self.eval_log = CSVLog(run_dir / "eval.csv", EVAL_COLUMNS)
        self.train_log = CSVLog(run_dir / "train.csv", ONPOLICY_TRAIN_COLUMNS)
        self.episodes = 0
        self.recent_returns: collections.deque = collections.deque(maxlen=RECENT)
        self.recent_lengths: collections.deque = collections.deque(maxlen=RECENT)
        self.carry: Any = None   # a resumed seed's env carry, until the group stacks them

    def show(self, episodes: int, returns: np.ndarray, lengths: np.ndarray) -> None:
        """Take the statistics of one rollout's end: the count and the ring of the last
        `RECENT` episodes (oldest first, as the host loop's deques hold them)."""
        self.episodes = int(episodes)
        held = min(self.episodes, RECENT)
        order = [(self.episodes - held + j) % RECENT for j in range(held)]
        self.recent_returns.clear()
        self.recent_returns.extend(float(returns[k]) for k in order)
        self.recent_lengths.clear()
        self.recent_lengths.extend(int(lengths[k]) for k in order)


# ---------------------------------------------------------------------------------------
# the loop


def train(spec: RunSpec, quiet: bool = False) -> list[dict]:
    """Train every seed of ``spec`` (an on-policy algorithm on a ``jax:`` id) to
    ``spec.loop.steps`` on the compiled loop, resuming what exists on disk. Returns one
    summary per seed (the contents of its done.json)."""
    if not uses_compiled_loop(spec):
        raise ValueError(f"the compiled loop trains on-policy algorithms on 'jax:' env ids; "
                         f"got {spec.algo} on {spec.env_id!r}")
    with pinned(spec.cpu):
        if spec.tensorboard:
            require_tensorboard()  # a missing extra fails before anything is written
        batch = spec.agent.batch_size
        n_iterations = math.ceil(spec.loop.steps / batch)
        longest = _longest_chunk(chunk_schedule(n_iterations, batch, spec.loop), 0)
        progs = compiled_programs(spec.algo, spec.agent, spec.env_id,
                                  spec.loop.max_episode_steps, longest,
                                  spec.loop.eval_episodes)
        return train_pending([(spec, run_dirs(spec))], lambda members, start: CompiledGroup(
            members, start, progs).train(quiet))[0]


class CompiledGroup:
    """Seeds resumed from the same rollout boundary, trained together by one compiled
    program: their stacked agent states and env carries."""

    def __init__(self, members: list[Member], start: int, progs: CompiledOnPolicy):
        spec = members[0][0]
        self.spec, self.cfg, self.loop, self.start, self.progs = \
            spec, spec.agent, spec.loop, start, progs
        self.batch = self.cfg.batch_size
        if start % self.batch:
            raise CheckpointError(f"checkpoint step {start} is not a whole number of rollouts "
                                  f"of {self.batch} steps; it was written with another n_steps "
                                  f"or n_envs")
        self.lanes = [Lane(seed, d) for _, seed, d in members]
        p = progs.pspec
        spaces = spaces_record(p.obs_dim, p.act_dim, p.discrete, p.act_low, p.act_high,
                               progs.action_dtype, progs.one_hot)
        self.run = RunGroup(self.lanes, [spec.callbacks] * len(self.lanes), self.loop,
                            spec.tensorboard, "Lower the learning rate or max_kl, check the "
                            "env's reward scale", spaces)
        self.states, self.carries = progs.init_states([lane.seed for lane in self.lanes])
        self.n_iterations = math.ceil(self.loop.steps / self.batch)
        self.ends = chunk_schedule(self.n_iterations, self.batch, self.loop)
        if start > 0:
            self.resume(start)
        else:
            self.run.truncate(0)

    def resume(self, start: int) -> None:
        """Continue from every seed's checkpoint at ``start``: agent state, env carry."""
        template = index_lane(self.carries, 0)

        def restore(lane: Lane, ckpt: Path, host: dict) -> None:
            if host.get("loop") != LOOP_NAME:
                raise CheckpointError(f"{ckpt} was written by the host loop (no env carry); "
                                      f"the compiled loop cannot continue it: train in a new "
                                      f"--out")
            lane.carry, _ = load_pytree(template, ckpt / "env.npz")

        self.states, hosts = load_checkpoints(self.progs, self.states, self.lanes, start,
                                              restore)
        self.carries = stack_lanes([lane.carry for lane in self.lanes])
        for lane in self.lanes:
            lane.carry = None
        self.run.truncate(start)
        self.run.start_clock(start, float(hosts[-1]["wall_time"]))

    # -- the algorithm box ------------------------------------------------------------------

    def fractions(self, first: int, n: int) -> np.ndarray:
        """The learning-rate fractions of rollouts first .. first + n − 1, as the host loop
        computes them, padded to the program's chunk length."""
        out = np.ones(self.progs.max_chunk, np.float32)
        if self.cfg.on("lr_annealing"):
            out[:n] = [np.float32(1.0 - it / self.n_iterations) for it in range(first, first + n)]
        return out

    def train_chunk(self, first: int, last: int) -> None:
        """Rollouts ``first`` .. ``last`` in one call, then their train.csv rows."""
        n = last - first + 1
        t0 = time.perf_counter()
        self.states, self.carries, outs, _ = self.progs.chunk(
            self.states, self.carries, jnp.asarray(self.fractions(first, n)), jnp.int32(n))
        outs = jax.device_get(outs)
        rate = n * self.batch / max(time.perf_counter() - t0, 1e-9)
        for j in range(n):
            for i, lane in enumerate(self.lanes):
                lane.show(outs["episodes"][j, i], outs["recent_returns"][j, i],
                          outs["recent_lengths"][j, i])
            metrics = host_metrics({k: v[j] for k, v in outs["metrics"].items()})
            self.run.log((first + j + 1) * self.batch, metrics,
                         lambda i: {"steps_per_second": rate}, iteration=first + j + 1)

    def evaluate(self, step: int) -> None:
        offset = self.loop.eval_seed_offset
        self.run.write_evaluations(step, self.progs.eval_returns(
            self.states, self.carries, [lane.seed + offset for lane in self.lanes]))

    def checkpoint(self, step: int, only: Sequence[int] | None = None) -> None:
        def files(i: int) -> dict:
            carry = index_lane(self.carries, i)
            host = {"loop": LOOP_NAME, "obs_norm": moments_json(carry["obs_moments"]),
                    "step": step, "wall_time": self.run.wall()}
            return checkpoint_files(
                self.progs.typed(index_lane(self.states, i)), step, host,
                {"env.npz": lambda p: save_pytree(carry, p, {"step": step})})
        self.run.checkpoint(step, files, only)

    def train(self, quiet: bool) -> list[dict]:
        """Chunks of rollouts → rows, evaluating and checkpointing where the host loop
        does; returns each seed's summary."""
        run, batch = self.run, self.batch
        if self.start == 0:
            self.evaluate(0)
        total = self.n_iterations * batch
        seeds = ",".join(str(lane.seed) for lane in self.lanes)
        desc = f"{self.spec.algo} {self.spec.env_id} seeds {seeds} (compiled)"
        one_by_one = bool(self.spec.callbacks)   # a callback may stop a seed after any row
        it = self.start // batch
        with training_progress(desc, total, self.start, quiet) as progress:
            while it < self.n_iterations:
                last = it if one_by_one else next(e for e in self.ends if e >= it)
                self.train_chunk(it, last)
                step, prev = (last + 1) * batch, last * batch
                done = rollout_boundary(self, step, prev, last == self.n_iterations - 1,
                                        last + 1)
                progress(step, eval=run.last_eval)
                if done:
                    break
                it = last + 1
        return run.finish(total, iterations=self.n_iterations)
