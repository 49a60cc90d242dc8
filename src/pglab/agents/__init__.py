"""Deep agents by name, and the TD3-ALD paper's five configurations as presets.

`ALGORITHMS[name]` gives the default config of an algorithm and the function that builds
its `Agent` from a config and the observation/action dimensions.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple

from pglab.agents.base import Agent
from pglab.agents.sac import SACConfig, make_sac
from pglab.agents.a2c import A2CConfig, make_a2c
from pglab.agents.ppo import PPOConfig, make_ppo, ppo_kl_config
from pglab.agents.reinforce import ReinforceConfig, make_reinforce
from pglab.agents.trpo import TRPOConfig, make_trpo, npg_config
from pglab.agents.td3 import (TRACED_FIELDS, TD3Config, ddpg_config, has_critic_only_updates,
                              make_td3, td3_ald_config)


class Algorithm(NamedTuple):
    default_config: Callable[[], Any]
    make: Callable[..., Any]
    """(config, obs_dim, act_dim) -> Agent off-policy; (config, obs_dim, ActionSpec) ->
    OnPolicyAgent on-policy."""
    summary: str
    family: str = "off-policy"
    """off-policy (replay, `pglab.training.offpolicy`) or on-policy (rollouts,
    `pglab.training.onpolicy`)."""
    traced: tuple[str, ...] = ()
    """Config fields the agent reads from its state (`Agent.hyper`) rather than compiling
    in: configs that differ only in them share compiled programs, and may share a batch."""
    critic_only_updates: Callable[[Any], bool] = lambda cfg: False
    """Whether a config's agent makes updates that leave its policy unchanged
    (`Agent.critic_step_keeps_policy` with ``policy_delay`` > 1), read from the config
    alone, without building the agent or starting JAX."""


ALGORITHMS: dict[str, Algorithm] = {
    "ddpg": Algorithm(ddpg_config, make_td3, "DDPG as re-implemented in the TD3 paper",
                      traced=TRACED_FIELDS, critic_only_updates=has_critic_only_updates),
    "td3": Algorithm(TD3Config, make_td3, "TD3 (Fujimoto et al. 2018)", traced=TRACED_FIELDS,
                     critic_only_updates=has_critic_only_updates),
    "td3-ald": Algorithm(td3_ald_config, make_td3,
                         "TD3 with the annealed preconditioned Langevin actor",
                         traced=TRACED_FIELDS, critic_only_updates=has_critic_only_updates),
    "sac": Algorithm(SACConfig, make_sac, "SAC with learned temperature (Haarnoja et al. 2018b)"),
    "reinforce": Algorithm(ReinforceConfig, make_reinforce,
                           "REINFORCE with reward-to-go and a learned baseline (Williams 1992)",
                           "on-policy"),
    "a2c": Algorithm(A2CConfig, make_a2c, "Synchronous advantage actor-critic (Mnih et al. 2016)",
                     "on-policy"),
    "npg": Algorithm(npg_config, make_trpo,
                     "(Truncated) natural policy gradient by conjugate gradient (Kakade 2001)",
                     "on-policy"),
    "trpo": Algorithm(TRPOConfig, make_trpo, "TRPO (Schulman et al. 2015)", "on-policy"),
    "ppo": Algorithm(PPOConfig, make_ppo, "PPO with the clipped surrogate (Schulman et al. 2017)",
                     "on-policy"),
    "ppo-kl": Algorithm(ppo_kl_config, make_ppo,
                        "PPO with the adaptive KL penalty (Schulman et al. 2017, §4)",
                        "on-policy"),
}

# Shared settings of the TD3-ALD paper's experiments (theory.md §10): (64, 64) tanh actor
# and critics, critic Adam 1e-3, τ = 0.001, TD3's target noise, clip and delay. The paper's
# main text is silent on the rest; pglab's choices: actor learning rate 1e-3 (TD3's), γ_rms
# = 0.99, δ = 1e-8, and LayerNorm after each actor hidden layer in all five configurations
# ("the hyperparameters that are not related to exploration are identical across all the
# algorithms"; OpenAI Baselines' DDPG, the paper's codebase, has --layer-norm on by default
# for every exploration type). Parameter noise starts at σ₀ = δ (exploration_sigma=None),
# as Baselines' adaptive-param_δ does.
_PAPER = dict(actor_hidden=(64, 64), critic_hidden=(64, 64), activation="tanh",
              critic_lr=1e-3, actor_lr=1e-3, tau=0.001, rms_decay=0.99, rms_eps=1e-8,
              actor_layer_norm=True)


class Preset(NamedTuple):
    algo: str
    summary: str
    overrides: dict


PRESETS: dict[str, Preset] = {
    "a": Preset("td3", "TD3 + Gaussian action noise, RMSProp actor",
                dict(_PAPER, actor_optimizer="rmsprop", exploration="gaussian",
                     exploration_sigma=0.1)),
    "b": Preset("td3", "TD3 + adaptive parameter noise, RMSProp actor",
                dict(_PAPER, actor_optimizer="rmsprop", exploration="param",
                     exploration_sigma=None, param_noise_target=0.2)),
    "c": Preset("td3-ald", "TD3-ALD without exploration noise",
                dict(_PAPER, actor_optimizer="langevin", exploration="none", beta=1e-4)),
    "d": Preset("td3-ald", "TD3-ALD + Gaussian action noise",
                dict(_PAPER, actor_optimizer="langevin", exploration="gaussian",
                     exploration_sigma=0.1, beta=1e-4)),
    "e": Preset("td3-ald", "TD3-ALD + adaptive parameter noise",
                dict(_PAPER, actor_optimizer="langevin", exploration="param",
                     exploration_sigma=None, param_noise_target=0.2, beta=1e-4)),
}


def agent_config(algo: str, preset: str | None = None) -> Any:
    """The default config of ``algo``, with ``preset``'s settings applied."""
    if algo not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algo!r}; choose one of {', '.join(ALGORITHMS)}")
    cfg = ALGORITHMS[algo].default_config()
    if preset is None:
        return cfg
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    p = PRESETS[preset]
    if p.algo != algo:
        raise ValueError(f"preset {preset!r} ({p.summary}) is a {p.algo} configuration, not "
                         f"{algo}; use --algo {p.algo} --preset {preset}")
    return dataclasses.replace(cfg, **p.overrides)


__all__ = ["Agent", "ALGORITHMS", "PPOConfig", "make_ppo", "ppo_kl_config",
           "A2CConfig", "make_a2c", "ReinforceConfig", "make_reinforce", "TRPOConfig",
           "make_trpo", "npg_config", "PRESETS", "agent_config", "TD3Config", "SACConfig",
           "make_td3", "make_sac", "ddpg_config", "td3_ald_config"]
