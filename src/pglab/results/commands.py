"""`pglab report`: the report of a sweep directory."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import tyro


@dataclass(frozen=True)
class Report:
    """Write report.md, a self-contained report.html, plots and CSV tables for a sweep."""

    sweep_dir: tyro.conf.Positional[Path]
    """A directory written by pglab sweep (the one holding plan.json) or pglab tune (the
    one holding tune.json)."""
    out: Path | None = None
    """Where to write the report (default SWEEP_DIR/report/)."""
    last_k: int = 5
    """Final score of a run: the mean of its last k evaluations."""
    smoothing: int = 1
    """Moving average over this many evaluations in the learning-curve plots."""
    compare: tuple[str, ...] = ()
    """Pairs X:Y for the probability of improvement P(X > Y), e.g. d:a e:b c:a (default:
    every pair of configurations, later vs earlier in plan order)."""


def report(cfg: Report) -> int:
    from pglab.results import theory_report
    from pglab.results.report import report_command
    from pglab.tune.study import is_tune_dir

    if is_tune_dir(cfg.sweep_dir):
        from pglab.tune.report import write_tune_report
        out = write_tune_report(cfg.sweep_dir, cfg.out).parent
        print(f"wrote {out / 'report.md'} and {out / 'report.html'}")
        return 0
    if theory_report.is_theory_sweep(cfg.sweep_dir):
        out = theory_report.write_theory_report(cfg.sweep_dir, cfg.out)
        print(f"wrote {out / 'report.md'} and {out / 'report.html'}")
        return 0
    pairs = []
    for item in cfg.compare:
        x, sep, y = item.partition(":")
        if not sep or not x or not y:
            raise ValueError(f"--compare takes pairs X:Y of configuration names, got {item!r}")
        pairs.append((x, y))
    return report_command(cfg.sweep_dir, cfg.out, cfg.last_k, cfg.smoothing,
                          pairs or None)
