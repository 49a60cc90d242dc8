"""Soft actor-critic with a learned temperature (Haarnoja et al. 2018b, Alg. 1).

Algorithm box (theory.md §10):

    y      = r + γ(1 − terminated)(min_i Q'_i(s', a') − α log π(a'|s')),  a' ~ π(·|s')
    critic : minimise ½ Σ_i mean (Q_i(s, a) − y)²
    actor  : minimise mean [α log π(a|s) − min_i Q_i(s, a)],  a ~ π(·|s) reparameterised
    α      : minimise mean [−log α · (log π(a|s) + H̄)],  H̄ = −dim(A)
    targets: Polyak averaging with τ after every update
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from pglab.agents.base import Agent, f32, no_op_adapt, no_op_episode_start, polyak
from pglab.config import check_choice, check_int, check_real, check_sizes
from pglab.losses import soft_q_target
from pglab.networks import (ACTIVATIONS, EnsembleCritic, TanhGaussianActor, flat_module,
                            tanh_gaussian_mode, tanh_gaussian_sample)


@dataclass(frozen=True)
class SACConfig:
    """SAC v2. Defaults: Haarnoja et al. (2018b), arXiv 1812.05905, Table 1 (Adam 3e-4,
    (256, 256) relu, batch 256, τ = 0.005, γ = 0.99, target entropy −dim(A), one gradient step
    per env step); initial α = 1 as in the authors' softlearning code."""

    actor_hidden: tuple[int, ...] = (256, 256)
    """Actor hidden layer sizes (SAC: 256, 256)."""
    critic_hidden: tuple[int, ...] = (256, 256)
    """Critic hidden layer sizes (SAC: 256, 256)."""
    activation: str = "relu"
    """Hidden activation (SAC: relu)."""
    actor_lr: float = 3e-4
    """Actor Adam learning rate (SAC: 3e-4)."""
    critic_lr: float = 3e-4
    """Critic Adam learning rate (SAC: 3e-4)."""
    alpha_lr: float = 3e-4
    """Temperature Adam learning rate (SAC: 3e-4)."""
    initial_alpha: float = 1.0
    """Initial temperature α > 0 (softlearning: 1.0)."""
    learn_alpha: bool = True
    """Learn α towards the target entropy (SAC v2); False keeps α fixed."""
    target_entropy: float | None = None
    """Target entropy H̄; None means −dim(A) (SAC v2)."""
    gamma: float = 0.99
    """Discount γ in [0, 1)."""
    tau: float = 0.005
    """Target Polyak rate τ in (0, 1] (SAC: 0.005)."""
    batch_size: int = 256
    """Minibatch size (SAC: 256)."""
    n_critics: int = 2
    """Critics whose minimum forms the target (SAC: 2)."""

    def __post_init__(self):
        check_sizes("actor_hidden", self.actor_hidden)
        check_sizes("critic_hidden", self.critic_hidden)
        check_choice("activation", self.activation, ACTIVATIONS)
        for name in ("actor_lr", "critic_lr", "alpha_lr", "initial_alpha"):
            check_real(name, getattr(self, name), 0, None, lo_open=True)
        if self.target_entropy is not None:
            check_real("target_entropy", self.target_entropy)
        check_real("gamma", self.gamma, 0, 1, hi_open=True)
        check_real("tau", self.tau, 0, 1, lo_open=True)
        check_int("batch_size", self.batch_size, 1)
        check_int("n_critics", self.n_critics, 1, 10)


class SACState(NamedTuple):
    actor: Any
    critic: Any
    target_critic: Any
    log_alpha: jax.Array
    actor_opt: Any
    critic_opt: Any
    alpha_opt: Any
    key: jax.Array


