"""Episodic Natural Actor-Critic (eNAC) vs vanilla REINFORCE on the scalar LQR.

The policy is linear Gaussian, u ~ N(kx, σ²), with parameters θ = (k, σ) (not log σ, so the
estimates compare directly with the closed forms of `pglab.theory.lqr`). With ε = u − kx the
score is ψ = ∇_θ log π(u|x) = (εx/σ², (ε² − σ²)/σ³).

**eNAC** (Peters & Schaal 2008, Table 2). For each episode j of length T form the
discounted score sum φ_j = Σ_t γ^t ψ_t and the discounted return R_j = Σ_t γ^t r_t, and
regress R_j ≈ φ_jᵀw + J by least squares. The regression is the advantage Bellman equation
summed along the episode with the *compatible* critic A(x, u) = ψ(x, u)ᵀw and a constant
baseline J for V(x_0); the critic's weights w are the natural-gradient estimate.

What w converges to, exactly. The score terms of different steps are uncorrelated
(E[ψ_s | history up to s] = 0), so the normal equations are

    E[φφᵀ] w = E[φ(R − J)],   E[φφᵀ] = Σ_t γ^{2t} E[ψ_tψ_tᵀ],   E[φR] = Σ_t γ^{2t} E[ψ_t A_t],

a Fisher and a gradient both weighted by γ^{2t}, not γ^t: E[φR] is *not* ∇J (its σ part is
about 1/(1+γ) of ∂J/∂σ here), and E[φφᵀ] is `lqr_fisher` of the system with discount γ².
The LQR's advantage is, however, exactly compatible: Q is quadratic in (x, u), so
A(x, u) = αxε + β(ε² − σ²) = ψᵀw* with w* = (ασ², βσ³). Then every weighting gives the
same projection, and w = w* = F⁻¹∇J with theory's unnormalised F = Σ_t γ^t E[ψψᵀ], i.e.
`pglab.theory.lqr.natural_gradient`. (Finite T adds time-dependent advantages whose
weight in the regression is O(γ^{2T}).) For a policy class whose advantage is not
compatible, eNAC with γ < 1 estimates the natural gradient of the γ²-weighted problem.

**REINFORCE** (Williams 1992, episodic). ∇J = E[(Σ_t ψ_t)(R − b)] with the *undiscounted*
score sum: the discount is already in R. A baseline b fitted to the *other* episodes
(leave-one-out) is independent of episode j's actions, so the estimate stays unbiased.

**Start-state baseline** (pglab's option, [R]). With x₀ random, J is only the mean of
V(x₀), and V(x₀) − J is noise in both estimators. On the scalar LQR V(x₀) = c₀ + c₁x₀²
exactly (`start_basis`), and the dynamics are deterministic given (x, u), so with that
baseline eNAC's regression has no noise left but the O(γ^T) truncation: at
(k, σ) = (−0.5, 0.8), 200 episodes of 50 steps give the natural gradient to ~4e-4
relative (std over batches), against ~10 % (k) and ~4 % (σ) with the constant baseline.

**The comparison** (`nac_vs_reinforce`, theory.md §7's experiment with sampled gradients).
Both methods start at (k₀, σ₀) and take fixed-length steps θ ← θ + η g/‖g‖ in (k, σ), σ
clamped at σ_min; each step's g comes from fresh rollouts. Vanilla's direction is
dominated by ∂J/∂σ, so σ collapses while k is still far from k*; the natural direction
rescales by F⁻¹ and reaches k* first. The rollouts are a vectorised numpy simulation of the
dynamics of `pglab.envs.lqr.LQREnv` (`simulate`; `env_rollouts` runs the env itself, and
the tests check the two agree to rounding).

Everything is numpy float64 and deterministic given the seed; the closed forms of
`pglab.theory.lqr` it compares with are float64 too (they run in the lab's float64 scope).

References:
    Peters & Schaal (2008), "Natural Actor-Critic", Neurocomputing 71(7–9), §3.4 and Table 2
    (eNAC); Peters & Schaal (2008), "Reinforcement learning of motor skills with policy
    gradients", Neural Networks 21(4), §3 (eNAC vs REINFORCE on the LQR); Williams (1992),
    "Simple statistical gradient-following algorithms", Machine Learning 8; Kakade (2001),
    "A natural policy gradient"; theory.md §7.
"""

