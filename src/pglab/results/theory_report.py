"""`pglab report DIR` for a theory study: rates, iterations-to-ε and the bounds beside them.

Reads a directory written by `pglab.theory.study.run_theory_study` (``plan.json`` with
``"kind": "theory"``, each cell's ``summary.csv`` and ``trace.csv``) and writes only into
the report directory (default ``DIR/report/``): ``report.md``, a self-contained
``report.html`` (PNGs embedded as data URIs), the PNGs and one CSV per table. It reads CSVs
and JSON only, so it imports neither jax nor `pglab.theory`'s numerics.

Rules (also printed in the report's "Method" section):

- a run's iterations-to-ε is the first t with V*(ρ) − V^{π_t}(ρ) ≤ ε; a run that did not
  get there within T updates is *censored*: it is drawn and averaged as T (so such a mean
  is a lower bound) with a hollow marker, and the tables say how many seeds reached ε;
- best step size of a method on one (|S|, γ): the fewest seeds not reaching ε, then the
  lowest mean iterations-to-ε (censored at T), then the lowest mean final gap; ties go to
  the first step size in spec order;
- a bound *covers* a run when the run's η (and λ) are ones its theorem is about (NPG: any
  η; entropy-NPG: any η ≤ (1−γ)/τ; PGA, softmax PG, log-barrier PG: only the theorem's own
  step; CPI: its rule). Only covered runs are checked against their bound.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from pglab.results.report import ReportDocument

__all__ = ["is_theory_sweep", "load_theory_plan", "load_results", "write_theory_report"]

PLAN_KEYS = ("name", "kind", "scale", "created", "study", "cells")
GAP_FLOOR = 1e-16  # an exact zero gap (PGA and CPI reach the optimum) is drawn here


# --------------------------------------------------------------------------- reading


def is_theory_sweep(sweep_dir: str | os.PathLike) -> bool:
    """Whether ``sweep_dir/plan.json`` is a theory study's (``"kind": "theory"``). Never
    raises: a missing or unreadable plan is not one."""
    try:
        plan = json.loads((Path(sweep_dir) / "plan.json").read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return False
    return isinstance(plan, dict) and plan.get("kind") == "theory"


def load_theory_plan(sweep_dir: str | os.PathLike) -> dict:
    """``plan.json`` of a theory study directory, checked for the keys the report reads.

    Raises:
        ValueError: no plan.json, invalid JSON, another kind of sweep, or a missing key.
    """
    path = Path(sweep_dir) / "plan.json"
    if not path.is_file():
        raise ValueError(f"{sweep_dir}: not a sweep directory: no plan.json; run pglab sweep "
                         f"first")
    try:
        plan = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e.msg} at line {e.lineno})") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: cannot read ({e})") from None
    if not isinstance(plan, dict) or plan.get("kind") != "theory":
        kind = plan.get("kind") if isinstance(plan, dict) else None
        raise ValueError(f"{path}: key 'kind' is {kind!r}; the theory report reads 'theory' "
                         f"studies")
    for key in PLAN_KEYS:
        if key not in plan:
            raise ValueError(f"{path}: missing key {key!r}")
    for key in ("iterations", "eps", "mdp", "states", "gammas", "seeds", "methods"):
        if key not in plan["study"]:
            raise ValueError(f"{path}: study lacks key {key!r}")
    return plan


def _opt_int(v: str) -> int | None:
    return None if v in ("", None) else int(float(v))


def _opt_float(v: str) -> float | None:
    return None if v in ("", None) else float(v)


def _typed(row: dict) -> dict:
    return {**row, "states": int(row["states"]), "actions": int(row["actions"]),
            "gamma": float(row["gamma"]), "seed": int(row["seed"]),
            "eta": _opt_float(row["eta"]), "tau": _opt_float(row["tau"]),
            "lam": _opt_float(row["lam"]), "iterations": int(row["iterations"]),
            "iterations_to_eps": _opt_int(row["iterations_to_eps"]),
            "initial_gap": float(row["initial_gap"]), "final_gap": float(row["final_gap"]),
            "bound_iterations": _opt_float(row["bound_iterations"]),
            "bound_applies": row["bound_applies"] == "True", "wall_s": float(row["wall_s"])}


def _read_csv(path: Path) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def load_results(sweep_dir: str | os.PathLike, plan: dict) -> tuple[list[dict], list[str]]:
    """(typed rows of every finished cell, ids of the unfinished cells), in plan order.

    Reads each cell's summary.csv (the cell's done marker), not results.csv, so a report of
    a study still running sees exactly the cells that finished."""
    rows, missing = [], []
    for c in plan["cells"]:
        path = Path(sweep_dir) / c["dir"] / "summary.csv"
        if not path.is_file():
            missing.append(c["id"])
            continue
        try:
            rows += [_typed(r) for r in _read_csv(path)]
        except (KeyError, ValueError, TypeError):
            missing.append(c["id"])
    return rows, missing


def _trace(sweep_dir: Path, cell_dir: str | None, step: str
           ) -> tuple[np.ndarray, np.ndarray] | None:
    """(iterations, gaps) of one step size's run in a cell's trace.csv, or None."""
    path = sweep_dir / cell_dir / "trace.csv" if cell_dir else None
    if path is None or not path.is_file():
        return None
    pts = [(int(r["iteration"]), float(r["gap"])) for r in _read_csv(path)
           if r["step_size"] == step]
    if not pts:
        return None
    t, g = np.array(pts).T
    return t.astype(int), g


# --------------------------------------------------------------------------- aggregation


class _Study:
    """The finished runs of a study grouped by (method, |S|, γ, step size) over seeds."""

    def __init__(self, plan: dict, rows: list[dict]):
        st = plan["study"]
        self.plan, self.rows = plan, rows
        self.T, self.eps = int(st["iterations"]), float(st["eps"])
        self.methods = list(st["methods"])
        self.steps = {m: list(v["step_size"]) for m, v in st["methods"].items()}
        self.states = sorted(int(s) for s in st["states"])
        self.gammas = sorted(float(g) for g in st["gammas"])
        self.seeds = list(st["seeds"])
        self.groups: dict[tuple, list[dict]] = defaultdict(list)
        for r in rows:
            self.groups[(r["method"], r["states"], r["gamma"], r["step_size"])].append(r)
        self.dirs = {(c["method"], int(c["states"]), float(c["gamma"]), c["seed"]): c["dir"]
                     for c in plan["cells"]}
        self.theorem = {}
        for r in rows:
            self.theorem.setdefault(r["method"], (r["bound"], r["bound_kind"]))

    def stats(self, method: str, states: int, gamma: float, step: str) -> dict | None:
        rs = self.groups.get((method, states, gamma, step))
        if not rs:
            return None
        hits = [r["iterations_to_eps"] for r in rs]
        censored = np.array([self.T if h is None else h for h in hits], dtype=float)
        reached = [h for h in hits if h is not None]
        bounds = np.array([np.inf if r["bound_iterations"] is None else r["bound_iterations"]
                           for r in rs])
        return {"method": method, "states": states, "gamma": gamma, "step_size": step,
                "eta": float(np.mean([r["eta"] for r in rs])) if rs[0]["eta"] is not None
                else None,
                "seeds": len(rs), "reached": len(reached),
                "iterations_mean": float(censored.mean()),
                "iterations_min": float(censored.min()), "iterations_max": float(censored.max()),
                "all_reached": len(reached) == len(rs),
                "final_gap_mean": float(np.mean([r["final_gap"] for r in rs])),
                "bound": rs[0]["bound"], "bound_iterations": float(bounds.mean()),
                "bound_applies": all(r["bound_applies"] for r in rs)}

    def best(self, method: str, states: int, gamma: float) -> dict | None:
        cands = [s for s in (self.stats(method, states, gamma, step)
                             for step in self.steps[method]) if s is not None]
        if not cands:
            return None
        # min() keeps the first of equal keys, i.e. spec order on ties.
        return min(cands, key=lambda s: (s["seeds"] - s["reached"], s["iterations_mean"],
                                         s["final_gap_mean"]))


# --------------------------------------------------------------------------- plots


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path: Path) -> Path:
    from pglab.plotting import save_figure
    return save_figure(fig, path)


def _grid(n: int, ncols: int, size=(4.6, 3.6)):
    plt = _plt()
    ncols = min(ncols, n)
    nrows = math.ceil(n / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(size[0] * ncols, size[1] * nrows),
                             squeeze=False)
    flat = [ax for row in axes for ax in row]
    for ax in flat[n:]:
        ax.set_visible(False)
    return fig, flat[:n]


def _seed_curves(sweep_dir: Path, sw: _Study, method: str, states: int, gamma: float,
                 step: str):
    """(t, mean, min, max) of the gap over seeds, on the iterations every seed recorded."""
    traces = [tr for seed in sw.seeds
              if (tr := _trace(sweep_dir, sw.dirs.get((method, states, gamma, seed)), step))
              is not None]
    if not traces:
        return None
    common = traces[0][0]
    for t, _ in traces[1:]:
        common = np.intersect1d(common, t)
    gaps = np.array([g[np.searchsorted(t, common)] for t, g in traces])
    gaps = np.maximum(gaps, GAP_FLOOR)
    return common, gaps.mean(0), gaps.min(0), gaps.max(0), len(traces)


def plot_gap_curves(sweep_dir: Path, sw: _Study, states: int, path: Path) -> Path | None:
    """(a) Gap vs iteration, log-log, one panel per γ, each method at its best step size."""
    fig, axes = _grid(len(sw.gammas), 2, (5.6, 4.0))
    plt = _plt()
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    drawn = False
    for ax, g in zip(axes, sw.gammas):
        for i, m in enumerate(sw.methods):
            b = sw.best(m, states, g)
            cur = b and _seed_curves(sweep_dir, sw, m, states, g, b["step_size"])
            if not cur:
                continue
            t, mean, lo, hi, n = cur
            c = colors[i % len(colors)]
            # Styles differ too: methods that coincide (softmax-pg and log-barrier-pg at a
            # tiny λ) stay visible on top of each other.
            ax.loglog(t + 1, mean, color=c, lw=1.6, ls=("-", "--", "-.", ":")[i % 4],
                      label=f"{m} [η {b['step_size']}]")
            if n > 1:
                ax.fill_between(t + 1, lo, hi, color=c, alpha=0.18, lw=0)
            drawn = True
        ax.axhline(sw.eps, color="grey", ls=":", lw=1, label=f"ε = {sw.eps:g}")
        # The last step of a run can overshoot ε by many decades; the rates live above.
        ax.set_ylim(bottom=sw.eps * 1e-3)
        ax.set_title(f"|S| = {states}, γ = {g:g}")
        ax.set_xlabel("iteration $t + 1$")
        ax.set_ylabel(r"gap $V^\star(\rho) - V^{\pi_t}(\rho)$")
        ax.grid(True, which="major", alpha=0.3)
        ax.legend(fontsize=7)
    if not drawn:
        plt.close(fig)
        return None
    fig.suptitle("Sub-optimality vs iteration at each method's best step size\n(mean over "
                 "seeds, band: min–max; runs stop at ε; axis cut at ε/1000)")
    fig.tight_layout()
    return _save(fig, path)


def _iterations_curve(ax, pts: list[tuple[float, dict]], color, label: str,
                      bound: bool) -> None:
    """Iterations-to-ε of one step size (solid, bars min–max over seeds; hollow = some seed
    censored at T) and, if `bound`, its theorem's count (dashed, same colour)."""
    if not pts:
        return
    x = np.array([p[0] for p in pts])
    y = np.array([p[1]["iterations_mean"] for p in pts])
    y = np.where(y > 0, y, np.nan)  # 0 updates (π_0 already ε-optimal) has no log
    full = np.array([p[1]["all_reached"] for p in pts])
    lo = np.array([p[1]["iterations_min"] for p in pts])
    hi = np.array([p[1]["iterations_max"] for p in pts])
    ax.plot(x, y, color=color, lw=1.4, label=label)
    ax.errorbar(x[full], y[full], yerr=[y[full] - lo[full], hi[full] - y[full]], fmt="o",
                color=color, ms=4, capsize=2, lw=0.8)
    ax.plot(x[~full], y[~full], "o", mfc="none", mec=color, ms=6)
    if bound:
        _bound_curve(ax, x, pts, color)


