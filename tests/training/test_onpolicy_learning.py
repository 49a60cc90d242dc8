"""Learning tests of the on-policy agents: return thresholds within CI-sized budgets.

Seed 0 with the defaults of each algorithm except where a row says otherwise; the budgets
are about 1.5× what these runs needed here (CartPole: TRPO solved it by 10k steps on seeds
0–2, PPO with the rl-zoo CartPole settings by 10–30k; InvertedPendulum: both at 1000 by 25k).
"""

import csv
import dataclasses

import pytest

from pglab.agents import agent_config
from pglab.training import train
from pglab.training.spec import OnPolicyLoopConfig, RunSpec

# rl-baselines3-zoo's CartPole-v1 PPO settings (the MuJoCo defaults are tuned for 1M steps).
PPO_CARTPOLE = dict(n_envs=8, n_steps=32, minibatch_size=256, gae_lambda=0.8, gamma=0.98,
                    epochs=20, lr=1e-3)


def run(tmp_path, algo, env, steps, eval_every, **changes):
    cfg = dataclasses.replace(agent_config(algo), **changes)
    loop = OnPolicyLoopConfig(steps=steps, eval_every=eval_every, eval_episodes=5)
    train(RunSpec(algo=algo, env_id=env, seeds=(0,), out=tmp_path / algo, agent=cfg,
                  loop=loop), quiet=True)
    with open(tmp_path / algo / "eval.csv") as f:
        return [float(r["return_mean"]) for r in csv.DictReader(f)]


@pytest.mark.slow
@pytest.mark.parametrize("algo,changes", [("trpo", {}), ("ppo", PPO_CARTPOLE)])
def test_ppo_and_trpo_solve_cartpole(tmp_path, algo, changes):
    returns = run(tmp_path, algo, "CartPole-v1", 30_000, 5_000, **changes)
    assert max(returns) >= 475, returns


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["ppo", "trpo"])
def test_ppo_and_trpo_balance_the_inverted_pendulum(tmp_path, algo):
    returns = run(tmp_path, algo, "InvertedPendulum-v5", 36_000, 12_000)
    assert returns[0] < 200 and max(returns) >= 900, returns


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["reinforce", "a2c"])
def test_reinforce_and_a2c_improve_on_cartpole(tmp_path, algo):
    returns = run(tmp_path, algo, "CartPole-v1", 30_000, 10_000)
    assert max(returns[1:]) >= max(200.0, 2 * returns[0]), returns
