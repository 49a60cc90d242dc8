"""`pglab report SWEEP_DIR`: a sweep directory → report.md, report.html, PNGs and CSVs.

Reads ``SWEEP_DIR/plan.json`` (written by ``pglab sweep``) and the run directories it names,
and writes only into the report directory (default ``SWEEP_DIR/report/``). The rules below
are also printed in the report's "Method" section:

- final score of a run: the mean of its last ``last_k`` evaluations (all of them if fewer);
  partial runs (no ``done.json``) count with the evaluations they have, and every table
  says how many of its seeds were partial;
- best grid point of a configuration on a task: the highest mean over seeds of the final
  score; ties go to the first grid point in plan order;
- normalised score: per task, min–max over the final scores of every run of every
  configuration and grid point (``aggregate.normalize_per_task``);
- best grid point across tasks: the highest mean over tasks of the per-task mean
  normalised score, among the grid points evaluated on every task;
- aggregate: per configuration at its per-task best grid points, the IQM of normalised
  final scores over seeds × tasks (``scipy.stats.trim_mean(·, 0.25)``, rliable's) with a
  95% stratified-bootstrap percentile interval;
- probability of improvement P(X > Y) for pairs of configurations (``--compare X:Y``;
  default every pair, later vs earlier in plan order), and performance profiles (fraction
  of runs × tasks above each normalised score τ), both with 95% stratified-bootstrap
  intervals, at the same grid points.

References:
    Agarwal, Schwarzer, Castro, Courville, Bellemare, "Deep Reinforcement Learning at the
    Edge of the Statistical Precipice", NeurIPS 2021 (IQM, stratified bootstrap CIs).
"""

from __future__ import annotations

import base64
import html
import json
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pglab.io import atomic_write, write_csv
from pglab.results.aggregate import (
    ZERO_RANGE_SCORE,
    final_score,
    interquartile_mean,
    normalize_per_task,
    per_task_bounds,
    performance_profile,
    probability_of_improvement,
    stratified_bootstrap_ci,
)
from pglab.results.curves import load_eval, plot_learning_curves

__all__ = ["PLAN_KEYS", "RUN_KEYS", "ReportDocument", "RunRecord", "load_plan", "load_runs",
           "never_updated", "write_report", "report_command"]

PLAN_KEYS = ("name", "kind", "scale", "created", "steps", "eval_every", "eval_episodes",
             "seeds", "envs", "configs", "runs")
RUN_KEYS = ("id", "config", "env", "grid", "grid_name", "seed", "run_dir")
CONFIG_KEYS = ("algo", "grid_keys")
BOOTSTRAP_REPS = 2000
CI_ALPHA = 0.05


# --------------------------------------------------------------------------- reading


def load_plan(sweep_dir: str | os.PathLike) -> dict:
    """``plan.json`` of a sweep directory, checked for the keys the report reads.

    Raises:
        ValueError: no ``plan.json``, invalid JSON, a missing key (named), a run naming an
            unknown configuration or env, or a sweep kind other than ``"rl"``.
    """
    sweep_dir = Path(sweep_dir)
    path = sweep_dir / "plan.json"
    if not path.is_file():
        raise ValueError(f"{sweep_dir}: not a sweep directory: no plan.json; "
                         f"run pglab sweep first")
    try:
        plan = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e.msg} at line {e.lineno}, column "
                         f"{e.colno})") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: cannot read ({e})") from None
    if not isinstance(plan, dict):
        raise ValueError(f"{path}: expected a JSON object, got {type(plan).__name__}")
    for key in PLAN_KEYS:
        if key not in plan:
            raise ValueError(f"{path}: missing key {key!r}")
    for key, kind in (("seeds", list), ("envs", list), ("configs", dict), ("runs", list)):
        if not isinstance(plan[key], kind):
            raise ValueError(f"{path}: key {key!r} must be a JSON "
                             f"{'array' if kind is list else 'object'}")
    if plan["kind"] != "rl":
        raise ValueError(f"{path}: key 'kind' is {plan['kind']!r}; pglab report reads 'rl' "
                         f"sweeps")
    for name, cfg in plan["configs"].items():
        if not isinstance(cfg, dict):
            raise ValueError(f"{path}: configs[{name!r}] must be a JSON object")
        for key in CONFIG_KEYS:
            if key not in cfg:
                raise ValueError(f"{path}: configs[{name!r}] lacks key {key!r}")
    for i, run in enumerate(plan["runs"]):
        if not isinstance(run, dict):
            raise ValueError(f"{path}: runs[{i}] must be a JSON object")
        for key in RUN_KEYS:
            if key not in run:
                raise ValueError(f"{path}: runs[{i}] lacks key {key!r}")
        if run["config"] not in plan["configs"]:
            raise ValueError(f"{path}: runs[{i}] key 'config' names {run['config']!r}, "
                             f"which is not in 'configs'")
        if run["env"] not in plan["envs"]:
            raise ValueError(f"{path}: runs[{i}] key 'env' names {run['env']!r}, which is "
                             f"not in 'envs'")
    return plan


@dataclass(frozen=True)
class RunRecord:
    """One planned run and what its directory holds."""

    id: str
    config: str
    env: str
    grid: dict
    grid_name: str
    seed: int
    run_dir: Path
    status: str
    """"complete" (evaluations and done.json), "partial" (evaluations, no done.json) or
    "missing" (no readable evaluation)."""
    steps: np.ndarray | None = None
    returns: np.ndarray | None = None
    problem: str = ""
    """why a missing run has no evaluations"""

    @property
    def n_evals(self) -> int:
        return 0 if self.returns is None else len(self.returns)


