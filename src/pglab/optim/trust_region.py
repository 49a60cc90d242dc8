"""Natural-gradient and trust-region machinery for NPG and TRPO (theory.md §8).

The pieces of one TRPO update, each a pure function over parameter pytrees:

1. `fisher_vector_product` — v ↦ F v with F the Hessian of the mean KL at θ_old, by
   forward-over-reverse differentiation (no matrix is ever formed);
2. `conjugate_gradient` — s ≈ F⁻¹ g in a fixed number of F v products;
3. `natural_step` — the maximal step √(2δ / sᵀFs)·s, for which ½ΔθᵀFΔθ = δ;
4. `backtracking_line_search` — shrink that step until the surrogate improves and the
   exact mean KL is within δ.

Parameters may be a flat vector or any pytree of arrays; vectors in parameter space
(gradients, directions, steps) are pytrees of the same structure. All four functions
trace: under `jax.jit` the hyperparameters may be Python numbers (checked eagerly) or
arrays (trusted). Each leaf keeps its dtype, so float32 policies stay float32 whatever
JAX's default float.

References:
    Kakade (2001), "A natural policy gradient", NIPS. Schulman, Levine, Moritz, Jordan,
    Abbeel (2015), "Trust region policy optimization", arXiv 1502.05477, §6 and App. C.
    Martens (2010), "Deep learning via Hessian-free optimization", ICML (the R-operator
    Fisher-vector products). theory.md §8.
"""

from __future__ import annotations

import math
import numbers
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

PyTree = Any

__all__ = [
    "LineSearchResult", "fisher_vector_product", "conjugate_gradient", "natural_step",
    "backtracking_line_search", "tree_vdot",
]


# ---------------------------------------------------------------------------------------
# validation (Python numbers only, so traced hyperparameters still trace)


