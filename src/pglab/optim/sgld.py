"""Stochastic gradient Langevin dynamics (SGLD) and its RMSProp-preconditioned variant.

Both are optax `GradientTransformation`s, so they chain, jit and vmap like any optax
optimiser, and their randomness is explicit: the PRNG key lives in the optimiser state and
is split once per update (theory.md §10; ARCHITECTURE.md, "Optimisers are optax
transformations").

Sign convention (as optax): the transformation receives the gradient ``g = ∇f`` of a loss
``f`` to be *minimised* and returns an update ``u`` that `optax.apply_updates` *adds* to the
parameters, θ_{t+1} = θ_t + u_t. For plain SGLD (TD3-ALD paper eq. 4)

    u_t = −η_t (1/β_t) g_t + √(2η_t) ξ_t,        ξ_t ~ N(0, I),

and for preconditioned SGLD (the paper numbers the update (5), the accumulator (6) and the
preconditioner (7)), with g̃_t = (1/β_t) g_t,

    u_t = −η_t C_t⁻¹ g̃_t + √(2η_t) C_t^(−1/2) ξ_t,                  (5)
    f_t = γ_rms f_{t−1} + (1 − γ_rms) g̃_t ⊙ g̃_t,                     (6)
    C_t = diag(√(f_t + δ)).                                           (7)

To *maximise* an objective J — as TD3-ALD's actor does with the DPG estimate of J_b
(eq. 12) — pass ``g = −∇J`` (i.e. differentiate the loss −J); the update then becomes
u = +η C⁻¹ (1/β)∇J + √(2η) C^(−1/2) ξ, exactly eq. (12). The noise term is symmetric, so it
is unaffected by the sign flip.

β is called the inverse temperature after the paper, but in this parameterisation it acts as
a temperature: at fixed η, β plain SGLD samples (up to O(η) bias) from p_β(θ) ∝ exp(−f(θ)/β),
e.g. N(0, βA⁻¹) for f = ½θᵀAθ. Annealing β_t = β t^(−r) therefore cools the chain.

Steps are counted as optax does: ``state.count`` is the number of updates already made. The
learning rate, if a schedule, is evaluated at ``count`` (0 on the first update, like
`optax.scale_by_learning_rate`); the temperature schedule at t = count + 1 (1 on the first
update, the paper's t), so the first update uses β_1 = β.

Every leaf is treated in its own dtype: the coefficients are computed in the default float
precision and cast to the leaf's dtype, and the noise is drawn in it, so float32 parameters
stay float32 and float64 ones float64, whatever JAX's default float.

References:
    Welling & Teh (2011), "Bayesian learning via stochastic gradient Langevin dynamics",
    ICML. Li, Chen, Carlson, Carin (2016), "Preconditioned stochastic gradient Langevin
    dynamics for deep neural networks", AAAI. Kamalaruban, Tekin, Rolland, Cevher,
    "Reinforcement Learning with Langevin Dynamics" (TD3-ALD), eqs. 4–7 and 12.
    theory.md §10.
"""

from __future__ import annotations

import math
import numbers
from typing import Any, Callable, NamedTuple, Union

import jax
import jax.numpy as jnp
import optax

ScalarOrSchedule = Union[float, Callable[[jax.Array], jax.Array]]

__all__ = [
    "SGLDState", "PreconditionedSGLDState", "annealed_inverse_temperature",
    "langevin_noise", "sgld", "preconditioned_sgld", "preconditioned_sgld_terms",
]


class SGLDState(NamedTuple):
    """State of `sgld`.

    Attributes:
        count: int32 scalar, number of updates already made.
        key: typed PRNG key (`jax.random.key`) from which the next update's noise is drawn.
    """

    count: jax.Array
    key: jax.Array


class PreconditionedSGLDState(NamedTuple):
    """State of `preconditioned_sgld`.

    Attributes:
        count: int32 scalar, number of updates already made.
        key: typed PRNG key (`jax.random.key`) from which the next update's noise is drawn.
        nu: the RMSProp accumulator f_{t} (eq. 5), a pytree like the parameters, f_0 = 0.
    """

    count: jax.Array
    key: jax.Array
    nu: optax.Updates


# ---------------------------------------------------------------------------------------
# validation