def load_runs(sweep_dir: str | os.PathLike, plan: dict) -> list[RunRecord]:
    """Every run of ``plan`` with its status and evaluations, in plan order."""
    sweep_dir = Path(sweep_dir)
    records = []
    for r in plan["runs"]:
        d = sweep_dir / r["run_dir"]
        common = {"id": str(r["id"]), "config": r["config"], "env": r["env"],
                  "grid": r["grid"], "grid_name": str(r["grid_name"]), "seed": r["seed"],
                  "run_dir": d}
        if not (d / "eval.csv").is_file():
            records.append(RunRecord(**common, status="missing", problem="no eval.csv"))
            continue
        try:
            ev = load_eval(d)
            steps, returns = ev["step"], ev["return_mean"]
        except ValueError as e:
            # load_eval's message already names the file: "no evaluations yet" and the like.
            records.append(RunRecord(**common, status="missing", problem=str(e)))
            continue
        except (KeyError, TypeError):
            # A missing column, or a short row (DictReader fills it with None).
            records.append(RunRecord(**common, status="missing",
                                     problem=f"{d / 'eval.csv'}: malformed"))
            continue
        status = "complete" if (d / "done.json").is_file() else "partial"
        records.append(RunRecord(**common, status=status, steps=steps, returns=returns))
    return records


def never_updated(runs: Sequence[RunRecord]) -> dict[str, str]:
    """{run id: why it never updated} for the runs whose config.json says their random
    warm-up covers their budget (`pglab.settings.idle_warmup`); a run without a readable
    config.json is not judged."""
    from pglab.settings import idle_warmup

    out = {}
    for r in runs:
        try:
            cfg = json.loads((r.run_dir / "config.json").read_text(encoding="utf-8"))
            reason = idle_warmup({**cfg["loop"], "steps": cfg["steps"]})
        except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError):
            continue
        if reason is not None:
            out[r.id] = f"never updated: {reason}"
    return out


def _never_updated_warning(idle: dict[str, str], runs: Sequence[RunRecord],
                           envs: list[str]) -> str:
    where: dict[str, list[str]] = {}  # configuration -> its tasks with such runs
    for r in runs:
        if r.id in idle and r.env not in where.setdefault(r.config, []):
            where[r.config].append(r.env)
    who = "; ".join(f"{c} on {'every task' if len(e) == len(envs) else ', '.join(e)}"
                    for c, e in where.items())
    reasons = sorted(set(idle.values()))
    return (f"Warning: {len(idle)} run{'s' if len(idle) != 1 else ''} never updated "
            f"({who}): {'; '.join(r.removeprefix('never updated: ') for r in reasons)}. "
            f"Their curves and scores are those of the initial policy; the runs table says "
            f"so in its column `problem`.")


# --------------------------------------------------------------------------- scoring


@dataclass
class _Sweep:
    """Final scores, per-task bests and normalised scores of one sweep."""

    plan: dict
    runs: list[RunRecord]
    last_k: int
    envs: list[str] = field(init=False)
    configs: list[str] = field(init=False)
    grid_points: dict[str, list[str]] = field(init=False)
    grid_of: dict[tuple[str, str], dict] = field(init=False)
    scored: dict[tuple[str, str, str], list[RunRecord]] = field(init=False)
    finals: dict[tuple[str, str, str], np.ndarray] = field(init=False)

    def __post_init__(self):
        self.envs = [str(e) for e in self.plan["envs"]]
        self.configs = list(self.plan["configs"])
        self.grid_points = {c: [] for c in self.configs}
        self.grid_of, self.scored, self.finals = {}, {}, {}
        for r in self.runs:
            if r.grid_name not in self.grid_points[r.config]:
                self.grid_points[r.config].append(r.grid_name)
                self.grid_of[(r.config, r.grid_name)] = r.grid
            if r.returns is not None:
                self.scored.setdefault((r.config, r.env, r.grid_name), []).append(r)
        for key, rs in self.scored.items():
            rs.sort(key=lambda r: r.seed)
            self.finals[key] = np.array([final_score(r.returns, self.last_k) for r in rs])
        self.best = {(c, e): self._best_on_task(c, e) for c in self.configs for e in self.envs}
        # One normalisation for the whole report: per task over every scored run.
        matrices = {(c, g): self._matrix(c, g) for c in self.configs
                    for g in self.grid_points[c]}
        self.lo, self.hi = (per_task_bounds(matrices) if matrices
                            else (np.full(len(self.envs), np.nan),) * 2)
        self.normalised = normalize_per_task(matrices) if matrices else {}

    def stats(self, config: str, env: str, grid_name: str | None) -> dict[str, Any]:
        """Final score over seeds: mean, std (ddof 0, as the curves' band), seeds, partial."""
        f = self.finals.get((config, env, grid_name))
        if f is None or f.size == 0:
            return {"final_mean": None, "final_std": None, "seeds": 0, "partial": 0}
        partial = sum(r.status == "partial" for r in self.scored[(config, env, grid_name)])
        return {"final_mean": float(f.mean()), "final_std": float(f.std()), "seeds": int(f.size),
                "partial": int(partial)}

    def _best_on_task(self, config: str, env: str) -> str | None:
        best, best_mean = None, -np.inf
        for g in self.grid_points[config]:
            m = self.stats(config, env, g)["final_mean"]
            # Strict ">" keeps the first in plan order on ties; NaN (a diverged run) never wins.
            if m is not None and np.isfinite(m) and m > best_mean:
                best, best_mean = g, m
        return best

    def _matrix(self, config: str, grid_name: str) -> np.ndarray:
        """``[seeds, tasks]`` final scores of one grid point, NaN-padded per task."""
        cols = [self.finals.get((config, e, grid_name), np.empty(0)) for e in self.envs]
        m = np.full((max([c.size for c in cols] + [0]), len(self.envs)), np.nan)
        for j, c in enumerate(cols):
            m[:c.size, j] = c
        return m

    def normalised_task_means(self, config: str, grid_name: str) -> list[float | None]:
        """Per task, the mean over seeds of the normalised final score (None: no runs; NaN:
        a run with a non-finite score, which like in `_best_on_task` disqualifies)."""
        z = self.normalised.get((config, grid_name))
        out = []
        for j, env in enumerate(self.envs):
            raw = self.finals.get((config, env, grid_name), np.empty(0))
            if raw.size and not np.all(np.isfinite(raw)):
                out.append(float("nan"))
                continue
            col = z[:, j][np.isfinite(z[:, j])] if z is not None else np.empty(0)
            out.append(float(col.mean()) if col.size else None)
        return out

    def normalised_scores(self, config: str, env: str, grid_name: str) -> np.ndarray:
        z = self.normalised[(config, grid_name)][:, self.envs.index(env)]
        return z[np.isfinite(z)]

    def counts(self, runs: Sequence[RunRecord] | None = None) -> dict[str, int]:
        runs = self.runs if runs is None else runs
        return {s: sum(r.status == s for r in runs) for s in ("complete", "partial", "missing")}


