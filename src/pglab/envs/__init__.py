"""Environments: ``make_env`` over gymnasium 1.x, observation normalisation state, and the
space checks continuous-control agents are built from."""

from pglab.envs.make import (
    EnvSpec,
    continuous_spec,
    freeze_obs_normalization,
    list_env_ids,
    make_env,
    obs_normalization_state,
    set_obs_normalization_state,
)

__all__ = ["EnvSpec", "continuous_spec", "freeze_obs_normalization", "list_env_ids", "make_env",
           "obs_normalization_state", "set_obs_normalization_state"]

# Exact JSON snapshots of an env's dynamic state, for mid-episode checkpoints.
from pglab.envs.state import env_state, restore_env_state, supports_state

__all__ += ["env_state", "restore_env_state", "supports_state"]

# pglab's own envs register themselves with gymnasium on import (pglab/ContinuousBandit-v0).
from pglab.envs import bandit  # noqa: E402,F401
