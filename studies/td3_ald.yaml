# The TD3-ALD paper's protocol (Kamalaruban, Tekin, Rolland, Cevher, "Reinforcement
# Learning with Langevin Dynamics"): five configurations on six MuJoCo tasks, 2M steps,
# evaluation every 10 000 steps over 10 noiseless episodes, five seeds shared by every
# configuration, and the paper's exploration grids.
#
#   pglab sweep studies/td3_ald.yaml --dry-run            # the full plan and its cost
#   pglab sweep studies/td3_ald.yaml --scale 0.005        # a laptop-sized run
#   pglab report sweeps/td3_ald-scale0.005
#
# The presets carry the shared settings ((64, 64) tanh actor and critics, critic Adam 1e-3,
# τ = 0.001, RMSProp actor for (a)/(b), Langevin actor for (c)–(e); see pglab.agents).
# Parameter noise (b, e) is gridded over its target action-space distance δ, the quantity
# Plappert et al.'s adaptation holds the noise at (σ₀ = δ).
name: td3_ald
envs: [Walker2d-v5, Hopper-v5, Reacher-v5, HalfCheetah-v5, Swimmer-v5, Ant-v5]
seeds: [0, 1, 2, 3, 4]
steps: 2000000
evaluation: {every: 10000, episodes: 10}
settings:
  anneal_r: 0.25              # β_t = β · t^(−r)
configs:
  a:
    algo: td3
    preset: a
    summary: TD3 + Gaussian action noise (RMSProp actor)
    grid:
      exploration_sigma: [0.01, 0.1, 0.2, 0.3, 0.4, 0.5, 1.0]
  b:
    algo: td3
    preset: b
    summary: TD3 + adaptive parameter noise (RMSProp actor)
    grid:
      param_noise_target: [0.01, 0.1, 0.2, 0.3, 0.4, 0.5, 1.0]
  c:
    algo: td3-ald
    preset: c
    summary: TD3-ALD without exploration noise
    grid:
      beta: [1.0e-4, 1.0e-5, 1.0e-6, 1.0e-7, 1.0e-8, 1.0e-9, 1.0e-10]
  d:
    algo: td3-ald
    preset: d
    summary: TD3-ALD + Gaussian action noise
    grid:
      beta: [1.0e-4, 1.0e-5, 1.0e-6, 1.0e-7, 1.0e-8, 1.0e-9, 1.0e-10]
      exploration_sigma: [0.001, 0.005, 0.01, 0.05, 0.1, 0.5]
  e:
    algo: td3-ald
    preset: e
    summary: TD3-ALD + adaptive parameter noise
    grid:
      beta: [1.0e-4, 1.0e-5, 1.0e-6, 1.0e-7, 1.0e-8, 1.0e-9, 1.0e-10]
      param_noise_target: [0.001, 0.005, 0.01, 0.05, 0.1, 0.5]
