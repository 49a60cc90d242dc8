"""Policy distributions as pure functions, and the policy-gradient losses (theory.md §8).

Distributions are their parameters, not objects: a diagonal Gaussian is ``(mean,
log_std)`` with the action dimension last, a categorical is its ``logits`` with the
action dimension last. Every density, entropy and KL is summed over that last axis, so a
batch ``[B, a]`` gives ``[B]``. ``log_std`` broadcasts against ``mean`` (a
state-independent ``[a]`` vector is the usual PPO/TRPO parameterisation). Categorical
functions work on log-probabilities from `jax.nn.log_softmax`, and accept ``-inf`` logits
for masked actions (0 · log 0 is taken as 0, with finite gradients).

Losses are to be *minimised* and return scalars; the trust-region ones also return a
metrics dict. The data they are given — advantages, old log-probabilities, value targets —
are constants of the update, so the losses apply `jax.lax.stop_gradient` to them: a critic
sharing a torso with the actor is then trained only by `value_loss`.
"""

from __future__ import annotations

import math
import numbers

import jax
import jax.numpy as jnp

__all__ = [
    "gaussian_log_prob", "gaussian_entropy", "gaussian_kl",
    "categorical_log_prob", "categorical_entropy", "categorical_kl",
    "policy_gradient_loss", "clipped_surrogate_loss", "kl_penalty_loss", "adaptive_kl_beta",
    "value_loss", "surrogate_objective",
]

_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)

sg = jax.lax.stop_gradient


def _check_positive(name: str, value) -> None:
    # Only Python numbers are checked, so a traced hyperparameter still traces.
    if isinstance(value, numbers.Real) and not isinstance(value, bool) \
            and not (math.isfinite(float(value)) and float(value) > 0.0):
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")


# ---------------------------------------------------------------------------------------
# diagonal Gaussian


def gaussian_log_prob(mean: jax.Array, log_std: jax.Array, actions: jax.Array) -> jax.Array:
    """log N(a; μ, diag σ²) = −½ Σ_i [((a_i − μ_i)/σ_i)² + 2 log σ_i + log 2π].

    Shapes: mean, actions [..., a]; log_std broadcastable to them ([a] or [..., a]).
    Returns [...].
    """
    z = (actions - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * jnp.square(z) - log_std - _HALF_LOG_2PI, axis=-1)


def gaussian_entropy(log_std: jax.Array, shape: tuple[int, ...] | None = None) -> jax.Array:
    """H = Σ_i (½ + ½ log 2π + log σ_i).

    Shapes: log_std [..., a]; with ``shape`` (the shape of the means, e.g. [B, a]) a
    state-independent log_std is broadcast to it first, so the result is [B] rather than
    a scalar. Returns ``shape[:-1]`` (or ``log_std.shape[:-1]``).
    """
    if shape is not None:
        log_std = jnp.broadcast_to(log_std, shape)
    return jnp.sum(0.5 + _HALF_LOG_2PI + log_std, axis=-1)


def gaussian_kl(mean_p: jax.Array, log_std_p: jax.Array, mean_q: jax.Array,
                log_std_q: jax.Array) -> jax.Array:
    """KL(p ‖ q) = Σ_i [log σ_q/σ_p + (σ_p² + (μ_p − μ_q)²)/(2σ_q²) − ½] for diagonal p, q.

    The variance ratio is formed as exp(2(log σ_p − log σ_q)), so KL(p ‖ p) is exactly 0
    and nothing overflows for small σ_q. Shapes: all broadcast to [..., a]; returns [...].
    """
    diff = log_std_p - log_std_q
    z = (mean_p - mean_q) * jnp.exp(-log_std_q)
    return jnp.sum(-diff + 0.5 * (jnp.exp(2.0 * diff) + jnp.square(z)) - 0.5, axis=-1)


# ---------------------------------------------------------------------------------------
# categorical


