"""Matplotlib figures of the theory lab (Agg backend; PNG files)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from pglab.plotting import save_figure  # noqa: E402


def _positive(x):
    x = np.asarray(x, dtype=float)
    return np.where(x > 0, x, np.nan)


def plot_run(record: dict, path) -> Path:
    """Gap V*(ρ) − V^{π_t}(ρ) vs t on log-log axes (left) and V^{π_t}(ρ) vs t (right)."""
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    t = np.arange(len(record["values"]))
    ax1.loglog(t + 1, _positive(record["gaps"]), label=record["algo"])
    if "soft_values" in record:
        soft_gap = record["soft_optimal_value"] - np.asarray(record["soft_values"])
        ax1.loglog(t + 1, _positive(soft_gap), "--", label=f"{record['algo']} (soft gap)")
    if record.get("eps") is not None:
        ax1.axhline(record["eps"], color="grey", lw=0.8, ls=":", label=f"ε = {record['eps']:g}")
    ax1.set_xlabel("iteration $t + 1$")
    ax1.set_ylabel(r"gap $V^\star(\rho) - V^{\pi_t}(\rho)$")
    ax1.set_title("Sub-optimality (log-log)")
    ax1.legend()
    ax2.plot(t, record["values"], label=r"$V^{\pi_t}(\rho)$")
    ax2.axhline(record["optimal_value"], color="k", ls="--", lw=0.8, label=r"$V^\star(\rho)$")
    ax2.set_xlabel("iteration $t$")
    ax2.set_ylabel("value")
    ax2.set_title(f"{record['algo']}, η = {record['step_size']:.3g}")
    ax2.legend()
    return save_figure(fig, path)


def plot_compare(result: dict, path) -> Path:
    """Every method's gap vs iteration (solid) and its theoretical bound (dashed, same colour)."""
    fig, ax = plt.subplots(figsize=(12, 6))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    lo, hi = np.inf, 0.0
    floor = 1e-13  # exact zeros (and rounding below it) are drawn on the floor
    for i, (name, rec) in enumerate(result["methods"].items()):
        c = colors[i % len(colors)]
        gaps = np.asarray(rec["gaps"], dtype=float)
        gaps = np.where(np.isnan(gaps), np.nan, np.maximum(gaps, floor))
        t = np.arange(1, gaps.size + 1)
        label = name + (" (soft gap)" if rec.get("gap_kind") == "soft" else "")
        ax.loglog(t, gaps, color=c, lw=1.8, label=label)
        if np.isfinite(gaps).any():
            lo, hi = min(lo, np.nanmin(gaps)), max(hi, np.nanmax(gaps))
        bound = rec.get("bound")
        if bound is not None:
            bt = np.asarray(bound["t"], dtype=float)
            kind = "min over t' ≤ t" if bound.get("kind") == "min" else "last iterate"
            ax.loglog(bt + 1, _positive(bound["gap"]), color=c, ls="--", lw=1.0,
                      label=f"  {bound['name']}: {bound.get('formula', '')} ({kind})")
    ax.axhline(result["eps"], color="grey", lw=0.8, ls=":", label=f"ε = {result['eps']:g}")
    ax.set_xlabel("iteration $t + 1$")
    ax.set_ylabel(r"gap $V^\star(\rho) - V^{\pi_t}(\rho)$")
    m = result["mdp"]
    ax.set_title(f"Exact methods on {m.get('name', 'an MDP')} (|S|={m['states']}, "
                 f"|A|={m['actions']}, γ={m['gamma']:g}): gap (solid; 0 drawn at {floor:g}) and "
                 "theory (dashed)")
    if np.isfinite(lo):
        ax.set_ylim(floor / 2, hi * 1e14)
    ax.grid(True, which="major", alpha=0.3)
    ax.legend(fontsize=7.5, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    return save_figure(fig, path)


def plot_exact_vs_sampled(result: dict, path) -> Path:
    """Gap vs iteration, exact gradients (solid) against Monte Carlo ones (mean, band = range
    over seeds), for softmax PG / REINFORCE and NPG / sample-based NPG."""
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), sharey=True)
    pairs = (("softmax-pg", "reinforce"), ("npg", "sample-npg"))
    for ax, (exact, sampled) in zip(axes, pairs):
        for name, color in ((exact, "C0"), (sampled, "C3")):
            g = np.asarray(result["methods"][name]["gaps"], dtype=float)
            t = np.arange(1, g.shape[1] + 1)
            ax.loglog(t, _positive(g.mean(0)), color=color,
                      label=f"{name} ({'mean of %d seeds' % g.shape[0] if g.shape[0] > 1 else 'exact'})")
            if g.shape[0] > 1:
                ax.fill_between(t, _positive(g.min(0)), _positive(g.max(0)), color=color,
                                alpha=0.2, lw=0)
        ax.set_xlabel("iteration $t + 1$")
        ax.set_title(f"{exact} vs {sampled}, η = {result['methods'][exact]['step_size']:g}")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_ylabel(r"gap $V^\star(\rho) - V^{\pi_t}(\rho)$")
    m = result["mdp"]
    fig.suptitle(f"Exact vs Monte Carlo gradients (|S|={m['states']}, |A|={m['actions']}, "
                 f"γ={m['gamma']:g}; {result['episodes']} episodes × {result['horizon']} steps "
                 "per iteration)")
    return save_figure(fig, path)
