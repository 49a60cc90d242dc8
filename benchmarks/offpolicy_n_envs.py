"""TD3 with several envs per seed (`LoopConfig.n_envs`): env steps/s and final return at equal
env steps, for n_envs 1, 4, 8 with gradient_steps = n_envs (one update per env step, as
with one env) and gradient_steps = 1 (one update per vector step: n_envs times fewer).

HalfCheetah-v5, TD3 as in `offpolicy_speed.py` (actor and critics (64, 64) tanh, batch 100,
10 000 uniformly random warm-up steps, TD3's defaults otherwise: Gaussian noise σ = 0.1,
policy delay 2), ``--seeds`` seeds vmapped in one process, ``--steps`` env steps per seed.
The return is the final evaluation (10 deterministic episodes seeded seed + 100, after the
last step), mean ± std over seeds.
The rate is env steps per second per seed over the steps after the warm-up (between the
train.csv rows at ``learning_starts`` and at the end, so the evaluations at 0 and at the
end fall outside it), updates included; each configuration first trains a short untimed
run in the same process, so its programs are compiled before the timed one starts.

    taskset -c 1 nice -n 10 .venv/bin/python benchmarks/offpolicy_n_envs.py --out DIR

Finished runs are skipped (a second invocation only prints the table; its rates are those
the runs recorded).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

ENV_ID = "HalfCheetah-v5"
HIDDEN = (64, 64)
BATCH = 100
CONFIGS = ((1, 1), (4, 4), (4, 1), (8, 8), (8, 1))   # (n_envs, gradient_steps)


def spec(out: Path, steps: int, seeds: tuple[int, ...], n_envs: int, gradient_steps: int,
         **loop_fields):
    from pglab.agents import agent_config
    from pglab.training.spec import LoopConfig, RunSpec

    loop = LoopConfig(steps=steps, n_envs=n_envs, gradient_steps=gradient_steps,
                      eval_every=steps, log_every=1000, **loop_fields)
    agent = dataclasses.replace(agent_config("td3"), actor_hidden=HIDDEN, critic_hidden=HIDDEN,
                                activation="tanh", batch_size=BATCH)
    return RunSpec(algo="td3", env_id=ENV_ID, seeds=seeds, out=out, agent=agent, loop=loop,
                   cpu="none")


def compile_first(seeds: tuple[int, ...], n_envs: int, g: int) -> None:
    """A short run with the timed run's programs and shapes: warm-up, then both parities of
    TD3's policy delay (gradient_steps 1 alternates a critic-only and a full update)."""
    from pglab.training.offpolicy import train

    with tempfile.TemporaryDirectory() as tmp:
        train(spec(Path(tmp), 8 * n_envs, seeds, n_envs, g, learning_starts=4 * n_envs,
                   eval_episodes=1, max_episode_steps=20), quiet=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="directory of the runs")
    parser.add_argument("--steps", type=int, default=30_000, help="env steps per seed")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    args = parser.parse_args()
    from pglab.training.offpolicy import train

    seeds = tuple(args.seeds)
    rows = []
    for n_envs, g in CONFIGS:
        s = spec(args.out / f"n_envs={n_envs}-gradient_steps={g}", args.steps, seeds, n_envs, g)
        dirs = [s.out / f"seed={seed}" for seed in seeds] if len(seeds) > 1 else [s.out]
        if not all((d / "done.json").exists() for d in dirs):
            compile_first(seeds, n_envs, g)
            print(f"n_envs={n_envs} gradient_steps={g}: training", flush=True)
            t0 = time.perf_counter()
            train(s, quiet=True)
            print(f"  {time.perf_counter() - t0:.0f} s", flush=True)
        done = [json.loads((d / "done.json").read_text()) for d in dirs]
        train_rows = list(csv.DictReader((dirs[0] / "train.csv").open()))
        wall = {int(r["step"]): float(r["wall_time"]) for r in train_rows}
        ls = s.loop.learning_starts
        rate = (args.steps - ls) / (wall[args.steps] - wall[ls])
        finals = np.array([d["final_return_mean"] for d in done])
        rows.append((n_envs, g, g / n_envs, done[0]["update_count"], rate, finals))
    print(f"\n{ENV_ID}, TD3 {HIDDEN} tanh, batch {BATCH}, {args.steps} env steps per seed "
          f"(warm-up {s.loop.learning_starts}), seeds {', '.join(map(str, seeds))} in one "
          f"process; os.cpu_count()={os.cpu_count()}, load average "
          f"{os.getloadavg()[0]:.1f}\n")
    print("| n_envs | gradient_steps | updates per env step | updates per seed | "
          "env steps/s per seed (after warm-up) | final return, mean ± std | per seed |")
    print("|---|---|---|---|---|---|---|")
    for n_envs, g, utd, updates, rate, finals in rows:
        print(f"| {n_envs} | {g} | {utd:g} | {updates:,} | {rate:,.0f} | "
              f"{finals.mean():.0f} ± {finals.std():.0f} | "
              f"{', '.join(f'{x:.0f}' for x in finals)} |")


if __name__ == "__main__":
    main()
