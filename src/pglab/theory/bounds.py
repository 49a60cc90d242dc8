"""Theoretical bounds of the exact policy-gradient theory, one function per theorem.

Every function returns what its theorem promises: an iteration count, a gap bound, or both
sides of an inequality, so tests and experiments can put the number next to what a method
actually did. All functions are pure and jitted (each compiles once per MDP shape; vmap them
over batches) and return arrays; iteration counts are float arrays, since they can be `inf`
or far beyond any integer a run could reach.

Conventions (theory.md §0): values are *unnormalised*, V^π = (I − γP_π)⁻¹r_π; the visitation
d^π_ρ is *normalised* (sums to one); ρ = `mdp.rho` is where performance is measured and μ is
the distribution an algorithm optimises V(μ) under (μ = ρ unless given). D_∞ :=
‖d^{π*}_ρ/μ‖_∞ is the distribution-mismatch coefficient. "Iteration t" is the policy after t
updates, which is `Trace.values[t]` of `pglab.theory.driver.run`.

Tags follow theory.md: [V] checked against the source text, [M] recalled, constant not
re-verified, [R] derived for pglab.

References:
    Agarwal, Kakade, Lee, Mahajan, "On the theory of policy gradient methods", JMLR 22(98)
    2021 (arXiv 1908.00261). Mei, Xiao, Szepesvári, Schuurmans, "On the global convergence
    rates of softmax policy gradient methods", ICML 2020 (arXiv 2005.06392). Cen, Cheng,
    Chen, Wei, Chi, "Fast global convergence of natural policy gradient methods with entropy
    regularization", Operations Research 2022 (arXiv 2007.06558). Kakade & Langford,
    "Approximately optimal approximate reinforcement learning", ICML 2002.
"""

from __future__ import annotations

from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from pglab.theory.evaluation import (
    evaluate, greedy_policy, optimal, soft_optimal, softmax_policy, v_pi, visitation,
)
from pglab.theory.gradients import direct_gradient, softmax_gradient
from pglab.theory.mdp import FiniteMDP
from pglab.theory.methods import cpi_step_size
from pglab.theory.precision import float64


def _dtype(mdp: FiniteMDP):
    return mdp.P.dtype


def _start(mdp: FiniteMDP, start):
    """A start distribution: None → ρ, an int → the one-hot δ_s, else the given vector."""
    if start is None:
        return mdp.rho
    start = jnp.asarray(start)
    if start.ndim == 0:
        return jax.nn.one_hot(start, mdp.num_states, dtype=_dtype(mdp))
    return start.astype(_dtype(mdp))


def _ratio_inf(num, den):
    """max_s num(s)/den(s) with 0/0 = 0 and x/0 = inf for x > 0 (num, den ≥ 0)."""
    safe = jnp.where(den > 0, den, 1.0)
    r = jnp.where(den > 0, num / safe, jnp.where(num > 0, jnp.inf, 0.0))
    return jnp.max(r)


def _count_gt(x):
    """The least integer T with T > x (for a theorem that says "whenever T > x")."""
    return jnp.floor(x) + 1.0


# --------------------------------------------------------------------------------------
# Distribution mismatch
# --------------------------------------------------------------------------------------

@float64
@jax.jit
def mismatch_coefficient(mdp: FiniteMDP, mu=None, rho=None):
    """D_∞ = ‖d^{π*}_ρ / μ‖_∞ = max_s d^{π*}_ρ(s)/μ(s).

    Args:
        mu: the optimisation distribution [S] (default ρ). Where μ(s) = 0 but d^{π*}_ρ(s) > 0
            the coefficient is +inf (every bound that uses it is then vacuous).
        rho: the performance distribution [S] (default `mdp.rho`). Mei et al.'s Thm 4 uses
            ‖d^{π*}_μ/μ‖_∞, i.e. rho = mu.

    π* is the policy-iteration optimum (ties broken to the lowest action index; D_∞ may depend
    on the tie-break when several optimal policies exist).

    References:
        Agarwal et al. (2021) §3 (definition of the distribution mismatch coefficient);
        theory.md §0.
    """
    mu = mdp.rho if mu is None else jnp.asarray(mu, _dtype(mdp))
    rho = mdp.rho if rho is None else jnp.asarray(rho, _dtype(mdp))
    _, _, pi_star = optimal(mdp)
    return _ratio_inf(visitation(pi_star, mdp, rho), mu)


