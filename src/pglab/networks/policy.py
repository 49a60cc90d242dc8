"""Stochastic policies and value functions of the on-policy agents.

Unlike the off-policy actors these work in the env's own action units: a Gaussian policy's
actions are unbounded and the loop clips them to the action box before stepping the env
(as OpenAI baselines and CleanRL do), so the log-probabilities the losses use are those of
the unclipped samples.
"""

from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from pglab.networks.mlp import MLP

_F32 = jnp.float32


class GaussianPolicyNet(nn.Module):
    """π(a|s) = N(μ_θ(s), diag σ²) with a state-independent, learned log σ.

    The PPO and TRPO papers' MuJoCo policy (Schulman et al. 2015, 2017). Returns (mean,
    log_std), both [..., act_dim].
    """

    hidden: Sequence[int]
    act_dim: int
    activation: str = "tanh"
    orthogonal_init: bool = False
    log_std_init: float = 0.0

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        mean = MLP(self.hidden, self.act_dim, self.activation,
                   orthogonal_init=self.orthogonal_init, output_gain=0.01)(obs)
        log_std = self.param("log_std", nn.initializers.constant(self.log_std_init),
                             (self.act_dim,), _F32)
        return mean, jnp.broadcast_to(log_std, mean.shape)


class CategoricalPolicyNet(nn.Module):
    """π(·|s) = softmax(logits_θ(s)) over n actions; returns logits [..., n]."""

    hidden: Sequence[int]
    n_actions: int
    activation: str = "tanh"
    orthogonal_init: bool = False

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        return MLP(self.hidden, self.n_actions, self.activation,
                   orthogonal_init=self.orthogonal_init, output_gain=0.01)(obs)


class ValueNet(nn.Module):
    """V_φ(s), a scalar per observation: [..., o] -> [...]."""

    hidden: Sequence[int]
    activation: str = "tanh"
    orthogonal_init: bool = False

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        return MLP(self.hidden, 1, self.activation, orthogonal_init=self.orthogonal_init,
                   output_gain=1.0)(obs)[..., 0]
