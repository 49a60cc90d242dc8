"""MLP building blocks.

Every network works in the *normalised* action box [-1, 1]^d; agents map to and from the
env's bounds at the boundary. Parameters are float32 whatever JAX's default dtype is
(JAX_ENABLE_X64, or a float64 scope around the call): the agents' configuration, and the
tolerances of their tests, are float32.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

ACTIVATIONS: dict[str, Callable[[jax.Array], jax.Array]] = {
    "relu": nn.relu, "tanh": jnp.tanh, "elu": nn.elu, "gelu": nn.gelu, "silu": nn.silu,
}

_F32 = jnp.float32


class MLP(nn.Module):
    """Dense layers with an activation after each hidden layer.

    Attributes:
        hidden: sizes of the hidden layers, e.g. (64, 64).
        out_dim: size of the linear output layer.
        activation: a key of `ACTIVATIONS`.
        layer_norm: put a LayerNorm after each hidden Dense (before the activation), as
            Plappert et al. (2017) do in actors that receive parameter noise.
        orthogonal_init: orthogonal weights with gain √2 in the hidden layers and
            ``output_gain`` in the last, zero biases (the "orthogonal initialisation and
            layer scaling" of Engstrom et al. 2020, as in OpenAI baselines' PPO); otherwise
            flax's default (LeCun normal weights, zero biases).
        output_gain: gain of the last layer's orthogonal init (0.01 for a policy mean, 1 for
            a value head in baselines).
    """

    hidden: Sequence[int]
    out_dim: int
    activation: str = "relu"
    layer_norm: bool = False
    orthogonal_init: bool = False
    output_gain: float = 1.0

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        act = ACTIVATIONS[self.activation]
        x = x.astype(_F32)

        def dense(size: int, gain: float) -> nn.Dense:
            if not self.orthogonal_init:
                return nn.Dense(size, param_dtype=_F32, dtype=_F32)
            return nn.Dense(size, param_dtype=_F32, dtype=_F32,
                            kernel_init=nn.initializers.orthogonal(gain),
                            bias_init=nn.initializers.zeros)

        for size in self.hidden:
            x = dense(size, 2.0 ** 0.5)(x)
            if self.layer_norm:
                x = nn.LayerNorm(param_dtype=_F32, dtype=_F32)(x)
            x = act(x)
        return dense(self.out_dim, self.output_gain)(x)


class DeterministicActor(nn.Module):
    """μ_θ(s) = tanh(MLP(s)) ∈ [-1, 1]^act_dim (DDPG/TD3 actor; Lillicrap et al. 2015)."""

    hidden: Sequence[int]
    act_dim: int
    activation: str = "relu"
    layer_norm: bool = False

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        return jnp.tanh(MLP(self.hidden, self.act_dim, self.activation, self.layer_norm)(obs))


class TanhGaussianActor(nn.Module):
    """SAC's squashed Gaussian: u ~ N(m(s), diag σ(s)²), a = tanh(u) (Haarnoja et al. 2018b).

    Returns (mean, log_std) of the pre-tanh Gaussian, log_std clipped to [log_std_min,
    log_std_max] as in the authors' softlearning code (−20, 2).
    """

    hidden: Sequence[int]
    act_dim: int
    activation: str = "relu"
    log_std_min: float = -20.0
    log_std_max: float = 2.0

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        out = MLP(self.hidden, 2 * self.act_dim, self.activation)(obs)
        mean, log_std = jnp.split(out, 2, axis=-1)
        return mean, jnp.clip(log_std, self.log_std_min, self.log_std_max)


def tanh_gaussian_sample(key: jax.Array, mean: jax.Array, log_std: jax.Array
                         ) -> tuple[jax.Array, jax.Array]:
    """Reparameterised a = tanh(m + σε) and log π(a|s) with the tanh Jacobian correction.

    log π(a|s) = Σ_i [log N(u_i; m_i, σ_i) − log(1 − tanh(u_i)²)], with the stable form
    log(1 − tanh(u)²) = 2(log 2 − u − softplus(−2u)) (SAC appendix C).

    Shapes: mean, log_std [..., d]; returns a [..., d] and log π [...].
    """
    std = jnp.exp(log_std)
    eps = jax.random.normal(key, mean.shape, mean.dtype)
    u = mean + std * eps
    log_normal = -0.5 * eps ** 2 - log_std - 0.5 * jnp.log(2.0 * jnp.pi).astype(mean.dtype)
    log_jac = 2.0 * (jnp.log(2.0).astype(mean.dtype) - u - jax.nn.softplus(-2.0 * u))
    return jnp.tanh(u), jnp.sum(log_normal - log_jac, axis=-1)


def tanh_gaussian_mode(mean: jax.Array) -> jax.Array:
    """The deterministic action tanh(m) SAC evaluates with."""
    return jnp.tanh(mean)


class EnsembleCritic(nn.Module):
    """n independent Q-networks Q_i(s, a) evaluated in one batched call.

    `nn.vmap` over a leading parameter axis, so twin critics are one matmul per layer
    instead of two. Returns [n, ...batch].
    """

    hidden: Sequence[int]
    activation: str = "relu"
    n: int = 2

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        ensemble = nn.vmap(MLP, variable_axes={"params": 0}, split_rngs={"params": True},
                           in_axes=None, out_axes=0, axis_size=self.n)
        x = jnp.concatenate([obs.astype(_F32), action.astype(_F32)], axis=-1)
        return ensemble(self.hidden, 1, self.activation)(x)[..., 0]


class FlatModule(NamedTuple):
    """A flax module whose parameters live in one flat float32 vector.

    ``init``/``apply`` have the module's signatures but take and return the vector. Agents
    keep their networks, optimiser moments and targets flat so that the optimiser step,
    `optax.apply_updates` and the Polyak update are one fused kernel each instead of several
    per layer: for the small networks of continuous control on a CPU, kernel count, not
    arithmetic, sets the cost of an update. ``tree``/``ravel`` convert to and from the usual
    nested dict (for layer-aware code such as parameter noise, and for inspection).
    """

    module: nn.Module
    tree: Callable[[jax.Array], Any]
    size: int

    def init(self, key: jax.Array, *args: Any) -> jax.Array:
        return self.ravel(self.module.init(key, *args))

    def apply(self, flat: jax.Array, *args: Any) -> Any:
        return self.module.apply(self.tree(flat), *args)

    @staticmethod
    def ravel(tree: Any) -> jax.Array:
        return ravel_pytree(tree)[0]


def flat_module(module: nn.Module, *example_args: Any) -> FlatModule:
    """Wrap ``module``; ``example_args`` fix the input shapes (only shapes are used)."""
    shapes = jax.eval_shape(module.init, jax.random.key(0), *example_args)
    template = jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)
    flat, unravel = ravel_pytree(template)
    return FlatModule(module, unravel, int(flat.size))