# --------------------------------------------------------------------------------------
# Agarwal et al.: projected gradient ascent, log barrier, NPG
# --------------------------------------------------------------------------------------

@float64
@jax.jit
def pga_step_size(mdp: FiniteMDP):
    """η = 1/β = (1−γ)³/(2γ|A|), β the smoothness of V^π(μ) in the direct parameterisation.

    Infinite for γ = 0 (the theorem needs γ > 0, theory.md §9.2).

    References:
        Agarwal et al. (2021) Thm 4.1 (arXiv v5) and Lemma D.3 (β = 2γ|A|/(1−γ)³) [V].
    """
    g = mdp.gamma
    return jnp.where(g > 0, (1 - g) ** 3 / (2 * jnp.where(g > 0, g, 1.0) * mdp.num_actions),
                     jnp.inf)


@float64
@jax.jit
def pga_iterations(mdp: FiniteMDP, eps, mu=None, rho=None):
    """Least T with T > 64γ|S||A| D_∞² / ((1−γ)⁶ ε²), Agarwal's count for projected GA.

    With η = `pga_step_size`, min_{t ≤ T} V*(ρ) − V^{π_t}(ρ) ≤ ε for every such T. (The
    printed statement has min_{t<T}; the proof gives t ≤ T, theory.md §9.2.) Vectorised over
    `eps`. Typically astronomically loose (≈ 2.5e11 for theory.md's 5-state MDP at ε = 0.1).

    References:
        Agarwal et al. (2021) Thm 4.1 (arXiv v5, p. 15) [V, via a formalisation].
    """
    D = mismatch_coefficient(mdp, mu, rho)
    g = mdp.gamma
    S, A = mdp.num_states, mdp.num_actions
    return _count_gt(64 * g * S * A * D**2 / ((1 - g) ** 6 * jnp.asarray(eps) ** 2))


@float64
@jax.jit
def log_barrier_parameters(mdp: FiniteMDP, eps, mu=None, rho=None):
    """(λ, η) of Agarwal's Cor 5.3: λ = ε(1−γ)/(2D_∞), η = 1/β_λ, β_λ = 8γ/(1−γ)³ + 2λ/|S|.

    The 8γ/(1−γ)³ smoothness term is the JMLR text's; Mei Lemma 7 has 8/(1−γ)³ (theory.md §9.3).

    References:
        Agarwal et al. (2021) Cor 5.3 (numbering [M]) [V for the constants].
    """
    D = mismatch_coefficient(mdp, mu, rho)
    g = mdp.gamma
    lam = jnp.asarray(eps) * (1 - g) / (2 * D)
    beta = 8 * g / (1 - g) ** 3 + 2 * lam / mdp.num_states
    return lam, 1.0 / beta


@float64
@jax.jit
def log_barrier_iterations(mdp: FiniteMDP, eps, mu=None, rho=None):
    """Least T with T ≥ 320|S|²|A|² D_∞² / ((1−γ)⁶ ε²), Agarwal's count for log-barrier PG.

    With the (λ, η) of `log_barrier_parameters` and any θ⁰, min_{t<T} gap_t ≤ ε.

    References:
        Agarwal et al. (2021) Cor 5.3 (numbering [M]) [V for the formula].
    """
    D = mismatch_coefficient(mdp, mu, rho)
    g = mdp.gamma
    S, A = mdp.num_states, mdp.num_actions
    return jnp.ceil(320 * S**2 * A**2 * D**2 / ((1 - g) ** 6 * jnp.asarray(eps) ** 2))


