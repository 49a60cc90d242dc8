"""The scalar LQR with a Gaussian policy: closed-form return, gradient and Fisher, and paths.

The system is x_{t+1} = A x_t + B u_t with u_t ~ N(k x_t, σ²), reward r_t = −Q x_t² − R u_t²,
discount γ and E[x_0²] = m₀ (theory.md §7). With a = A + Bk and γa² < 1 everything is a
function of the discounted state second moment M = Σ_t γ^t E[x_t²]:

    M(k, σ) = (m₀ + γB²σ²/(1−γ)) / (1 − γa²),    J(k, σ) = −(Q + Rk²) M − Rσ²/(1−γ).

The Fisher information is the *unnormalised* discounted one, F = Σ_t γ^t E[∇log π ∇log πᵀ]
= diag(M/σ², 2/(σ²(1−γ))) (theory.md §9.6: normalising by (1−γ) only rescales step sizes).
Every closed form takes an optional `horizon`: with it, the same quantity summed over
t < horizon only, which is what a Monte Carlo estimate from rollouts of that length targets.

Parameter paths (`gradient_path`) follow the vanilla gradient ∇J or the natural gradient
F⁻¹∇J with fixed-length steps in (k, σ); the vanilla one shrinks σ to zero long before k is
optimal, the natural one does not (Peters & Schaal 2008, Fig. 1; Deisenroth et al. 2013).

All functions are pure and jit-friendly; `ScalarLQR` is a pytree, so it can be traced.

References:
    Peters & Schaal (2008), "Reinforcement learning of motor skills with policy gradients",
    Neural Networks 21(4); Deisenroth, Neumann, Peters (2013), "A survey on policy search for
    robotics", FnT Robotics 2(1–2), §2.4; Kakade (2001), "A natural policy gradient", NIPS 14;
    Williams (1992) REINFORCE. theory.md §7.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from functools import partial
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pglab.theory.precision import float64

_FIELDS = ("A", "B", "Q", "R", "gamma", "m0")


@jax.tree_util.register_pytree_node_class
@dataclasses.dataclass(frozen=True)
class ScalarLQR:
    """A discounted scalar LQR x' = Ax + Bu, reward −Qx² − Ru², E[x₀²] = m₀ (theory.md §7).

    Validation runs once, on construction from concrete numbers; the pytree round trip inside
    jit/vmap bypasses it (the leaves may be tracers then).

    Raises:
        ValueError: naming the field and the allowed range.
    """

    A: float = 1.0
    """State transition coefficient (any finite number)."""
    B: float = 1.0
    """Control coefficient (any finite number)."""
    Q: float = 1.0
    """State cost weight, >= 0."""
    R: float = 0.1
    """Control cost weight, > 0 (it makes the optimal gain finite)."""
    gamma: float = 0.9
    """Discount factor in [0, 1)."""
    m0: float = 1.0
    """Initial second moment E[x₀²], > 0."""

    def __post_init__(self):
        for name in _FIELDS:
            v = getattr(self, name)
            try:
                f = float(v)
            except (TypeError, ValueError):
                raise ValueError(f"{name} must be a number, got {v!r}") from None
            if not math.isfinite(f):
                raise ValueError(f"{name} is {f}, must be finite")
            object.__setattr__(self, name, f)
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"gamma is {self.gamma}, must be in [0, 1)")
        if self.Q < 0.0:
            raise ValueError(f"Q is {self.Q}, must be >= 0")
        if self.R <= 0.0:
            raise ValueError(f"R is {self.R}, must be > 0")
        if self.m0 <= 0.0:
            raise ValueError(f"m0 is {self.m0}, must be > 0")

    # --- pytree protocol: unflattening skips validation (values may be tracers) ---
    def tree_flatten(self):
        return tuple(getattr(self, n) for n in _FIELDS), None

    @classmethod
    def tree_unflatten(cls, aux, children):
        obj = object.__new__(cls)
        for name, v in zip(_FIELDS, children):
            object.__setattr__(obj, name, v)
        return obj

    def stable(self, k):
        """Whether the gain k keeps the discounted second moment finite: γ(A + Bk)² < 1."""
        return self.gamma * (self.A + self.B * k) ** 2 < 1.0

    def stable_gains(self) -> tuple[float, float]:
        """The open interval of gains k with γ(A + Bk)² < 1 ((−inf, inf) if every k is stable)."""
        if self.gamma == 0.0:
            return (-math.inf, math.inf)
        if self.B == 0.0:
            return (-math.inf, math.inf) if self.gamma * self.A**2 < 1 else (math.nan, math.nan)
        lo, hi = sorted(((-1 / math.sqrt(self.gamma) - self.A) / self.B,
                         (1 / math.sqrt(self.gamma) - self.A) / self.B))
        return (lo, hi)


# --------------------------------------------------------------------------------------
# Closed forms
# --------------------------------------------------------------------------------------

def _moments(lqr: ScalarLQR, k, sigma, horizon: int):
    """E[x_t²] for t < horizon [T], from m_{t+1} = a² m_t + B²σ²."""
    a2 = (lqr.A + lqr.B * k) ** 2
    noise = lqr.B**2 * sigma**2

    def step(m, _):
        return a2 * m + noise, m

    m0 = jnp.asarray(lqr.m0, jnp.result_type(float, k, sigma))
    _, ms = jax.lax.scan(step, m0, None, length=horizon)
    return ms


def _discounts(lqr: ScalarLQR, horizon: int, dtype):
    return lqr.gamma ** jnp.arange(horizon, dtype=dtype)


@float64
@partial(jax.jit, static_argnames="horizon")
def second_moment(lqr: ScalarLQR, k, sigma, horizon: int | None = None):
    """M = Σ_{t<horizon} γ^t E[x_t²]; infinite horizon: (m₀ + γB²σ²/(1−γ))/(1 − γa²), +inf if
    unstable."""
    if horizon is not None:
        ms = _moments(lqr, k, sigma, horizon)
        return _discounts(lqr, horizon, ms.dtype) @ ms
    a = lqr.A + lqr.B * k
    denom = 1.0 - lqr.gamma * a**2
    num = lqr.m0 + lqr.gamma * lqr.B**2 * sigma**2 / (1.0 - lqr.gamma)
    return jnp.where(denom > 0, num / jnp.where(denom > 0, denom, 1.0), jnp.inf)


@float64
@partial(jax.jit, static_argnames="horizon")
def lqr_return(lqr: ScalarLQR, k, sigma, horizon: int | None = None):
    """J(k, σ) = E[Σ_{t<horizon} γ^t r_t]; infinite horizon: −(Q + Rk²)M − Rσ²/(1−γ).

    Unstable gains (γa² ≥ 1) have J = −inf when the horizon is infinite.

    References:
        theory.md §7 (derived: E[r_t] = −(Q + Rk²)E[x_t²] − Rσ²).
    """
    M = second_moment(lqr, k, sigma, horizon)
    if horizon is None:
        noise_cost = lqr.R * sigma**2 / (1.0 - lqr.gamma)
    else:
        noise_cost = lqr.R * sigma**2 * (1.0 - lqr.gamma**horizon) / (1.0 - lqr.gamma)
    return -(lqr.Q + lqr.R * k**2) * M - noise_cost


@float64
@partial(jax.jit, static_argnames="horizon")
def lqr_gradient(lqr: ScalarLQR, k, sigma, horizon: int | None = None):
    """(∂J/∂k, ∂J/∂σ) [2].

    Infinite horizon, the closed form of theory.md §7 (NaN where unstable):
        ∂J/∂k = −2RkM − (Q + Rk²) · M · 2γaB/(1 − γa²),
        ∂J/∂σ = −(Q + Rk²) · 2γB²σ/((1−γ)(1 − γa²)) − 2Rσ/(1−γ).
    With a horizon, the exact gradient of the truncated return (by autodiff of the recursion).

    References:
        theory.md §7; Peters & Schaal (2008) §2.
    """
    if horizon is not None:
        g = jax.grad(lambda th: lqr_return(lqr, th[0], th[1], horizon))
        return g(jnp.stack([jnp.asarray(k, float), jnp.asarray(sigma, float)]))
    a = lqr.A + lqr.B * k
    denom = 1.0 - lqr.gamma * a**2
    safe = jnp.where(denom > 0, denom, 1.0)
    M = second_moment(lqr, k, sigma)
    c = lqr.Q + lqr.R * k**2
    dk = -2.0 * lqr.R * k * M - c * M * 2.0 * lqr.gamma * a * lqr.B / safe
    ds = (-c * 2.0 * lqr.gamma * lqr.B**2 * sigma / ((1.0 - lqr.gamma) * safe)
          - 2.0 * lqr.R * sigma / (1.0 - lqr.gamma))
    return jnp.where(denom > 0, jnp.stack([dk, ds]), jnp.nan)


@float64
@partial(jax.jit, static_argnames="horizon")
def lqr_fisher(lqr: ScalarLQR, k, sigma, horizon: int | None = None):
    """Unnormalised discounted Fisher F = Σ_{t<horizon} γ^t E[∇log π ∇log πᵀ], shape [2, 2].

    For π = N(kx, σ²): ∇_k log π = εx/σ², ∇_σ log π = (ε² − σ²)/σ³ with ε = u − kx, so
    F = diag(M/σ², 2/(σ²(1−γ))) for the infinite horizon, the off-diagonal being E[ε³] = 0.

    References:
        Kakade (2001); Peters & Schaal (2008) §3; theory.md §7.
    """
    M = second_moment(lqr, k, sigma, horizon)
    steps = (1.0 / (1.0 - lqr.gamma) if horizon is None
             else (1.0 - lqr.gamma**horizon) / (1.0 - lqr.gamma))
    return jnp.diag(jnp.stack([M / sigma**2, 2.0 * steps / sigma**2 * jnp.ones_like(M)]))


@float64
@jax.jit
def natural_gradient(lqr: ScalarLQR, k, sigma):
    """F⁻¹∇J [2] with the unnormalised Fisher of `lqr_fisher` (infinite horizon).

    Written out, (σ²/M · ∂J/∂k, σ²(1−γ)/2 · ∂J/∂σ): F is diagonal, and this form stays finite
    (it tends to 0) as σ → 0, where F itself blows up.

    References:
        Kakade (2001); Peters & Schaal (2008) eq. (9); theory.md §7.
    """
    g = lqr_gradient(lqr, k, sigma)
    M = second_moment(lqr, k, sigma)
    return jnp.stack([sigma**2 / M * g[0], sigma**2 * (1.0 - lqr.gamma) / 2.0 * g[1]])


@float64
@jax.jit
def riccati(lqr: ScalarLQR):
    """The stabilising root p of the scalar discounted Riccati equation

        p = Q + γA²p − (γABp)² / (R + γB²p),   i.e.  γB²p² + (R − γQB² − γA²R)p − QR = 0,

    so that the optimal deterministic policy has value −p x² and J(k*, 0) = −p m₀.

    References:
        Bertsekas, Dynamic Programming and Optimal Control, Vol. I, §4.1 (discounted form).
    """
    alpha = lqr.gamma * lqr.B**2
    b = lqr.R - lqr.gamma * lqr.Q * lqr.B**2 - lqr.gamma * lqr.A**2 * lqr.R
    disc = jnp.sqrt(b**2 + 4.0 * alpha * lqr.Q * lqr.R)
    # The larger root is the stabilising one. For b > 0 the textbook formula cancels (and
    # divides by 0 when B = 0); the product-of-roots form is exact there.
    big = (-b + disc) / (2.0 * jnp.where(alpha > 0, alpha, 1.0))
    small_b = 2.0 * lqr.Q * lqr.R / jnp.where(b + disc > 0, b + disc, 1.0)
    return jnp.where(b > 0, small_b, big)


@float64
@jax.jit
def optimal_gain(lqr: ScalarLQR):
    """k* = −γABp/(R + γB²p) with p from `riccati`; it maximises J(k, σ) for every σ.

    References:
        theory.md §7 (k* = −0.90755 for the default system).
    """
    p = riccati(lqr)
    return -lqr.gamma * lqr.A * lqr.B * p / (lqr.R + lqr.gamma * lqr.B**2 * p)


# --------------------------------------------------------------------------------------
# Monte Carlo estimators (the tests' independent checks of the closed forms)
# --------------------------------------------------------------------------------------

@float64
def rollouts(lqr: ScalarLQR, k, sigma, key, episodes: int, horizon: int):
    """Sample `episodes` trajectories of length `horizon`, x₀ ~ N(0, m₀).

    Returns (x, ε, r), each [T, N]: states, exploration noise u − kx, and rewards.
    """
    kx, ke = jax.random.split(key)
    dtype = jnp.result_type(float, k, sigma)
    x0 = jnp.sqrt(lqr.m0) * jax.random.normal(kx, (episodes,), dtype)
    eps = sigma * jax.random.normal(ke, (horizon, episodes), dtype)

    def step(x, e):
        u = k * x + e
        return lqr.A * x + lqr.B * u, (x, e, -lqr.Q * x**2 - lqr.R * u**2)

    _, traj = jax.lax.scan(step, x0, eps)
    return traj


def _mean_and_se(samples):
    """Mean and standard error over the leading (episode) axis."""
    n = samples.shape[0]
    return samples.mean(0), samples.std(0, ddof=1) / jnp.sqrt(n)


@float64
@partial(jax.jit, static_argnames=("episodes", "horizon"))
def mc_return(lqr: ScalarLQR, k, sigma, key, episodes: int = 20_000, horizon: int = 100):
    """Monte Carlo J: mean and standard error of Σ_{t<horizon} γ^t r_t over episodes.

    Compare with `lqr_return(..., horizon=horizon)`; the two differ only by sampling error.
    """
    _, _, r = rollouts(lqr, k, sigma, key, episodes, horizon)
    disc = _discounts(lqr, horizon, r.dtype)
    return _mean_and_se(disc @ r)


def _scores(x, e, k, sigma):
    """(∇_k log π, ∇_σ log π), each [T, N], for u = kx + ε ~ N(kx, σ²)."""
    return e * x / sigma**2, (e**2 - sigma**2) / sigma**3


@float64
@partial(jax.jit, static_argnames=("episodes", "horizon"))
def reinforce_gradient_mc(lqr: ScalarLQR, k, sigma, key, episodes: int = 20_000,
                          horizon: int = 100):
    """REINFORCE with reward-to-go: ĝ = Σ_t ∇log π(u_t|x_t) Σ_{t'≥t} γ^{t'} r_{t'}.

    Unbiased for the gradient of the truncated return, `lqr_gradient(..., horizon=horizon)`.
    Returns the mean [2] and its standard error [2] over episodes.

    References:
        Williams (1992); Baxter & Bartlett (2001) (reward-to-go); Peters & Schaal (2008) §2.
    """
    x, e, r = rollouts(lqr, k, sigma, key, episodes, horizon)
    disc_r = _discounts(lqr, horizon, r.dtype)[:, None] * r
    to_go = jnp.cumsum(disc_r[::-1], axis=0)[::-1]
    sk, ss = _scores(x, e, k, sigma)
    per_episode = jnp.stack([(sk * to_go).sum(0), (ss * to_go).sum(0)], axis=-1)
    return _mean_and_se(per_episode)


@float64
@partial(jax.jit, static_argnames=("episodes", "horizon"))
def fisher_mc(lqr: ScalarLQR, k, sigma, key, episodes: int = 20_000, horizon: int = 100):
    """Monte Carlo F = Σ_{t<horizon} γ^t E[∇log π ∇log πᵀ]: mean [2, 2] and standard error [2, 2].

    Compare with `lqr_fisher(..., horizon=horizon)`.

    References:
        Kakade (2001); Peters & Schaal (2008) §3.
    """
    x, e, _ = rollouts(lqr, k, sigma, key, episodes, horizon)
    disc = _discounts(lqr, horizon, x.dtype)[:, None]
    s = jnp.stack(_scores(x, e, k, sigma), axis=-1)  # [T, N, 2]
    per_episode = jnp.einsum("tn,tni,tnj->nij", disc, s, s)
    return _mean_and_se(per_episode)


# --------------------------------------------------------------------------------------
# Vanilla vs natural paths in (k, σ)
# --------------------------------------------------------------------------------------

STOP_REASONS = ("sigma_min", "unstable", "stationary", "steps")


class LQRPath(NamedTuple):
    """A parameter path. k, sigma, J [n+1] (numpy) for the n steps taken; `stop` is one of
    `STOP_REASONS`: σ reached sigma_min, the next step would leave the stable gains (it was
    not taken), the gradient vanished, or the step budget ran out."""

    kind: str
    k: np.ndarray
    sigma: np.ndarray
    J: np.ndarray
    steps: int
    stop: str


def _direction(lqr, k, sigma, kind: str):
    if kind == "vanilla":
        return lqr_gradient(lqr, k, sigma)
    return natural_gradient(lqr, k, sigma)


@partial(jax.jit, static_argnames=("kind", "steps", "normalise"))
def _path(lqr, k0, sigma0, step_length, sigma_min, *, kind: str, steps: int, normalise: bool):
    dtype = jnp.result_type(float, k0, sigma0)
    nan = jnp.full(steps + 1, jnp.nan, dtype)
    ks, ss = nan.at[0].set(k0), nan.at[0].set(sigma0)

    def cond(c):
        n, reason = c[0], c[1]
        return (n < steps) & (reason < 0)

    def body(c):
        n, _, k, s, ks, ss = c
        g = _direction(lqr, k, s, kind)
        norm = jnp.linalg.norm(g)
        scale = jnp.where(norm > 0, 1.0 / jnp.where(norm > 0, norm, 1.0), 0.0) if normalise else 1.0
        d = step_length * scale * g
        k2 = k + d[0]
        # A full step would overshoot σ = 0 (σ is a std, and J is even in σ): clip at sigma_min
        # so the last point is a valid policy and "where σ hits sigma_min" is well defined.
        s2 = jnp.maximum(s + d[1], sigma_min)
        unstable = ~lqr.stable(k2)
        reason = jnp.where(unstable, 1, jnp.where(norm == 0, 2, jnp.where(s2 <= sigma_min, 0, -1)))
        reason = reason.astype(jnp.int32)
        take = ~unstable & (norm > 0)
        k2, s2 = jnp.where(take, k2, k), jnp.where(take, s2, s)
        n2 = n + take.astype(jnp.int32)
        ks = jnp.where(take, ks.at[n + 1].set(k2), ks)
        ss = jnp.where(take, ss.at[n + 1].set(s2), ss)
        return n2, reason, k2, s2, ks, ss

    start = (jnp.int32(0), jnp.int32(-1), jnp.asarray(k0, dtype), jnp.asarray(sigma0, dtype))
    n, reason, _, _, ks, ss = jax.lax.while_loop(cond, body, (*start, ks, ss))
    reason = jnp.where(reason < 0, 3, reason)
    return n, reason, ks, ss, lqr_return(lqr, ks, ss)


@float64
def gradient_path(lqr: ScalarLQR, k0: float, sigma0: float, kind: str = "vanilla",
                  step_length: float = 0.05, steps: int = 2000, sigma_min: float = 1e-3,
                  normalise: bool = True) -> LQRPath:
    """Follow the vanilla (∇J) or natural (F⁻¹∇J) gradient from (k0, σ0).

    With `normalise` (default), fixed-length steps θ ← θ + step_length · g/‖g‖₂ in (k, σ), the
    experiment of theory.md §7: the path shows the direction field alone, free of its scale.
    Without, a fixed step size θ ← θ + step_length · g. It stops when σ ≤ sigma_min, when the
    next step would make the gain unstable, when g = 0, or after `steps` steps.

    Returns:
        An `LQRPath`; from (−0.2, 1.0) on the default system the vanilla path reaches σ = 0.001
        at k ≈ −0.745, the natural one at k ≈ −0.907 = k*.

    References:
        Peters & Schaal (2008) Fig. 1; Deisenroth, Neumann, Peters (2013) Fig. 2.6; Kakade (2001).
    """
    if kind not in ("vanilla", "natural"):
        raise ValueError(f"kind is {kind!r}, must be 'vanilla' or 'natural'")
    if not sigma0 > 0:
        raise ValueError(f"sigma0 is {sigma0}, must be > 0")
    if not sigma_min > 0:
        raise ValueError(f"sigma_min is {sigma_min}, must be > 0")
    if not step_length > 0:
        raise ValueError(f"step_length is {step_length}, must be > 0")
    if steps < 1:
        raise ValueError(f"steps is {steps}, must be >= 1")
    if not bool(lqr.stable(k0)):
        raise ValueError(f"k0 = {k0} is not a stable gain: need γ(A + B k0)² < 1, "
                         f"k0 in {lqr.stable_gains()}")
    n, reason, ks, ss, Js = _path(lqr, float(k0), float(sigma0), float(step_length),
                                  float(sigma_min), kind=kind, steps=int(steps),
                                  normalise=bool(normalise))
    n = int(n)
    return LQRPath(kind, np.asarray(ks)[: n + 1], np.asarray(ss)[: n + 1],
                   np.asarray(Js)[: n + 1], n, STOP_REASONS[int(reason)])


class LQRComparison(NamedTuple):
    """Vanilla and natural paths from one start, with the optimum for reference."""

    lqr: ScalarLQR
    vanilla: LQRPath
    natural: LQRPath
    k_star: float
    J_star: float


@float64
def lqr_comparison(lqr: ScalarLQR | None = None, k0: float = -0.2, sigma0: float = 1.0,
                   step_length: float = 0.05, steps: int = 2000, sigma_min: float = 1e-3,
                   normalise: bool = True) -> LQRComparison:
    """Both paths of `gradient_path` from (k0, σ0), plus k* and J* = J(k*, 0) = −p m₀."""
    lqr = ScalarLQR() if lqr is None else lqr
    kw = dict(step_length=step_length, steps=steps, sigma_min=sigma_min, normalise=normalise)
    return LQRComparison(lqr, gradient_path(lqr, k0, sigma0, "vanilla", **kw),
                         gradient_path(lqr, k0, sigma0, "natural", **kw),
                         float(optimal_gain(lqr)), float(-riccati(lqr) * lqr.m0))


def table_rows(result: LQRComparison) -> list[dict]:
    """One row per path: where it stopped, against k*."""
    return [{"gradient": p.kind, "steps": int(p.steps), "stop": p.stop,
             "final_k": float(p.k[-1]), "final_sigma": float(p.sigma[-1]),
             "final_J": float(p.J[-1]), "k_minus_k_star": float(p.k[-1] - result.k_star)}
            for p in (result.vanilla, result.natural)]


def summary_lines(result: LQRComparison) -> list[str]:
    """A few human-readable lines: where each path stopped, against k*."""
    lines = [f"k* = {result.k_star:.5f}, J* = J(k*, 0) = {result.J_star:.5f}"]
    for p in (result.vanilla, result.natural):
        lines.append(f"{p.kind:8s}: {p.steps} steps, stop={p.stop}, k = {p.k[-1]:.4f}, "
                     f"σ = {p.sigma[-1]:.4g}, J = {p.J[-1]:.5f}")
    return lines


# --------------------------------------------------------------------------------------
# Plot
# --------------------------------------------------------------------------------------

@float64
def contour_grid(lqr: ScalarLQR, ks: np.ndarray, sigmas: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(k, σ, J) meshes around the visited gains ``ks`` and stds ``sigmas``, for contours of
    the return: padded by 15% of the k range, inside the stable gains (J → −inf at their
    edge and would swamp the contours), σ from 0 to 1.1 × the largest visited."""
    lo, hi = lqr.stable_gains()
    pad = 0.15 * max(np.ptp(ks), 0.1)
    k_lo, k_hi = ks.min() - pad, ks.max() + pad
    if math.isfinite(lo):
        margin = 0.02 * (hi - lo)
        k_lo, k_hi = max(k_lo, lo + margin), min(k_hi, hi - margin)
    kk, ss = np.meshgrid(np.linspace(k_lo, k_hi, 241),
                         np.linspace(0.0, 1.1 * sigmas.max(), 201))
    return kk, ss, np.asarray(lqr_return(lqr, jnp.asarray(kk), jnp.asarray(ss)))


def plot_lqr(result_or_paths: LQRComparison | Mapping[str, LQRPath], path,
             lqr: ScalarLQR | None = None) -> Path:
    """Left: the (k, σ) plane with contours of J, the paths and k*; right: J along the steps.

    Args:
        result_or_paths: an `LQRComparison`, or a mapping name → `LQRPath` (then `lqr` gives
            the system, default `ScalarLQR()`).
        path: output file (png, pdf, svg, ...).

    Returns:
        The path written.
    """
    from pglab.plotting import save_figure

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if isinstance(result_or_paths, LQRComparison):
        lqr = result_or_paths.lqr
        paths: Mapping[str, Any] = {"vanilla": result_or_paths.vanilla,
                                    "natural": result_or_paths.natural}
    else:
        lqr = ScalarLQR() if lqr is None else lqr
        paths = dict(result_or_paths)
    k_star = float(optimal_gain(lqr))
    J_star = float(-riccati(lqr) * lqr.m0)

    kk, ss, JJ = contour_grid(lqr, np.concatenate([p.k for p in paths.values()] + [[k_star]]),
                              np.concatenate([p.sigma for p in paths.values()]))

    fig = Figure(figsize=(12, 4.8), layout="constrained")
    FigureCanvasAgg(fig)
    ax, ax2 = fig.subplots(1, 2)
    # log(J* − J) spreads the levels evenly from the optimum outwards.
    regret = np.log10(np.maximum(J_star - JJ, 1e-6))
    cs = ax.contourf(kk, ss, regret, levels=20, cmap="viridis")
    fig.colorbar(cs, ax=ax, label=r"$\log_{10}(J^* - J(k,\sigma))$")
    colours = {"vanilla": "tab:red", "natural": "tab:orange"}
    for name, p in paths.items():
        c = colours.get(name)
        ax.plot(p.k, p.sigma, ".-", ms=3, lw=1.2, color=c, label=f"{name} ({p.steps} steps)")
        # The regret J* − J on a log axis: on a linear one the endgame (where the two differ)
        # is invisible next to the first steps.
        ax2.semilogy(np.arange(p.steps + 1), np.maximum(J_star - p.J, 1e-12), ".-", ms=3,
                     color=c, label=f"{name}: J = {p.J[-1]:.5f} at the end")
    first = next(iter(paths.values()))
    ax.plot(first.k[0], first.sigma[0], "ws", ms=7, mec="k", label="start")
    ax.plot([k_star], [0.0], "w*", ms=14, mec="k", clip_on=False, label=f"$k^*$ = {k_star:.4f}")
    ax.axvline(k_star, color="w", lw=0.8, ls=":")
    ax.set(xlabel="gain $k$", ylabel=r"exploration std $\sigma$", xlim=(kk.min(), kk.max()),
           title=r"policy $\mathcal{N}(u\,|\,kx,\sigma^2)$: paths in $(k,\sigma)$")
    ax.legend(loc="lower right", fontsize=8, framealpha=0.9)
    ax2.set(xlabel="step", ylabel=r"$J^* - J(k,\sigma)$",
            title=f"return along the path ($J^* = J(k^*, 0)$ = {J_star:.5f})")
    ax2.legend(fontsize=8)
    fig.suptitle(f"Scalar LQR (A={lqr.A:g}, B={lqr.B:g}, Q={lqr.Q:g}, R={lqr.R:g}, "
                 f"γ={lqr.gamma:g}): vanilla vs natural gradient")
    return save_figure(fig, path)


__all__ = ["ScalarLQR", "second_moment", "lqr_return", "lqr_gradient", "lqr_fisher",
           "natural_gradient", "riccati", "optimal_gain", "rollouts", "mc_return",
           "reinforce_gradient_mc", "fisher_mc", "STOP_REASONS", "LQRPath", "gradient_path",
           "LQRComparison", "lqr_comparison", "summary_lines", "plot_lqr"]