from __future__ import annotations

import math
import numbers
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from pglab.theory.lqr import (
    ScalarLQR,
    gradient_path,
    contour_grid,
    lqr_return,
    optimal_gain,
    riccati,
)

__all__ = [
    "STOP_REASONS",
    "EpisodeFeatures",
    "NACComparison",
    "NACRun",
    "Rollouts",
    "enac_gradient",
    "env_rollouts",
    "episode_features",
    "nac_vs_reinforce",
    "plot_nac_vs_reinforce",
    "reinforce_gradient",
    "sample_rollouts",
    "simulate",
    "start_basis",
]

METHODS = ("nac", "reinforce")
STOP_REASONS = ("sigma_min", "unstable", "stationary", "iterations")


# --------------------------------------------------------------------------------------
# Rollouts
# --------------------------------------------------------------------------------------

class Rollouts(NamedTuple):
    """A batch of scalar-LQR episodes, each [episodes, T]; ``mask`` is False after an
    episode ended (env rollouts of unequal length are padded with zeros)."""

    states: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    mask: np.ndarray


def simulate(lqr: ScalarLQR, k: float, x0: np.ndarray, noise: np.ndarray) -> Rollouts:
    """Run the scalar LQR under u_t = k x_t + ε_t, all episodes at once.

    The arithmetic is `pglab.envs.lqr.LQREnv`'s: r_t = −x(Qx) − u(Ru), x' = Ax + Bu.

    Args:
        lqr: the system.
        k: the gain.
        x0: initial states [N].
        noise: the exploration noise ε [N, T] (N(0, σ²) for the Gaussian policy).

    Returns:
        `Rollouts` of T steps, mask all True.
    """
    x0, noise = np.asarray(x0, np.float64), np.asarray(noise, np.float64)
    N, T = noise.shape
    if x0.shape != (N,):
        raise ValueError(f"x0 must have shape ({N},) to match noise {noise.shape}, got "
                         f"{x0.shape}")
    xs, us, rs = (np.empty((N, T)) for _ in range(3))
    x = x0
    for t in range(T):
        u = k * x + noise[:, t]
        xs[:, t], us[:, t] = x, u
        rs[:, t] = -(x * (lqr.Q * x)) - (u * (lqr.R * u))
        x = lqr.A * x + lqr.B * u
    return Rollouts(xs, us, rs, np.ones((N, T), dtype=bool))


def sample_rollouts(lqr: ScalarLQR, k: float, sigma: float, episodes: int, horizon: int,
                    rng: np.random.Generator) -> Rollouts:
    """Episodes of u ~ N(kx, σ²) from x₀ ~ N(0, m₀), drawn from ``rng`` (x₀ first, then ε)."""
    x0 = math.sqrt(lqr.m0) * rng.standard_normal(episodes)
    return simulate(lqr, k, x0, sigma * rng.standard_normal((episodes, horizon)))