@float64
@jax.jit
def log_barrier_stationarity_gap_bound(mdp: FiniteMDP, lam, mu=None, rho=None):
    """(gradient threshold, gap bound) of Agarwal's Thm 5.2.

    If ‖∇_θ L_λ(θ)‖₂ ≤ λ/(2|S||A|) (the threshold), then V*(ρ) − V^{π_θ}(ρ) ≤ 2λD_∞/(1−γ)
    (the bound). With λ = ε(1−γ)/(2D_∞) the bound is exactly ε.

    References:
        Agarwal et al. (2021) Thm 5.2 (numbering [M]) [V for the statement].
    """
    D = mismatch_coefficient(mdp, mu, rho)
    lam = jnp.asarray(lam, _dtype(mdp))
    threshold = lam / (2 * mdp.num_states * mdp.num_actions)
    return threshold, 2 * lam * D / (1 - mdp.gamma)


@float64
@jax.jit
def npg_gap_bound(mdp: FiniteMDP, step_size, t):
    """V*(ρ) − V^{π_t}(ρ) ≤ log|A|/(η t) + 1/((1−γ)² t) for NPG from θ⁰ = 0, any ρ, t ≥ 1.

    Vectorised over `t` (and `step_size`); t = 0 gives inf. pglab's NPG is θ ← θ + ηA/(1−γ),
    the same η as the theorem (the Fisher there is taken with the normalised d, theory.md
    §9.6). With masked actions log|A| (the largest action count) is still a valid bound on
    KL(π* ‖ π⁰).

    References:
        Agarwal et al. (2021) Thm 5.3 (numbering [M]) [V for update and bound].
    """
    t = jnp.asarray(t, _dtype(mdp))
    eta = jnp.asarray(step_size, _dtype(mdp))
    bound = jnp.log(mdp.num_actions) / eta + 1.0 / (1 - mdp.gamma) ** 2
    safe = jnp.where(t > 0, t, 1.0)
    return jnp.where(t > 0, bound / safe, jnp.inf)


@float64
@jax.jit
def npg_iterations(mdp: FiniteMDP, eps, step_size):
    """Least T ≥ 1 with `npg_gap_bound`(T) ≤ ε: ⌈(log|A|/η + 1/(1−γ)²)/ε⌉.

    References:
        Agarwal et al. (2021) Thm 5.3 (numbering [M]).
    """
    eta = jnp.asarray(step_size, _dtype(mdp))
    bound = jnp.log(mdp.num_actions) / eta + 1.0 / (1 - mdp.gamma) ** 2
    return jnp.maximum(jnp.ceil(bound / jnp.asarray(eps)), 1.0)


# --------------------------------------------------------------------------------------
# Mei et al.: softmax PG rates and the Łojasiewicz inequality
# --------------------------------------------------------------------------------------

@float64
@jax.jit
def softmax_pg_gap_bound(mdp: FiniteMDP, t, c, mu=None):
    """Mei's O(1/t) bound for softmax PG with η = (1−γ)³/8:

        V*(μ) − V^{π_{θ_t}}(μ) ≤ 16|S| / (c² (1−γ)⁶ t) · ‖d^{π*}_μ/μ‖_∞² · ‖1/μ‖_∞,

    with c = inf_{s, t≥1} π_{θ_t}(a*(s)|s) (Lemma 9: c > 0, but it is non-constructive; use the
    running minimum over a simulated trajectory). Performance is measured on ρ = μ here, as
    theory.md §9.4 advises (the printed theorem mixes ρ and μ). Indexing: Mei's θ₁ is the
    initialisation, so pglab's iterate k (`Trace.values[k]`) is Mei's t = k + 1. Vectorised
    over t; t ≤ 0 gives inf.

    References:
        Mei et al. (2020) Thm 4 [V, quoted in a formalisation]; Lemma 9 for c.
    """
    mu = mdp.rho if mu is None else jnp.asarray(mu, _dtype(mdp))
    D = mismatch_coefficient(mdp, mu, rho=mu)
    inv_mu = jnp.max(jnp.where(mu > 0, 1.0 / jnp.where(mu > 0, mu, 1.0), jnp.inf))
    t = jnp.asarray(t, _dtype(mdp))
    c = jnp.asarray(c, _dtype(mdp))
    const = 16 * mdp.num_states / (c**2 * (1 - mdp.gamma) ** 6) * D**2 * inv_mu
    return jnp.where(t > 0, const / jnp.where(t > 0, t, 1.0), jnp.inf)


