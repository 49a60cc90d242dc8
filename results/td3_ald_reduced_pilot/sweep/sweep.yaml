# Pilot of the reduced TD3-ALD study (issue 14): which grid point of each configuration
# (a)–(e) goes into the main runs (studies/td3_ald_reduced.yaml), and what a 10 000-step
# random warm-up does to (a) and (c).
#
#   pglab sweep studies/td3_ald_reduced_pilot.yaml --backend process --workers 1 --max-lanes 6
#   pglab report sweeps/td3_ald_reduced_pilot
#
# Selection rule, fixed before any pilot run finished: for each task, a grid point's score
# is the mean over its seeds of the mean of its last 3 evaluations; scores are normalised
# per task to [0, 1] by the lowest and highest score of all pilot points on that task; the
# chosen point of a configuration is the one with the best mean normalised score over the
# two tasks (ties: the earlier point in this file). The warm-up variants (a.warmup,
# c.warmup) are reported, not selected: the main runs keep the paper codebase's warm-up.
# `pglab report` applies the rule (results/selection.csv) and README/report.md record it.
#
# Grids: 3 values per axis, ends and middle of the paper's lists (the thinning of
# `--scale`: positions 0, ⌊(n−1)/2⌉, n−1). Two-axis configurations (d), (e) vary one axis
# at a time through the centre point (β = 1e-7, σ or δ = 0.01): 5 points each, not 9. With
# 21 points × 2 tasks × 2 seeds × 100 000 steps the pilot is 8.4M env steps, over the
# issue's 4M: 3 values per axis for five configurations cannot fit 4M at this length
# (even one axis at a time needs ≥ 19 points = 7.6M), and the grid and length were kept.
#
# Settings, each with its source (the paper is Kamalaruban, Tekin, Rolland, Cevher,
# "Reinforcement Learning with Langevin Dynamics"; "Baselines" is OpenAI Baselines' DDPG,
# the codebase the paper says it builds on; "TD3" is Fujimoto et al. 2018):
#   networks        (64, 64) tanh actor and twin critics — the paper (presets a–e).
#   actor LayerNorm on in all five configurations — identical non-exploration settings
#                   (paper); Baselines' --layer-norm defaults to on for every noise type.
#                   Critics have no LayerNorm (Baselines' critic has it; pglab's does not).
#   critic          Adam 1e-3, τ = 0.001 — the paper.
#   actor step η    1e-3 — not in the paper's main text; TD3's actor learning rate.
#   RMSProp γ, δ    0.99, 1e-8 inside the square root, accumulator from 0, no bias
#                   correction — pglab's choice (the paper is silent; Baselines' A2C uses
#                   0.99 / ε 1e-5, TF1's RMSProp 0.9 / ε 1e-10 with the accumulator from 1).
#   τ cadence       with the delayed actor, every 2nd critic update — TD3.
#   target noise    σ̃ = 0.2, c = 0.5, policy delay 2 — TD3 (the paper: "TD3's").
#   update cadence  1 update per env step, batch 100 — TD3 (Baselines: 50 updates per 100
#                   steps, batch 64).
#   warm-up         none: the policy acts from the first step and training starts once the
#                   buffer holds a batch (random_steps 0, learning_starts 100) — the paper
#                   mentions no warm-up and Baselines has none. Alternative measured here:
#                   10 000 uniformly random steps (TD3's HalfCheetah/Ant setting).
#   observations    not normalised — TD3 (Baselines normalises them; the paper is silent).
#   replay          1M transitions — TD3 and Baselines.
#   annealing       β_t = β t^(−0.25) — the paper.
#   parameter noise σ₀ = δ, adapted every 50 steps by α = 1.01 — Baselines'
#                   adaptive-param_δ and Plappert et al.
#   envs            Hopper-v5, HalfCheetah-v5 (the paper used v2; v5 models and rewards
#                   differ slightly, so returns are not comparable with the paper's).
#   evaluation      every 10 000 steps, 10 noiseless episodes — the paper.
name: td3_ald_reduced_pilot
envs: [Hopper-v5, HalfCheetah-v5]
seeds: [0, 1]
steps: 100000
evaluation: {every: 10000, episodes: 10}
settings:
  anneal_r: 0.25
  learning_starts: 100
  random_steps: 0
  buffer_size: 1000000
configs:
  a:
    algo: td3
    preset: a
    summary: TD3 + Gaussian action noise (RMSProp actor)
    grid:
      exploration_sigma: [0.01, 0.3, 1.0]
  b:
    algo: td3
    preset: b
    summary: TD3 + adaptive parameter noise (RMSProp actor), σ₀ = δ
    grid:
      param_noise_target: [0.01, 0.3, 1.0]
  c:
    algo: td3-ald
    preset: c
    summary: TD3-ALD without exploration noise
    grid:
      beta: [1.0e-4, 1.0e-7, 1.0e-10]
  d.beta:
    algo: td3-ald
    preset: d
    summary: TD3-ALD + Gaussian action noise, β axis at σ = 0.01
    grid:
      beta: [1.0e-4, 1.0e-7, 1.0e-10]
      exploration_sigma: [0.01]
  d.sigma:
    algo: td3-ald
    preset: d
    summary: TD3-ALD + Gaussian action noise, σ axis at β = 1e-7
    grid:
      beta: [1.0e-7]
      exploration_sigma: [0.001, 0.5]
  e.beta:
    algo: td3-ald
    preset: e
    summary: TD3-ALD + adaptive parameter noise, β axis at δ = 0.01
    grid:
      beta: [1.0e-4, 1.0e-7, 1.0e-10]
      param_noise_target: [0.01]
  e.delta:
    algo: td3-ald
    preset: e
    summary: TD3-ALD + adaptive parameter noise, δ axis at β = 1e-7
    grid:
      beta: [1.0e-7]
      param_noise_target: [0.001, 0.5]
  a.warmup:
    algo: td3
    preset: a
    summary: (a) at its centre point with a 10 000-step random warm-up
    settings: {learning_starts: 10000, random_steps: 10000}
    grid:
      exploration_sigma: [0.3]
  c.warmup:
    algo: td3-ald
    preset: c
    summary: (c) at its centre point with a 10 000-step random warm-up
    settings: {learning_starts: 10000, random_steps: 10000}
    grid:
      beta: [1.0e-7]