# --------------------------------------------------------------------------- document


def _fmt(v) -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, float):
        return "—" if not np.isfinite(v) else f"{v:.4g}"
    return str(v)


def _fmt_value(v) -> str:
    """A grid value as a label: 1e-05, 0.1, relu, [64, 64]."""
    if isinstance(v, str):
        return v
    if isinstance(v, float):
        return f"{v:g}"
    return json.dumps(v)


def _inline_html(text: str) -> str:
    return re.sub(r"`([^`]+)`", r"<code>\1</code>", html.escape(text))


class _Slugs:
    """File-name-safe, unique stems for names such as ``ALE/Pong-v5``."""

    def __init__(self):
        self.taken: dict[str, str] = {}

    def __call__(self, name: str) -> str:
        if name in self.taken:
            return self.taken[name]
        base = re.sub(r"[^A-Za-z0-9._=-]+", "_", name).strip("._") or "x"
        stem, i = base, 2
        while stem in self.taken.values():
            stem, i = f"{base}-{i}", i + 1
        self.taken[name] = stem
        return stem


class ReportDocument:
    """Blocks of a report rendered twice: Markdown with linked files, HTML self-contained."""

    def __init__(self, out: Path):
        self.out = out
        self.blocks: list[tuple] = []

    def heading(self, level: int, text: str):
        self.blocks.append(("h", level, text))

    def text(self, text: str):
        self.blocks.append(("p", text))

    def table(self, stem: str, columns: Sequence[str], rows: list[dict], show: bool = True):
        """Write ``stem.csv`` (header even when empty); show the table or only name it."""
        path = self.out / f"{stem}.csv"
        if rows:
            write_csv([{c: r.get(c) for c in columns} for r in rows], path)
        else:
            atomic_write(path, ",".join(columns) + "\n")
        self.blocks.append(("table", path.name, list(columns), rows, show))

    def image(self, path: Path, alt: str):
        self.blocks.append(("img", Path(path).name, alt))

    def markdown(self) -> str:
        lines = []
        for b in self.blocks:
            if b[0] == "h":
                lines += ["#" * b[1] + " " + b[2], ""]
            elif b[0] == "p":
                lines += [b[1], ""]
            elif b[0] == "img":
                lines += [f"![{b[2]}]({b[1]})", ""]
            elif b[0] == "table":
                _, name, cols, rows, show = b
                if show and rows:
                    def cell(v):
                        return _fmt(v).replace("|", "\\|")
                    lines += ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
                    lines += ["| " + " | ".join(cell(r.get(c)) for c in cols) + " |"
                              for r in rows]
                    lines.append("")
                lines += [f"Table as CSV: [{name}]({name})" + ("" if rows else " (empty)"), ""]
        return "\n".join(lines)

    def html(self, title: str) -> str:
        parts = ["<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
                 f"<title>{html.escape(title)}</title>",
                 ("<style>body{font-family:sans-serif;max-width:70em;margin:2em auto;"
                  "padding:0 1em;line-height:1.4}table{border-collapse:collapse;margin:.5em 0}"
                  "th,td{border:1px solid #bbb;padding:.2em .5em;text-align:left}"
                  "th{background:#eee}img{max-width:100%}code{background:#f4f4f4}</style>"),
                 "</head>", "<body>"]
        for b in self.blocks:
            if b[0] == "h":
                parts.append(f"<h{b[1]}>{_inline_html(b[2])}</h{b[1]}>")
            elif b[0] == "p":
                parts.append(f"<p>{_inline_html(b[1])}</p>")
            elif b[0] == "img":
                # Embedded, so the file stands alone (mail it, open it from anywhere).
                data = base64.b64encode((self.out / b[1]).read_bytes()).decode("ascii")
                parts.append(f'<figure><img alt="{html.escape(b[2])}" '
                             f'src="data:image/png;base64,{data}"></figure>')
            elif b[0] == "table":
                _, name, cols, rows, show = b
                if show and rows:
                    parts.append("<table><thead><tr>"
                                 + "".join(f"<th>{html.escape(c)}</th>" for c in cols)
                                 + "</tr></thead><tbody>")
                    parts += ["<tr>" + "".join(f"<td>{html.escape(_fmt(r.get(c)))}</td>"
                                               for c in cols) + "</tr>" for r in rows]
                    parts.append("</tbody></table>")
                parts.append(f"<p>Table as CSV: <code>{html.escape(name)}</code>"
                             + ("" if rows else " (empty)") + "</p>")
        parts += ["</body>", "</html>", ""]
        return "\n".join(parts)