@float64
@jax.jit
def optimal_action_gap(mdp: FiniteMDP):
    """Δ* = min_s [Q*(s, a*(s)) − max_{a≠a*(s)} Q*(s, a)] over states with ≥ 2 allowed actions.

    Mei's Assumption/Thm 10 need Δ* > 0 (a unique optimal action everywhere); 0 signals ties.
    Single-action states are skipped (inf if every state has one action).

    References:
        Mei et al. (2020) §3 (notation Δ*(s)) [V].
    """
    _, q, pi_star = optimal(mdp)
    q = jnp.where(mdp.mask, q, -jnp.inf)
    best = jnp.sum(jnp.where(pi_star > 0, q, 0.0), -1)
    second = jnp.max(jnp.where(pi_star > 0, -jnp.inf, q), -1)
    gaps = jnp.where(jnp.isfinite(second), best - second, jnp.inf)
    return jnp.min(gaps)


@float64
@jax.jit
def softmax_pg_bandit_lower_bound(mdp: FiniteMDP, t):
    """Mei's bandit lower bound [M]: (π* − π_t)ᵀr ≥ Δ²/(6t) for large t, η ∈ (0, 1].

    Δ = r(a*) − max_{a≠a*} r(a) of a one-state MDP (`pglab.theory.mdp.bandit`). The left side
    is in reward units: for a one-state MDP (π* − π_t)ᵀr = (1−γ)(V* − V^{π_t}), which is the
    gap itself at γ = 0. Only an asymptotic statement; the constant 1/6 is not re-verified.

    References:
        Mei et al. (2020) Thm 3 [M: constant recalled, not checked against the paper].
    """
    if mdp.num_states != 1:
        raise ValueError(f"the bandit lower bound needs a one-state MDP, got S={mdp.num_states}")
    r = jnp.where(mdp.mask[0], mdp.r[0], -jnp.inf)
    top2 = -jnp.sort(-r)[:2]
    delta = top2[0] - top2[1]
    t = jnp.asarray(t, _dtype(mdp))
    return delta**2 / (6 * t)


@float64
@jax.jit
def softmax_pg_mdp_lower_bound(mdp: FiniteMDP, t):
    """Mei's MDP lower bound [M]: V*(μ) − V^{π_{θ_t}}(μ) ≥ (1−γ)⁵ (Δ*)² / (12 t) for large t.

    Δ* from `optimal_action_gap`; η_t ∈ (0, 1]. Only asymptotic; constants not re-verified.

    References:
        Mei et al. (2020) Thm 10 [M: constants recalled, not checked against the paper].
    """
    delta = optimal_action_gap(mdp)
    t = jnp.asarray(t, _dtype(mdp))
    return (1 - mdp.gamma) ** 5 * delta**2 / (12 * t)


