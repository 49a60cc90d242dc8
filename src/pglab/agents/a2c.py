"""Advantage actor-critic (A2C): the synchronous form of A3C.

Per rollout of ``n_steps`` steps from each of ``n_envs`` envs, one gradient step of RMSProp
on −Ê[log π(a|s)·Â] + c_v·½Ê[(V(s) − R)²] − c_e·H[π], where Â, R come from GAE(λ) with the
value function the rollout was collected with: λ = 1 gives the n-step returns of Mnih et
al. (bootstrapped from V at the end of the rollout and at truncations), λ < 1 GAE(λ).

References:
    Mnih et al., "Asynchronous Methods for Deep Reinforcement Learning", ICML 2016 (A3C;
    Algorithm S3). OpenAI baselines' a2c and Stable-Baselines3's A2C for the synchronous
    form and its defaults.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import optax

from pglab.agents.onpolicy import (ActionSpec, OnPolicyAgent, OnPolicyConfig, act_fn,
                                   apply_lr, explained_variance, explore_fn, flatten_time,
                                   gradient_chain, normalize, policy_head, value_net)
from pglab.config import check_real
from pglab.losses import gae, policy_gradient_loss, value_loss


@dataclass(frozen=True)
class A2CConfig(OnPolicyConfig):
    """A2C. Defaults: 8 envs × 5 steps, RMSProp lr 7e-4 (decay 0.99, ε 1e-5), λ = 1 (n-step
    returns), c_v = 0.5, no entropy bonus, gradient norm clipped at 0.5 (Stable-Baselines3
    A2C; OpenAI baselines a2c uses 16 envs). The PPO-specific code-level optimisations are
    off; the switches turn them on."""

    n_envs: int = 8
    n_steps: int = 5
    gae_lambda: float = 1.0
    code_level_optimizations: bool = False
    gradient_clipping: bool | None = True
    lr: float = 7e-4
    """RMSProp learning rate (SB3 A2C: 7e-4)."""
    rms_decay: float = 0.99
    """RMSProp decay α (SB3 A2C: 0.99)."""
    rms_eps: float = 1e-5
    """RMSProp ε, added to the root (SB3 A2C: 1e-5)."""
    value_coef: float = 0.5
    """Weight c_v of the value loss (A3C / SB3: 0.5)."""
    entropy_coef: float = 0.0
    """Weight c_e of the entropy bonus (SB3: 0; A3C Atari: 0.01)."""

    def __post_init__(self):
        super().__post_init__()
        check_real("lr", self.lr, 0, None, lo_open=True)
        check_real("rms_decay", self.rms_decay, 0, 1, hi_open=True)
        check_real("rms_eps", self.rms_eps, 0, None, lo_open=True)
        check_real("value_coef", self.value_coef, 0, None)
        check_real("entropy_coef", self.entropy_coef, 0, None)


def make_a2c(cfg: A2CConfig, obs_dim: int, action: ActionSpec) -> OnPolicyAgent:
    policy = policy_head(cfg, obs_dim, action)
    value = value_net(cfg, obs_dim)
    tx = gradient_chain(cfg, optax.scale_by_rms(decay=cfg.rms_decay, eps=cfg.rms_eps,
                                                eps_in_sqrt=False))

    def init(key):
        k_pi, k_v, key = jax.random.split(key, 3)
        obs0 = jnp.zeros((obs_dim,), jnp.float32)
        params = {"policy": policy.net.init(k_pi, obs0), "value": value.init(k_v, obs0)}
        return {**params, "opt": tx.init(params), "key": key}

    def update(state, rollout, lr_fraction):
        values = value.apply(state["value"], rollout["obs"])
        next_values = value.apply(state["value"], rollout["next_obs"])
        adv, ret = gae(rollout["reward"], values, next_values, rollout["terminated"],
                       rollout["truncated"], cfg.gamma, cfg.gae_lambda)
        obs, act = flatten_time(rollout["obs"]), flatten_time(rollout["action"])
        adv = jax.lax.stop_gradient(flatten_time(adv))
        ret = jax.lax.stop_gradient(flatten_time(ret))
        if cfg.on("advantage_normalization"):
            adv = normalize(adv)

        def loss_fn(params):
            d = policy.dist(params["policy"], obs)
            pg = policy_gradient_loss(policy.log_prob(d, act), adv)
            vf = value_loss(value.apply(params["value"], obs), ret)
            entropy = policy.entropy(d).mean()
            return pg + cfg.value_coef * vf - cfg.entropy_coef * entropy, {
                "policy_loss": pg, "value_loss": vf, "entropy": entropy}

        params = {"policy": state["policy"], "value": state["value"]}
        grads, metrics = jax.grad(loss_fn, has_aux=True)(params)
        direction, opt = tx.update(grads, state["opt"], params)
        params = optax.apply_updates(params, apply_lr(direction, cfg.lr, lr_fraction))
        metrics = {**metrics, "grad_norm": optax.tree.norm(grads),
                   "explained_variance": explained_variance(ret, flatten_time(values)),
                   "lr": cfg.lr * lr_fraction}
        return {**params, "opt": opt, "key": state["key"]}, metrics

    return OnPolicyAgent(config=cfg, policy=policy, init=init, explore=explore_fn(policy),
                         act=act_fn(policy), update=update)
