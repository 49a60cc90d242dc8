"""Exact evaluation on a `FiniteMDP`: values, visitation, optimal and soft-optimal solutions.

Conventions follow theory.md §0: V^π = (I − γP_π)⁻¹ r_π, Q^π = r + γPV^π, A^π = Q^π − V^π and
the *normalised* visitation d^π_ρ = (1−γ) ρᵀ(I − γP_π)⁻¹ (sums to one). Policies are
probability tables π[S, A]; logits become policies through `softmax_policy`, which honours
the MDP's action mask. All functions are pure and jit/vmap-friendly.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.scipy.special import logsumexp

from pglab.theory.mdp import FiniteMDP
from pglab.theory.precision import float64

NEG_INF = -jnp.inf


@float64
def softmax_policy(theta, mdp: FiniteMDP):
    """π_θ(a|s) = exp θ_{s,a} / Σ_{a' allowed} exp θ_{s,a'}; masked actions get probability 0."""
    return jax.nn.softmax(jnp.where(mdp.mask, theta, NEG_INF), axis=-1)


@float64
def uniform_policy(mdp: FiniteMDP):
    m = mdp.mask.astype(mdp.P.dtype)
    return m / m.sum(-1, keepdims=True)


@float64
def policy_matrices(pi, mdp: FiniteMDP):
    """P_π[S, S] and r_π[S]."""
    P_pi = jnp.einsum("sa,sat->st", pi, mdp.P)
    r_pi = jnp.sum(pi * mdp.r, axis=-1)
    return P_pi, r_pi


def _resolvent_solve(pi, mdp: FiniteMDP, b, transpose=False):
    P_pi, _ = policy_matrices(pi, mdp)
    M = jnp.eye(mdp.num_states) - mdp.gamma * P_pi
    return jnp.linalg.solve(M.T if transpose else M, b)


@float64
def v_pi(pi, mdp: FiniteMDP):
    """V^π [S] by one dense linear solve."""
    _, r_pi = policy_matrices(pi, mdp)
    return _resolvent_solve(pi, mdp, r_pi)


@float64
def q_from_v(v, mdp: FiniteMDP):
    """Q = r + γ P V; masked actions get the value 0 (they are never chosen)."""
    return jnp.where(mdp.mask, mdp.r + mdp.gamma * mdp.P @ v, 0.0)


@float64
def q_pi(pi, mdp: FiniteMDP):
    return q_from_v(v_pi(pi, mdp), mdp)


@float64
def advantage(pi, mdp: FiniteMDP):
    """A^π = Q^π − V^π, computed as Σ_b π_b (Q_a − Q_b) to avoid cancellation when π ≈ one-hot."""
    return pairwise_advantage(pi, q_pi(pi, mdp), mdp)


@float64
def visitation(pi, mdp: FiniteMDP, start=None):
    """Normalised discounted visitation d^π_start [S] (default start: ρ)."""
    start = mdp.rho if start is None else start
    return (1.0 - mdp.gamma) * _resolvent_solve(pi, mdp, start, transpose=True)


@float64
def value(pi, mdp: FiniteMDP, start=None):
    """V^π(start) = startᵀ V^π (default start: ρ)."""
    start = mdp.rho if start is None else start
    return start @ v_pi(pi, mdp)


@float64
def evaluate(pi, mdp: FiniteMDP, start=None, tau=0.0):
    """(V, Q, A, d_start) of π from one LU factorisation; the workhorse of the exact methods.

    With τ > 0 these are the entropy-regularised V_τ, Q_τ and soft advantage
    Ã = Q_τ − τ log π − V_τ (Mei et al. §5). Advantages are formed as Σ_b π_b (z_a − z_b),
    which avoids the cancellation of z_a − V when π is nearly deterministic.
    """
    start = mdp.rho if start is None else start
    P_pi, r_pi = policy_matrices(pi, mdp)
    M = jnp.eye(mdp.num_states) - mdp.gamma * P_pi
    lu = jax.scipy.linalg.lu_factor(M)
    v = jax.scipy.linalg.lu_solve(lu, r_pi + tau * entropy(pi))
    d = (1.0 - mdp.gamma) * jax.scipy.linalg.lu_solve(lu, start, trans=1)
    q = q_from_v(v, mdp)
    logpi = jnp.log(jnp.where(mdp.mask & (pi > 0), pi, 1.0))
    return v, q, pairwise_advantage(pi, q - tau * logpi, mdp), d


@float64
def pairwise_advantage(pi, z, mdp: FiniteMDP):
    """A(s,a) = Σ_b π(b|s)(z(s,a) − z(s,b)), which equals z − Σ_b π_b z_b exactly.

    The pairwise form matters when π is nearly deterministic: then z(s,a) − V(s) for the
    dominant action is the difference of two almost equal numbers and rounding swamps it
    (Li et al.'s instance needs advantages of size π ≈ 1e-13 to drive its escapes).
    """
    a = jnp.einsum("sb,sab->sa", pi, z[..., :, None] - z[..., None, :])
    return jnp.where(mdp.mask, a, 0.0)


# --- optimal control ---------------------------------------------------------------------

@float64
def greedy_policy(q, mdp: FiniteMDP):
    """Deterministic policy putting all mass on the first allowed argmax of q (ties: lowest index)."""
    a = jnp.argmax(jnp.where(mdp.mask, q, NEG_INF), axis=-1)
    return jax.nn.one_hot(a, mdp.num_actions, dtype=mdp.P.dtype)


@float64
def bellman_optimality(v, mdp: FiniteMDP):
    return jnp.max(jnp.where(mdp.mask, mdp.r + mdp.gamma * mdp.P @ v, NEG_INF), axis=-1)


@float64
def value_iteration(mdp: FiniteMDP, tol: float = 1e-12, max_iters: int = 100_000):
    """V* by value iteration until ‖V_{k+1} − V_k‖_∞ ≤ tol(1−γ)/(2γ) (so ‖V − V*‖ ≤ tol/2).

    Returns (V*, Q*, π*, iterations).
    """
    thresh = tol * (1.0 - mdp.gamma) / (2.0 * jnp.maximum(mdp.gamma, 1e-300))

    def cond(c):
        _, delta, k = c
        return (delta > thresh) & (k < max_iters)

    def body(c):
        v, _, k = c
        v2 = bellman_optimality(v, mdp)
        return v2, jnp.max(jnp.abs(v2 - v)), k + 1

    v0 = jnp.zeros(mdp.num_states, mdp.P.dtype)
    v, _, k = jax.lax.while_loop(cond, body, (v0, jnp.inf, 0))
    q = q_from_v(v, mdp)
    return v, q, greedy_policy(q, mdp), k


@float64
def policy_iteration(mdp: FiniteMDP, pi0=None, max_iters: int = 10_000):
    """Howard's policy iteration: exact π* in finitely many steps.

    Improvement switches action only on a strict gain (> 1e-12 relative) so ties cannot cycle.
    Returns (V*, Q*, π*, iterations).
    """
    pi0 = greedy_policy(mdp.r, mdp) if pi0 is None else pi0

    def improve(pi):
        q = q_pi(pi, mdp)
        cur = jnp.sum(pi * q, -1, keepdims=True)
        best = greedy_policy(q, mdp)
        gain = jnp.sum(best * q, -1, keepdims=True) - cur
        return jnp.where(gain > 1e-12 * (1.0 + jnp.abs(cur)), best, pi)

    def cond(c):
        _, changed, k = c
        return changed & (k < max_iters)

    def body(c):
        pi, _, k = c
        pi2 = improve(pi)
        return pi2, jnp.any(pi2 != pi), k + 1

    pi, _, k = jax.lax.while_loop(cond, body, (pi0, True, 0))
    v = v_pi(pi, mdp)
    return v, q_from_v(v, mdp), pi, k


@float64
@jax.jit
def optimal(mdp: FiniteMDP):
    """(V*, Q*, π*) by policy iteration (exact up to the linear solve)."""
    v, q, pi, _ = policy_iteration(mdp)
    return v, q, pi


# --- entropy regularisation (Cen et al.; Mei et al. §5) -----------------------------------

@float64
def entropy(pi):
    """Per-state Shannon entropy −Σ_a π log π [S] (0 log 0 = 0).

    Written with a double `where` rather than `xlogy`, whose derivative at π = 0 is −inf: that
    made jax.grad of any value NaN for masked actions (even at τ = 0, as 0·(−inf)).
    """
    pos = pi > 0
    return -jnp.sum(jnp.where(pos, pi * jnp.log(jnp.where(pos, pi, 1.0)), 0.0), axis=-1)


@float64
def soft_v_pi(pi, mdp: FiniteMDP, tau):
    """V^π_τ = (I − γP_π)⁻¹ (r_π + τ H(π(·|s)))."""
    _, r_pi = policy_matrices(pi, mdp)
    return _resolvent_solve(pi, mdp, r_pi + tau * entropy(pi))


@float64
def soft_q_pi(pi, mdp: FiniteMDP, tau):
    """Q^π_τ = r + γ P V^π_τ."""
    return q_from_v(soft_v_pi(pi, mdp, tau), mdp)


@float64
def soft_value(pi, mdp: FiniteMDP, tau, start=None):
    start = mdp.rho if start is None else start
    return start @ soft_v_pi(pi, mdp, tau)


@float64
def soft_bellman(v, mdp: FiniteMDP, tau):
    q = jnp.where(mdp.mask, mdp.r + mdp.gamma * mdp.P @ v, NEG_INF)
    return tau * logsumexp(q / tau, axis=-1)


@float64
def soft_value_iteration(mdp: FiniteMDP, tau, tol: float = 1e-13, max_iters: int = 1_000_000):
    """Soft-optimal (V*_τ, Q*_τ, π*_τ) by V ← τ log Σ_a exp((r + γPV)/τ), a γ-contraction."""
    thresh = tol * (1.0 - mdp.gamma) / (2.0 * jnp.maximum(mdp.gamma, 1e-300))

    def cond(c):
        v, delta, k = c
        # Never ask for less than one ulp of ‖V‖_∞: for γ ≥ 0.99 `thresh` is below it, the
        # change stalls at rounding noise and the loop used to run all `max_iters` sweeps.
        floor = jnp.finfo(v.dtype).eps * jnp.max(jnp.abs(v))
        return (delta > jnp.maximum(thresh, floor)) & (k < max_iters)

    def body(c):
        v, _, k = c
        v2 = soft_bellman(v, mdp, tau)
        return v2, jnp.max(jnp.abs(v2 - v)), k + 1

    v0 = jnp.zeros(mdp.num_states, mdp.P.dtype)
    v, _, _ = jax.lax.while_loop(cond, body, (v0, jnp.inf, 0))
    q = q_from_v(v, mdp)
    pi = jnp.where(mdp.mask, jnp.exp((q - v[:, None]) / tau), 0.0)
    pi = pi / pi.sum(-1, keepdims=True)
    return v, q, pi


soft_optimal = float64(jax.jit(soft_value_iteration))