# --------------------------------------------------------------------------- plots


def _plot_sensitivity(panels: dict[tuple[str, str], list[dict]], keys: list[str],
                      envs: list[str], title: str, path: Path) -> Path:
    """Final return vs grid value: one panel per (key, env), ± ½ std error bars."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pglab.plotting import save_figure

    fig, axes = plt.subplots(len(keys), len(envs), figsize=(4.2 * len(envs), 3.2 * len(keys)),
                             squeeze=False)
    for i, key in enumerate(keys):
        for j, env in enumerate(envs):
            ax = axes[i][j]
            pts = panels.get((key, env), [])
            ax.set_title(f"{env}: {key}")
            ax.set_xlabel(key)
            ax.set_ylabel("final return")
            ax.grid(alpha=0.3)
            if not pts:
                ax.text(0.5, 0.5, "no evaluations", ha="center", va="center",
                        transform=ax.transAxes)
                continue
            numeric = all(p["numeric"] for p in pts)
            x = np.array([p["x"] for p in pts], dtype=float) if numeric else np.arange(len(pts))
            y = np.array([p["final_mean"] for p in pts], dtype=float)
            s = np.array([p["final_std"] for p in pts], dtype=float)
            # Categories have no order between them: points only, no connecting line.
            ax.errorbar(x, y, yerr=s / 2, marker="o", capsize=3, ls="-" if numeric else "none",
                        label="mean over seeds ± ½ std")
            ax.margins(x=0.1)
            if numeric and np.all(x > 0) and x.max() / x.min() > 100:
                ax.set_xscale("log")  # values spanning > 2 decades
            if not numeric:
                ax.set_xticks(x, [p["value"] for p in pts])
            ax.legend(fontsize="small")
    fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, path)


def _plot_intervals(rows: list[dict], title: str, path: Path, point: str = "iqm",
                    labels: Sequence[str] | None = None,
                    xlabel: str = "IQM of min–max normalised final score",
                    reference: float | None = None) -> Path:
    """Horizontal bars from CI low to CI high per row, the point estimate as a tick."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pglab.plotting import save_figure

    fig, ax = plt.subplots(figsize=(6.4, 0.6 * len(rows) + 1.6))
    y = np.arange(len(rows))[::-1]
    lo = np.array([r["ci_low"] for r in rows])
    hi = np.array([r["ci_high"] for r in rows])
    ax.barh(y, hi - lo, left=lo, height=0.6, alpha=0.4, label=f"{1 - CI_ALPHA:.0%} CI")
    ax.plot([r[point] for r in rows], y, "k|", markersize=18, markeredgewidth=2,
            label=point)
    if reference is not None:
        ax.axvline(reference, color="grey", ls="--", lw=1)
    ax.set_yticks(y, [r["config"] for r in rows] if labels is None else labels)
    # Scores and probabilities live in [0, 1]; a fixed range makes reports comparable.
    ax.set_xlim(min(0.0, float(lo.min())) - 0.03, max(1.0, float(hi.max())) + 0.03)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("configuration" if labels is None else "")
    ax.set_title(title)
    ax.grid(axis="x", alpha=0.3)
    ax.legend(fontsize="small")
    return save_figure(fig, path)


# --------------------------------------------------------------------------- sections