@float64
@jax.jit
def lojasiewicz(mdp: FiniteMDP, theta, mu=None, rho=None):
    """Both sides of Mei's non-uniform Łojasiewicz inequality, (lhs, rhs) with lhs ≥ rhs:

        ‖∂V^{π_θ}(μ)/∂θ‖₂ ≥ min_s π_θ(a*(s)|s) / (√|S| · ‖d^{π*}_ρ / d^{π_θ}_μ‖_∞)
                            · [V*(ρ) − V^{π_θ}(ρ)].

    a*(s) is the action of the policy-iteration optimum π* (theory.md §3).

    References:
        Mei et al. (2020) Lemma 8 [M, numerically consistent: worst rhs/lhs 0.554 in theory.md].
    """
    mu = mdp.rho if mu is None else jnp.asarray(mu, _dtype(mdp))
    rho = mdp.rho if rho is None else jnp.asarray(rho, _dtype(mdp))
    v_star, _, pi_star = optimal(mdp)
    pi = softmax_policy(theta, mdp)
    grad = softmax_gradient(theta, mdp, mu)
    lhs = jnp.sqrt(jnp.sum(grad**2))
    c = jnp.min(jnp.sum(pi * pi_star, -1))  # π* is one-hot: π_θ(a*(s)|s)
    mismatch = _ratio_inf(visitation(pi_star, mdp, rho), visitation(pi, mdp, mu))
    gap = rho @ v_star - rho @ v_pi(pi, mdp)
    rhs = c / (jnp.sqrt(mdp.num_states) * mismatch) * gap
    return lhs, rhs


# --------------------------------------------------------------------------------------
# Cen et al.: entropy-regularised NPG
# --------------------------------------------------------------------------------------

class CenBounds(NamedTuple):
    """Cen et al. Thm 1 bounds on the policy after t+1 updates (t = the argument given).

    q: on ‖Q*_τ − Q^{(t+1)}_τ‖_∞. log_policy: on ‖log π*_τ − log π^{(t+1)}‖_∞. value: on
    ‖V*_τ − V^{(t+1)}_τ‖_∞. c1: the constant C₁. rate: the contraction factor 1 − ητ.
    """

    q: Any
    log_policy: Any
    value: Any
    c1: Any
    rate: Any


def _init_policy(mdp: FiniteMDP, init, init_is_policy: bool):
    if init is None:
        return softmax_policy(jnp.zeros(mdp.r.shape, _dtype(mdp)), mdp)
    init = jnp.asarray(init, _dtype(mdp))
    return init if init_is_policy else softmax_policy(init, mdp)


@float64
@partial(jax.jit, static_argnames=('init_is_policy',))
def entropy_npg_c1(mdp: FiniteMDP, tau, step_size, init=None, *, init_is_policy=False):
    """C₁ := ‖Q*_τ − Q^{(0)}_τ‖_∞ + 2τ(1 − ητ/(1−γ)) ‖log π*_τ − log π^{(0)}‖_∞.

    Args:
        init: starting logits θ⁰ [S, A] (default zeros = uniform), or a policy table when
            `init_is_policy`. Masked actions are left out of the log-policy norm.

    References:
        Cen et al. (2022) Thm 1 [V text; formula M-but-numerically-tight].
    """
    tau = jnp.asarray(tau, _dtype(mdp))
    eta = jnp.asarray(step_size, _dtype(mdp))
    pi0 = _init_policy(mdp, init, init_is_policy)
    v_star, q_star, _ = soft_optimal(mdp, tau)
    _, q0, _, _ = evaluate(pi0, mdp, mdp.rho, tau)
    q_err = jnp.max(jnp.abs(jnp.where(mdp.mask, q_star - q0, 0.0)))
    # log π*_τ = (Q*_τ − V*_τ)/τ exactly; exp then log would underflow to −inf for small τ.
    log_pi_star = (q_star - v_star[:, None]) / tau
    log_pi0 = jnp.log(jnp.where(mdp.mask, pi0, 1.0))
    log_err = jnp.max(jnp.abs(jnp.where(mdp.mask, log_pi_star - log_pi0, 0.0)))
    return q_err + 2 * tau * (1 - eta * tau / (1 - mdp.gamma)) * log_err


