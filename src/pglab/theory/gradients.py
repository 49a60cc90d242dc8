"""Exact policy gradients of V(μ) under the four tabular parameterisations.

References:
    Agarwal, Kakade, Lee, Mahajan (JMLR 2021), Lemma C.1 (softmax), eq. for the direct
    parameterisation (§4), the log-barrier objective of §5.2; Mei et al. (ICML 2020) §5 and
    Cen et al. (OR 2022) for the entropy-regularised soft advantage. theory.md §§1, 3, 4.

Each function returns a gradient array shaped like the parameters [S, A], zero on masked
actions. `mu` is the distribution the objective V(μ) is taken under.
"""

from __future__ import annotations

import jax.numpy as jnp
from pglab.theory.evaluation import evaluate, softmax_policy
from pglab.theory.mdp import FiniteMDP
from pglab.theory.precision import float64


@float64
def softmax_term(pi, adv, d, gamma):
    """d(s) π(a|s) A(s,a)/(1−γ): the softmax policy gradient from evaluated quantities."""
    return d[:, None] * pi * adv / (1.0 - gamma)


@float64
def barrier_term(pi, mdp: FiniteMDP, lam):
    """Gradient of −λ E_{s~Unif} KL(Unif_{A_s} ‖ π_θ(·|s)) in the logits: (λ/|S|)(1/|A_s| − π)."""
    n = allowed_count(mdp)
    return jnp.where(mdp.mask, (lam / mdp.num_states) * (1.0 / n - pi), 0.0)


@float64
def barrier_kl(pi, mdp: FiniteMDP):
    """E_{s~Unif(S)} KL(Unif_{A_s} ‖ π(·|s))."""
    n = allowed_count(mdp)
    logpi = jnp.log(jnp.where(mdp.mask, pi, 1.0))
    kl = -jnp.log(n[:, 0]) - jnp.sum(jnp.where(mdp.mask, logpi / n, 0.0), -1)
    return jnp.mean(kl)


@float64
def direct_gradient(pi, mdp: FiniteMDP, mu):
    """∂V^π(μ)/∂π(a|s) = d^π_μ(s) Q^π(s,a)/(1−γ)."""
    _, q, _, d = evaluate(pi, mdp, mu)
    return direct_term(q, d, mdp)


@float64
def direct_term(q, d, mdp: FiniteMDP):
    """d(s) Q(s,a)/(1−γ): the direct-parameterisation gradient from evaluated quantities."""
    return jnp.where(mdp.mask, d[:, None] * q / (1.0 - mdp.gamma), 0.0)


@float64
def softmax_gradient(theta, mdp: FiniteMDP, mu):
    """∂V^{π_θ}(μ)/∂θ_{s,a} = d^{π_θ}_μ(s) π_θ(a|s) A^{π_θ}(s,a)/(1−γ)  (Agarwal Lemma C.1)."""
    pi = softmax_policy(theta, mdp)
    _, _, a, d = evaluate(pi, mdp, mu)
    return softmax_term(pi, a, d, mdp.gamma)


@float64
def allowed_count(mdp: FiniteMDP):
    """|A_s|: the number of allowed actions in each state [S, 1]."""
    return mdp.mask.sum(-1, keepdims=True).astype(mdp.P.dtype)


@float64
def log_barrier_objective(theta, mdp: FiniteMDP, mu, lam):
    """L_λ(θ) = V^{π_θ}(μ) − λ E_{s~Unif(S)} KL(Unif_{A_s} ‖ π_θ(·|s)).

    With masks, Unif_{A_s} is uniform over the allowed actions of s (theory.md §2 uses |A|).
    """
    pi = softmax_policy(theta, mdp)
    v = evaluate(pi, mdp, mu)[0]
    return mu @ v - lam * barrier_kl(pi, mdp)


@float64
def log_barrier_gradient(theta, mdp: FiniteMDP, mu, lam):
    """∇L_λ = d_μ π A/(1−γ) + (λ/|S|)(1/|A_s| − π)  (theory.md §1(c))."""
    pi = softmax_policy(theta, mdp)
    _, _, a, d = evaluate(pi, mdp, mu)
    return softmax_term(pi, a, d, mdp.gamma) + barrier_term(pi, mdp, lam)


@float64
def entropy_softmax_gradient(theta, mdp: FiniteMDP, mu, tau):
    """∂Ṽ^{π_θ}(μ)/∂θ_{s,a} = d_μ(s) π(a|s) Ã(s,a)/(1−γ)  (Mei et al. §5)."""
    pi = softmax_policy(theta, mdp)
    _, _, adv, d = evaluate(pi, mdp, mu, tau)
    return softmax_term(pi, adv, d, mdp.gamma)


@float64
def fisher_softmax(theta, mdp: FiniteMDP, start):
    """F_ρ(θ) = E_{s~d_ρ} E_{a~π}[∇log π ∇log πᵀ], as a dense [SA, SA] matrix (Agarwal §5.3).

    For the tabular softmax ∇_θ log π(a|s) = e_s ⊗ (e_a − π(·|s)), so F is block diagonal
    with blocks d(s)(diag π_s − π_s π_sᵀ).
    """
    pi = softmax_policy(theta, mdp)
    _, _, _, d = evaluate(pi, mdp, start)
    blocks = d[:, None, None] * (jnp.eye(mdp.num_actions)[None] * pi[:, None, :]
                                 - pi[:, :, None] * pi[:, None, :])
    S, A = pi.shape
    eye_s = jnp.eye(S)
    return jnp.einsum("st,sab->satb", eye_s, blocks).reshape(S * A, S * A)
