"""PPO with the tuned settings (``--hyperparams zoo``) against PPO's defaults, same seeds.

Two classic-control tasks, each at one step budget for both configurations, 3 seeds trained
together per configuration; the number reported is each seed's final evaluation (10
deterministic episodes seeded seed + 100, after the last rollout), mean ± std over seeds.
The budgets are multiples of every rollout size involved (2048 for the defaults; 8 × 32 on
CartPole and 16 × 256 on Acrobot for the tuned settings), so both configurations train on
exactly the same number of env steps. The zoo tuned CartPole for 1e5 steps and Acrobot for
1e6; Acrobot gets 65 536 here, to keep the check short.

    taskset -c 1 nice -n 10 .venv/bin/python benchmarks/tuned_settings.py --out runs/tuned

Each run is one `pglab train` command, printed before it starts; finished runs are skipped,
so a second invocation only prints the table.
"""

from __future__ import annotations

import argparse
import csv
import json
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np

TASKS = (("CartPole-v1", 98_304), ("Acrobot-v1", 65_536))
CONFIGS = (("defaults", []), ("zoo", ["--hyperparams", "zoo"]))
SEEDS = (0, 1, 2)


def command(env: str, steps: int, extra: list[str], out: Path) -> list[str]:
    return ["pglab", "train", "--algo", "ppo", "--env", env, *extra, "--steps", str(steps),
            "--seeds", *map(str, SEEDS), "--eval-every", str(steps // 4), "--eval-episodes",
            "10", "--cpu", "one", "--quiet", "--out", str(out)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="directory of the runs")
    args = parser.parse_args()
    rows = []
    for env, steps in TASKS:
        for label, extra in CONFIGS:
            out = args.out / f"{env}-{label}"
            cmd = command(env, steps, extra, out)
            print("$", shlex.join(cmd), flush=True)
            subprocess.run([sys.executable, "-m", "pglab.cli", *cmd[1:]], check=True)
            done = [json.loads((out / f"seed={s}" / "done.json").read_text()) for s in SEEDS]
            finals = np.array([d["final_return_mean"] for d in done])
            curves = np.array([[float(r["return_mean"]) for r in csv.DictReader(
                (out / f"seed={s}" / "eval.csv").open())] for s in SEEDS])
            rows.append((env, label, done[0]["step"], finals, curves.mean(axis=0),
                         max(d["wall_time"] for d in done)))
    print("\n| task | settings | env steps | final eval return, mean ± std (3 seeds) | "
          "seeds 0, 1, 2 | mean eval return at 0, ¼, ½, ¾ of the budget | wall time |")
    print("|---|---|---|---|---|---|---|")
    for env, label, step, finals, curve, wall in rows:
        print(f"| {env} | {label} | {step:,} | {finals.mean():.1f} ± {finals.std():.1f} | "
              f"{', '.join(f'{f:.1f}' for f in finals)} | "
              f"{', '.join(f'{c:.1f}' for c in curve[:-1])} | {wall / 60:.1f} min |")


if __name__ == "__main__":
    main()