def _is_number(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _check_positive(name: str, value: Any) -> None:
    if _is_number(value) and not (math.isfinite(float(value)) and float(value) > 0.0):
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")


def _check_nonnegative(name: str, value: Any) -> None:
    if _is_number(value) and not (math.isfinite(float(value)) and float(value) >= 0.0):
        raise ValueError(f"{name} must be finite and >= 0, got {value!r}")


def _check_count(name: str, value: Any) -> int:
    # A loop bound fixes the compiled program, so it must be a concrete int.
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise ValueError(f"{name} must be an int >= 1, got {value!r}")
    return int(value)


# ---------------------------------------------------------------------------------------
# pytree linear algebra


def tree_vdot(a: PyTree, b: PyTree) -> jax.Array:
    """Σ over leaves of ⟨a_leaf, b_leaf⟩ (real inner product); a and b share a structure."""
    dots = jax.tree.leaves(jax.tree.map(lambda x, y: jnp.vdot(x, y).real, a, b))
    return sum(dots[1:], dots[0]) if dots else jnp.zeros([])


def _cast_like(tree: PyTree, like: PyTree) -> PyTree:
    return jax.tree.map(lambda x, p: jnp.asarray(x, jnp.asarray(p).dtype), tree, like)


# ---------------------------------------------------------------------------------------
# 1. Fisher-vector products


def fisher_vector_product(mean_kl: Callable[[PyTree], jax.Array], params: PyTree,
                          damping: float | jax.Array = 0.0) -> Callable[[PyTree], PyTree]:
    """v ↦ (∇²_θ D̄_KL(θ) at θ = ``params``) v + damping·v, without forming the Hessian.

    ``mean_kl(θ)`` must be Ê_s[KL(π_old(·|s) ‖ π_θ(·|s))] with π_old held fixed: either
    computed once from ``params`` and closed over as constants, or written as
    KL(stop_gradient(π_θ) ‖ π_θ), which has the same Hessian at θ = ``params``. The KL and
    its gradient vanish there, and its Hessian is the Fisher information
    F = Ê_s E_{a~π}[∇log π ∇log πᵀ] (Schulman et al. 2015, App. C.1), positive
    semi-definite; ``damping`` > 0 makes it definite for conjugate gradient.

    Each product is one forward-over-reverse pass, `jax.jvp` of `jax.grad(mean_kl)`: about
    the cost of two gradients, and no O(n²) memory.

    Args:
        mean_kl: a scalar function of a parameter pytree.
        params: θ_old, a flat vector or any pytree of float arrays.
        damping: λ ≥ 0 added as λI.

    Returns:
        ``fvp(v)``, taking and returning pytrees shaped like ``params`` (v is cast to the
        parameters' dtypes).

    Raises:
        ValueError: if ``damping`` is a Python number that is not ≥ 0.

    References: Schulman et al. (2015), arXiv 1502.05477, App. C.1; Martens (2010).
    """
    _check_nonnegative("damping", damping)
    grad_kl = jax.grad(mean_kl)

    def fvp(v: PyTree) -> PyTree:
        v = _cast_like(v, params)
        hv = jax.jvp(grad_kl, (params,), (v,))[1]
        if _is_number(damping) and float(damping) == 0.0:
            return hv
        return jax.tree.map(lambda h, x: h + jnp.asarray(damping, h.dtype) * x, hv, v)

    return fvp


# ---------------------------------------------------------------------------------------
# 2. conjugate gradient


def conjugate_gradient(matvec: Callable[[PyTree], PyTree], b: PyTree, iters: int = 10,
                       tol: float = 1e-10, x0: PyTree | None = None) -> PyTree:
    """x ≈ A⁻¹ b for a symmetric positive (semi-)definite A given as ``matvec``.

    A thin wrapper of `jax.scipy.sparse.linalg.cg`, which handles pytrees and runs in a
    `lax.while_loop`: at most ``iters`` products, stopping early once
    ‖b − A x‖ ≤ tol·‖b‖. The bound is static, so the solve jits. From x0 = 0 on a
    consistent singular system (the tabular softmax Fisher, whose null space holds the
    per-state constants) the iterates stay in range(A), so CG converges to the
    minimum-norm solution A⁺b.

    Args:
        matvec: v ↦ A v on pytrees shaped like ``b`` (e.g. `fisher_vector_product`).
        b: the right-hand side, e.g. the policy gradient g.
        iters: maximum number of iterations, an int ≥ 1 (TRPO uses 10).
        tol: relative residual tolerance ≥ 0.
        x0: starting point (default zeros).

    Returns:
        x, a pytree shaped like ``b``.

    Raises:
        ValueError: if ``iters`` is not an int ≥ 1 or ``tol`` is a negative number.

    References: Hestenes & Stiefel (1952); Schulman et al. (2015), arXiv 1502.05477, App. C.
    """
    iters = _check_count("iters", iters)
    _check_nonnegative("tol", tol)
    x, _ = jax.scipy.sparse.linalg.cg(matvec, b, x0=x0, tol=tol, atol=0.0, maxiter=iters)
    return x


# ---------------------------------------------------------------------------------------
# 3. the natural step


def natural_step(direction: PyTree, fvp: Callable[[PyTree], PyTree],
                 max_kl: float | jax.Array) -> PyTree:
    """Scale a search direction s ≈ F⁻¹g to the trust-region boundary: √(2δ / sᵀFs)·s.

    Then ½ΔθᵀFΔθ = δ, the quadratic model of the mean KL is exactly at its bound. If
    sᵀFs is not a positive finite number (s = 0, a zero gradient, or a broken F) there is
    no meaningful step and zeros are returned instead of NaNs.

    Args:
        direction: s, a pytree shaped like the parameters.
        fvp: v ↦ F v (`fisher_vector_product`).
        max_kl: δ > 0.

    Returns:
        Δθ, shaped and typed like ``direction``.

    Raises:
        ValueError: if ``max_kl`` is a Python number that is not > 0.

    References: Schulman et al. (2015), arXiv 1502.05477, App. C; theory.md §8.
    """
    _check_positive("max_kl", max_kl)
    shs = tree_vdot(direction, fvp(direction))
    ok = jnp.isfinite(shs) & (shs > 0)
    scale = jnp.where(ok, jnp.sqrt(2.0 * max_kl / jnp.where(ok, shs, 1.0)), 0.0)
    return jax.tree.map(lambda d: scale.astype(d.dtype) * d, direction)


# ---------------------------------------------------------------------------------------
# 4. backtracking line search


class LineSearchResult(NamedTuple):
    """Outcome of `backtracking_line_search`.

    Attributes:
        params: the accepted θ_old + b^j·Δθ, or θ_old if no step was accepted.
        accepted: bool scalar.
        step_fraction: b^j of the accepted step, 0 if none.
        tries: int32 scalar, the number of candidates evaluated (j + 1 if accepted,
            ``max_backtracks`` otherwise).
    """

    params: PyTree
    accepted: jax.Array
    step_fraction: jax.Array
    tries: jax.Array


def backtracking_line_search(objective: Callable[[PyTree], jax.Array],
                             mean_kl: Callable[[PyTree], jax.Array], params_old: PyTree,
                             full_step: PyTree, max_kl: float | jax.Array,
                             decay: float = 0.8, max_backtracks: int = 10) -> LineSearchResult:
    """TRPO's line search: the first θ_old + b^j Δθ, j = 0, 1, …, that is admissible.

    A candidate θ is admissible when L(θ) − L(θ_old) > 0 and D̄_KL(θ) ≤ δ, with the exact
    mean KL (not its quadratic model). A NaN in either fails the test, so a step into a
    region where the policy breaks is rejected. The search runs in a `lax.while_loop`
    that stops at the first admissible j, so it costs j + 1 evaluations of each function
    and jits. If none of j = 0 … max_backtracks − 1 is admissible, θ_old is kept.

    Args:
        objective: the surrogate L(θ) to be *maximised* (`pglab.losses.surrogate_objective`
            of the new log-probabilities), a scalar function of a parameter pytree.
        mean_kl: θ ↦ Ê_s[KL(π_old ‖ π_θ)], a scalar.
        params_old: θ_old.
        full_step: Δθ, a pytree shaped like ``params_old`` (e.g. `natural_step`).
        max_kl: δ > 0.
        decay: b ∈ (0, 1), the shrink factor per try.
        max_backtracks: the number of candidates, an int ≥ 1.

    Returns:
        A `LineSearchResult`.

    Raises:
        ValueError: if ``max_kl`` or ``decay`` is a Python number out of range, or
            ``max_backtracks`` is not an int ≥ 1.

    References: Schulman et al. (2015), arXiv 1502.05477, App. C; theory.md §8.
    """
    _check_positive("max_kl", max_kl)
    if _is_number(decay) and not 0.0 < float(decay) < 1.0:
        raise ValueError(f"decay must lie in (0, 1), got {decay!r}")
    max_backtracks = _check_count("max_backtracks", max_backtracks)

    f_old = objective(params_old)
    frac_dtype = jnp.result_type(float)

    def candidate(frac):
        return jax.tree.map(lambda p, s: p + frac.astype(s.dtype) * s, params_old, full_step)

    def cond(carry):
        j, accepted, _ = carry
        return (~accepted) & (j < max_backtracks)

    def body(carry):
        j, _, frac = carry
        theta = candidate(frac)
        ok = (objective(theta) - f_old > 0) & (mean_kl(theta) <= max_kl)
        # On acceptance the loop exits with this frac; otherwise it moves on to b^{j+1}.
        return j + 1, ok, jnp.where(ok, frac, frac * decay).astype(frac_dtype)

    init = (jnp.zeros([], jnp.int32), jnp.zeros([], bool), jnp.ones([], frac_dtype))
    tries, accepted, frac = jax.lax.while_loop(cond, body, init)
    params = jax.tree.map(lambda new, old: jnp.where(accepted, new, old),
                          candidate(frac), params_old)
    return LineSearchResult(params=params, accepted=accepted,
                            step_fraction=jnp.where(accepted, frac, 0.0).astype(frac_dtype),
                            tries=tries)
