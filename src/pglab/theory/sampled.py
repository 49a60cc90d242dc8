"""Sample-based counterparts of the exact methods, on the same `FiniteMDP`s.

They replace exact gradients by Monte Carlo estimates from `episodes` rollouts of length
`horizon` started from μ, so the gap between theory (exact gradients) and practice
(estimated ones) shows on identical problems. Randomness comes only from the key carried in
the state: same seed, same numbers.

References:
    Williams (1992) REINFORCE; Sutton et al. (2000) policy-gradient theorem with reward-to-go;
    Kakade (2001) natural policy gradient with the Fisher information estimated from samples.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from pglab.theory.evaluation import evaluate, softmax_policy
from pglab.theory.mdp import FiniteMDP
from pglab.theory.precision import float64


@float64
def init_state(mdp: FiniteMDP, hp, key):
    return {"theta": jnp.zeros(mdp.r.shape, mdp.P.dtype), "key": key,
            "baseline": jnp.zeros(mdp.num_states, mdp.P.dtype)}


@float64
def rollouts(key, pi, mdp: FiniteMDP, start, episodes: int, horizon: int):
    """Sample trajectories under π from s₀ ~ start.

    Returns (states [N, H] int, actions [N, H] int, rewards [N, H]).
    """
    # log 0 = −inf: impossible actions and transitions are never sampled.
    logp, logP = jnp.log(pi), jnp.log(mdp.P)
    k0, kt = jax.random.split(key)
    s0 = jax.random.categorical(k0, jnp.log(start), shape=(episodes,))

    def one_step(s, k):
        ka, ks = jax.random.split(k)
        a = jax.random.categorical(ka, logp[s])
        s2 = jax.random.categorical(ks, logP[s, a])
        return s2, (s, a, mdp.r[s, a])

    def episode(s, k):
        _, traj = jax.lax.scan(one_step, s, jax.random.split(k, horizon))
        return traj

    return jax.vmap(episode)(s0, jax.random.split(kt, episodes))


@float64
def rewards_to_go(rewards, gamma):
    """G_t = Σ_{k≥t} γ^{k−t} r_k along the last axis (truncated at the horizon)."""
    def back(g, r):
        g = r + gamma * g
        return g, g

    # Time-major for the scan. (`.T` reversed *all* axes, which broke inputs with ndim > 2.)
    r = jnp.moveaxis(rewards, -1, 0)
    _, g = jax.lax.scan(back, jnp.zeros(r.shape[1:], rewards.dtype), r, reverse=True)
    return jnp.moveaxis(g, 0, -1)


def _score_terms(pi, states, actions, mdp):
    """One-hot states [N, H, S] and ∇_θ log π(a|s) rows e_a − π(·|s) [N, H, A]."""
    s1 = jax.nn.one_hot(states, mdp.num_states, dtype=pi.dtype)
    psi = jax.nn.one_hot(actions, mdp.num_actions, dtype=pi.dtype) - pi[states]
    return s1, psi


def _batch(key, theta, mdp: FiniteMDP, mu, episodes, horizon, baseline):
    """Roll out π_θ and form the REINFORCE estimate; also what the Fisher estimate needs."""
    pi = softmax_policy(theta, mdp)
    states, actions, rewards = rollouts(key, pi, mdp, mu, episodes, horizon)
    g = rewards_to_go(rewards, mdp.gamma)
    disc = jnp.broadcast_to(mdp.gamma ** jnp.arange(horizon, dtype=pi.dtype), states.shape)
    b = 0.0 if baseline is None else baseline[states]
    s1, psi = _score_terms(pi, states, actions, mdp)
    grad = jnp.einsum("nhs,nh,nha->sa", s1, disc * (g - b), psi) / episodes
    return grad, states, g, s1, psi, disc


@float64
def reinforce_gradient(key, theta, mdp: FiniteMDP, mu, episodes, horizon, baseline=None):
    """ĝ = (1/N) Σ_n Σ_t γ^t ∇log π(a_t|s_t) (G_t − b(s_t)), an estimate of ∇_θ V^{π_θ}(μ).

    Returns (ĝ [S, A], states, returns) so callers can update a baseline.
    """
    grad, states, g, *_ = _batch(key, theta, mdp, mu, episodes, horizon, baseline)
    return grad, states, g


@float64
def update_baseline(b, states, g, mdp: FiniteMDP, rate: float):
    """b(s) ← b(s) + rate·(mean of the batch's returns from s − b(s)) for visited s.

    Applied *after* the batch's gradient, so the baseline a batch is corrected with never
    depends on that batch: no bias."""
    s1 = jax.nn.one_hot(states, mdp.num_states, dtype=b.dtype)
    visits = s1.sum((0, 1))
    mean_g = jnp.einsum("nhs,nh->s", s1, g) / jnp.maximum(visits, 1.0)
    return jnp.where(visits > 0, b + rate * (mean_g - b), b)


def reinforce_step(episodes: int, horizon: int, use_baseline: bool, baseline_rate: float = 0.1):
    """REINFORCE θ ← θ + η ĝ, optionally with a per-state running-mean baseline."""

    def step(state, mdp, hp):
        key, sub = jax.random.split(state["key"])
        theta, b = state["theta"], state["baseline"]
        grad, states, g = reinforce_gradient(sub, theta, mdp, hp.mu, episodes, horizon,
                                             b if use_baseline else None)
        b = update_baseline(b, states, g, mdp, baseline_rate)
        v = evaluate(softmax_policy(theta, mdp), mdp, mdp.rho)[0]
        return ({"theta": theta + hp.step_size * grad, "key": key, "baseline": b},
                {"value": mdp.rho @ v, "objective": mdp.rho @ v})

    return float64(step)


@float64
def sample_npg_direction(key, theta, mdp: FiniteMDP, mu, episodes, horizon, damping,
                         baseline=None, return_batch: bool = False):
    """(F̂ + damping·I)⁻¹ ĝ with the Fisher estimated from the same rollouts as the gradient.

    F̂ = (1−γ)/N Σ_n Σ_t γ^t ψψᵀ estimates F_ρ = E_{d_μ} E_π[ψψᵀ] (normalised visitation),
    ĝ = (1/N) Σ Σ γ^t ψ (G_t − b(s_t)) estimates ∇V(μ) (the baseline b is optional; it does
    not bias ĝ and, since it is independent of the batch, leaves F̂⁻¹ĝ consistent). For the
    tabular softmax ψ = e_s ⊗ (e_a − π_s), so F̂ is block diagonal and is solved state by
    state ([S] solves of size [A, A]). With `return_batch`, also (states, returns).
    """
    grad, states, g, s1, psi, disc = _batch(key, theta, mdp, mu, episodes, horizon, baseline)
    fisher = (1.0 - mdp.gamma) * jnp.einsum("nhs,nh,nha,nhb->sab", s1, disc, psi, psi) / episodes
    eye = jnp.eye(mdp.num_actions, dtype=grad.dtype)
    direction = jnp.linalg.solve(fisher + damping * eye, grad[..., None])[..., 0]
    return (direction, states, g) if return_batch else direction


def sample_npg_step(episodes: int, horizon: int, damping: float, use_baseline: bool = True,
                    baseline_rate: float = 0.1):
    """Sample-based NPG θ ← θ + η (F̂ + λI)⁻¹ ĝ (Kakade 2001), with REINFORCE's baseline."""

    def step(state, mdp, hp):
        key, sub = jax.random.split(state["key"])
        theta, b = state["theta"], state["baseline"]
        direction, states, g = sample_npg_direction(
            sub, theta, mdp, hp.mu, episodes, horizon, damping,
            b if use_baseline else None, return_batch=True)
        direction = jnp.where(mdp.mask, direction, 0.0)
        b = update_baseline(b, states, g, mdp, baseline_rate)
        v = evaluate(softmax_policy(theta, mdp), mdp, mdp.rho)[0]
        return ({"theta": theta + hp.step_size * direction, "key": key, "baseline": b},
                {"value": mdp.rho @ v, "objective": mdp.rho @ v})

    return float64(step)