def _bound_curve(ax, x, pts, color, label=None) -> None:
    b = np.array([p[1]["bound_iterations"] for p in pts])
    ok = np.isfinite(b) & (b > 0)
    if ok.any():
        ax.plot(x[ok], b[ok], ls="--", color=color, lw=1.1, label=label)


def _style_handles(T: int):
    from matplotlib.lines import Line2D
    return [Line2D([], [], color="k", marker="o", lw=1.4,
                   label="measured (mean over seeds, bars: min–max)"),
            Line2D([], [], color="k", marker="o", mfc="none", ls="none",
                   label="some seed not at ε within T (counted as T)"),
            Line2D([], [], color="k", ls="--", lw=1.1,
                   label="theorem's iterations-to-ε (colour: at that η; black: at the "
                         "theorem's own η)"),
            Line2D([], [], color="grey", ls=":", lw=1, label=f"budget T = {T:,}")]


def _eta_dependent(sw: _Study, method: str) -> bool:
    """Whether the method's bound changes with η (NPG, entropy-NPG) — read off the data, so
    the report needs no list of theorems."""
    for s in sw.states:
        for g in sw.gammas:
            bs = {st["bound_iterations"] for step in sw.steps[method]
                  if (st := sw.stats(method, s, g, step)) is not None}
            if len(bs) > 1:
                return True
    return False