def make_sac(cfg: SACConfig, obs_dim: int, act_dim: int) -> Agent:
    obs0, act0 = jnp.zeros((1, obs_dim), jnp.float32), jnp.zeros((1, act_dim), jnp.float32)
    actor_net = flat_module(TanhGaussianActor(cfg.actor_hidden, act_dim, cfg.activation), obs0)
    critic_net = flat_module(EnsembleCritic(cfg.critic_hidden, cfg.activation, cfg.n_critics),
                             obs0, act0)
    actor_tx, critic_tx = optax.adam(cfg.actor_lr), optax.adam(cfg.critic_lr)
    alpha_tx = optax.adam(cfg.alpha_lr)  # one scalar: nothing to ravel
    target_entropy = -float(act_dim) if cfg.target_entropy is None else cfg.target_entropy

    def init(key: jax.Array, hyper: tuple = ()) -> SACState:
        del hyper  # SAC traces no hyperparameters
        k_actor, k_critic, key = jax.random.split(key, 3)
        actor = actor_net.init(k_actor, obs0)
        critic = critic_net.init(k_critic, obs0, act0)
        log_alpha = f32(jnp.log(cfg.initial_alpha))
        return SACState(actor, critic, critic, log_alpha, actor_tx.init(actor),
                        critic_tx.init(critic), alpha_tx.init(log_alpha), key)

    def act(state: SACState, obs: jax.Array) -> jax.Array:
        mean, _ = actor_net.apply(state.actor, obs)
        return tanh_gaussian_mode(mean)

    def explore(state: SACState, obs: jax.Array):
        key, sub = jax.random.split(state.key)
        action, _ = tanh_gaussian_sample(sub, *actor_net.apply(state.actor, obs))
        return state._replace(key=key), action

    def critic_loss(critic, state: SACState, batch, key):
        alpha = jnp.exp(state.log_alpha)
        next_action, next_log_prob = tanh_gaussian_sample(
            key, *actor_net.apply(state.actor, batch["next_obs"]))
        next_q = critic_net.apply(state.target_critic, batch["next_obs"], next_action)
        y = jax.lax.stop_gradient(soft_q_target(batch["reward"], batch["terminated"], next_q,
                                                next_log_prob, alpha, cfg.gamma))
        q = critic_net.apply(critic, batch["obs"], batch["action"])
        loss = 0.5 * jnp.sum(jnp.mean((q - y) ** 2, axis=-1))
        return loss, {"critic_loss": loss, "q_mean": jnp.mean(q[0])}

    def actor_loss(actor, critic, log_alpha, obs, key):
        action, log_prob = tanh_gaussian_sample(key, *actor_net.apply(actor, obs))
        q = jnp.min(critic_net.apply(critic, obs, action), axis=0)
        loss = jnp.mean(jnp.exp(log_alpha) * log_prob - q)
        return loss, log_prob

    def update(state: SACState, batch, update_actor: bool = True):
        del update_actor  # SAC updates everything every step
        key, k_target, k_actor = jax.random.split(state.key, 3)
        grads, metrics = jax.grad(critic_loss, has_aux=True)(state.critic, state, batch,
                                                             k_target)
        updates, critic_opt = critic_tx.update(grads, state.critic_opt, state.critic)
        critic = optax.apply_updates(state.critic, updates)

        (loss, log_prob), grads = jax.value_and_grad(actor_loss, has_aux=True)(
            state.actor, critic, state.log_alpha, batch["obs"], k_actor)
        updates, actor_opt = actor_tx.update(grads, state.actor_opt, state.actor)
        actor = optax.apply_updates(state.actor, updates)

        log_alpha, alpha_opt = state.log_alpha, state.alpha_opt
        entropy_gap = jax.lax.stop_gradient(log_prob + target_entropy)
        if cfg.learn_alpha:
            grad = -jnp.mean(entropy_gap)  # d/d(log α) of −log α · mean(log π + H̄)
            update_, alpha_opt = alpha_tx.update(grad, state.alpha_opt, state.log_alpha)
            log_alpha = optax.apply_updates(state.log_alpha, update_)
        metrics = {**metrics, "actor_loss": loss, "alpha": jnp.exp(log_alpha),
                   "entropy": -jnp.mean(log_prob)}
        return SACState(actor, critic, polyak(state.target_critic, critic, cfg.tau), log_alpha,
                        actor_opt, critic_opt, alpha_opt, key), metrics

    def action_noise(seed: int, lane_cfg: SACConfig | None = None):
        del seed, lane_cfg
        return None

    return Agent(cfg, init, act, explore, update, no_op_episode_start, no_op_adapt,
                 action_noise, policy_delay=1,
                 networks={"actor": actor_net, "critic": critic_net})
