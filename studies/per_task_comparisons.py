"""The report's three comparisons, task by task: each pair's per-task probability of
improvement with a two-sided Mann–Whitney U test over the 5 × 5 seed pairs.

    python studies/per_task_comparisons.py results/td3_ald_reduced [d:a e:b c:a]

Reads the report's runs.csv (final score = mean of the last 3 evaluations) and prints a
markdown table. The report's own probability of improvement averages these per-task values
over tasks, with a stratified-bootstrap interval; this table shows where an average near ½
hides a per-task difference. With 5 seeds against 5 the exact test's smallest two-sided
p-value is 2/252 ≈ 0.008, and nine tests are run, so a per-task p below 0.05 is a lead, not
a finding (Bonferroni over the nine needs p < 0.0056, below what even complete separation
of 5 against 5 gives).
"""

from __future__ import annotations

import csv
import sys
from collections import defaultdict
from pathlib import Path

from scipy.stats import mannwhitneyu


def main(report_dir: str, pairs: list[str]) -> None:
    scores: dict[tuple[str, str], list[float]] = defaultdict(list)
    envs: list[str] = []
    for row in csv.DictReader(open(Path(report_dir) / "runs.csv")):
        if row["final_score"]:
            scores[row["config"], row["env"]].append(float(row["final_score"]))
            if row["env"] not in envs:
                envs.append(row["env"])
    print("| x vs y | env | x final (mean) | y final (mean) | P(x > y) | Mann–Whitney p (two-sided) |")
    print("|---|---|---|---|---|---|")
    for pair in pairs:
        x, y = pair.split(":")
        for env in envs:
            a, b = scores[x, env], scores[y, env]
            if not a or not b:
                continue
            u = mannwhitneyu(a, b, alternative="two-sided", method="exact")
            p_imp = u.statistic / (len(a) * len(b))   # ties count ½, as rliable
            print(f"| {x} vs {y} | {env} | {sum(a) / len(a):.0f} | {sum(b) / len(b):.0f} | "
                  f"{p_imp:.2f} | {u.pvalue:.3f} |")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:] or ["d:a", "e:b", "c:a"])
