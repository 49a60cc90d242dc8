"""Proximal Policy Optimization: the clipped surrogate and the adaptive KL penalty.

Per rollout: advantages by GAE(λ) with the value function the rollout was collected with,
then ``epochs`` passes of minibatch Adam on

    L = L^policy − c_v · L^V + c_e · H[π],

where L^policy is the clipped surrogate (``objective="clip"``, PPO paper eq. 7) or
r·Â − β·KL(π_old ‖ π) (``objective="kl"``, eq. 8), and after the epochs β is doubled or
halved when the mean KL left the band [d_targ/1.5, 1.5·d_targ] (theory.md §8). The
policy and the value function are separate networks trained by one Adam on the sum of the
losses, as in OpenAI baselines' ``ppo2`` for MuJoCo.

References:
    Schulman, Wolski, Dhariwal, Radford, Klimov, "Proximal Policy Optimization Algorithms",
    arXiv:1707.06347 (2017), §3–4 and Table 3 (MuJoCo hyperparameters). Engstrom et al.
    (2020) for the value clipping and the other code-level switches.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import optax

from pglab.agents.onpolicy import (ActionSpec, OnPolicyAgent, OnPolicyConfig, act_fn,
                                   apply_lr, explained_variance, explore_fn, flatten_time, gradient_chain,
                                   minibatch_epochs, normalize, policy_head, value_net)
from pglab.config import check_choice, check_int, check_real
from pglab.losses import (adaptive_kl_beta, clipped_surrogate_loss, gae, kl_penalty_loss,
                          value_loss)


@dataclass(frozen=True)
class PPOConfig(OnPolicyConfig):
    """PPO. Defaults: the PPO paper's MuJoCo settings (Table 3: 2048 steps, 10 epochs,
    minibatch 64, Adam 3e-4, γ 0.99, λ 0.95, ε 0.2) with the code-level optimisations on, as
    in OpenAI baselines' ppo2 (value clipping at ε, max gradient norm 0.5, Adam ε 1e-5,
    value coefficient 0.5, no entropy bonus, linear learning-rate decay)."""

    objective: str = "clip"
    """clip (clipped surrogate, PPO paper eq. 7) or kl (adaptive KL penalty, eq. 8)."""
    epochs: int = 10
    """Passes over each rollout (PPO paper: 10)."""
    minibatch_size: int = 64
    """Transitions per minibatch (PPO paper: 64); must divide n_steps · n_envs."""
    lr: float = 3e-4
    """Adam learning rate (PPO paper: 3e-4)."""
    adam_eps: float = 1e-5
    """Adam ε (baselines ppo2: 1e-5)."""
    clip_eps: float = 0.2
    """Clipping ε of the surrogate, in (0, 1) (PPO paper: 0.2)."""
    kl_target: float = 0.01
    """d_targ of the adaptive KL penalty (PPO paper Table 1 tries 0.003–0.03)."""
    kl_beta_init: float = 1.0
    """Initial β of the KL penalty (PPO paper: 1; insensitive, it adapts)."""
    value_coef: float = 0.5
    """Weight c_v of the value loss (baselines: 0.5)."""
    entropy_coef: float = 0.0
    """Weight c_e of the entropy bonus (PPO paper MuJoCo: 0; 0.01 is common for discrete tasks)."""
    value_clipping: bool | None = None
    """Clip the value update to ±clip_eps around the old prediction (follows code_level_optimizations)."""

    def __post_init__(self):
        super().__post_init__()
        check_choice("objective", self.objective, ("clip", "kl"))
        check_int("epochs", self.epochs, 1)
        self.check_minibatch("minibatch_size")
        check_real("lr", self.lr, 0, None, lo_open=True)
        check_real("adam_eps", self.adam_eps, 0, None, lo_open=True)
        check_real("clip_eps", self.clip_eps, 0, 1, lo_open=True, hi_open=True)
        check_real("kl_target", self.kl_target, 0, None, lo_open=True)
        check_real("kl_beta_init", self.kl_beta_init, 0, None, lo_open=True)
        check_real("value_coef", self.value_coef, 0, None)
        check_real("entropy_coef", self.entropy_coef, 0, None)

    @classmethod
    def extra_switches(cls) -> tuple[str, ...]:
        return ("value_clipping",)


def ppo_kl_config() -> PPOConfig:
    """PPO with the adaptive KL penalty instead of clipping (PPO paper §4)."""
    return PPOConfig(objective="kl")


def make_ppo(cfg: PPOConfig, obs_dim: int, action: ActionSpec) -> OnPolicyAgent:
    policy = policy_head(cfg, obs_dim, action)
    value = value_net(cfg, obs_dim)
    tx = gradient_chain(cfg, optax.scale_by_adam(eps=cfg.adam_eps))

    def init(key):
        k_pi, k_v, key = jax.random.split(key, 3)
        params = {"policy": policy.net.init(k_pi, jnp.zeros((obs_dim,), jnp.float32)),
                  "value": value.init(k_v, jnp.zeros((obs_dim,), jnp.float32))}
        return {**params, "opt": tx.init(params), "key": key,
                "kl_beta": jnp.asarray(cfg.kl_beta_init, jnp.float32)}

    def loss_fn(params, mb, kl_beta):
        d = policy.dist(params["policy"], mb["obs"])
        log_prob = policy.log_prob(d, mb["action"])
        adv = normalize(mb["adv"]) if cfg.on("advantage_normalization") else mb["adv"]
        if cfg.objective == "clip":
            pg, m = clipped_surrogate_loss(log_prob, mb["old_log_prob"], adv, cfg.clip_eps)
        else:
            kl = policy.kl(mb["old_dist"], d)
            pg, m = kl_penalty_loss(log_prob, mb["old_log_prob"], adv, kl, kl_beta)
        v = value.apply(params["value"], mb["obs"])
        vf = value_loss(v, mb["ret"], mb["old_value"],
                        cfg.clip_eps if cfg.on("value_clipping") else None)
        entropy = policy.entropy(d).mean()
        loss = pg + cfg.value_coef * vf - cfg.entropy_coef * entropy
        return loss, {**m, "policy_loss": pg, "value_loss": vf, "entropy": entropy}

    def update(state, rollout, lr_fraction):
        values = value.apply(state["value"], rollout["obs"])
        next_values = value.apply(state["value"], rollout["next_obs"])
        adv, ret = gae(rollout["reward"], values, next_values, rollout["terminated"],
                       rollout["truncated"], cfg.gamma, cfg.gae_lambda)
        old_dist = policy.dist(state["policy"], rollout["obs"])
        batch = {"obs": rollout["obs"], "action": rollout["action"], "adv": adv, "ret": ret,
                 "old_value": values, "old_log_prob": policy.log_prob(old_dist,
                                                                      rollout["action"]),
                 "old_dist": old_dist}
        batch = jax.tree.map(jax.lax.stop_gradient, jax.tree.map(flatten_time, batch))
        params = {"policy": state["policy"], "value": state["value"]}
        key, k_epochs = jax.random.split(state["key"])

        def step(carry, mb):
            params, opt = carry
            grads, m = jax.grad(loss_fn, has_aux=True)(params, mb, state["kl_beta"])
            direction, opt = tx.update(grads, opt, params)
            params = optax.apply_updates(params, apply_lr(direction, cfg.lr, lr_fraction))
            return (params, opt), {**m, "grad_norm": optax.tree.norm(grads)}

        (params, opt), metrics = minibatch_epochs(k_epochs, (params, state["opt"]), batch,
                                                  cfg.epochs, cfg.minibatch_size, step)
        new_dist = policy.dist(params["policy"], batch["obs"])
        kl = policy.kl(batch["old_dist"], new_dist).mean()
        beta = state["kl_beta"]
        if cfg.objective == "kl":
            beta = adaptive_kl_beta(beta, kl, cfg.kl_target)
        explained = explained_variance(batch["ret"], batch["old_value"])
        metrics = {**metrics, "kl": kl, "kl_beta": beta, "explained_variance": explained,
                   "lr": cfg.lr * lr_fraction}
        return {**params, "opt": opt, "key": key, "kl_beta": beta}, metrics

    return OnPolicyAgent(config=cfg, policy=policy, init=init, explore=explore_fn(policy),
                         act=act_fn(policy), update=update)