def _points(sw: _Study, method: str, step: str, axis: str, fixed) -> list[tuple[float, dict]]:
    pts = []
    for v in (sw.gammas if axis == "horizon" else sw.states):
        s, g = (fixed, v) if axis == "horizon" else (v, fixed)
        st = sw.stats(method, s, g, step)
        if st is not None:
            pts.append((1 / (1 - g) if axis == "horizon" else float(s), st))
    return pts


def plot_iterations(sw: _Study, axis: str, fixed, path: Path) -> Path | None:
    """(b) axis="horizon": iterations-to-ε vs 1/(1−γ) at |S| = fixed; (c) axis="states":
    vs |S| at γ = fixed. One panel per method, one curve per step size, log-log, the
    theorem's count dashed."""
    plt = _plt()
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    fig, axes = _grid(len(sw.methods), 3)
    drawn = False
    for ax, m in zip(axes, sw.methods):
        per_step = _eta_dependent(sw, m)
        for j, step in enumerate(sw.steps[m]):
            pts = _points(sw, m, step, axis, fixed)
            _iterations_curve(ax, pts, colors[j % len(colors)], f"η = {step}", per_step)
            drawn |= bool(pts)
        if not per_step:  # one theorem, about its own step: the same count for every run
            pts = _points(sw, m, sw.steps[m][0], axis, fixed)
            if pts:
                _bound_curve(ax, np.array([p[0] for p in pts]), pts, "k", "theorem")
        ax.axhline(sw.T, color="grey", ls=":", lw=1)
        ax.set_xscale("log")
        ax.set_yscale("log")
        # Ticks at the values studied: a decade or less of x needs no 10^k notation.
        ticks = [1 / (1 - g) for g in sw.gammas] if axis == "horizon" else \
            [float(s) for s in sw.states]
        ax.set_xticks(ticks, [f"{t:.3g}" for t in ticks])
        ax.xaxis.set_minor_locator(plt.NullLocator())
        name, kind = sw.theorem.get(m, ("no bound", ""))
        ax.set_title(f"{m}\n(dashed: {name}" + (", min over t' ≤ t)" if kind == "min" else ")"),
                     fontsize=9)
        ax.set_xlabel(r"effective horizon $1/(1-\gamma)$" if axis == "horizon"
                      else "number of states |S|")
        ax.set_ylabel(f"iterations to gap ≤ ε = {sw.eps:g}")
        ax.grid(True, which="major", alpha=0.3)
        ax.legend(fontsize=7, loc="center right")
    if not drawn:
        plt.close(fig)
        return None
    fig.legend(handles=_style_handles(sw.T), loc="lower center", ncol=2, fontsize=8,
               frameon=False, bbox_to_anchor=(0.5, -0.01))
    where = f"|S| = {fixed}" if axis == "horizon" else f"γ = {fixed:g}"
    fig.suptitle(("Iterations to ε vs the horizon 1/(1−γ)" if axis == "horizon" else
                  "Iterations to ε vs |S|") + f" at {where}, one curve per step size")
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    return _save(fig, path)