@float64
@partial(jax.jit, static_argnames=('init_is_policy',))
def entropy_npg_bounds(mdp: FiniteMDP, tau, step_size, init=None, t=0, *,
                       init_is_policy=False) -> CenBounds:
    """Cen et al.'s linear-rate bounds for entropy-regularised NPG, for the iterate t + 1:

        ‖Q*_τ − Q^{(t+1)}_τ‖_∞    ≤ C₁ γ (1−ητ)^t,
        ‖log π*_τ − log π^{(t+1)}‖_∞ ≤ 2 C₁ τ⁻¹ (1−ητ)^t,
        ‖V*_τ − V^{(t+1)}_τ‖_∞    ≤ 3 C₁ (1−ητ)^t        ([R]/[M]: eq. (24)'s form, theory.md §4),

    for 0 < η ≤ (1−γ)/τ, C₁ from `entropy_npg_c1`. Vectorised over t (t ≥ 0).

    **Normalisation of η (resolved).** pglab's update is Cen's eq. (13) verbatim,
    θ ← (1 − ητ/(1−γ))θ + ηQ_τ/(1−γ), i.e. π⁺ ∝ π^{1−ητ/(1−γ)} exp(ηQ_τ/(1−γ)), so pglab's η
    *is* Cen's η and the contraction factor is 1 − ητ with that same η; no extra (1−γ)
    factor. Consistency check: at the largest step η = (1−γ)/τ (soft policy iteration) the
    factor is 1 − (1−γ) = γ, which is exactly the γ^t rate the paper states for SPI, and
    1/(ητ) = 1/(1−γ) reproduces its SPI iteration count. The alternative reading
    1 − ητ/(1−γ) would be 0 at SPI (a claim of exact convergence after one step) and is
    refuted numerically (tests/theory/test_bounds.py). Measured on a random 5×3 MDP,
    γ = 0.9, random θ⁰, τ ∈ {0.1, 1}, η ∈ {1, .5, .1}·(1−γ)/τ, t < 300, the ratios
    error/bound stay ≤ 0.6 (theory.md: Q ≤ 0.57, log π ≤ 0.16, V ≤ 0.20).

    References:
        Cen et al. (2022) Thm 1 and its corollaries [V text; formulas M-but-numerically-tight];
        theory.md §4.
    """
    tau = jnp.asarray(tau, _dtype(mdp))
    eta = jnp.asarray(step_size, _dtype(mdp))
    c1 = entropy_npg_c1(mdp, tau, eta, init, init_is_policy=init_is_policy)
    rate = 1 - eta * tau
    decay = rate ** jnp.asarray(t, _dtype(mdp))
    return CenBounds(c1 * mdp.gamma * decay, 2 * c1 / tau * decay, 3 * c1 * decay, c1, rate)


@float64
@partial(jax.jit, static_argnames=('target', 'init_is_policy'))
def entropy_npg_iterations(mdp: FiniteMDP, tau, step_size, init=None, eps=1e-6, *,
                           target: str = "q", init_is_policy=False):
    """Cen's iteration count: ⌈(1/(ητ)) log(C₁γ/ε)⌉ until ‖Q*_τ − Q_τ‖_∞ ≤ ε (target "q"), or
    ⌈(1/(ητ)) log(2C₁/(ετ))⌉ until ‖log π*_τ − log π‖_∞ ≤ ε (target "log_policy").

    Soft policy iteration (η = (1−γ)/τ) is the special case 1/(ητ) = 1/(1−γ), i.e.
    (1/(1−γ)) log(C₁γ/ε) with C₁ = ‖Q*_τ − Q^{(0)}_τ‖_∞. Clipped at 0 when ε is already met
    by the bound at t = 0. Vectorised over eps.

    References:
        Cen et al. (2022) Thm 1, corollaries after it [V]; theory.md §4.
    """
    tau = jnp.asarray(tau, _dtype(mdp))
    eta = jnp.asarray(step_size, _dtype(mdp))
    c1 = entropy_npg_c1(mdp, tau, eta, init, init_is_policy=init_is_policy)
    eps = jnp.asarray(eps, _dtype(mdp))
    if target == "q":
        arg = c1 * mdp.gamma / eps
    elif target == "log_policy":
        arg = 2 * c1 / (eps * tau)
    else:
        raise ValueError(f"target is {target!r}, must be 'q' or 'log_policy'")
    return jnp.maximum(jnp.ceil(jnp.log(arg) / (eta * tau)), 0.0)


