"""The pilot's selection rule (studies/td3_ald_reduced_pilot.yaml), applied to its report.

    pglab report sweeps/td3_ald_reduced_pilot --last-k 3
    python studies/select_pilot_points.py sweeps/td3_ald_reduced_pilot/report

Reads the report's grid_points_across_tasks.csv (per grid point: the mean over the two
tasks of the per-task mean normalised final score, final = mean of the last 3
evaluations, normalised per task by the lowest and highest final score of all pilot runs)
and prints, for each of the paper's configurations (a)–(e), the grid point with the best
score among the pilot configurations of that preset (d = d.beta ∪ d.sigma, e = e.beta ∪
e.delta; ties: the earlier row). The warm-up variants are printed for the record, not
selected.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

GROUPS = {"a": ["a"], "b": ["b"], "c": ["c"], "d": ["d.beta", "d.sigma"],
          "e": ["e.beta", "e.delta"]}
RECORD = ["a.warmup", "c.warmup"]


def main(report_dir: str) -> None:
    rows = list(csv.DictReader(open(Path(report_dir) / "grid_points_across_tasks.csv")))
    for row in rows:
        row["score"] = float(row["normalised_score"]) if row["normalised_score"] else None
    print("| configuration | chosen grid point (pilot config) | normalised score |")
    print("|---|---|---|")
    for name, members in GROUPS.items():
        cands = [r for r in rows if r["config"] in members and r["score"] is not None]
        best = max(cands, key=lambda r: r["score"]) if cands else None  # max keeps the first
        if best is None:
            print(f"| {name} | (no complete point) | |")
        else:
            print(f"| {name} | {best['grid_name']} ({best['config']}) | {best['score']:.3f} |")
    for name in RECORD:
        for r in rows:
            if r["config"] == name:
                print(f"| {name} (not selected) | {r['grid_name']} | {r['score']:.3f} |")


if __name__ == "__main__":
    main(sys.argv[1])
