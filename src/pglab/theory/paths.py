"""Vanilla vs natural policy gradient on Kakade's two-state stay/switch problem (theory.md §7).

On `mdp.two_state()` (γ = 0.99, ρ = δ_{s1}), from π(stay|s1) = π(switch|s2) = 0.95, the
optimal policy switches in s1 and stays in s2 (V* = 198). Softmax PG on V(ρ) drives
π(switch|s1) to ~0 within a few iterations, after which s2 is almost never visited, its
gradient vanishes and the gap sits at ≈ 98 (the value of staying in s1 forever) for hundreds
of thousands of iterations. NPG's update θ ← θ + ηA/(1−γ) is not weighted by the visitation
d_ρ, so it fixes s2 at once and reaches a 1% gap in a handful of iterations for any η.
Optimising V(μ) with μ uniform (Agarwal et al.'s assumption) lets PG escape eventually.

`policy_trace` records the whole policy per iteration (the driver's `run` records values
only), with one compiled `lax.scan` per (method, T) that is vmapped over step sizes.

References:
    Kakade (2001), "A natural policy gradient", NIPS 14 (the stay/switch example); Agarwal,
    Kakade, Lee, Mahajan (JMLR 2021) §5 (softmax PG and NPG, the role of μ); Peters & Schaal
    (2008); Deisenroth, Neumann, Peters (2013) §2.4.
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pglab.theory.driver import initial_state, iterations_to_eps, trajectory_fn
from pglab.theory.evaluation import optimal, softmax_policy, value
from pglab.plotting import save_figure
from pglab.theory.mdp import FiniteMDP, two_state, two_state_initial_logits
from pglab.theory.methods import Hyper, hyper, make_method
from pglab.theory.precision import float64

METHODS = ("softmax-pg", "npg")
LABELS = {"softmax-pg": "softmax PG", "npg": "NPG"}
GAP_FLOOR = 1e-10  # where exact zero gaps are drawn on the log axis


@lru_cache(maxsize=None)
def _compiled_trace(method_name: str, iters: int):
    method = make_method(method_name)
    trajectory = trajectory_fn(method_name, iters)

    def trace(mdp, hp, state):
        states, infos = trajectory(mdp, hp, state)
        return infos["value"], jax.vmap(method.policy, in_axes=(0, None))(states, mdp)

    # Step sizes are the batch axis: one compiled program serves the whole sweep.
    hp_axes = Hyper(0, None, None, None)
    return jax.jit(jax.vmap(trace, in_axes=(None, hp_axes, None)))


@float64
def policy_trace(method_name: str, mdp: FiniteMDP, iters: int, step_sizes, mu=None,
                 init_theta=None):
    """Run an exact method for `iters` updates per step size, recording π_t for t = 0..iters.

    Args:
        method_name: a deterministic method of `pglab.theory.methods` ("softmax-pg", "npg", ...).
        step_sizes: η values [E]; they run side by side under one vmap.
        mu: the distribution V(μ) is optimised under [S] (default ρ).
        init_theta: starting logits [S, A] (default zeros).

    Returns:
        (values [E, T+1], policies [E, T+1, S, A]) as numpy arrays, values[e, t] = V^{π_t}(ρ)
        exactly as `driver.run` records them (the last update is computed but not recorded).
    """
    method = make_method(method_name)
    if method.sampled:
        raise ValueError(f"method {method_name!r} is sampled; policy_trace takes exact methods")
    etas = jnp.asarray(np.atleast_1d(np.asarray(step_sizes, dtype=np.float64)))
    hp = hyper(mdp, 1.0, mu=mu)._replace(step_size=etas)
    state = initial_state(method, mdp, hyper(mdp, 1.0, mu=mu), 0, init_theta)
    values, pis = _compiled_trace(method_name, int(iters))(mdp, hp, state)
    return np.asarray(values), np.asarray(pis)


class TwoStateRun(NamedTuple):
    """One (method, η) run. values, gaps, p_stay_s1, p_switch_s2 are [T+1] over t = 0..T;
    iterations_to_tol is the first t with gap_t ≤ tol·V*(ρ), or None."""

    method: str
    step_size: float
    values: np.ndarray
    gaps: np.ndarray
    p_stay_s1: np.ndarray
    p_switch_s2: np.ndarray
    iterations_to_tol: int | None


class TwoStateComparison(NamedTuple):
    """All runs of `two_state_comparison`, with the constants they are measured against."""

    runs: tuple[TwoStateRun, ...]
    mu: str
    tol: float
    iters: int
    optimal_value: float
    initial_value: float

    def get(self, method: str, step_size: float) -> TwoStateRun:
        """The run of `method` with step size `step_size`."""
        for r in self.runs:
            if r.method == method and np.isclose(r.step_size, step_size):
                return r
        raise KeyError(f"no run for method={method!r}, step_size={step_size}")


def _mu(mdp: FiniteMDP, mu):
    if isinstance(mu, str):
        if mu == "rho":
            return None
        if mu == "uniform":
            return np.full(mdp.num_states, 1.0 / mdp.num_states)
        raise ValueError(f"mu is {mu!r}, must be 'rho', 'uniform' or a distribution [S]")
    mu = np.asarray(mu, dtype=np.float64)
    if (mu.shape != (mdp.num_states,) or not np.all(np.isfinite(mu)) or np.any(mu < 0)
            or abs(mu.sum() - 1.0) > 1e-8):
        raise ValueError(f"mu must be a distribution over the {mdp.num_states} states "
                         f"(non-negative, summing to 1), got {mu.tolist()}")
    return mu


@float64
def two_state_comparison(step_sizes=(0.01, 0.1, 1.0), iters: int = 100_000, mu="rho",
                         tol: float = 0.01, methods=METHODS,
                         mdp: FiniteMDP | None = None, init_theta=None) -> TwoStateComparison:
    """Softmax PG vs NPG on the two-state problem, for each step size.

    Args:
        step_sizes: the η values, shared by both methods.
        iters: updates per run; 1e5 runs in about a second per method on a CPU.
        mu: "rho" (optimise V(ρ), the hard case), "uniform", or a distribution [S].
        tol: the relative gap that counts as solved: gap ≤ tol · V*(ρ).
        mdp, init_theta: default `two_state()` and `two_state_initial_logits()`.

    Returns:
        A `TwoStateComparison`. With the defaults, NPG reaches the 1% gap after 5, 2, 2
        iterations; softmax PG never does (gap ≈ 98 throughout); with mu="uniform", PG with
        η = 1 escapes the plateau between 10⁴ and 10⁵ iterations.

    References:
        Kakade (2001); Agarwal et al. (JMLR 2021) Thm 5.1 and Thm 5.3; theory.md §7.
    """
    if iters < 1:
        raise ValueError(f"iters is {iters}, must be >= 1")
    if not 0 < tol < 1:
        raise ValueError(f"tol is {tol}, must be in (0, 1)")
    mdp = two_state() if mdp is None else mdp
    theta0 = two_state_initial_logits() if init_theta is None else np.asarray(init_theta)
    mu_arr = _mu(mdp, mu)
    etas = [float(e) for e in np.atleast_1d(step_sizes)]
    if not etas or min(etas) <= 0:
        raise ValueError(f"step_sizes are {etas}, must be a non-empty list of numbers > 0")
    vstar = float(mdp.rho @ optimal(mdp)[0])
    v0 = float(value(softmax_policy(jnp.asarray(theta0), mdp), mdp))
    runs = []
    for name in methods:
        values, pis = policy_trace(name, mdp, iters, etas, mu_arr, theta0)
        for e, eta in enumerate(etas):
            gaps = vstar - values[e]
            runs.append(TwoStateRun(name, eta, values[e], gaps, pis[e, :, 0, 0], pis[e, :, 1, 1],
                                    iterations_to_eps(gaps, tol * abs(vstar))))
    label = mu if isinstance(mu, str) else "custom"
    return TwoStateComparison(tuple(runs), label, tol, int(iters), vstar, v0)


def table_rows(result: TwoStateComparison) -> list[dict]:
    """One row per (method, η): iterations to gap ≤ tol·V*(ρ) and the gap at checkpoints."""
    marks = [t for t in (10, 1_000, 100_000) if t < result.iters] + [result.iters]
    rows = []
    for r in result.runs:
        row = {"method": r.method, "step_size": r.step_size, "mu": result.mu,
               "iterations_to_tol": r.iterations_to_tol}
        row.update({f"gap_t{t}": float(r.gaps[t]) for t in marks})
        rows.append(row)
    return rows


def summary_lines(result: TwoStateComparison) -> list[str]:
    """One line per run: iterations to the tolerance and the gap at a few checkpoints."""
    T = result.iters
    marks = [t for t in (1, 10, 100, 1_000, 10_000, 100_000, 1_000_000) if t <= T]
    lines = [f"two-state, μ = {result.mu}: V*(ρ) = {result.optimal_value:.4f}, "
             f"V^π⁰(ρ) = {result.initial_value:.4f}, solved at gap ≤ {result.tol:g}·V*"]
    for r in result.runs:
        hit = "never" if r.iterations_to_tol is None else str(r.iterations_to_tol)
        at = ", ".join(f"{t:g}: {r.gaps[t]:.3g}" for t in marks)
        lines.append(f"{LABELS.get(r.method, r.method):10s} η={r.step_size:<5g} "
                     f"iterations to tol: {hit:>6s};  gap at t = {at}")
    return lines


def plot_two_state(result: TwoStateComparison, path):
    """Left: policy paths in the (π(stay|s1), π(switch|s2)) square; right: gap vs iteration
    (log-log), with the tolerance as a dashed line.

    Returns:
        The path written.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 5), layout="constrained")
    FigureCanvasAgg(fig)
    ax, ax2 = fig.subplots(1, 2)
    cmaps = {"softmax-pg": "Reds", "npg": "Blues"}
    etas = sorted({r.step_size for r in result.runs})
    for r in result.runs:
        shade = 0.45 + 0.5 * (etas.index(r.step_size) / max(len(etas) - 1, 1))
        colour = _colour(cmaps.get(r.method, "Greys"), shade)
        style = "--o" if r.method == "npg" else "-."
        label = f"{LABELS.get(r.method, r.method)}, η={r.step_size:g}"
        # Log-spaced iterations: the early ones carry the story, 1e5 points only bloat the file.
        t = np.unique(np.geomspace(1, r.gaps.size, 3000).astype(int)) - 1
        ax.plot(r.p_stay_s1[t], r.p_switch_s2[t], style, ms=3, lw=1.2, color=colour,
                label=label)
        # Exact gaps reach 0 (NPG): floor them so they show on the log axis.
        ax2.loglog(t + 1, np.maximum(r.gaps[t], GAP_FLOOR), lw=1.4, color=colour, label=label)
    r0 = result.runs[0]
    ax.plot(r0.p_stay_s1[0], r0.p_switch_s2[0], "ks", ms=7, label="start π⁰")
    ax.plot([0.0], [0.0], "k*", ms=14, clip_on=False, label="optimum π*")
    ax.set(xlim=(-0.02, 1.02), ylim=(-0.02, 1.02), aspect="equal",
           xlabel=r"$\pi(\mathrm{stay}\,|\,s_1)$", ylabel=r"$\pi(\mathrm{switch}\,|\,s_2)$",
           title="policy paths")
    ax.legend(fontsize=8, loc="center left")
    ax2.axhline(result.tol * result.optimal_value, color="k", ls="--", lw=0.8,
                label=f"{result.tol:g}·V* gap")
    ax2.set(xlabel="iteration t + 1", ylabel=r"gap $V^*(\rho) - V^{\pi_t}(\rho)$",
            title=f"optimality gap (0 drawn at {GAP_FLOOR:g})",
            ylim=(GAP_FLOOR / 3, 10 * result.optimal_value))
    ax2.legend(fontsize=8)
    fig.suptitle(f"Two-state stay/switch (V*(ρ) = {result.optimal_value:.4g}): "
                 f"softmax PG vs NPG, optimising V(μ) with μ = {result.mu}")
    return save_figure(fig, path)


def _colour(cmap_name: str, x: float):
    import matplotlib

    return matplotlib.colormaps[cmap_name](x)


__all__ = ["METHODS", "policy_trace", "TwoStateRun", "TwoStateComparison",
           "two_state_comparison", "summary_lines", "plot_two_state"]
