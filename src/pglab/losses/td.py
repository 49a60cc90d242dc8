"""Temporal-difference targets of DDPG, TD3 and SAC (theory.md §10).

Bootstrapping stops only at a true terminal state: ``terminated`` multiplies the next
value by zero, a time-limit truncation does not (Pardo et al. 2018, "Time limits in RL").
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def smoothed_target_action(key: jax.Array, target_action: jax.Array, noise: float,
                           noise_clip: float) -> jax.Array:
    """TD3's target policy smoothing ã = clip(μ'(s') + clip(ε, −c, c), −1, 1), ε ~ N(0, σ̃²).

    Shapes: target_action [B, a] in the normalised box. σ̃, c are in units of the half-range.

    References: Fujimoto, van Hoof, Meger (2018), arXiv 1802.09477, eq. (15).
    """
    eps = noise * jax.random.normal(key, target_action.shape, target_action.dtype)
    return jnp.clip(target_action + jnp.clip(eps, -noise_clip, noise_clip), -1.0, 1.0)


def clipped_double_q_target(reward: jax.Array, terminated: jax.Array, next_q: jax.Array,
                            gamma: float) -> jax.Array:
    """y = r + γ(1 − terminated) min_i Q'_i(s', ã).

    Shapes: reward, terminated [B]; next_q [n, B] (n = 1 gives DDPG's target).

    References: Fujimoto et al. (2018), eq. (10); Lillicrap et al. (2015), eq. (5) for n = 1.
    """
    not_done = 1.0 - terminated.astype(reward.dtype)
    return reward + gamma * not_done * jnp.min(next_q, axis=0)


def soft_q_target(reward: jax.Array, terminated: jax.Array, next_q: jax.Array,
                  next_log_prob: jax.Array, alpha: jax.Array, gamma: float) -> jax.Array:
    """SAC's y = r + γ(1 − terminated)(min_i Q'_i(s', a') − α log π(a'|s')), a' ~ π(·|s').

    Shapes: reward, terminated, next_log_prob [B]; next_q [n, B]; alpha scalar.

    References: Haarnoja et al. (2018b), arXiv 1812.05905, eqs. (3), (7).
    """
    not_done = 1.0 - terminated.astype(reward.dtype)
    return reward + gamma * not_done * (jnp.min(next_q, axis=0) - alpha * next_log_prob)