def env_rollouts(env: Any, k: float, sigma: float, episodes: int, rng: np.random.Generator,
                 seed: int | None = None, max_steps: int = 100_000) -> Rollouts:
    """Episodes of u = k·obs + ε, ε ~ N(0, σ²) from ``rng``, on a 1-D LQR gymnasium env.

    Each episode runs until the env terminates or truncates (e.g. ``pglab/LQR-v0``'s time
    limit). Shorter episodes are zero-padded, with ``mask`` False there.

    Args:
        env: a gymnasium env with 1-D observations and actions (``pglab/LQR-v0``).
        k, sigma: the policy.
        episodes: how many episodes.
        rng: the policy's noise generator.
        seed: seeds the env's first reset (None: leave it as it is).
        max_steps: a guard against an env that never ends an episode.
    """
    rows = []
    for j in range(episodes):
        obs, _ = env.reset(seed=seed if j == 0 else None)
        xs, us, rs = [], [], []
        for _ in range(max_steps):
            x = float(np.asarray(obs).reshape(-1)[0])
            u = k * x + sigma * rng.standard_normal()
            obs, r, terminated, truncated, _ = env.step(np.array([u]))
            xs.append(x), us.append(u), rs.append(float(r))
            if terminated or truncated:
                break
        else:
            raise ValueError(f"an episode ran {max_steps} steps without ending; give the "
                             f"env a time limit (max_episode_steps)")
        rows.append((xs, us, rs))
    T = max(len(r[0]) for r in rows)
    out = np.zeros((3, episodes, T))
    mask = np.zeros((episodes, T), dtype=bool)
    for j, row in enumerate(rows):
        n = len(row[0])
        out[:, j, :n] = row
        mask[j, :n] = True
    return Rollouts(out[0], out[1], out[2], mask)


# --------------------------------------------------------------------------------------
# Estimators
# --------------------------------------------------------------------------------------

class EpisodeFeatures(NamedTuple):
    """Per-episode statistics, N episodes: ``phi`` [N, 2] = Σ_t γ^t ∇_θ log π (eNAC's
    features), ``score_sum`` [N, 2] = Σ_t ∇_θ log π (REINFORCE's), ``returns`` [N] =
    Σ_t γ^t r_t, θ = (k, σ), and ``x0`` [N] the start states (for a start-state baseline)."""

    phi: np.ndarray
    score_sum: np.ndarray
    returns: np.ndarray
    x0: np.ndarray


def episode_features(states, actions, rewards, k: float, sigma: float, gamma: float,
                     mask=None) -> EpisodeFeatures:
    """Discounted and plain score sums and discounted returns of u ~ N(kx, σ²) episodes.

    ψ_t = ∇_θ log π(u_t|x_t) = (ε_t x_t/σ², (ε_t² − σ²)/σ³) with ε_t = u_t − k x_t.

    Args:
        states, actions, rewards: [N, T].
        k, sigma: the policy the actions were drawn from (σ > 0).
        gamma: discount in [0, 1].
        mask: [N, T] bool, the steps that happened (default all).

    Returns:
        `EpisodeFeatures`.

    References:
        Peters & Schaal (2008), Neurocomputing, Table 2; Williams (1992).
    """
    x, u, r = (np.asarray(a, np.float64) for a in (states, actions, rewards))
    if not x.shape == u.shape == r.shape or x.ndim != 2 or x.shape[1] < 1:
        raise ValueError(f"states, actions and rewards must share one shape [episodes, T] "
                         f"with T >= 1, got {x.shape}, {u.shape}, {r.shape}")
    if not sigma > 0:
        raise ValueError(f"sigma must be > 0, got {sigma}")
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma must be in [0, 1], got {gamma}")
    m = np.ones(x.shape) if mask is None else np.asarray(mask, np.float64)
    if m.shape != x.shape:
        raise ValueError(f"mask must have shape {x.shape}, got {m.shape}")
    eps = u - k * x
    psi = np.stack([eps * x / sigma**2, (eps**2 - sigma**2) / sigma**3], axis=-1) * m[..., None]
    disc = gamma ** np.arange(x.shape[1])
    return EpisodeFeatures(np.einsum("t,ntd->nd", disc, psi), psi.sum(axis=1),
                           (r * m) @ disc, x[:, 0].copy())


