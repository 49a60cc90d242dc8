"""Exact-gradient policy optimisation methods on a `FiniteMDP`, one update rule each.

Every method is a `Method(init, step, policy)` triple of pure functions:

* ``init(mdp, hp, key) -> state`` — the starting point (uniform policy / zero logits unless
  the caller passes its own state);
* ``step(state, mdp, hp) -> (state, info)`` — one iteration; ``info`` holds the exact value
  V^{π_t}(ρ) of the policy *before* the update and the regularised objective where there is
  one, so evaluation costs nothing beyond what the update itself computes;
* ``policy(state, mdp) -> π[S, A]``.

Hyperparameters that may vary inside a vmapped sweep (step size, τ, λ, μ) live in the
`Hyper` pytree; sizes that change array shapes (episodes, horizon) are bound when the
method is built by `make_method`. Methods optimise V(μ) (μ = ρ unless given) and are
*reported* on ρ, which is how Agarwal et al. state their results.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax.numpy as jnp

from pglab.theory import sampled
from pglab.theory.evaluation import evaluate, greedy_policy, softmax_policy, uniform_policy
from pglab.theory.gradients import barrier_kl, barrier_term, direct_term, softmax_term
from pglab.theory.mdp import FiniteMDP
from pglab.theory.precision import float64


class Hyper(NamedTuple):
    """Per-run hyperparameters (arrays, so a sweep can vmap over them).

    step_size: η. tau: entropy temperature τ (entropy-npg). lam: log-barrier strength λ.
    mu: the distribution V(μ) is optimised under [S].
    """

    step_size: Any
    tau: Any
    lam: Any
    mu: Any


@float64
def hyper(mdp: FiniteMDP, step_size=1.0, tau=0.1, lam=0.01, mu=None) -> Hyper:
    mu = mdp.rho if mu is None else jnp.asarray(mu, dtype=mdp.P.dtype)
    f = lambda x: jnp.asarray(x, dtype=mdp.P.dtype)  # noqa: E731
    return Hyper(f(step_size), f(tau), f(lam), mu)


class Method(NamedTuple):
    name: str
    init: Callable
    step: Callable
    policy: Callable
    regularised: str | None = None  # "entropy" | "log-barrier" | None
    sampled: bool = False


def _info(value, objective=None):
    return {"value": value, "objective": value if objective is None else objective}


# --- the direct parameterisation -------------------------------------------------------

@float64
def project_simplex(y, mask):
    """Euclidean projection of each row of y onto the simplex over its allowed actions.

    The standard sort-based algorithm (Held, Wolfe, Crowder 1974; Duchi et al. 2008).
    """
    y = jnp.where(mask, y, -1e30)
    u = -jnp.sort(-y, axis=-1)
    css = jnp.cumsum(u, axis=-1) - 1.0
    k = jnp.arange(1, y.shape[-1] + 1, dtype=y.dtype)
    cond = (u - css / k) > 0
    n = jnp.sum(cond, axis=-1, keepdims=True)
    theta = jnp.take_along_axis(css, n - 1, axis=-1) / n.astype(y.dtype)
    return jnp.where(mask, jnp.maximum(y - theta, 0.0), 0.0)


def _pga():
    """Projected gradient ascent on the simplex (Agarwal et al. Thm 4.1; η = (1−γ)³/(2γ|A|))."""

    def init(mdp, hp, key):
        return {"pi": uniform_policy(mdp)}

    def step(state, mdp, hp):
        pi = state["pi"]
        v, q, _, d = evaluate(pi, mdp, hp.mu)
        grad = direct_term(q, d, mdp)
        new = project_simplex(pi + hp.step_size * grad, mdp.mask)
        return {"pi": new}, _info(mdp.rho @ v)

    return Method("pga", init, step, lambda s, mdp: s["pi"])


# --- softmax family --------------------------------------------------------------------

def _logits_init(mdp, hp, key):
    return {"theta": jnp.zeros(mdp.r.shape, mdp.P.dtype)}


def _softmax_pi(state, mdp):
    return softmax_policy(state["theta"], mdp)


def _softmax_pg():
    """θ ← θ + η d_μ π A/(1−γ) (Agarwal Thm 5.1; Mei Thm 4 with η = (1−γ)³/8)."""

    def step(state, mdp, hp):
        pi = softmax_policy(state["theta"], mdp)
        v, _, a, d = evaluate(pi, mdp, hp.mu)
        grad = softmax_term(pi, a, d, mdp.gamma)
        return {"theta": state["theta"] + hp.step_size * grad}, _info(mdp.rho @ v)

    return Method("softmax-pg", _logits_init, step, _softmax_pi)


def _log_barrier_pg():
    """θ ← θ + η ∇L_λ, L_λ = V(μ) − λ E_{s~Unif} KL(Unif_A ‖ π_s) (Agarwal Cor 5.3)."""

    def step(state, mdp, hp):
        theta = state["theta"]
        pi = softmax_policy(theta, mdp)
        v, _, a, d = evaluate(pi, mdp, hp.mu)
        grad = softmax_term(pi, a, d, mdp.gamma) + barrier_term(pi, mdp, hp.lam)
        objective = hp.mu @ v - hp.lam * barrier_kl(pi, mdp)
        return {"theta": theta + hp.step_size * grad}, _info(mdp.rho @ v, objective)

    return Method("log-barrier-pg", _logits_init, step, _softmax_pi, regularised="log-barrier")


def _npg():
    """Natural PG, closed form for the tabular softmax: θ ← θ + η A^{π_θ}/(1−γ) (Agarwal Thm 5.3).

    Equals θ + η F_ρ(θ)^† ∇V(ρ) up to a per-state constant, which the softmax ignores.
    """

    def step(state, mdp, hp):
        pi = softmax_policy(state["theta"], mdp)
        v, _, a, _ = evaluate(pi, mdp, hp.mu)
        return ({"theta": state["theta"] + hp.step_size * a / (1.0 - mdp.gamma)},
                _info(mdp.rho @ v))

    return Method("npg", _logits_init, step, _softmax_pi)


def _entropy_npg():
    """Entropy-regularised NPG (Cen et al. 2022, eq. (13)):

    θ ← (1 − ητ/(1−γ)) θ + η Q_τ^{π_θ}/(1−γ), 0 < η ≤ (1−γ)/τ; η = (1−γ)/τ is soft policy
    iteration, π ∝ exp(Q_τ/τ). The reported objective is the soft value V_τ^{π_t}(ρ).
    """

    def step(state, mdp, hp):
        theta = state["theta"]
        pi = softmax_policy(theta, mdp)
        v_soft, q_soft, _, _ = evaluate(pi, mdp, mdp.rho, hp.tau)
        # Unregularised value of the same policy: V_τ = V + τ·(I−γP)⁻¹H, so one more solve.
        v = evaluate(pi, mdp, mdp.rho)[0]
        keep = 1.0 - hp.step_size * hp.tau / (1.0 - mdp.gamma)
        new = keep * theta + hp.step_size * q_soft / (1.0 - mdp.gamma)
        # Re-centre per state: the softmax ignores it and it keeps logits bounded.
        new = new - jnp.max(jnp.where(mdp.mask, new, -jnp.inf), -1, keepdims=True)
        return {"theta": new}, _info(mdp.rho @ v, mdp.rho @ v_soft)

    return Method("entropy-npg", _logits_init, step, _softmax_pi, regularised="entropy")


# --- conservative policy iteration and the references -----------------------------------

@float64
def cpi_step_size(policy_advantage_normalised, r_max, gamma):
    """Kakade & Langford (2002) Cor 4.2: α = (1−γ)𝔸/(4R), clipped to [0, 1].

    𝔸 is the policy advantage in normalised units (values scaled by (1−γ)), R the largest
    |reward|; this α guarantees an improvement of at least 𝔸²/(8R) in normalised units.
    """
    r_max = jnp.asarray(r_max)
    safe_r = jnp.where(r_max > 0, r_max, 1.0)  # no ZeroDivisionError for Python floats
    alpha = (1.0 - gamma) * policy_advantage_normalised / (4.0 * safe_r)
    return jnp.clip(jnp.where(r_max > 0, alpha, 0.0), 0.0, 1.0)


def _cpi():
    """Conservative policy iteration with exact advantages (Kakade & Langford 2002, §4–5).

    π' = greedy(A^π); π ← (1−α)π + απ' with α from `cpi_step_size`. The step size of `Hyper`
    is not used: the rule fixes α.
    """

    def init(mdp, hp, key):
        return {"pi": uniform_policy(mdp)}

    def step(state, mdp, hp):
        pi = state["pi"]
        v, _, a, d = evaluate(pi, mdp, hp.mu)
        greedy = greedy_policy(a, mdp)
        adv_n = (1.0 - mdp.gamma) * jnp.sum(d[:, None] * greedy * a)
        r_max = jnp.max(jnp.abs(jnp.where(mdp.mask, mdp.r, 0.0)))
        alpha = cpi_step_size(adv_n, r_max, mdp.gamma)
        return {"pi": (1.0 - alpha) * pi + alpha * greedy}, _info(mdp.rho @ v)

    return Method("cpi", init, step, lambda s, mdp: s["pi"])


def _policy_iteration():
    """Howard's policy iteration: π ← greedy(Q^π), switching only on a strict gain."""

    def init(mdp, hp, key):
        return {"pi": greedy_policy(jnp.zeros(mdp.r.shape, mdp.P.dtype), mdp)}

    def step(state, mdp, hp):
        pi = state["pi"]
        v, q, _, _ = evaluate(pi, mdp, hp.mu)
        cur = jnp.sum(pi * q, -1, keepdims=True)
        best = greedy_policy(q, mdp)
        gain = jnp.sum(best * q, -1, keepdims=True) - cur
        new = jnp.where(gain > 1e-12 * (1.0 + jnp.abs(cur)), best, pi)
        return {"pi": new}, _info(mdp.rho @ v)

    return Method("policy-iteration", init, step, lambda s, mdp: s["pi"])