def _header(doc: ReportDocument, sw: _Sweep, last_k: int, smoothing: int):
    plan = sw.plan
    n = sw.counts()
    doc.heading(1, f"Sweep report: {plan['name']}")
    doc.text(f"Sweep `{plan['name']}` (kind {plan['kind']}, scale {plan['scale']}, created "
             f"{plan['created']}). Budget: {plan['steps']} environment steps per run, "
             f"evaluation every {plan['eval_every']} steps over {plan['eval_episodes']} "
             f"noiseless episodes. Seeds: {', '.join(map(str, plan['seeds']))}. Tasks: "
             f"{', '.join(sw.envs)}.")
    doc.text(f"Runs: {len(sw.runs)} planned; {n['complete']} complete, {n['partial']} "
             f"partial (evaluations but no done.json), {n['missing']} missing (no "
             f"evaluations).")
    if n["partial"]:
        doc.text(f"Warning: {n['partial']} partial run{'s are' if n['partial'] != 1 else ' is'} "
                 f"included with the evaluations it has, so its final score comes from "
                 f"earlier in training; the tables count such runs in the column `partial`.")
    idle = never_updated(sw.runs)
    if idle:
        doc.text(_never_updated_warning(idle, sw.runs, sw.envs))
    doc.text("Configurations:")
    doc.table("configs", ["config", "algo", "preset", "grid_keys", "grid_points", "summary"],
              [{"config": c, "algo": cfg["algo"], "preset": cfg.get("preset"),
                "grid_keys": ", ".join(cfg["grid_keys"]) or None,
                "grid_points": len(sw.grid_points[c]), "summary": cfg.get("summary")}
               for c, cfg in plan["configs"].items()])
    status_rows = []
    for c in sw.configs:
        for e in sw.envs:
            status_rows.append({"config": c, "env": e, **sw.counts(
                [r for r in sw.runs if r.config == c and r.env == e])})
    doc.text("Runs per configuration and task:")
    doc.table("status", ["config", "env", "complete", "partial", "missing"], status_rows)
    doc.text("Every run with its status, evaluations and final score (not shown here):")
    run_rows = []
    for r in sw.runs:
        run_rows.append({"id": r.id, "config": r.config, "env": r.env,
                         "grid_name": r.grid_name, "seed": r.seed, "status": r.status,
                         "evaluations": r.n_evals,
                         "last_step": None if r.steps is None else float(r.steps[-1]),
                         "final_score": None if r.returns is None
                         else final_score(r.returns, last_k),
                         "problem": r.problem or idle.get(r.id) or None})
    doc.table("runs", ["id", "config", "env", "grid_name", "seed", "status", "evaluations",
                       "last_step", "final_score", "problem"], run_rows, show=False)

    doc.heading(2, "Method")
    doc.text(f"Final score of a run: the mean of its last {last_k} evaluations (all of them "
             f"if it has fewer). Mean and std are over seeds; std is the population std "
             f"(ddof 0), as in the curves' bands, so one seed gives std 0. Best grid point of "
             f"a configuration on a task: the highest mean over seeds of the final score "
             f"(ties: the first in plan order). Normalised score: per task, (s − min) / "
             f"(max − min), with min and max over the final scores of every scored run of "
             f"every configuration and grid point on that task ({ZERO_RANGE_SCORE} where the "
             f"range is zero). Curves: mean over seeds on the steps all seeds reached, band "
             f"± ½ std (the TD3-ALD paper's Figure 1)"
             + (f", trailing moving average of {smoothing} evaluations" if smoothing > 1
                else "") + ".")
    doc.text("Caveat: the per-task best grid point is chosen on the same final scores that "
             "are then reported, so its numbers are optimistic (selection bias), more so "
             "with many grid points and few seeds.")


def _curves(doc: ReportDocument, sw: _Sweep, choice: dict[tuple[str, str], str | None], stem: str,
            what: str, smoothing: int, slugs: _Slugs):
    """One learning-curve PNG per task for the chosen grid point of each configuration."""
    for env in sw.envs:
        groups, absent = {}, []
        for c in sw.configs:
            g = choice.get((c, env))
            runs = sw.scored.get((c, env, g), []) if g is not None else []
            if runs:
                partial = sum(r.status == "partial" for r in runs)
                label = f"{c} [{g}" + (f"; {partial} partial]" if partial else "]")
                groups[label] = [r.run_dir for r in runs]
            else:
                absent.append(c)
        doc.heading(3, env)
        if groups:
            path = doc.out / f"{stem}_{slugs(env)}.png"
            title = (f"{env}: {what} (band: ± ½ std over seeds"
                     + (f"; {smoothing}-evaluation moving average)" if smoothing > 1 else ")"))
            plot_learning_curves(groups, path, title=title, smoothing=smoothing)
            doc.image(path, f"{env}: {what}")
        if absent:
            doc.text(f"No evaluations on {env} for: {', '.join(absent)}.")


def _best_per_task(doc: ReportDocument, sw: _Sweep, smoothing: int, slugs: _Slugs):
    doc.heading(2, "Best grid point per task")
    doc.text("For each configuration and task, the grid point with the highest mean final "
             "score over seeds; `grid_points` counts the grid points with any evaluation.")
    rows = []
    for e in sw.envs:
        for c in sw.configs:
            g = sw.best[(c, e)]
            evaluated = sum((c, e, gp) in sw.scored for gp in sw.grid_points[c])
            rows.append({"env": e, "config": c, "grid_name": g, **sw.stats(c, e, g),
                         "grid_points": f"{evaluated}/{len(sw.grid_points[c])}"})
    doc.table("best_hyperparameters", ["env", "config", "grid_name", "final_mean", "final_std",
                                       "seeds", "partial", "grid_points"], rows)
    doc.heading(2, "Learning curves of the best grid point per task")
    _curves(doc, sw, sw.best, "curves", "best grid point per configuration", smoothing, slugs)