def _check_batch(features, returns, baseline_features):
    phi, R = np.asarray(features, np.float64), np.asarray(returns, np.float64)
    if phi.ndim != 2 or R.shape != (phi.shape[0],):
        raise ValueError(f"features must be [N, d] and returns [N], got {phi.shape} and "
                         f"{R.shape}")
    N = phi.shape[0]
    base = np.ones((N, 1))
    if baseline_features is not None:
        extra = np.asarray(baseline_features, np.float64)
        extra = extra[:, None] if extra.ndim == 1 else extra
        if extra.ndim != 2 or extra.shape[0] != N:
            raise ValueError(f"baseline_features must be [N] or [N, p] with N = {N}, got "
                             f"{np.shape(baseline_features)}")
        base = np.concatenate([base, extra], axis=1)
    return phi, R, base


def _lstsq(X, y):
    # Column scaling: at small σ the score features are O(1/σ) next to the constant column,
    # and lstsq's rank cutoff is relative to the largest singular value.
    scale = np.sqrt((X**2).mean(axis=0))
    scale = np.where(scale > 0, scale, 1.0)
    sol, *_ = np.linalg.lstsq(X / scale, y, rcond=None)
    return sol / scale


def start_basis(x0) -> np.ndarray:
    """[x₀²] [N, 1]: with the constant, the scalar LQR's start-state value V(x₀) = c₀ + c₁x₀²
    exactly, for every linear Gaussian policy."""
    return np.asarray(x0, np.float64)[:, None] ** 2


def enac_gradient(features, returns, baseline_features=None) -> tuple[np.ndarray, float]:
    """eNAC's natural-gradient estimate: least squares R_j ≈ φ_jᵀw + J (+ b(x₀)ᵀv) over
    episodes.

    The constant J stands in for V(x₀) (Peters & Schaal's eNAC). With a start-state
    distribution V(x₀) − J is a zero-mean error that only adds noise: φ is uncorrelated with
    any function of x₀, so w stays consistent. ``baseline_features`` b(x₀) (pglab's option,
    e.g. `start_basis`) model V(x₀) better and remove that noise; on the LQR, where the
    dynamics are deterministic, the compatible critic is exact and V(x₀) = c₀ + c₁x₀², the
    fit is then exact up to truncation at the horizon.

    Args:
        features: φ [N, d], discounted score sums (`EpisodeFeatures.phi`).
        returns: R [N], discounted returns.
        baseline_features: None, or [N] / [N, p] functions of each episode's start state.

    Returns:
        (w [d], J): the compatible critic's weights — the natural gradient, F⁻¹∇J on the
        LQR (see the module docstring) — and the constant, an estimate of the expected
        return when there are no baseline features.

    References:
        Peters & Schaal (2008), Neurocomputing, §3.4 and Table 2.
    """
    phi, R, base = _check_batch(features, returns, baseline_features)
    d = phi.shape[1]
    if phi.shape[0] <= d + base.shape[1]:
        raise ValueError(f"the regression has {d + base.shape[1]} unknowns and needs more "
                         f"episodes than that, got {phi.shape[0]}")
    sol = _lstsq(np.concatenate([phi, base], axis=1), R)
    return sol[:d], float(sol[d])


def reinforce_gradient(features, returns, baseline: bool = True,
                       baseline_features=None) -> np.ndarray:
    """Vanilla REINFORCE: mean_j Φ_j (R_j − b_j).

    Args:
        features: Φ [N, d], the *undiscounted* score sums Σ_t ∇log π
            (`EpisodeFeatures.score_sum`), which make the estimate unbiased for ∇J; the
            discounted sums would estimate the γ²-weighted gradient instead (module
            docstring).
        returns: R [N], discounted returns.
        baseline: subtract b_j, fitted to the *other* episodes' returns, so it is
            independent of episode j and the estimate stays unbiased: their mean, or with
            ``baseline_features`` their least-squares fit on [1, b(x₀)] evaluated at
            episode j's start. False: b = 0.
        baseline_features: None, or [N] / [N, p] functions of the start state.

    Returns:
        The gradient estimate [d].

    References:
        Williams (1992), eq. (11) with a reinforcement baseline; Peters & Schaal (2008),
        Neural Networks, §3.1.
    """
    phi, R, base = _check_batch(features, returns, baseline_features)
    if baseline:
        N, p = base.shape
        if N < p + 2:
            raise ValueError(f"a leave-one-out baseline with {p} parameter(s) needs at least "
                             f"{p + 2} episodes, got {N}")
        # Leave-one-out residuals of the baseline fit, all at once: R_j − b_{−j}(x₀ⱼ) equals
        # e_j / (1 − h_jj) with e the full-fit residuals and h the hat matrix's diagonal.
        Qm, _ = np.linalg.qr(base)
        h = (Qm**2).sum(axis=1)
        R = (R - Qm @ (Qm.T @ R)) / (1.0 - h)
    return (phi * R[:, None]).mean(axis=0)