# --------------------------------------------------------------------------- tables


def _slope(x, y) -> float | None:
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
    if ok.sum() < 2 or np.ptp(np.log(x[ok])) == 0:
        return None
    # Rounded: a constant bound would otherwise print as a 1e-16 slope.
    return round(float(np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)[0]), 3)


def _exponents(sw: _Study, s_ref: int, g_ref: float) -> list[dict]:
    """Per method and step size: log-log slopes of iterations-to-ε (over the points where
    every seed reached ε) and of the bound, vs 1/(1−γ) at |S| = s_ref and vs |S| at
    γ = g_ref."""
    rows = []
    for m in sw.methods:
        for step in sw.steps[m]:
            row: dict[str, Any] = {"method": m, "step_size": step}
            for key, fixed in (("horizon", s_ref), ("states", g_ref)):
                pts = _points(sw, m, step, key, fixed)
                meas = [(x, st["iterations_mean"]) for x, st in pts if st["all_reached"]]
                row[f"slope_{key}_measured"] = _slope(*zip(*meas)) if meas else None
                row[f"points_{key}"] = len(meas)
                row[f"slope_{key}_bound"] = _slope([x for x, _ in pts],
                                                   [st["bound_iterations"] for _, st in pts]) \
                    if pts else None
            rows.append(row)
    return rows