def _sensitivity(doc: ReportDocument, sw: _Sweep, slugs: _Slugs):
    doc.heading(2, "Sensitivity to the grid")
    gridless = []
    for c in sw.configs:
        keys = list(sw.plan["configs"][c]["grid_keys"])
        if not keys:
            gridless.append(c)
            continue
        doc.heading(3, c)
        rows, panels = [], {}
        for key in keys:
            for e in sw.envs:
                # Best grid point for each value of `key` (max over the other keys).
                best: dict[str, tuple[str, dict, Any]] = {}
                for g in sw.grid_points[c]:
                    grid = sw.grid_of[(c, g)]
                    st = sw.stats(c, e, g)
                    if key not in grid or st["final_mean"] is None \
                            or not np.isfinite(st["final_mean"]):
                        continue
                    v = json.dumps(grid[key], sort_keys=True)
                    if v not in best or st["final_mean"] > best[v][1]["final_mean"]:
                        best[v] = (g, st, grid[key])
                pts = []
                for g, st, value in best.values():
                    numeric = isinstance(value, (int, float)) and not isinstance(value, bool)
                    pts.append({"config": c, "env": e, "key": key, "value": _fmt_value(value),
                                "x": float(value) if numeric else None, "numeric": numeric,
                                "grid_name": g, **st})
                if pts and all(p["numeric"] for p in pts):
                    pts.sort(key=lambda p: p["x"])
                panels[(key, e)] = pts
                rows += pts
        stem = f"sensitivity_{slugs(c)}"
        others = ("" if len(keys) == 1 else
                  " Several grid keys: each point is the best grid point among those with "
                  "that value, i.e. the maximum over the other keys (marginalised by max), "
                  "named in `grid_name`.")
        doc.text(f"Final return (mean over seeds ± ½ std) against each grid value of {c}."
                 + others)
        if rows:
            title = f"{c}: final return vs grid value" + (" (best over the other keys)"
                                                        if len(keys) > 1 else "")
            path = _plot_sensitivity(panels, keys, sw.envs, title, doc.out / f"{stem}.png")
            doc.image(path, f"{c}: sensitivity")
        else:
            doc.text(f"No evaluations of {c} yet.")
        doc.table(stem, ["config", "env", "key", "value", "grid_name", "final_mean",
                         "final_std", "seeds", "partial"], rows)
    if gridless:
        doc.text(f"No grid (one grid point): {', '.join(gridless)}.")


def _across_tasks(doc: ReportDocument, sw: _Sweep, smoothing: int, slugs: _Slugs):
    doc.heading(2, "Best grid point across all tasks")
    doc.text("The one grid point per configuration with the highest mean over tasks of the "
             "per-task mean normalised final score, among grid points evaluated on every "
             "task (the analogue of the TD3-ALD paper's Table 8).")
    every, chosen = [], {}
    for c in sw.configs:
        best, best_score = None, -np.inf
        for g in sw.grid_points[c]:
            z = sw.normalised_task_means(c, g)
            covered = [v for v in z if v is not None]
            score = float(np.mean(z)) if len(covered) == len(z) and z else None
            every.append({"config": c, "grid_name": g, "normalised_score": score,
                          "tasks": len(covered),
                          **{f"{e} normalised": v for e, v in zip(sw.envs, z)}})
            if score is not None and np.isfinite(score) and score > best_score:
                best, best_score = g, score
        chosen[c] = best
    rows = []
    for c in sw.configs:
        g = chosen[c]
        row = {"config": c, "grid_name": g,
               "normalised_score": next(r["normalised_score"] for r in every
                                        if r["config"] == c and r["grid_name"] == g)
               if g is not None else None}
        for e in sw.envs:
            st = sw.stats(c, e, g)
            row[f"{e} final_mean"], row[f"{e} final_std"] = st["final_mean"], st["final_std"]
            row[f"{e} seeds"] = st["seeds"]
        rows.append(row)
    cols = ["config", "grid_name", "normalised_score"]
    cols += [f"{e} {s}" for e in sw.envs for s in ("final_mean", "final_std", "seeds")]
    doc.table("best_across_tasks", cols, rows)
    absent = [c for c in sw.configs if chosen[c] is None]
    if absent:
        doc.text(f"No grid point evaluated on every task for: {', '.join(absent)}.")
    doc.table("grid_points_across_tasks", ["config", "grid_name", "normalised_score", "tasks"]
              + [f"{e} normalised" for e in sw.envs], every, show=False)
    _curves(doc, sw, {(c, e): chosen[c] for c in sw.configs for e in sw.envs}, "across",
            "best grid point across all tasks", smoothing, slugs)


def _aggregate(doc: ReportDocument, sw: _Sweep):
    doc.heading(2, "Aggregate comparison across tasks")
    doc.text(f"Per configuration at its per-task best grid point: the interquartile mean "
             f"(IQM: `scipy.stats.trim_mean(·, 0.25)`, as rliable) of the "
             f"normalised final scores over seeds × tasks, with a {1 - CI_ALPHA:.0%} "
             f"percentile interval from {BOOTSTRAP_REPS} stratified bootstrap resamples "
             f"(seeds resampled within each task; Agarwal et al., NeurIPS 2021). `tasks` "
             f"counts the tasks the configuration has scores on, out of {len(sw.envs)}.")
    doc.text("Normalisation bounds (final scores of every scored run on the task):")
    doc.table("normalisation", ["env", "min", "max"],
              [{"env": e, "min": float(lo) if np.isfinite(lo) else None,
                "max": float(hi) if np.isfinite(hi) else None}
               for e, lo, hi in zip(sw.envs, sw.lo, sw.hi)])

    def iqm(s: np.ndarray) -> float:
        return interquartile_mean(s[np.isfinite(s)])

    rows = []
    for i, c in enumerate(sw.configs):
        m, tasks = _best_matrix(sw, c)
        runs = int(np.isfinite(m).sum())
        row = {"config": c, "iqm": None, "ci_low": None, "ci_high": None, "mean": None,
               "runs": runs, "tasks": len(tasks)}
        if runs:
            row["iqm"], row["ci_low"], row["ci_high"] = stratified_bootstrap_ci(
                m, iqm, reps=BOOTSTRAP_REPS, alpha=CI_ALPHA, seed=i)
            row["mean"] = float(np.nanmean(m))
        rows.append(row)
    doc.table("aggregate", ["config", "iqm", "ci_low", "ci_high", "mean", "runs", "tasks"], rows)
    one_seed = [r["config"] for r in rows if r["runs"] and r["runs"] == r["tasks"]]
    if one_seed:
        doc.text(f"One seed per task for {', '.join(one_seed)}: the stratified bootstrap has "
                 f"nothing to resample within a task, so its interval has zero width.")
    plotted = [r for r in rows if r["iqm"] is not None]
    if plotted:
        path = _plot_intervals(plotted, f"IQM over {len(sw.envs)} tasks, per-task best grid "
                                        f"point", doc.out / "aggregate_iqm.png")
        doc.image(path, "aggregate IQM with confidence intervals")
    else:
        doc.text("No finished evaluations yet: nothing to aggregate.")