def _value_iteration():
    """Value iteration V ← max_a (r + γPV); π_t is greedy in V_t and is what gets evaluated."""

    def init(mdp, hp, key):
        return {"v": jnp.zeros(mdp.num_states, mdp.P.dtype)}

    def policy(state, mdp):
        return greedy_policy(mdp.r + mdp.gamma * mdp.P @ state["v"], mdp)

    def step(state, mdp, hp):
        pi = policy(state, mdp)
        v_pi = evaluate(pi, mdp, hp.mu)[0]
        q = jnp.where(mdp.mask, mdp.r + mdp.gamma * mdp.P @ state["v"], -jnp.inf)
        return {"v": jnp.max(q, -1)}, _info(mdp.rho @ v_pi)

    return Method("value-iteration", init, step, policy)


EXACT_METHODS = ("pga", "softmax-pg", "log-barrier-pg", "npg", "entropy-npg", "cpi",
                 "policy-iteration", "value-iteration")
SAMPLED_METHODS = ("reinforce", "sample-npg")
ALL_METHODS = EXACT_METHODS + SAMPLED_METHODS

_BUILDERS = {
    "pga": _pga, "softmax-pg": _softmax_pg, "log-barrier-pg": _log_barrier_pg, "npg": _npg,
    "entropy-npg": _entropy_npg, "cpi": _cpi, "policy-iteration": _policy_iteration,
    "value-iteration": _value_iteration,
}


