"""`pglab report TUNE_DIR`: the study of a tune directory as report.md, report.html, PNGs
and CSVs under ``TUNE_DIR/report/``.

* ``best_trial.json``: the best complete trial's number, value, parameters, per-env scores
  and the resolved config (``config.json``'s agent and loop) of its runs on each env;
* ``trials.csv``: one row per trial: number, state, value, each parameter, the evaluations
  reported, the last reported step, start, duration, its directory and any error;
* Optuna's own matplotlib figures (`optuna.visualization.matplotlib`): the optimisation
  history, the parameter importances (Optuna's default evaluator, PED-ANOVA), one slice
  plot of the value against every parameter, and the intermediate values (what pruning
  saw); a figure Optuna cannot draw yet (e.g. importances with fewer than two complete
  trials) is named in the report with Optuna's reason.
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path
from typing import Any

from pglab.io import atomic_write
from pglab.plotting import save_figure
from pglab.tune.study import (default_storage, read_tune_json, require_optuna, trial_dir)

__all__ = ["write_tune_report", "trial_rows", "best_trial_record", "FIGURES"]

FIGURES = (("optimization_history", "plot_optimization_history", "Optimisation history"),
           ("param_importances", "plot_param_importances", "Parameter importances"),
           ("slice", "plot_slice", "Value against each parameter (slice plot)"),
           ("intermediate_values", "plot_intermediate_values",
            "Reported values per trial (what the pruner compares)"))


def load_tune_study(tune_dir: Path) -> Any:
    """The Optuna study of ``tune_dir``: in its study.db, or in the storage its tune.json
    names (a URL whose password tune.json does not keep is read from
    ``PGLAB_TUNE_STORAGE``)."""
    optuna = require_optuna()
    meta = read_tune_json(tune_dir)
    url = meta["storage"] or default_storage(tune_dir)
    if "***" in url:
        url = os.environ.get("PGLAB_TUNE_STORAGE", "")
        if not url:
            raise ValueError(f"{tune_dir}'s study is in {meta['storage']}, whose password "
                             f"tune.json does not keep: set PGLAB_TUNE_STORAGE to the full URL")
    return optuna.load_study(study_name=meta["study_name"], storage=url)


def trial_rows(study: Any, tune_dir: Path) -> list[dict]:
    names = sorted({k for t in study.trials for k in t.params})
    rows = []
    for t in study.trials:
        duration = (t.datetime_complete - t.datetime_start).total_seconds() \
            if t.datetime_complete and t.datetime_start else None
        steps = sorted(t.intermediate_values)
        rows.append({"number": t.number, "state": t.state.name, "value": t.value,
                     **{f"param {k}": t.params.get(k) for k in names},
                     "evaluations reported": len(steps),
                     "last step": steps[-1] if steps else None,
                     "start": t.datetime_start.isoformat(timespec="seconds")
                     if t.datetime_start else None,
                     "duration_s": None if duration is None else round(duration, 1),
                     "dir": trial_dir(tune_dir, t.number).name,
                     "error": t.user_attrs.get("error")})
    return rows


def best_trial_record(study: Any, tune_dir: Path) -> dict | None:
    """The best complete trial, with the resolved config of its runs (None: none yet)."""
    optuna = require_optuna()
    if not any(t.state == optuna.trial.TrialState.COMPLETE for t in study.trials):
        return None
    best = study.best_trial
    d = trial_dir(tune_dir, best.number)
    configs = {}
    for cfg in sorted(d.glob("*/seed=*/config.json")):
        env = cfg.parent.parent.name
        if env not in configs:
            c = json.loads(cfg.read_text())
            configs[env] = {k: c.get(k) for k in ("algo", "preset", "hyperparams", "env_id",
                                                  "steps", "agent", "loop")}
    return {"number": best.number, "value": best.value, "params": best.params,
            "scores": best.user_attrs.get("scores"), "dir": d.name,
            "runs": sorted(str(p.parent.relative_to(tune_dir))
                           for p in d.glob("*/seed=*/config.json")),
            "config": configs}


def _plot(optuna: Any, function: str, study: Any, path: Path) -> Path:
    """Optuna's matplotlib figure ``function`` of ``study``, written to ``path``. Optuna
    switches pyplot to its own style; `matplotlib.rc_context` puts the process's back."""
    import matplotlib

    with matplotlib.rc_context(), warnings.catch_warnings():
        # The matplotlib backend of optuna.visualization is marked experimental.
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        axes = getattr(optuna.visualization.matplotlib, function)(study)
        first = axes.flat[0] if hasattr(axes, "flat") else axes
        return save_figure(first.figure, path)


def write_tune_report(tune_dir: str | os.PathLike, out: str | os.PathLike | None = None
                      ) -> Path:
    """Write the report of ``tune_dir`` to ``out`` (default TUNE_DIR/report/); returns it."""
    from pglab.results.report import ReportDocument

    optuna = require_optuna()
    tune_dir = Path(tune_dir)
    out = Path(out) if out is not None else tune_dir / "report"
    out.mkdir(parents=True, exist_ok=True)
    study = load_tune_study(tune_dir)
    doc = ReportDocument(out)
    doc.heading(1, f"Tune report: {study.study_name}")
    counts: dict[str, int] = {}
    for t in study.trials:
        counts[t.state.name.lower()] = counts.get(t.state.name.lower(), 0) + 1
    doc.text(f"{len(study.trials)} trials ({', '.join(f'{n} {s}' for s, n in counts.items())}"
             f"), maximising the objective of `{tune_dir / 'tune.yaml'}`.")
    best = best_trial_record(study, tune_dir)
    atomic_write(out / "best_trial.json", json.dumps(best, indent=2, default=str) + "\n")
    doc.heading(2, "Best trial")
    if best is None:
        doc.text("No trial has completed yet.")
    else:
        doc.text(f"Trial {best['number']} (`{best['dir']}/`): value {best['value']:.6g}. "
                 f"Its parameters, per-env scores and the resolved config of its runs are in "
                 f"[best_trial.json](best_trial.json).")
        doc.table("best_params", ["parameter", "value"],
                  [{"parameter": k, "value": v} for k, v in best["params"].items()])
    doc.heading(2, "Trials")
    rows = trial_rows(study, tune_dir)
    doc.table("trials", list(rows[0]) if rows else ["number", "state", "value"], rows)
    doc.heading(2, "Figures")
    for stem, function, title in FIGURES:
        try:
            path = _plot(optuna, function, study, out / f"{stem}.png")
        except (ValueError, RuntimeError, ZeroDivisionError) as e:
            doc.text(f"{title}: not drawn ({e}).")
            continue
        doc.heading(3, title)
        doc.image(path, title)
    atomic_write(out / "report.html", doc.html(f"Tune report: {study.study_name}"))
    return atomic_write(out / "report.md", doc.markdown())