def _best_matrix(sw: _Sweep, config: str) -> tuple[np.ndarray, list[str]]:
    """``[seeds, tasks]`` normalised final scores of ``config`` at its per-task best grid
    points, over the tasks where it has any (NaN-padded), and those tasks."""
    cols, tasks = [], []
    for e in sw.envs:
        g = sw.best[(config, e)]
        if g is not None:
            cols.append(sw.normalised_scores(config, e, g))
            tasks.append(e)
    m = np.full((max([c.size for c in cols] + [0]), len(cols)), np.nan)
    for j, col in enumerate(cols):
        m[:col.size, j] = col
    return m, tasks


def _default_pairs(configs: list[str]) -> list[tuple[str, str]]:
    return [(x, y) for i, x in enumerate(configs) for y in configs[:i]]


def _improvement(doc: ReportDocument, sw: _Sweep, pairs: list[tuple[str, str]] | None):
    doc.heading(2, "Probability of improvement")
    doc.text(f"P(X > Y): the probability that a run of X scores above a run of Y on a task "
             f"drawn at random (per task the Mann–Whitney statistic over all pairs of seeds, "
             f"ties ½, then the mean over tasks; Agarwal et al. 2021, rliable's definition), "
             f"at each configuration's per-task best grid point, on the tasks both have. "
             f"Interval: {1 - CI_ALPHA:.0%} percentile interval of {BOOTSTRAP_REPS} "
             f"stratified bootstrap resamples, X's and Y's seeds resampled independently "
             f"within each task. An interval that excludes 0.5 is a difference at this level.")
    pairs = _default_pairs(sw.configs) if pairs is None else pairs
    rows = []
    for i, (x, y) in enumerate(pairs):
        mx, tx = _best_matrix(sw, x)
        my, ty = _best_matrix(sw, y)
        common = [t for t in tx if t in ty]
        row = {"x": x, "y": y, "p_improvement": None, "ci_low": None, "ci_high": None,
               "tasks": len(common)}
        if common:
            a = mx[:, [tx.index(t) for t in common]]
            b = my[:, [ty.index(t) for t in common]]
            row["p_improvement"], row["ci_low"], row["ci_high"] = stratified_bootstrap_ci(
                (a, b), probability_of_improvement, reps=BOOTSTRAP_REPS, alpha=CI_ALPHA,
                seed=1000 + i)
        rows.append(row)
    doc.table("probability_of_improvement", ["x", "y", "p_improvement", "ci_low", "ci_high",
                                             "tasks"], rows)
    plotted = [r for r in rows if r["p_improvement"] is not None]
    if plotted:
        path = _plot_intervals(plotted, "probability of improvement",
                               doc.out / "probability_of_improvement.png",
                               point="p_improvement",
                               labels=[f"P({r['x']} > {r['y']})" for r in plotted],
                               xlabel="P(X > Y)", reference=0.5)
        doc.image(path, "probability of improvement with confidence intervals")


PROFILE_TAUS = np.linspace(0.0, 1.0, 51)


def _profiles(doc: ReportDocument, sw: _Sweep):
    doc.heading(2, "Performance profiles")
    doc.text(f"For each normalised score τ ∈ [0, 1], the fraction of runs × tasks whose "
             f"normalised final score exceeds τ (rliable's score distribution), at each "
             f"configuration's per-task best grid point; bands: {1 - CI_ALPHA:.0%} "
             f"stratified-bootstrap intervals ({BOOTSTRAP_REPS} resamples). A curve above "
             f"another everywhere is stochastic dominance.")
    curves, rows = {}, []
    for i, c in enumerate(sw.configs):
        m, _ = _best_matrix(sw, c)
        if not np.isfinite(m).any():
            continue
        point, lo, hi = stratified_bootstrap_ci(
            m, lambda s: performance_profile(s, PROFILE_TAUS), reps=BOOTSTRAP_REPS,
            alpha=CI_ALPHA, seed=2000 + i)
        curves[c] = (point, lo, hi)
        rows += [{"config": c, "tau": float(t), "fraction": float(p), "ci_low": float(a),
                  "ci_high": float(b)} for t, p, a, b in zip(PROFILE_TAUS, point, lo, hi)]
    doc.table("performance_profiles", ["config", "tau", "fraction", "ci_low", "ci_high"],
              rows, show=False)
    if not curves:
        doc.text("No finished evaluations yet: no profiles.")
        return
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pglab.plotting import save_figure

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for c, (point, lo, hi) in curves.items():
        (line,) = ax.plot(PROFILE_TAUS, point, label=c)
        ax.fill_between(PROFILE_TAUS, lo, hi, color=line.get_color(), alpha=0.2)
    ax.set_xlabel("normalised score τ")
    ax.set_ylabel("fraction of runs with score > τ")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    doc.image(save_figure(fig, doc.out / "performance_profiles.png"), "performance profiles")


