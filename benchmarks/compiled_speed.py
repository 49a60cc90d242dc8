"""Compiled PPO on ``jax:phys2d/CartPole-v1`` against the host-loop PPO on ``CartPole-v1``.

Issue 15 §4, first version: pglab's two on-policy loops at the same settings, 1 and 8
seeds (the 8 vmapped in one program by both loops), env steps per second:

- compiled: `pglab.training.compiled` (``--env jax:phys2d/CartPole-v1``): per chunk between
  evaluations one jitted loop over rollouts, the functional envs vmapped;
- host: `pglab.training.onpolicy` on gymnasium's numpy ``CartPole-v1`` (the host loop's
  default env, one jitted sampler call and one vector-env step per env step).

Settings: rl-baselines3-zoo's tuned PPO for CartPole-v1 (``--hyperparams zoo``: 8 envs ×
32 steps, 20 epochs of one 256-transition minibatch, λ 0.8, γ 0.98, lr 1e-3 annealed) on
both sides, one CPU (``cpu="one"``). ``phys2d/CartPole-v1`` is not the same task as
``CartPole-v1`` (README: its pole's mass × length differs); the rates compare loops, not
returns.

The rate is env steps per seed per second of a whole ``pglab.training.train`` call — every
rollout and update, the evaluations at step 0 and at the end (``--eval-episodes`` each)
and the final checkpoint — measured on a second run of the same spec in a fresh
directory, so that compiles (reported separately: the first run's extra time) are outside
it; process start and imports are outside both.

``--learn`` adds the learning check of issue 15 §3: compiled PPO, zoo settings and budget
(100 000 steps), on ``jax:phys2d/CartPole-v1``, 8 seeds vmapped; it prints each seed's final
evaluation (10 episodes) and whether all reach ≥ 475.

``--epochs 1`` shows the other end: one pass per rollout instead of the zoo's 20, so
collection, which is what the compiled loop speeds up, is a larger share of the work.

    python benchmarks/compiled_speed.py [--steps 16384] [--seeds 1 8] [--epochs E] [--learn]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from pathlib import Path


import pglab
from pglab.settings import build_run_spec
from pglab.training import train


def zoo_spec(env: str, out: Path, steps: int, seeds: int, eval_episodes: int,
             epochs: int | None = None):
    config = {} if epochs is None else {"epochs": epochs}
    spec = build_run_spec("ppo", "CartPole-v1", out=out, steps=steps,
                          seeds=tuple(range(seeds)), hyperparams="zoo", config=config,
                          eval_every=steps, eval_episodes=eval_episodes, cpu="one")
    return dataclasses.replace(spec, env_id=env)


def timed(env: str, steps: int, seeds: int, eval_episodes: int, root: Path,
          epochs: int | None = None) -> dict:
    """(first run's seconds, second run's seconds) of one spec, and the rate."""
    out = []
    for name in ("first", "second"):
        spec = zoo_spec(env, root / f"{env.replace('/', '_')}-{seeds}-{name}", steps, seeds,
                        eval_episodes, epochs)
        t0 = time.perf_counter()
        train(spec, quiet=True)
        out.append(time.perf_counter() - t0)
    steps_done = spec.agent.batch_size * -(-steps // spec.agent.batch_size)
    return {"env": env, "seeds": seeds, "epochs": spec.agent.epochs,
            "steps_per_seed": steps_done,
            "first_s": round(out[0], 2), "second_s": round(out[1], 2),
            "compile_s": round(out[0] - out[1], 2),
            "steps_per_s_per_seed": round(steps_done / out[1]),
            "steps_per_s_all_seeds": round(seeds * steps_done / out[1])}


def learn(root: Path, seeds: int) -> dict:
    spec = zoo_spec("jax:phys2d/CartPole-v1", root / "learn", 100_000, seeds, 10)
    spec = dataclasses.replace(spec, loop=dataclasses.replace(spec.loop, eval_every=10_000))
    t0 = time.perf_counter()
    summaries = train(spec, quiet=True)
    final = [s["final_return_mean"] for s in summaries]
    return {"learn_env": spec.env_id, "seeds": seeds, "steps": spec.loop.steps,
            "final_return_mean": final, "min": min(final), "all_at_least_475":
            bool(min(final) >= 475), "wall_s": round(time.perf_counter() - t0, 1)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=16_384, help="env steps per seed")
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 8])
    p.add_argument("--eval-episodes", type=int, default=2)
    p.add_argument("--epochs", type=int, default=None,
                   help="override the zoo's 20 epochs per rollout (1: collection-bound)")
    p.add_argument("--learn", action="store_true", help="also run the learning check")
    p.add_argument("--skip-host", action="store_true")
    args = p.parse_args()
    pglab.configure_cpu()  # what `pglab train` runs with, before JAX starts
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        results = []
        for seeds in args.seeds:
            envs = ["jax:phys2d/CartPole-v1"] + ([] if args.skip_host else ["CartPole-v1"])
            for env in envs:
                r = timed(env, args.steps, seeds, args.eval_episodes, root, args.epochs)
                print(json.dumps(r), flush=True)
                results.append(r)
            if not args.skip_host:
                c, h = results[-2], results[-1]
                print(f"seeds {seeds}: compiled / host = "
                      f"{c['steps_per_s_per_seed'] / h['steps_per_s_per_seed']:.1f}x",
                      flush=True)
        if args.learn:
            print(json.dumps(learn(root, 8)), flush=True)


if __name__ == "__main__":
    main()