def _bound_check(sw: _Study) -> list[dict]:
    """Per method: runs a theorem covers, and whether any contradicts it."""
    out = []
    for m in sw.methods:
        rs = [r for r in sw.rows if r["method"] == m]
        cov = [r for r in rs if r["bound_applies"] and r["bound_iterations"] is not None]
        hit = [r for r in cov if r["iterations_to_eps"] is not None]
        ratios = [r["iterations_to_eps"] / r["bound_iterations"] for r in hit
                  if r["bound_iterations"] > 0 and math.isfinite(r["bound_iterations"])]
        bad = [r for r in hit if r["iterations_to_eps"] > r["bound_iterations"]]
        bad += [r for r in cov if r["iterations_to_eps"] is None
                and r["bound_iterations"] <= r["iterations"]]
        promised = [r for r in cov if r["bound_iterations"] <= sw.T]
        name, kind = sw.theorem.get(m, (None, None))
        out.append({"method": m, "bound": name, "kind": kind, "runs": len(rs),
                    "covered": len(cov), "covered_reached": len(hit),
                    "bound_within_T": len(promised), "violations": len(bad),
                    "max_measured_over_bound": max(ratios) if ratios else None,
                    "median_measured_over_bound": float(np.median(ratios)) if ratios
                    else None})
    return out


# --------------------------------------------------------------------------- the report


def _fmt_list(xs) -> str:
    return ", ".join(f"{x:g}" if isinstance(x, float) else str(x) for x in xs)


def _figure(doc: ReportDocument, path: Path | None, alt: str) -> None:
    if path is None:
        doc.text("No finished runs to plot yet.")
    else:
        doc.image(path, alt)