# --------------------------------------------------------------------------------------
# Kakade & Langford: conservative policy iteration
# --------------------------------------------------------------------------------------

class CPIBound(NamedTuple):
    """Kakade & Langford's improvement guarantee for π_new = (1−α)π + απ', normalised units.

    advantage: the policy advantage 𝔸_{π,μ}(π') (normalised). alpha: the mixture weight used.
    epsilon: max_s |E_{a~π'} A_π(s,a)| (normalised). thm41: the Thm 4.1 lower bound at alpha.
    cor42: 𝔸²/(8R) (Cor 4.2; it applies at α = (1−γ)𝔸/(4R) and needs 𝔸 ≥ 0, else 0).
    r_max: R.
    """

    advantage: Any
    alpha: Any
    epsilon: Any
    thm41: Any
    cor42: Any
    r_max: Any


@float64
@jax.jit
def policy_advantage(mdp: FiniteMDP, pi, pi_prime, mu=None):
    """𝔸_{π,μ}(π') = E_{s~d^π_μ} E_{a~π'}[A_π(s,a)] in normalised units ((1−γ)× pglab's A).

    References:
        Kakade & Langford (2002) Def. 4.1 (policy advantage) [V].
    """
    mu = mdp.rho if mu is None else jnp.asarray(mu, _dtype(mdp))
    _, _, a, d = evaluate(pi, mdp, mu)
    return (1 - mdp.gamma) * jnp.sum(d[:, None] * pi_prime * a)


@float64
@jax.jit
def cpi_improvement_lower_bound(mdp: FiniteMDP, pi, pi_prime=None, mu=None, alpha=None,
                                r_max=None) -> CPIBound:
    """Lower bounds on η_μ(π_new) − η_μ(π) for the CPI mixture, in *normalised* units.

    Normalised values are η_μ(π) = (1−γ)·V^π(μ) with pglab's V: compare the bounds with
    (1−γ)·(V^{π_new}(μ) − V^π(μ)). Thm 4.1, for every α ∈ [0, 1]:

        η_μ(π_new) − η_μ(π) ≥ α/(1−γ) · (𝔸 − 2αγε/(1 − γ(1−α))),  ε = max_s |E_{π'} A_π(s,·)|.

    Cor 4.2: if 𝔸 ≥ 0, α = (1−γ)𝔸/(4R) guarantees ≥ 𝔸²/(8R). The corollary uses ε ≤ R,
    which holds for rewards in [0, R] (normalised values then lie in [0, R]).

    Args:
        pi_prime: the policy mixed in (default: greedy in A^π, as pglab's CPI uses).
        alpha: the mixture weight (default: Cor 4.2's, clipped to [0, 1], = what pglab's CPI
            takes with exact advantages).
        r_max: R (default max |r| over allowed actions).

    References:
        Kakade & Langford (2002) Thm 4.1 and Cor 4.2 [V, text read]; theory.md §6.
    """
    mu = mdp.rho if mu is None else jnp.asarray(mu, _dtype(mdp))
    _, _, a, d = evaluate(pi, mdp, mu)
    if pi_prime is None:
        pi_prime = greedy_policy(a, mdp)
    if r_max is None:
        r_max = jnp.max(jnp.abs(jnp.where(mdp.mask, mdp.r, 0.0)))
    r_max = jnp.asarray(r_max, _dtype(mdp))
    g = mdp.gamma
    a_n = (1 - g) * a
    adv = jnp.sum(d[:, None] * pi_prime * a_n)
    eps = jnp.max(jnp.abs(jnp.sum(pi_prime * a_n, -1)))
    if alpha is None:
        alpha = cpi_step_size(adv, r_max, g)  # the rule pglab's CPI applies
    alpha = jnp.asarray(alpha, _dtype(mdp))
    thm41 = alpha / (1 - g) * (adv - 2 * alpha * g * eps / (1 - g * (1 - alpha)))
    cor42 = jnp.where(adv >= 0, adv**2 / (8 * r_max), 0.0)
    return CPIBound(adv, alpha, eps, thm41, cor42, r_max)