def _langevin(doc: ReportDocument, sw: _Sweep):
    """How much of a Langevin actor step is noise, per grid point (train.csv's
    ``langevin_noise_ratio``: RMS of the noise term over RMS of the drift term)."""
    import csv

    rows = []
    for (c, e, g), runs in sw.scored.items():
        medians, lasts = [], []
        for r in runs:
            path = r.run_dir / "train.csv"
            try:
                with open(path, newline="") as f:
                    vals = [float(row["langevin_noise_ratio"]) for row in csv.DictReader(f)
                            if row.get("langevin_noise_ratio")]
            except (OSError, KeyError, ValueError):
                vals = []
            if vals:
                medians.append(float(np.median(vals)))
                lasts.append(vals[-1])
        if medians:
            rows.append({"config": c, "env": e, "grid_name": g,
                         "ratio_median": float(np.mean(medians)),
                         "ratio_last": float(np.mean(lasts)), "seeds": len(medians)})
    if not rows:
        return
    doc.heading(2, "Langevin noise against drift")
    doc.text("For the Langevin (TD3-ALD) actor: RMS of the noise term √(2η) C^(−1/2) ξ over "
             "RMS of the drift term η C⁻¹ g̃ of each logged actor step (train.csv "
             "`langevin_noise_ratio`); `ratio_median` is the median over a run's log rows, "
             "`ratio_last` the last row, both averaged over seeds. Far above 1 the actor "
             "step is a random walk; far below 1 it is plain RMSProp, whatever β is.")
    rows.sort(key=lambda r: (sw.configs.index(r["config"]), sw.envs.index(r["env"]),
                             sw.grid_points[r["config"]].index(r["grid_name"])))
    doc.table("langevin_noise_ratio", ["config", "env", "grid_name", "ratio_median",
                                       "ratio_last", "seeds"], rows)


# --------------------------------------------------------------------------- entry points


def write_report(sweep_dir: str | os.PathLike, out: str | os.PathLike | None = None,
                 last_k: int = 5, smoothing: int = 1,
                 compare: Sequence[tuple[str, str]] | None = None) -> Path:
    """Write the report of a sweep directory; returns the path of ``report.md``.

    Args:
        sweep_dir: a directory written by ``pglab sweep`` (holding ``plan.json``).
        out: report directory (default ``SWEEP_DIR/report``); receives ``report.md``,
            ``report.html`` (self-contained: PNGs as data URIs), the PNGs and one CSV per
            table. Nothing else is written, and nothing into the run directories.
        last_k: evaluations averaged into a run's final score.
        smoothing: trailing moving average (in evaluations) of the plotted curves; 1 = none.
        compare: (X, Y) configuration pairs for the probability of improvement P(X > Y);
            None: every pair, later vs earlier in plan order.

    Raises:
        ValueError: not a sweep directory, a bad ``plan.json`` (the message names the key),
            or ``last_k`` / ``smoothing`` < 1.

    References:
        Agarwal et al., "Deep RL at the Edge of the Statistical Precipice", NeurIPS 2021.
    """
    for name, v in (("last_k", last_k), ("smoothing", smoothing)):
        if int(v) != v or v < 1:
            raise ValueError(f"{name} must be an integer ≥ 1, got {v!r}")
    sweep_dir = Path(sweep_dir)
    plan = load_plan(sweep_dir)
    out = sweep_dir / "report" if out is None else Path(out)
    out.mkdir(parents=True, exist_ok=True)
    sw = _Sweep(plan, load_runs(sweep_dir, plan), int(last_k))
    for x, y in compare or ():
        for name in (x, y):
            if name not in sw.configs:
                raise ValueError(f"--compare: {name!r} is not a configuration of this sweep "
                                 f"(configurations: {', '.join(sw.configs)})")
    doc = ReportDocument(out)
    env_slugs = _Slugs()
    _header(doc, sw, int(last_k), int(smoothing))
    _best_per_task(doc, sw, int(smoothing), env_slugs)
    _sensitivity(doc, sw, _Slugs())
    _across_tasks(doc, sw, int(smoothing), env_slugs)
    _aggregate(doc, sw)
    _improvement(doc, sw, None if compare is None else [tuple(p) for p in compare])
    _profiles(doc, sw)
    _langevin(doc, sw)
    atomic_write(out / "report.html", doc.html(f"Sweep report: {plan['name']}"))
    return atomic_write(out / "report.md", doc.markdown())


def report_command(sweep_dir: Path, out: Path | None, last_k: int, smoothing: int,
                   compare: Sequence[tuple[str, str]] | None = None) -> int:
    """``pglab report SWEEP_DIR``: write the report and say where it is.

    A ``ValueError`` (not a sweep directory, bad plan.json) propagates for the CLI to turn
    into its one-paragraph message and exit code 2.
    """
    md = write_report(sweep_dir, out, last_k=last_k, smoothing=smoothing, compare=compare)
    n_png = len(list(md.parent.glob("*.png")))
    print(f"report written to {md.parent}/ (report.md, report.html, {n_png} plots, CSV "
          f"tables)")
    return 0
