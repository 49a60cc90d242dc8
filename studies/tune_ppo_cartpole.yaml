# Hyperparameter search with Optuna (`pglab tune`, pip install 'pglab[tune]'): PPO on
# CartPole-v1, four fields searched, two seeds per trial trained as one vmapped batch.
#
#   pglab tune studies/tune_ppo_cartpole.yaml --trials 20            # → tunes/ppo_cartpole
#   pglab tune studies/tune_ppo_cartpole.yaml --trials 20 --workers 2
#   pglab report tunes/ppo_cartpole
#
# The format is a sweep spec's (pglab/runner/spec.py) with one configuration and no grid,
# plus search, objective and pruning (pglab/tune/spec.py). Each trial costs what
# `pglab train --algo ppo --env CartPole-v1 --steps 30000 --seeds 0 1` costs: about 25 s of
# CPU here, compiling included (every trial's settings compile their own programs); the
# first two trials of the TPE sampler (--seed 0) scored 500 and 496.
name: ppo_cartpole
envs: [CartPole-v1]
seeds: [0, 1]
steps: 30000
evaluation: {every: 3000, episodes: 5}
settings: {n_envs: 4}
configs:
  ppo:
    algo: ppo
    settings: {epochs: 4}
search:
  lr: {type: float, low: 1.0e-4, high: 3.0e-3, log: true}
  n_steps: {type: categorical, choices: [64, 128, 256]}
  gae_lambda: {type: float, low: 0.8, high: 1.0}
  entropy_coef: {type: float, low: 0.0, high: 0.02}
objective: {last_k: 3}                    # mean of each seed's last 3 evaluations
pruning: {startup_trials: 5}              # --pruner median prunes from the 6th trial on
