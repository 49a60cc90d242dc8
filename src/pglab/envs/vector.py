"""Vector envs for the on-policy agents, and what their policies need from the spaces.

:func:`make_vec_env` is ``gymnasium.make_vec`` with the autoreset mode set explicitly to
``SAME_STEP``: when a sub-env's episode ends, ``step`` resets it at once, returns the first
observation of the next episode, and puts the true last observation in
``info["final_obs"]``. :func:`true_next_obs` rebuilds the next observation of every step
from that, which is what GAE needs to bootstrap a truncated episode from V(s_T) rather
than from the next episode's first state (and what ``NEXT_STEP`` mode would hide behind an
extra, action-less step per episode). A ``Dict`` or ``Tuple`` observation space pglab
flattens (`pglab.envs.make.flattens`) is flattened in every sub-env, as `make_env` does.

References:
    Gymnasium 1.x vector API, "Autoreset modes" (gymnasium.vector.AutoresetMode).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.wrappers import FlattenObservation

from pglab.envs.functional import JAX_PREFIX, jax_env_spec
from pglab.envs.make import (check_flat_observations, env_name, flattened_structure, flattens,
                             make_env)

__all__ = ["PolicySpec", "make_vec_env", "one_hot_observations", "policy_spec", "true_next_obs",
           "VECTORIZATION"]

VECTORIZATION = ("sync", "async")


@dataclass(frozen=True)
class PolicySpec:
    """The spaces of an env as an on-policy agent sees them."""

    obs_dim: int
    discrete: bool
    act_dim: int
    """Number of actions (Discrete) or the action vector's length (Box)."""
    act_low: np.ndarray | None
    act_high: np.ndarray | None
    flatten: dict | None = None
    """The `pglab.envs.make.observation_structure` of the Dict or Tuple observation space
    the env flattens, or None if its observations are flat (or a one-hot Discrete)."""


def policy_spec(env: gymnasium.Env, algo: str = "this agent") -> PolicySpec:
    """Check env suits an on-policy agent (flat Box observations; Discrete or 1-D Box
    actions) and return its dimensions.

    Raises:
        ValueError: naming the unsupported space and what to do instead.
    """
    name = env_name(env)
    check_flat_observations(env, algo)
    obs = env.observation_space
    act = env.action_space
    if isinstance(act, spaces.Discrete):
        if act.start != 0:
            raise ValueError(f"{algo} needs Discrete actions numbered from 0; {name} has {act}.")
        return PolicySpec(int(obs.shape[0]), True, int(act.n), None, None,
                          flattened_structure(env))
    if isinstance(act, spaces.Box) and len(act.shape) == 1 and act.shape[0] >= 1 \
            and np.issubdtype(act.dtype, np.floating):
        return PolicySpec(int(obs.shape[0]), False, int(act.shape[0]),
                          act.low.astype(np.float64), act.high.astype(np.float64),
                          flattened_structure(env))
    raise ValueError(f"{algo} supports Discrete actions (a categorical policy) and 1-D Box "
                     f"actions (a Gaussian policy); {name} has {act}. MultiDiscrete, Tuple "
                     f"and Dict action spaces are not supported.")


def one_hot_observations(env: gymnasium.Env) -> bool:
    """Whether env's observations are state indices (``Discrete``), which the on-policy
    loop feeds to the networks one-hot (``gymnasium.wrappers.FlattenObservation``)."""
    return isinstance(env.observation_space, spaces.Discrete)


def make_vec_env(env_id: str, n_envs: int, *, vectorization: str = "sync",
                 max_episode_steps: int | None = None, one_hot: bool = False,
                 flatten_obs: bool = True, **kwargs: Any) -> gymnasium.vector.VectorEnv:
    """``n_envs`` copies of ``env_id`` in a gymnasium vector env with SAME_STEP autoreset.

    Args:
        env_id: a registered id; an unknown one gets close-match suggestions.
        n_envs: number of sub-envs, >= 1.
        vectorization: ``sync`` (one process; its sub-envs can be snapshotted for exact
            resume) or ``async`` (one subprocess per sub-env).
        max_episode_steps: overrides the registered time limit.
        one_hot: wrap each sub-env in ``FlattenObservation`` (Discrete observations become
            one-hot vectors; see `one_hot_observations`).
        flatten_obs: wrap each sub-env in ``FlattenObservation`` when its observation space
            is a Dict or Tuple pglab flattens (`pglab.envs.make.flattens`), as `make_env`
            does; False keeps the structured observations.
        **kwargs: passed to the env's constructor.

    The caller seeds with ``vec.reset(seed=s)``, which seeds sub-env i with s + i.
    """
    if isinstance(n_envs, bool) or not isinstance(n_envs, (int, np.integer)) or n_envs < 1:
        raise ValueError(f"n_envs must be a positive integer, got {n_envs!r}")
    if vectorization not in VECTORIZATION:
        raise ValueError(f"vectorization must be 'sync' or 'async', got {vectorization!r}")
    # make_env gives the friendly errors (unknown id, missing dependency, bad limits).
    probe = make_env(env_id, max_episode_steps=max_episode_steps, flatten_obs=False, **kwargs)
    structured = flatten_obs and flattens(probe.observation_space)
    probe.close()
    extra = {} if max_episode_steps is None else {"max_episode_steps": int(max_episode_steps)}
    vector_kwargs: dict[str, Any] = {"autoreset_mode": AutoresetMode.SAME_STEP}
    if vectorization == "async":
        # Forking a process that runs JAX's thread pools can deadlock the child; spawn
        # starts clean interpreters (slower to start, safe).
        vector_kwargs["context"] = "spawn"
    wrappers = [FlattenObservation] if one_hot or structured else None
    # gymnasium reads "jax:X" as "import jax, then make X": a jax: id goes by its spec.
    target = jax_env_spec(env_id) if env_id.startswith(JAX_PREFIX) else env_id
    return gymnasium.make_vec(target, int(n_envs), vectorization_mode=vectorization,
                              vector_kwargs=vector_kwargs, wrappers=wrappers, **extra, **kwargs)


def true_next_obs(obs: np.ndarray, info: dict, done: np.ndarray) -> np.ndarray:
    """The next observation of each sub-env's last step: ``obs`` where the episode goes on,
    ``info["final_obs"]`` where it ended (SAME_STEP autoreset)."""
    if not done.any():
        return obs
    out = np.array(obs, copy=True)
    final = info["final_obs"]
    for i in np.flatnonzero(done):
        out[i] = final[i]
    return out