@float64
@jax.jit
def cpi_iterations(eps, r_max):
    """72R²/ε²: the most policy updates CPI makes before it stops (w.p. ≥ 1−δ).

    References:
        Kakade & Langford (2002) Thm 4.4 [V].
    """
    return 72 * jnp.asarray(r_max) ** 2 / jnp.asarray(eps) ** 2


# --------------------------------------------------------------------------------------
# Checkable lemmas
# --------------------------------------------------------------------------------------

@float64
@jax.jit
def performance_difference(mdp: FiniteMDP, pi, pi_prime, start=None):
    """Both sides of the performance difference lemma, (lhs, rhs), equal in exact arithmetic:

        V^π(s₀) − V^{π'}(s₀) = 1/(1−γ) · E_{s~d^π_{s₀}} E_{a~π(·|s)}[A^{π'}(s,a)].

    Args:
        start: a start distribution [S], or a state index, or None for ρ.

    References:
        Agarwal et al. (2021) Lemma 3.2; Kakade & Langford (2002) Lemma 6.1 [V].
    """
    start = _start(mdp, start)
    v, _, _, d = evaluate(pi, mdp, start)
    v_prime, _, a_prime, _ = evaluate(pi_prime, mdp, start)
    lhs = start @ v - start @ v_prime
    rhs = jnp.sum(d[:, None] * pi * a_prime) / (1 - mdp.gamma)
    return lhs, rhs


@float64
@jax.jit
def gradient_domination(mdp: FiniteMDP, pi, mu, rho=None):
    """Agarwal's gradient domination for the direct parameterisation, (lhs, tight, loose):

        V*(ρ) − V^π(ρ) ≤ ‖d^{π*}_ρ / d^π_μ‖_∞ · max_{π̄} (π̄ − π)ᵀ∇_π V^π(μ)          (tight)
                       ≤ 1/(1−γ) · ‖d^{π*}_ρ / μ‖_∞ · max_{π̄} (π̄ − π)ᵀ∇_π V^π(μ)  (loose)

    The max over policies π̄ is attained state by state on argmax_a of the gradient row:
    Σ_s [max_a g_{s,a} − Σ_a π(a|s) g_{s,a}] with g = d^π_μ Q^π/(1−γ).

    References:
        Agarwal et al. (2021) Lemma 4.1 (numbering [M]) [V for the statement]; theory.md §1.
    """
    mu = jnp.asarray(mu, _dtype(mdp))
    rho = mdp.rho if rho is None else jnp.asarray(rho, _dtype(mdp))
    v_star, _, pi_star = optimal(mdp)
    g = direct_gradient(pi, mdp, mu)
    best = jnp.max(jnp.where(mdp.mask, g, -jnp.inf), -1)
    inner = jnp.sum(best - jnp.sum(pi * g, -1))
    d_star = visitation(pi_star, mdp, rho)
    d_pi = visitation(pi, mdp, mu)
    lhs = rho @ v_star - rho @ v_pi(pi, mdp)
    tight = _ratio_inf(d_star, d_pi) * inner
    loose = _ratio_inf(d_star, mu) * inner / (1 - mdp.gamma)
    return lhs, tight, loose


__all__ = [
    "mismatch_coefficient", "pga_step_size", "pga_iterations", "log_barrier_parameters",
    "log_barrier_iterations", "log_barrier_stationarity_gap_bound", "npg_gap_bound",
    "npg_iterations", "softmax_pg_gap_bound", "optimal_action_gap",
    "softmax_pg_bandit_lower_bound", "softmax_pg_mdp_lower_bound", "lojasiewicz", "CenBounds",
    "entropy_npg_c1", "entropy_npg_bounds", "entropy_npg_iterations", "CPIBound",
    "policy_advantage", "cpi_improvement_lower_bound", "cpi_iterations",
    "performance_difference", "gradient_domination",
]