def _plogp_terms(logits: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(p, log p with masked entries set to 0, mask p > 0), all [..., n]."""
    logp = jax.nn.log_softmax(logits, axis=-1)
    support = logp > -jnp.inf
    # Replacing −inf before any product keeps 0·(−inf) = NaN out of values and gradients.
    safe = jnp.where(support, logp, 0.0)
    return jnp.exp(logp), safe, support


def categorical_log_prob(logits: jax.Array, actions: jax.Array) -> jax.Array:
    """log π(a) = log_softmax(logits)[a].

    Shapes: logits [..., n]; actions [...] integer. Returns [...].
    """
    logp = jax.nn.log_softmax(logits, axis=-1)
    idx = jnp.asarray(actions).astype(jnp.int32)[..., None]
    return jnp.take_along_axis(logp, idx, axis=-1)[..., 0]


def categorical_entropy(logits: jax.Array) -> jax.Array:
    """H = −Σ_a π(a) log π(a). Shapes: logits [..., n]; returns [...]."""
    p, logp, _ = _plogp_terms(logits)
    return -jnp.sum(p * logp, axis=-1)


def categorical_kl(logits_p: jax.Array, logits_q: jax.Array) -> jax.Array:
    """KL(p ‖ q) = Σ_a p(a)(log p(a) − log q(a)), with 0 · log(0/q) = 0.

    Shapes: logits_p, logits_q [..., n]; returns [...]. Infinite where q masks an action
    p allows, as it should be.
    """
    p, logp, support = _plogp_terms(logits_p)
    logq = jax.nn.log_softmax(logits_q, axis=-1)
    logq = jnp.where(support, logq, 0.0)
    return jnp.sum(p * (logp - logq), axis=-1)


# ---------------------------------------------------------------------------------------
# policy losses


def policy_gradient_loss(log_prob: jax.Array, advantages: jax.Array) -> jax.Array:
    """Vanilla policy-gradient loss −Ê[log π_θ(a|s) Â] (REINFORCE, A2C).

    Its gradient is −Ê[∇log π Â], the score-function estimate of −∇J. Shapes: log_prob,
    advantages [...] (same shape); returns a scalar.

    References: Williams (1992), Machine Learning 8; Mnih et al. (2016), arXiv 1602.01783.
    """
    return -jnp.mean(log_prob * sg(advantages))


def _ratio(log_prob: jax.Array, old_log_prob: jax.Array) -> tuple[jax.Array, jax.Array]:
    log_ratio = log_prob - sg(old_log_prob)
    return jnp.exp(log_ratio), log_ratio


def _approx_kl(ratio: jax.Array, log_ratio: jax.Array) -> jax.Array:
    # (r − 1) − log r ≥ 0 is unbiased for KL(π_old ‖ π_θ) under a ~ π_old and has lower
    # variance than −log r (Schulman, "Approximating KL divergence", 2020).
    return jnp.mean(sg((ratio - 1.0) - log_ratio))


def clipped_surrogate_loss(log_prob: jax.Array, old_log_prob: jax.Array,
                           advantages: jax.Array,
                           clip_eps: float) -> tuple[jax.Array, dict[str, jax.Array]]:
    """PPO-clip loss −Ê[min(r Â, clip(r, 1 − ε, 1 + ε) Â)], r = π_θ(a|s)/π_old(a|s).

    Where the clipped term is the smaller one (r > 1 + ε with Â > 0, or r < 1 − ε with
    Â < 0) the entry contributes no gradient.

    Args:
        log_prob: log π_θ(a_t|s_t) [...].
        old_log_prob: log π_old(a_t|s_t) [...], a constant.
        advantages: Â_t [...], a constant (normalise it before, if wanted).
        clip_eps: ε > 0 (0.2 is typical).

    Returns:
        (loss, metrics): a scalar, and ``clip_fraction`` (share of entries with |r − 1| > ε)
        and ``approx_kl`` (Ê[(r − 1) − log r]), both scalars without gradient.

    Raises:
        ValueError: if ``clip_eps`` is a Python number that is not > 0.

    References: Schulman, Wolski, Dhariwal, Radford, Klimov (2017), arXiv 1707.06347,
    eq. (7). theory.md §8.
    """
    _check_positive("clip_eps", clip_eps)
    ratio, log_ratio = _ratio(log_prob, old_log_prob)
    adv = sg(advantages)
    surrogate = jnp.minimum(ratio * adv, jnp.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps) * adv)
    clip_fraction = jnp.mean(sg(jnp.abs(ratio - 1.0) > clip_eps).astype(ratio.dtype))
    metrics = {"clip_fraction": clip_fraction, "approx_kl": _approx_kl(ratio, log_ratio)}
    return -jnp.mean(surrogate), metrics


def kl_penalty_loss(log_prob: jax.Array, old_log_prob: jax.Array, advantages: jax.Array,
                    kl: jax.Array,
                    beta: float | jax.Array) -> tuple[jax.Array, dict[str, jax.Array]]:
    """PPO's KL-penalised loss −Ê[r Â] + β Ê[KL(π_old(·|s) ‖ π_θ(·|s))].

    Args:
        log_prob: log π_θ(a_t|s_t) [...].
        old_log_prob: log π_old(a_t|s_t) [...], a constant.
        advantages: Â_t [...], a constant.
        kl: KL(π_old(·|s_t) ‖ π_θ(·|s_t)) [...] in closed form (e.g. `gaussian_kl` with the
            old parameters first); gradients flow through it.
        beta: the penalty coefficient β ≥ 0, a constant (adapt it with `adaptive_kl_beta`).

    Returns:
        (loss, metrics) with ``kl`` (Ê[KL], the d of the adaptive rule), ``approx_kl`` and
        ``surrogate`` (Ê[r Â]), all scalars without gradient.

    References: Schulman et al. (2017), arXiv 1707.06347, eq. (8). theory.md §8.
    """
    ratio, log_ratio = _ratio(log_prob, old_log_prob)
    surrogate = jnp.mean(ratio * sg(advantages))
    mean_kl = jnp.mean(kl)
    loss = -surrogate + sg(beta) * mean_kl
    metrics = {"kl": sg(mean_kl), "approx_kl": _approx_kl(ratio, log_ratio),
               "surrogate": sg(surrogate)}
    return loss, metrics


def adaptive_kl_beta(beta: float | jax.Array, kl: float | jax.Array,
                     kl_target: float | jax.Array) -> jax.Array:
    """PPO's adaptive penalty: β/2 if d < d_targ/1.5, 2β if d > 1.5 d_targ, else β.

    Both inequalities are strict, so at either boundary β is unchanged. The lower one is
    evaluated as 1.5·d < d_targ (the same test in exact arithmetic, and the same in
    floating point with and without jit). Written with `jnp.where`, so it runs under jit
    with a traced d. Returns β's dtype (scalar or [...]).

    References: Schulman et al. (2017), arXiv 1707.06347, §4. theory.md §8.
    """
    beta = jnp.asarray(beta)
    if not jnp.issubdtype(beta.dtype, jnp.floating):
        beta = beta.astype(jnp.result_type(float))  # an int β = 1 would halve to 0
    kl = jnp.asarray(kl)
    # d < d_targ/1.5 is tested as 1.5·d < d_targ: under jit XLA rewrites x/1.5 as
    # x·(1/1.5), which moves the boundary by an ulp between jitted and eager calls.
    new = jnp.where(1.5 * kl < kl_target, beta / 2.0,
                    jnp.where(kl > 1.5 * kl_target, beta * 2.0, beta))
    return new.astype(beta.dtype)


def value_loss(values: jax.Array, returns: jax.Array, old_values: jax.Array | None = None,
               clip_eps: float | None = None) -> jax.Array:
    """Squared-error critic loss ½ Ê[(V − R)²], or PPO's clipped form.

    With ``clip_eps`` = ε the loss is ½ Ê[max((V − R)², (V_old + clip(V − V_old, −ε, ε) − R)²)]:
    the pessimistic of the unclipped and clipped errors, so V gets no gradient for
    moving more than ε away from V_old in the direction that helps.

    Args:
        values: V_θ(s_t) [...].
        returns: targets R_t [...], a constant.
        old_values: V_old(s_t) [...], a constant; required with ``clip_eps``.
        clip_eps: ε > 0, or None for the plain loss.

    Returns:
        A scalar.

    Raises:
        ValueError: if ``clip_eps`` is given without ``old_values``, or is a Python number
            that is not > 0.

    References: Schulman et al. (2017), arXiv 1707.06347, eq. (9); the clipped form is
    the OpenAI baselines `ppo2` one (Engstrom et al. 2020, arXiv 2005.12729, §3).
    """
    returns = sg(returns)
    err = jnp.square(values - returns)
    if clip_eps is None:
        return 0.5 * jnp.mean(err)
    if old_values is None:
        raise ValueError("value_loss: clip_eps needs old_values")
    _check_positive("clip_eps", clip_eps)
    old_values = sg(old_values)
    clipped = old_values + jnp.clip(values - old_values, -clip_eps, clip_eps)
    return 0.5 * jnp.mean(jnp.maximum(err, jnp.square(clipped - returns)))


def surrogate_objective(log_prob: jax.Array, old_log_prob: jax.Array,
                        advantages: jax.Array) -> jax.Array:
    """TRPO's surrogate L(θ) = Ê[π_θ(a|s)/π_old(a|s) · Â], to be *maximised*.

    At θ = θ_old its gradient is the policy gradient Ê[∇log π Â]. Shapes: [...] each;
    returns a scalar.

    References: Schulman, Levine, Moritz, Jordan, Abbeel (2015), arXiv 1502.05477,
    eq. (14). theory.md §8.
    """
    ratio, _ = _ratio(log_prob, old_log_prob)
    return jnp.mean(ratio * sg(advantages))
