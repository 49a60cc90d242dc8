# The reduced TD3-ALD study (issue 14): the paper's five configurations, each at the one
# grid point the pilot chose (studies/td3_ald_reduced_pilot.yaml, rule stated there;
# applied by studies/select_pilot_points.py to the pilot's report), on three MuJoCo tasks,
# the paper's five seeds and evaluation protocol, 200 000 steps per run.
#
#   pglab sweep studies/td3_ald_reduced.yaml --backend process --workers 2 --max-lanes 5
#   pglab report sweeps/td3_ald_reduced --compare d:a e:b c:a --last-k 3
#
# Budget: 5 configurations × 3 tasks × 5 seeds × 200 000 = 15M env steps, plus the
# pilot's 8.4M: 23.4M, over the issue's ≈ 20M by the pilot's overshoot (see its file).
# Each configuration × task trains its five seeds as one vmapped program (--max-lanes 5),
# two such programs at once on the two cores (--workers 2).
#
# Every setting not listed here is the presets' (pglab.agents.PRESETS) and is stated, with
# its source, in the pilot's file; the two files share them.
name: td3_ald_reduced
envs: [Hopper-v5, Walker2d-v5, HalfCheetah-v5]
seeds: [0, 1, 2, 3, 4]
steps: 200000
evaluation: {every: 10000, episodes: 10}
settings:
  anneal_r: 0.25
  learning_starts: 100
  random_steps: 0
  buffer_size: 1000000
# Chosen points (pilot report: results/td3_ald_reduced_pilot/, studies/select_pilot_points.py):
#   a σ = 0.01 (0.388) · b δ = 0.3 (0.357) · c β = 1e-4 (0.326) · d β = 1e-4, σ = 0.01 (0.401)
#   · e β = 1e-7, δ = 0.5 (0.377)   (mean normalised score over Hopper and HalfCheetah)
# Each is a one-value grid, so run directories name the point.
configs:
  a:
    algo: td3
    preset: a
    summary: TD3 + Gaussian action noise (RMSProp actor)
    grid:
      exploration_sigma: [0.01]
  b:
    algo: td3
    preset: b
    summary: TD3 + adaptive parameter noise (RMSProp actor), σ₀ = δ
    grid:
      param_noise_target: [0.3]
  c:
    algo: td3-ald
    preset: c
    summary: TD3-ALD without exploration noise
    grid:
      beta: [1.0e-4]
  d:
    algo: td3-ald
    preset: d
    summary: TD3-ALD + Gaussian action noise
    grid:
      beta: [1.0e-4]
      exploration_sigma: [0.01]
  e:
    algo: td3-ald
    preset: e
    summary: TD3-ALD + adaptive parameter noise, σ₀ = δ
    grid:
      beta: [1.0e-7]
      param_noise_target: [0.5]