def _check_positive(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a positive real number, got {value!r}")
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")
    return value


def _check_learning_rate(learning_rate: ScalarOrSchedule) -> ScalarOrSchedule:
    # A schedule cannot be checked without evaluating it at every step; it is trusted.
    if callable(learning_rate):
        return learning_rate
    return _check_positive("learning_rate", learning_rate)


def _check_exponent(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a real number in [0, 1], got {value!r}")
    value = float(value)
    if not 0.0 <= value <= 1.0:  # also rejects NaN
        raise ValueError(f"{name} must lie in [0, 1], got {value!r}")
    return value


def _make_key(seed: Any) -> Callable[[], jax.Array]:
    """Return a thunk making the initial key from an int seed or an existing typed key."""
    if isinstance(seed, jax.Array) and jnp.issubdtype(seed.dtype, jax.dtypes.prng_key):
        return lambda: seed
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
        raise ValueError(f"seed must be an int or a jax.random.key, got {seed!r}")
    seed = int(seed)
    return lambda: jax.random.key(seed)


# ---------------------------------------------------------------------------------------
# building blocks


def annealed_inverse_temperature(beta: float, r: float = 0.25) -> optax.Schedule:
    """The annealing schedule β_t = β · t^(−r) of the TD3-ALD paper.

    Args:
        beta: β > 0, the value at t = 1.
        r: the decay exponent, 0 ≤ r ≤ 1 (the paper uses 0.25; r = 0 keeps β fixed).

    Returns:
        A function t ↦ β · max(t, 1)^(−r). Steps are counted from t = 1 as in the paper;
        t = 0 (which would give β·0^(−r) = ∞ for r > 0) is mapped to β_0 := β, the same as
        t = 1, so the schedule is finite everywhere. `sgld` and `preconditioned_sgld`
        evaluate it at t = count + 1, so they never hit t = 0 themselves.

    Raises:
        ValueError: if ``beta`` is not > 0 or ``r`` is outside [0, 1]; the message names the
            field.

    References:
        Kamalaruban, Tekin, Rolland, Cevher, "Reinforcement Learning with Langevin
        Dynamics", §3 (β_t = β t^(−r)). theory.md §10.
    """
    beta = _check_positive("beta", beta)
    r = _check_exponent("r", r)

    def schedule(count: jax.Array) -> jax.Array:
        # The default float dtype (float64 under x64): t^(−r) for t in the millions needs no
        # more than float32, but the cast to the leaf dtype happens later anyway.
        t = jnp.maximum(jnp.asarray(count), 1).astype(jnp.result_type(float))
        return beta * t ** (-r)

    return schedule


def langevin_noise(key: jax.Array, like: optax.Updates) -> optax.Updates:
    """Standard normal noise ξ ~ N(0, I) shaped and typed like the pytree ``like``.

    The key is split into one key per leaf, in `jax.tree_util` leaf order, with a single
    `jax.random.split(key, n_leaves)`, and leaf i gets ``jax.random.normal(keys[i],
    leaf.shape, leaf.dtype)``. This is the exact rule `sgld` and `preconditioned_sgld` use
    (with the subkey of ``jax.random.split(state.key)``), so the noise of a step can be
    reproduced outside the optimiser.

    Args:
        key: a typed PRNG key.
        like: a pytree of floating-point arrays.

    Returns:
        A pytree of the same structure, shapes and dtypes as ``like``.
    """
    leaves, treedef = jax.tree_util.tree_flatten(like)
    if not leaves:
        return like
    keys = jax.random.split(key, len(leaves))
    noise = [jax.random.normal(k, jnp.shape(x), jnp.asarray(x).dtype)
             for k, x in zip(keys, leaves)]
    return jax.tree_util.tree_unflatten(treedef, noise)


def _learning_rate_at(learning_rate: ScalarOrSchedule, count: jax.Array) -> jax.Array:
    if callable(learning_rate):
        return jnp.asarray(learning_rate(count), jnp.result_type(float))
    return jnp.asarray(learning_rate, jnp.result_type(float))


# ---------------------------------------------------------------------------------------
# the transformations


def sgld(learning_rate: ScalarOrSchedule, beta: float = 1.0, anneal_r: float = 0.25,
         seed: int | jax.Array = 0) -> optax.GradientTransformation:
    """Stochastic gradient Langevin dynamics (TD3-ALD paper eq. 4), for minimising f.

    Given g_t = ∇̂f(θ_t) the update (added to θ by `optax.apply_updates`) is

        u_t = −η_t (1/β_t) g_t + √(2η_t) ξ_t,     ξ_t ~ N(0, I) independently per leaf,

    with β_t = β t^(−r) (`annealed_inverse_temperature`). To maximise J pass g = −∇J.
    At fixed η and β (``anneal_r=0``) the iterates sample, up to O(η) bias, from
    p(θ) ∝ exp(−f(θ)/β).

    Args:
        learning_rate: η > 0, or an optax schedule evaluated at the number of updates
            already made (0 on the first update).
        beta: β > 0, the (inverse) temperature at t = 1; see the module docstring for why
            it acts as a temperature here.
        anneal_r: r ∈ [0, 1] in β_t = β t^(−r); 0 disables annealing.
        seed: an int seed or a typed PRNG key for the noise. To run seeds as a batch axis,
            vmap over states whose ``key`` fields differ (``state._replace(key=...)``).

    Returns:
        An `optax.GradientTransformation` with state `SGLDState`. ``update(grads, state,
        params=None)`` ignores ``params``.

    Raises:
        ValueError: on a non-positive learning rate or β, or r outside [0, 1]; the message
            names the field.

    References:
        Welling & Teh (2011), ICML. Kamalaruban, Tekin, Rolland, Cevher, "Reinforcement
        Learning with Langevin Dynamics", eq. 4. theory.md §10.
    """
    learning_rate = _check_learning_rate(learning_rate)
    beta_schedule = annealed_inverse_temperature(beta, _check_exponent("anneal_r", anneal_r))
    make_key = _make_key(seed)

    def init_fn(params: optax.Params) -> SGLDState:
        del params
        return SGLDState(count=jnp.zeros([], jnp.int32), key=make_key())

    def update_fn(updates: optax.Updates, state: SGLDState, params: optax.Params | None = None):
        del params
        eta = _learning_rate_at(learning_rate, state.count)
        count_inc = optax.safe_increment(state.count)
        beta_t = beta_schedule(count_inc)
        key, sub = jax.random.split(state.key)
        xi = langevin_noise(sub, updates)
        drift, diffusion = eta / beta_t, jnp.sqrt(2.0 * eta)

        def leaf(g, n):
            dtype = g.dtype
            # Coefficients are cast, not the product promoted: keeps float32 leaves float32.
            return -drift.astype(dtype) * g + diffusion.astype(dtype) * n

        new_updates = jax.tree_util.tree_map(leaf, updates, xi)
        return new_updates, SGLDState(count=count_inc, key=key)

    return optax.GradientTransformation(init_fn, update_fn)


def preconditioned_sgld(learning_rate: ScalarOrSchedule, beta: float, anneal_r: float = 0.25,
                        rms_decay: float = 0.99, eps: float = 1e-8,
                        seed: int | jax.Array = 0) -> optax.GradientTransformation:
    """RMSProp-preconditioned SGLD (TD3-ALD paper eqs. 5–7; Li et al. 2016), minimising f.

    With g̃_t = (1/β_t) ∇̂f(θ_t) and f_0 = 0 (no bias correction, as in the paper),

        f_t = γ_rms f_{t−1} + (1 − γ_rms) g̃_t ⊙ g̃_t,       C_t = √(f_t + δ),
        u_t = −η_t C_t⁻¹ g̃_t + √(2η_t) C_t^(−1/2) ξ_t,      ξ_t ~ N(0, I),

    elementwise, with δ inside the square root as the paper writes it. To maximise J pass
    g = −∇J; this gives TD3-ALD's actor update (eq. 12).

    Because C_t scales like 1/β_t when δ is negligible, the drift C⁻¹g̃ is roughly
    independent of β while the noise C^(−1/2)ξ scales like √β_t: small β means a cold
    chain. Without bias correction the first steps are large: at t = 1, f_1 = (1 − γ_rms)g̃²
    so the drift has size η/√(1 − γ_rms) per coordinate (10η at γ_rms = 0.99), as in
    RMSProp with a zero-initialised accumulator. For very small β (the paper's grid reaches 1e-10) g̃ ⊙ g̃ may overflow float32
    once |g| exceeds about 1.8e19·β.

    Args:
        learning_rate: η > 0, or an optax schedule evaluated at the number of updates
            already made (0 on the first update).
        beta: β > 0, the (inverse) temperature at t = 1.
        anneal_r: r ∈ [0, 1] in β_t = β t^(−r); 0 disables annealing.
        rms_decay: γ_rms ∈ [0, 1), the accumulator's decay (pglab's choice 0.99; the
            paper does not give it: OpenAI Baselines' A2C uses 0.99 with ε = 1e-5, TF1's
            RMSPropOptimizer 0.9 with ε = 1e-10 and the accumulator starting at 1).
        eps: δ ≥ 0, added to f_t inside the square root.
        seed: an int seed or a typed PRNG key for the noise.

    Returns:
        An `optax.GradientTransformation` with state `PreconditionedSGLDState`.
        ``update(grads, state, params=None)`` ignores ``params``.

    Raises:
        ValueError: on a non-positive learning rate or β, r outside [0, 1], ``rms_decay``
            outside [0, 1) or a negative ``eps``; the message names the field.

    References:
        Li, Chen, Carlson, Carin (2016), "Preconditioned stochastic gradient Langevin
        dynamics for deep neural networks", AAAI. Kamalaruban, Tekin, Rolland, Cevher,
        "Reinforcement Learning with Langevin Dynamics", eqs. 5–7 and 12. theory.md §10.
    """
    learning_rate = _check_learning_rate(learning_rate)
    beta_schedule = annealed_inverse_temperature(beta, _check_exponent("anneal_r", anneal_r))
    if isinstance(rms_decay, bool) or not isinstance(rms_decay, numbers.Real) \
            or not 0.0 <= float(rms_decay) < 1.0:
        # γ_rms = 1 would freeze f at f_0 = 0, leaving C = √δ forever.
        raise ValueError(f"rms_decay must lie in [0, 1), got {rms_decay!r}")
    if isinstance(eps, bool) or not isinstance(eps, numbers.Real) \
            or not (math.isfinite(float(eps)) and float(eps) >= 0.0):
        raise ValueError(f"eps must be finite and >= 0, got {eps!r}")
    rms_decay, eps = float(rms_decay), float(eps)
    make_key = _make_key(seed)

    def init_fn(params: optax.Params) -> PreconditionedSGLDState:
        return PreconditionedSGLDState(count=jnp.zeros([], jnp.int32), key=make_key(),
                                       nu=jax.tree_util.tree_map(jnp.zeros_like, params))

    def update_fn(updates: optax.Updates, state: PreconditionedSGLDState,
                  params: optax.Params | None = None):
        del params
        eta = _learning_rate_at(learning_rate, state.count)
        count_inc = optax.safe_increment(state.count)
        inv_beta_t = 1.0 / beta_schedule(count_inc)
        key, sub = jax.random.split(state.key)
        xi = langevin_noise(sub, updates)
        sqrt_2eta = jnp.sqrt(2.0 * eta)

        def leaf(g, nu, n):
            dtype = g.dtype
            g_tilde = inv_beta_t.astype(dtype) * g                                  # g̃_t
            nu = (rms_decay * nu + (1.0 - rms_decay) * g_tilde * g_tilde).astype(dtype)  # (6)
            c_inv = jax.lax.rsqrt(nu + jnp.asarray(eps, dtype))                   # C_t⁻¹ (7)
            u = -eta.astype(dtype) * c_inv * g_tilde + sqrt_2eta.astype(dtype) * jnp.sqrt(c_inv) * n
            return u, nu                                                          # (5)

        flat_g, treedef = jax.tree_util.tree_flatten(updates)
        flat_nu = treedef.flatten_up_to(state.nu)
        flat_xi = treedef.flatten_up_to(xi)
        out = [leaf(g, nu, n) for g, nu, n in zip(flat_g, flat_nu, flat_xi)]
        new_updates = jax.tree_util.tree_unflatten(treedef, [u for u, _ in out])
        new_nu = jax.tree_util.tree_unflatten(treedef, [nu for _, nu in out])
        return new_updates, PreconditionedSGLDState(count=count_inc, key=key, nu=new_nu)

    return optax.GradientTransformation(init_fn, update_fn)


def preconditioned_sgld_terms(grads: optax.Updates, state_before: PreconditionedSGLDState,
                              state_after: PreconditionedSGLDState,
                              learning_rate: ScalarOrSchedule, beta: float,
                              anneal_r: float = 0.25, eps: float = 1e-8
                              ) -> tuple[optax.Updates, optax.Updates]:
    """The drift −η C⁻¹g̃ and the noise √(2η) C^(−1/2) ξ of one `preconditioned_sgld` step.

    Their sum is the update that step returned (eq. 5). Both are recomputed from the step's
    inputs — the accumulator of ``state_after`` and the noise drawn from ``state_before``'s
    key by the same rule — rather than by subtracting one from the update, which would lose
    the small term to float32 rounding where the other dominates. Used to log how much of
    TD3-ALD's actor step is Langevin noise at a given β.

    Args:
        grads: the gradient the step received.
        state_before, state_after: the optimiser state before and after the step.
        learning_rate, beta, anneal_r, eps: the transformation's arguments.
    """
    eta = _learning_rate_at(learning_rate, state_before.count)
    inv_beta_t = 1.0 / annealed_inverse_temperature(beta, anneal_r)(state_after.count)
    xi = langevin_noise(jax.random.split(state_before.key)[1], grads)
    sqrt_2eta = jnp.sqrt(2.0 * eta)

    def drift(g, nu):
        c_inv = jax.lax.rsqrt(nu + jnp.asarray(eps, g.dtype))
        return -eta.astype(g.dtype) * c_inv * (inv_beta_t.astype(g.dtype) * g)

    def noise(g, nu, n):
        c_inv = jax.lax.rsqrt(nu + jnp.asarray(eps, g.dtype))
        return sqrt_2eta.astype(g.dtype) * jnp.sqrt(c_inv) * n

    return (jax.tree_util.tree_map(drift, grads, state_after.nu),
            jax.tree_util.tree_map(noise, grads, state_after.nu, xi))
