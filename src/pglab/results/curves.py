"""Learning curves from run directories: mean over seeds with a ± ½ std band.

The band of half a standard deviation is the TD3-ALD paper's Figure 1 convention.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

__all__ = ["load_eval", "learning_curve", "plot_learning_curves"]


def load_eval(run_dir: str | os.PathLike) -> dict[str, np.ndarray]:
    """``eval.csv`` of a run directory as float arrays keyed by column."""
    path = Path(run_dir) / "eval.csv"
    try:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
    except OSError as e:
        raise ValueError(f"{path}: cannot read ({e.strerror})") from None
    if not rows:
        raise ValueError(f"{path}: no evaluations yet")
    return {k: np.asarray([float(r[k]) for r in rows]) for k in rows[0]}


def learning_curve(run_dirs: Sequence[str | os.PathLike], smoothing: int = 1
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(steps, mean, std) of ``return_mean`` over seeds, on the steps all seeds reached.

    ``smoothing`` > 1 applies a trailing moving average of that many evaluations to each
    seed's curve before averaging.
    """
    curves = [load_eval(d) for d in run_dirs]
    n = min(len(c["step"]) for c in curves)
    steps = curves[0]["step"][:n]
    y = np.stack([c["return_mean"][:n] for c in curves])
    if smoothing > 1:
        kernel = np.ones(smoothing)
        pad = np.concatenate([np.repeat(y[:, :1], smoothing - 1, axis=1), y], axis=1)
        y = np.stack([np.convolve(row, kernel, "valid") / smoothing for row in pad])
    return steps, y.mean(axis=0), y.std(axis=0)


def plot_learning_curves(groups: Mapping[str, Sequence[str | os.PathLike]],
                         path: str | os.PathLike, title: str = "", smoothing: int = 1) -> Path:
    """One line per group (mean over its run directories) with a ± ½ std band; PNG."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pglab.plotting import save_figure

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for label, dirs in groups.items():
        steps, mean, std = learning_curve(dirs, smoothing)
        n = len(dirs)
        line, = ax.plot(steps, mean, label=f"{label} ({n} seed{'' if n == 1 else 's'})")
        ax.fill_between(steps, mean - std / 2, mean + std / 2, color=line.get_color(),
                        alpha=0.2, linewidth=0)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("evaluation return (noiseless policy)")
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")  # long labels (config [grid point]) must not hide the curves
    return save_figure(fig, path)