def write_theory_report(sweep_dir: str | os.PathLike,
                        out: str | os.PathLike | None = None) -> Path:
    """Write the report of a theory study directory; returns the report directory.

    Args:
        sweep_dir: a directory written by `pglab.theory.study.run_theory_study`.
        out: report directory (default ``SWEEP_DIR/report``): receives report.md,
            report.html (self-contained), gap_vs_iteration.png,
            iterations_vs_horizon.png, iterations_vs_states.png and the tables as CSV.

    Raises:
        ValueError: not a theory study directory, or a bad plan.json (the message says why).
    """
    sweep_dir = Path(sweep_dir)
    plan = load_theory_plan(sweep_dir)
    out = sweep_dir / "report" if out is None else Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows, missing = load_results(sweep_dir, plan)
    sw = _Study(plan, rows)
    st = plan["study"]
    doc = ReportDocument(out)
    s_max = sw.states[-1]
    g_ref = sw.gammas[(len(sw.gammas) - 1) // 2]

    doc.heading(1, f"Theory study report: {plan['name']}")
    doc.text(f"Theory study `{plan['name']}` (scale {plan['scale']:g}"
             + (" — a shrunk version of the spec, see `pglab sweep --scale`" if
                plan["scale"] != 1 else "") + f"; created {plan['created']}). Exact methods "
             f"on {st['mdp']['family']} MDPs with |A| = {st['mdp']['actions']}, |S| ∈ "
             f"{{{_fmt_list(sw.states)}}}, γ ∈ {{{_fmt_list(sw.gammas)}}}, seeds "
             f"{_fmt_list(sw.seeds)}; at most T = {sw.T:,} updates per run, each run stopping "
             f"at the first gap V*(ρ) − V^π_t(ρ) ≤ ε = {sw.eps:g}.")
    n_cells = len(plan["cells"])
    wall = sum({(r["method"], r["states"], r["gamma"], r["seed"]): r["wall_s"]
                for r in rows}.values())
    doc.text(f"Cells (method × |S| × γ × seed, all step sizes in one program): "
             f"{n_cells - len(missing)} of {n_cells} finished, {len(rows)} runs, "
             f"{wall:.1f} s of compute (compilation included).")
    if missing:
        doc.text(f"Warning: {len(missing)} cells have not finished (e.g. `{missing[0]}`); "
                 f"their runs are absent from every table and plot.")
    doc.text("Methods, their step sizes and the theorem each is checked against:")
    doc.table("methods", ["method", "step_sizes", "tau", "lam", "bound", "bound_kind"],
              [{"method": m, "step_sizes": ", ".join(v["step_size"]),
                "tau": None if m != "entropy-npg" else (v.get("tau") or "auto"),
                "lam": None if m != "log-barrier-pg" else (v.get("lam") or "auto"),
                "bound": sw.theorem.get(m, (None,))[0],
                "bound_kind": sw.theorem.get(m, (None, None))[1]}
               for m, v in st["methods"].items()])

    doc.heading(2, "Gap vs iteration")
    doc.text(f"|S| = {s_max} (the largest), one panel per γ; each method at its best step "
             f"size for that (|S|, γ), named in the legend. Mean over seeds on the "
             f"iterations every seed recorded, band min–max over seeds. The slope of a "
             f"straight stretch is the rate's exponent: −1 for O(1/t), steepening for a "
             f"linear (geometric) rate.")
    _figure(doc, plot_gap_curves(sweep_dir, sw, s_max, out / "gap_vs_iteration.png"),
            "gap vs iteration")

    doc.heading(2, "Iterations to ε vs the horizon 1/(1−γ)")
    doc.text(f"|S| = {s_max}; one panel per method, one curve per step size (a bound is a "
             f"statement about one step rule, so the curves are not re-tuned point by "
             f"point). Dashed: the theorem's iterations-to-ε, mean over the seeds' MDP "
             f"instances — in the step's colour where it depends on η (npg, entropy-npg), "
             f"in black where the theorem is about its own step (\"default\"), in which "
             f"case only the \"default\" runs are covered by it. The slope of a curve is "
             f"its (1−γ) exponent; the table of exponents below fits them.")
    _figure(doc, plot_iterations(sw, "horizon", s_max, out / "iterations_vs_horizon.png"),
            "iterations to eps vs 1/(1-gamma)")

    doc.heading(2, "Iterations to ε vs |S|")
    doc.text(f"As above at γ = {g_ref:g} (the median discount), with |S| on the x axis; "
             f"every γ is in the table below.")
    _figure(doc, plot_iterations(sw, "states", g_ref, out / "iterations_vs_states.png"),
            "iterations to eps vs |S|")

    doc.heading(2, "Iterations to ε per method, γ and |S|")
    doc.text("At the best step size; `reached` counts the seeds that got to ε within T; "
             "`iterations_to_eps` is their mean when every seed did (else —, and "
             "`iterations_censored` is the mean with the others counted as T); "
             "`bound_iterations` is the theorem's count (mean over seeds) and "
             "`bound_covers` whether the theorem is about that step size.")
    table = []
    for m in sw.methods:
        for g in sw.gammas:
            for s in sw.states:
                b = sw.best(m, s, g)
                if b is None:
                    continue
                table.append({"method": m, "gamma": g, "states": s, "step_size": b["step_size"],
                              "eta": b["eta"], "reached": f"{b['reached']}/{b['seeds']}",
                              "iterations_to_eps": b["iterations_mean"] if b["all_reached"]
                              else None,
                              "iterations_censored": b["iterations_mean"],
                              "final_gap": b["final_gap_mean"], "bound": b["bound"],
                              "bound_iterations": b["bound_iterations"],
                              "bound_covers": b["bound_applies"]})
    doc.table("iterations_to_eps", ["method", "gamma", "states", "step_size", "eta",
                                    "reached", "iterations_to_eps", "iterations_censored",
                                    "final_gap", "bound", "bound_iterations", "bound_covers"],
              table)
    every = [s for m in sw.methods for g in sw.gammas for s_ in sw.states
             for step in sw.steps[m] if (s := sw.stats(m, s_, g, step)) is not None]
    doc.text("Every step size (not only the best), as CSV:")
    doc.table("all_step_sizes", ["method", "gamma", "states", "step_size", "eta", "seeds",
                                 "reached", "iterations_mean", "iterations_min",
                                 "iterations_max", "final_gap_mean", "bound",
                                 "bound_iterations", "bound_applies"], every, show=False)

    doc.heading(2, "Bound check")
    doc.text("Per method, over every run: `covered` runs are those whose step size (and λ) "
             "the theorem is about; a violation is a covered run that needed more "
             "iterations than the bound, or that did not reach ε within its updates although "
             "the bound promised it would. `bound_within_T` counts covered runs whose bound "
             "is at most T (the only ones that could show a violation by not converging); "
             "`max_measured_over_bound` is the tightest covered run (1 would be a tight "
             "bound).")
    doc.table("bound_check", ["method", "bound", "kind", "runs", "covered", "covered_reached",
                              "bound_within_T", "violations", "max_measured_over_bound",
                              "median_measured_over_bound"], _bound_check(sw))

    doc.heading(2, "Empirical exponents")
    doc.text(f"Least-squares log-log slopes of iterations-to-ε per step size (over the "
             f"points where every seed reached ε; `points` counts them) and of the bound: "
             f"against 1/(1−γ) at |S| = {s_max}, and against |S| at γ = {g_ref:g}. A "
             f"measured slope below the bound's means the bound overstates the dependence "
             f"on these MDPs.")
    doc.table("exponents", ["method", "step_size", "slope_horizon_measured",
                            "slope_horizon_bound",
                            "points_horizon", "slope_states_measured", "slope_states_bound",
                            "points_states"], _exponents(sw, s_max, g_ref))

    doc.heading(2, "Method")
    doc.text(f"Iterations-to-ε: the first t with gap ≤ ε = {sw.eps:g} (t counts updates; "
             f"t = 0 is the initial policy, uniform for every method). Runs that do not get "
             f"there within T = {sw.T:,} updates are censored: averaged and drawn as T "
             f"(hollow markers), so a censored mean is a lower bound. Best step size: fewest "
             f"seeds not reaching ε, then lowest censored mean, then lowest mean final gap; "
             f"ties go to spec order. Bounds come from `pglab.theory.experiments.bound_curve` "
             f"and `pglab.theory.bounds` (theorem names as in the tables; kind `min` bounds "
             f"min over t' ≤ t of the gap, which the first hitting time measures too). "
             f"entropy-npg's bound is Cen et al.'s soft-value bound plus the entropy bonus "
             f"τ log|A|/(1−γ), i.e. on the unregularised gap measured here "
             f"(`pglab.theory.study.entropy_npg_unregularised_iterations`). softmax-pg's "
             f"(Mei Thm 4) uses the running min c of π_t(a*|s) over the first T iterations "
             f"at the theorem's step. Caveat: the best step size is chosen on the same runs "
             f"that are reported.")
    doc.text("Every run, as CSV (not shown):")
    doc.table("runs", ["method", "states", "gamma", "seed", "step_size", "eta", "tau", "lam",
                       "iterations", "iterations_to_eps", "final_gap", "bound",
                       "bound_iterations", "bound_applies", "wall_s"], rows, show=False)
    from pglab.io import atomic_write
    atomic_write(out / "report.html", doc.html(f"Theory study report: {plan['name']}"))
    atomic_write(out / "report.md", doc.markdown())
    return out