# --------------------------------------------------------------------------------------
# The comparison
# --------------------------------------------------------------------------------------

class NACRun(NamedTuple):
    """One method's path: k, sigma, J [n+1] for the n steps taken (J from the closed form
    `lqr_return`, infinite horizon), J_hat [n] the sampled mean discounted return at each
    iterate, and why it stopped (one of `STOP_REASONS`: σ reached sigma_min, the next step
    would make the gain unstable (not taken), the estimate was zero or not finite, or the
    iterations ran out)."""

    method: str
    k: np.ndarray
    sigma: np.ndarray
    J: np.ndarray
    J_hat: np.ndarray
    steps: int
    stop: str


class NACComparison(NamedTuple):
    """Both runs from one start, the optimum, and the settings that produced them."""

    lqr: ScalarLQR
    nac: NACRun
    reinforce: NACRun
    k_star: float
    J_star: float
    settings: dict


def _pos(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, numbers.Real) or not (
            math.isfinite(float(v)) and float(v) > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
    return float(v)


def _int(name: str, v: Any, low: int) -> int:
    if isinstance(v, bool) or not isinstance(v, numbers.Integral) or int(v) < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {v!r}")
    return int(v)


def _run(method: str, lqr: ScalarLQR, k: float, sigma: float, step_size: float,
         iterations: int, episodes: int, horizon: int, sigma_min: float,
         start_baseline: bool, rng: np.random.Generator) -> NACRun:
    ks, ss, J_hat = [k], [sigma], []
    stop = "iterations"
    for _ in range(iterations):
        ro = sample_rollouts(lqr, k, sigma, episodes, horizon, rng)
        f = episode_features(ro.states, ro.actions, ro.rewards, k, sigma, lqr.gamma)
        J_hat.append(float(f.returns.mean()))
        b = start_basis(f.x0) if start_baseline else None
        g = (enac_gradient(f.phi, f.returns, b)[0] if method == "nac"
             else reinforce_gradient(f.score_sum, f.returns, baseline_features=b))
        norm = float(np.linalg.norm(g))
        if not (math.isfinite(norm) and norm > 0):
            stop = "stationary"
            break
        k2 = k + step_size * g[0] / norm
        # σ is a standard deviation: a step past σ_min is clamped, and ends the run, as in
        # theory's gradient_path (σ → 0 is where vanilla's collapse ends).
        s2 = max(sigma + step_size * g[1] / norm, sigma_min)
        if not bool(lqr.stable(k2)):
            stop = "unstable"
            break
        k, sigma = k2, s2
        ks.append(k), ss.append(sigma)
        if sigma <= sigma_min:
            stop = "sigma_min"
            break
    ks, ss = np.array(ks), np.array(ss)
    J = np.asarray(lqr_return(lqr, ks, ss))
    return NACRun(method, ks, ss, J, np.array(J_hat), len(ks) - 1, stop)


def nac_vs_reinforce(lqr: ScalarLQR | None = None, k0: float = -0.2, sigma0: float = 1.0,
                     step_size: float = 0.05, iterations: int = 100,
                     episodes_per_iter: int = 100, horizon: int = 50, seed: int = 0,
                     sigma_min: float = 1e-3, start_baseline: bool = True) -> NACComparison:
    """eNAC and REINFORCE from the same start with fixed-length sampled-gradient steps.

    Each iteration draws ``episodes_per_iter`` fresh episodes of length ``horizon`` at the
    current (k, σ), estimates the gradient (eNAC's w, or REINFORCE with baseline), and steps
    θ ← θ + step_size · g/‖g‖, σ clamped at sigma_min (theory.md §7's normalised steps). A
    run stops when σ reaches sigma_min, when a step would make the gain unstable, or after
    ``iterations`` steps. Both methods draw from generators seeded with ``seed``, so their
    first batches are the same episodes (common random numbers) and the first steps differ
    by the estimator alone.

    Args:
        lqr: the system (default `ScalarLQR`: A=B=Q=1, R=0.1, γ=0.9, m₀=1).
        k0: initial gain; must be stable, γ(A + Bk0)² < 1.
        sigma0: initial exploration std, > sigma_min.
        step_size: the step length in (k, σ), > 0.
        iterations: at most this many steps per method, ≥ 1.
        episodes_per_iter: episodes per gradient estimate, ≥ 5 (eNAC fits up to 4
            unknowns).
        horizon: steps per episode, ≥ 1; γ^horizon is the truncated tail's weight.
        seed: the seed of both methods' generators.
        sigma_min: the smallest σ, > 0.
        start_baseline: both methods model V(x₀) by [1, x₀²] (`start_basis`) instead of a
            constant (see the module docstring).

    Returns:
        A `NACComparison`. With the defaults, over seeds 0–7, eNAC follows the exact natural
        path: σ_min after 26 steps at k = −0.906…−0.907 (k* = −0.9076), and at its first
        σ < 0.3 already k = −0.863. REINFORCE reaches σ_min after 23–27 steps at
        k = −0.68…−0.83 (the exact vanilla path: −0.745), at k = −0.56…−0.62 when σ < 0.3.
        With the constant baseline, eNAC's endgame (σ ≲ 0.2, where its steps are
        noise-dominated) wanders: its final k ranged −0.37…−1.37 over seeds 0–7 with 200
        episodes per iteration.

    References:
        Peters & Schaal (2008), Neural Networks, Fig. 2 and §3; theory.md §7.
    """
    lqr = ScalarLQR() if lqr is None else lqr
    step_size = _pos("step_size", step_size)
    sigma_min = _pos("sigma_min", sigma_min)
    sigma0 = _pos("sigma0", sigma0)
    if sigma0 <= sigma_min:
        raise ValueError(f"sigma0 must be > sigma_min = {sigma_min}, got {sigma0}")
    if isinstance(k0, bool) or not isinstance(k0, numbers.Real) or not math.isfinite(k0):
        raise ValueError(f"k0 must be a finite number, got {k0!r}")
    k0 = float(k0)
    if not bool(lqr.stable(k0)):
        raise ValueError(f"k0 = {k0} is not a stable gain: need γ(A + B k0)² < 1, k0 in "
                         f"{lqr.stable_gains()}")
    iterations = _int("iterations", iterations, 1)
    episodes = _int("episodes_per_iter", episodes_per_iter, 5)
    horizon = _int("horizon", horizon, 1)
    seed = _int("seed", seed, 0)
    runs = {m: _run(m, lqr, k0, sigma0, step_size, iterations, episodes, horizon, sigma_min,
                    bool(start_baseline), np.random.default_rng(seed)) for m in METHODS}
    settings = {"k0": k0, "sigma0": sigma0, "step_size": step_size, "iterations": iterations,
                    "episodes_per_iter": episodes, "horizon": horizon, "seed": seed,
                    "sigma_min": sigma_min, "start_baseline": bool(start_baseline)}
    return NACComparison(lqr, runs["nac"], runs["reinforce"], float(optimal_gain(lqr)),
                         float(-riccati(lqr) * lqr.m0), settings)


# --------------------------------------------------------------------------------------
# Plot
# --------------------------------------------------------------------------------------

def plot_nac_vs_reinforce(result: NACComparison, path, exact: bool = True) -> Path:
    """Left: the sampled paths in the (k, σ) plane over contours of J, with k*; right:
    J* − J (closed form) along the iterations.

    Args:
        result: from `nac_vs_reinforce`.
        path: output file (png, pdf, svg, ...).
        exact: also draw the exact vanilla and natural paths of `gradient_path` from the
            same start with the same step length (thin dashed lines).

    Returns:
        The path written.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from pglab.plotting import save_figure

    lqr, k_star, J_star = result.lqr, result.k_star, result.J_star
    runs = {"eNAC": result.nac, "REINFORCE": result.reinforce}
    colours = {"eNAC": "tab:orange", "REINFORCE": "tab:red"}
    ref = {}
    if exact:
        s = result.settings
        for name, kind in (("natural (exact)", "natural"), ("vanilla (exact)", "vanilla")):
            ref[name] = gradient_path(lqr, s["k0"], s["sigma0"], kind,
                                      step_length=s["step_size"], sigma_min=s["sigma_min"])
    kk, ss, JJ = contour_grid(
        lqr, np.concatenate([r.k for r in runs.values()] + [p.k for p in ref.values()]
                            + [[k_star]]), np.concatenate([r.sigma for r in runs.values()]))

    fig = Figure(figsize=(12, 4.8), layout="constrained")
    FigureCanvasAgg(fig)
    ax, ax2 = fig.subplots(1, 2)
    # log(J* − J) spreads the levels evenly from the optimum outwards.
    cs = ax.contourf(kk, ss, np.log10(np.maximum(J_star - JJ, 1e-6)), levels=20,
                     cmap="viridis")
    fig.colorbar(cs, ax=ax, label=r"$\log_{10}(J^* - J(k,\sigma))$")
    for name, p in ref.items():
        ax.plot(p.k, p.sigma, "--", lw=0.9, color="w" if "natural" in name else "0.75",
                label=name)
    for name, r in runs.items():
        ax.plot(r.k, r.sigma, ".-", ms=3, lw=1.2, color=colours[name],
                label=f"{name} ({r.steps} steps, stop: {r.stop})")
        # Log scale: the endgame, where the two differ, is invisible on a linear one.
        ax2.semilogy(np.arange(r.steps + 1), np.maximum(J_star - r.J, 1e-12), ".-", ms=3,
                     color=colours[name], label=f"{name}: final k = {r.k[-1]:.3f}")
    ax.plot(result.nac.k[0], result.nac.sigma[0], "ws", ms=7, mec="k", label="start")
    ax.plot([k_star], [0.0], "w*", ms=14, mec="k", clip_on=False,
            label=f"$k^*$ = {k_star:.4f}")
    ax.axvline(k_star, color="w", lw=0.8, ls=":")
    ax.set(xlabel="gain $k$", ylabel=r"exploration std $\sigma$", xlim=(kk.min(), kk.max()),
           title=r"sampled gradients, policy $\mathcal{N}(u\,|\,kx,\sigma^2)$")
    ax.legend(loc="upper left", fontsize=8, framealpha=0.9)  # the paths leave it empty
    ax2.set(xlabel="iteration", ylabel=r"$J^* - J(k,\sigma)$ (closed form)",
            title=f"return along the path ($J^*$ = {J_star:.4f})")
    ax2.legend(fontsize=8)
    s = result.settings
    fig.suptitle(f"eNAC vs REINFORCE on the scalar LQR (A={lqr.A:g}, B={lqr.B:g}, "
                 f"Q={lqr.Q:g}, R={lqr.R:g}, γ={lqr.gamma:g}); {s['episodes_per_iter']} "
                 f"episodes × {s['horizon']} steps per iteration, step {s['step_size']:g}")
    return save_figure(fig, path)
