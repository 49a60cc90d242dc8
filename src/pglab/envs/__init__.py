"""Environments: ``make_env`` over gymnasium 1.x, observation normalisation state, and the
space checks continuous-control agents are built from."""

from pglab.envs.make import (
    EnvSpec,
    continuous_spec,
    list_env_ids,
    make_env,
    obs_normalization_state,
    set_obs_normalization_state,
)

__all__ = ["EnvSpec", "continuous_spec", "list_env_ids", "make_env", "obs_normalization_state",
           "set_obs_normalization_state"]

# Exact JSON snapshots of an env's dynamic state, for mid-episode checkpoints.
from pglab.envs.state import env_state, restore_env_state, supports_state

__all__ += ["env_state", "restore_env_state", "supports_state"]

# pglab's own envs register themselves with gymnasium on import (pglab/ContinuousBandit-v0).
from pglab.envs import bandit  # noqa: E402,F401

# Vector envs and space checks of the on-policy agents.
from pglab.envs.vector import PolicySpec, make_vec_env, policy_spec, true_next_obs  # noqa: E402

__all__ += ["PolicySpec", "make_vec_env", "policy_spec", "true_next_obs"]

# pglab/LQR-v0 (a linear-quadratic regulator), pglab/TwoState-v0 and pglab/FiniteMDP-v0 (a
# pglab.theory FiniteMDP as an env).
from pglab.envs import finite, lqr  # noqa: F401

# JAX-native (functional) envs, named jax:<id>: make_env gives their host view,
# make_functional_env the functional env itself (pglab.envs.functional).
from pglab.envs.functional import FunctionalEnv, list_jax_env_ids  # noqa: E402
from pglab.envs.make import make_functional_env  # noqa: E402

__all__ += ["FunctionalEnv", "list_jax_env_ids", "make_functional_env"]