def make_method(name: str, episodes: int = 16, horizon: int = 100, baseline: bool = True,
                damping: float = 1e-3) -> Method:
    """The `Method` called `name` (one of `ALL_METHODS`).

    Args:
        episodes: Monte Carlo episodes per iteration for the sampled methods.
        horizon: steps per Monte Carlo episode (sampled methods).
        baseline: REINFORCE and sample-npg subtract a per-state running-mean baseline.
        damping: ridge added to the sampled Fisher before solving (sample-npg).
    """
    if name in _BUILDERS:
        method = _BUILDERS[name]()
    elif name == "reinforce":
        step = sampled.reinforce_step(episodes, horizon, baseline)
        method = Method(name, sampled.init_state, step, _softmax_pi, sampled=True)
    elif name == "sample-npg":
        step = sampled.sample_npg_step(episodes, horizon, damping, baseline)
        method = Method(name, sampled.init_state, step, _softmax_pi, sampled=True)
    else:
        raise ValueError(f"unknown method {name!r}; choose one of {', '.join(ALL_METHODS)}")
    return method._replace(init=float64(method.init), step=float64(method.step),
                           policy=float64(method.policy))


def default_step_size(name: str, mdp: FiniteMDP, tau: float = 0.1, lam: float = 0.01) -> float:
    """The step size each method's theory prescribes (or a sensible one where it is free)."""
    g = float(mdp.gamma)
    A = mdp.num_actions
    if name == "pga":
        return (1 - g) ** 3 / (2 * max(g, 1e-12) * A)  # Agarwal Thm 4.1: 1/β
    if name == "softmax-pg":
        return (1 - g) ** 3 / 8  # Agarwal Thm 5.1 / Mei Thm 4
    if name == "log-barrier-pg":
        return 1.0 / (8 * g / (1 - g) ** 3 + 2 * lam / mdp.num_states)  # Agarwal Cor 5.3: 1/β_λ
    if name == "entropy-npg":
        return 0.5 * (1 - g) / tau  # Cen et al.: any η ≤ (1−γ)/τ; (1−γ)/τ is soft PI
    if name in ("npg", "cpi", "policy-iteration", "value-iteration"):
        return 1.0
    if name == "sample-npg":
        return 0.01  # a natural step through a noisy Fisher estimate: keep it small
    return 0.1  # reinforce


__all__ = ["Hyper", "hyper", "Method", "make_method", "default_step_size", "project_simplex",
           "cpi_step_size", "EXACT_METHODS", "SAMPLED_METHODS", "ALL_METHODS"]
