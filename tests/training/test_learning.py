"""Learning tests: the agents solve Pendulum-v1 within a CI budget (return thresholds).

A random policy scores about −1200 to −1500 on Pendulum; −400 is well on the way to the
solved ≈ −150. Settings: (64, 64) networks, 1000 warm-up steps, otherwise the algorithms'
defaults. Seeds 0 and 1 train together (one vmapped batch, as `pglab train --seeds 0 1`),
and both must pass: no chosen seed. Measured here (2026-12-18), best evaluation within 10k
steps, seeds 0 / 1: TD3 −153 / −254, TD3-ALD (β = 1e-4, no action noise) −145 / −246,
SAC −169 / −211; every one was above −400 by step 7.5k and below −400 at step 2.5k.
"""

import csv
import dataclasses

import pytest

from pglab.agents import agent_config
from pglab.training.offpolicy import train
from pglab.training.spec import LoopConfig, RunSpec

LOOP = LoopConfig(steps=10_000, learning_starts=1_000, eval_every=2_500, eval_episodes=5,
                  log_every=2_500)


def best_returns(out, seeds):
    best = []
    for s in seeds:
        with open(out / f"seed={s}" / "eval.csv") as f:
            best.append(max(float(r["return_mean"]) for r in csv.DictReader(f)))
    return best


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["td3", "td3-ald", "sac"])
def test_agent_learns_pendulum(tmp_path, algo):
    cfg = dataclasses.replace(agent_config(algo), actor_hidden=(64, 64),
                              critic_hidden=(64, 64))
    train(RunSpec(algo, "Pendulum-v1", (0, 1), tmp_path, cfg, LOOP, seed_dirs=True),
          quiet=True)
    best = best_returns(tmp_path, (0, 1))
    assert min(best) > -400, best
