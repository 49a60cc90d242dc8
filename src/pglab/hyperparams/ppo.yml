# PPO: tuned settings per env, in pglab's field names (`pglab train --hyperparams zoo`).
#
# Source: rl-baselines3-zoo's hyperparams/ppo.yml, as released in rl-zoo3 2.9.2 (PyPI,
# 2026-10-26; read 2026-12-18). The entries used here are identical in the repository at
# commit 208b6fdf3a9aa24de44b2e068c6e5f6a07d97fcc.
#
# How the zoo's fields map (SB3's PPO defaults fill the fields an entry leaves out):
#   n_timesteps    -> steps (the budget the entry was tuned for; --steps overrides it)
#   n_envs, n_steps, gamma, gae_lambda, max_grad_norm -> the same names
#   batch_size     -> minibatch_size. Where it exceeds the rollout (n_steps x n_envs), SB3
#                     takes the whole rollout as its one minibatch, so that is what is here.
#   n_epochs       -> epochs;  ent_coef -> entropy_coef;  clip_range -> clip_eps
#   vf_coef        -> value_coef = 2 x vf_coef: SB3's value loss is the mean squared error,
#                     pglab's is half of it (baselines ppo2's), so the gradient is the same.
#   learning_rate  -> lr with lr_annealing: false; zoo's "lin_X" (X decayed linearly to 0
#                     over the run) -> lr X with lr_annealing: true, pglab's same decay.
#   clip_range "lin_X": pglab has no clip schedule; clip_eps X, constant (noted per entry).
#   normalize: true -> obs_normalization and reward_scaling (SB3's VecNormalize: running
#                     obs mean/std clipped to +-10, rewards over the running std of the
#                     discounted return, clipped to +-10, with the entry's gamma); entries
#                     without it train unnormalised, as SB3 does.
#   policy_kwargs  -> log_std_init; ortho_init -> orthogonal_init; activation_fn nn.ReLU ->
#                     activation: relu; net_arch dict(pi=..., vf=...) -> policy_hidden,
#                     value_hidden.
#   use_sde, sde_sample_freq: pglab has no generalized state-dependent exploration (gSDE);
#                     its policy is a Gaussian with a state-independent log std. Such
#                     entries are kept without it, and their log_std_init, which sets gSDE's
#                     noise-matrix scale there, is not carried over (pglab's 0 is kept).
#   policy: 'MlpPolicy' -> pglab's MLP policy and value networks (always separate, as SB3's).
#
# The MuJoCo entries were tuned on v4 (InvertedPendulum, InvertedDoublePendulum, Reacher
# on v2); they are applied unchanged to gymnasium's v5 tasks, not retuned.
# LunarLander is left out: pglab's envs do not include Box2D.

source: https://pypi.org/project/rl-zoo3/2.9.2/ (rl_zoo3/hyperparams/ppo.yml = https://github.com/DLR-RM/rl-baselines3-zoo/blob/208b6fdf3a9aa24de44b2e068c6e5f6a07d97fcc/hyperparams/ppo.yml for these entries)
date: "2026-10-26"

common:
  # SB3's PPO where pglab's PPO defaults differ (the rest match: n_envs 1, n_steps 2048,
  # minibatch 64, 10 epochs, Adam 3e-4 with eps 1e-5, gamma 0.99, lambda 0.95, clip 0.2,
  # no entropy bonus, gradient norm 0.5, orthogonal init, advantage normalisation, tanh
  # (64, 64) networks, log std 0).
  sb3: &sb3
    value_clipping: false     # SB3 clip_range_vf=None
    lr_annealing: false       # a constant learning rate unless the entry says lin_
    obs_normalization: false  # only with zoo's normalize: true
    reward_scaling: false
    value_coef: 1.0           # 2 x SB3's vf_coef 0.5

envs:
  # --- classic control ---
  CartPole-v1:  # "Tuned"
    <<: *sb3
    steps: 100000
    n_envs: 8
    n_steps: 32
    minibatch_size: 256
    gae_lambda: 0.8
    gamma: 0.98
    epochs: 20
    entropy_coef: 0.0
    lr: 0.001                 # zoo: lin_0.001
    lr_annealing: true
    clip_eps: 0.2             # zoo: lin_0.2 (decayed to 0); pglab keeps it constant

  Acrobot-v1:
    <<: *sb3
    obs_normalization: true   # zoo: normalize: true
    reward_scaling: true
    steps: 1000000
    n_envs: 16
    n_steps: 256
    gae_lambda: 0.94
    gamma: 0.99
    epochs: 4
    entropy_coef: 0.0

  MountainCar-v0:
    <<: *sb3
    obs_normalization: true   # zoo: normalize: true
    reward_scaling: true
    steps: 1000000
    n_envs: 16
    n_steps: 16
    gae_lambda: 0.98
    gamma: 0.99
    epochs: 4
    entropy_coef: 0.0

  MountainCarContinuous-v0:  # "Tuned" (with gSDE, which pglab lacks)
    <<: *sb3
    obs_normalization: true   # zoo: normalize: true
    reward_scaling: true
    steps: 20000
    n_envs: 1
    n_steps: 8
    minibatch_size: 8         # zoo: batch_size 256 > the 8-step rollout: SB3 uses all 8
    gamma: 0.9999
    lr: 7.77e-05
    entropy_coef: 0.00429
    clip_eps: 0.1
    epochs: 10
    gae_lambda: 0.9
    max_grad_norm: 5.0
    value_coef: 0.38          # 2 x vf_coef 0.19
    orthogonal_init: false    # policy_kwargs ortho_init=False
    # zoo: use_sde: True, log_std_init=-3.29 (gSDE's) -- not carried over

  Pendulum-v1:  # "Tuned" (with gSDE, which pglab lacks)
    <<: *sb3
    steps: 100000
    n_envs: 4
    n_steps: 1024
    gae_lambda: 0.95
    gamma: 0.9
    epochs: 10
    entropy_coef: 0.0
    lr: 0.001
    clip_eps: 0.2
    # zoo: use_sde: True, sde_sample_freq: 4 -- not carried over

  # --- MuJoCo ("Tuned": the zoo's 10 MuJoCo envs; Ant and Swimmer from its defaults) ---
  Ant-v5:  # zoo: Ant-v4 (its mujoco-defaults: normalize, 1e6 steps, SB3's defaults)
    <<: *sb3
    obs_normalization: true
    reward_scaling: true
    steps: 1000000

  Swimmer-v5:  # zoo: Swimmer-v4 ("tuned")
    <<: *sb3
    obs_normalization: true
    reward_scaling: true
    steps: 1000000
    gamma: 0.9999
    n_envs: 4
    n_steps: 1024
    minibatch_size: 256
    lr: 0.0006
    gae_lambda: 0.98

  HalfCheetah-v5:  # zoo: HalfCheetah-v4
    <<: *sb3
    obs_normalization: true
    reward_scaling: true
    n_envs: 1
    steps: 1000000
    minibatch_size: 64
    n_steps: 512
    gamma: 0.98
    lr: 2.0633e-05
    entropy_coef: 0.000401762
    clip_eps: 0.1
    epochs: 20
    gae_lambda: 0.92
    max_grad_norm: 0.8
    value_coef: 1.16192       # 2 x vf_coef 0.58096
    log_std_init: -2.0        # policy_kwargs
    orthogonal_init: false
    activation: relu
    policy_hidden: [256, 256]
    value_hidden: [256, 256]

  Hopper-v5:  # zoo: Hopper-v4
    <<: *sb3
    obs_normalization: true
    reward_scaling: true
    n_envs: 1
    steps: 1000000
    minibatch_size: 32
    n_steps: 512
    gamma: 0.999
    lr: 9.80828e-05
    entropy_coef: 0.00229519
    clip_eps: 0.2
    epochs: 5
    gae_lambda: 0.99
    max_grad_norm: 0.7
    value_coef: 1.671342      # 2 x vf_coef 0.835671
    log_std_init: -2.0        # policy_kwargs
    orthogonal_init: false
    activation: relu
    policy_hidden: [256, 256]
    value_hidden: [256, 256]

  Humanoid-v5:  # zoo: Humanoid-v4
    <<: *sb3
    obs_normalization: true
    reward_scaling: true
    n_envs: 1
    steps: 10000000
    minibatch_size: 256
    n_steps: 512
    gamma: 0.95
    lr: 3.56987e-05
    entropy_coef: 0.00238306
    clip_eps: 0.3
    epochs: 5
    gae_lambda: 0.9
    max_grad_norm: 2.0
    value_coef: 0.863784      # 2 x vf_coef 0.431892
    log_std_init: -2.0        # policy_kwargs
    orthogonal_init: false
    activation: relu
    policy_hidden: [256, 256]
    value_hidden: [256, 256]

  InvertedDoublePendulum-v5:  # zoo: InvertedDoublePendulum-v2
    <<: *sb3
    obs_normalization: true
    reward_scaling: true
    n_envs: 1
    steps: 1000000
    minibatch_size: 128       # zoo: batch_size 512 > the 128-step rollout: SB3 uses all 128
    n_steps: 128
    gamma: 0.98
    lr: 0.000155454
    entropy_coef: 1.05057e-06
    clip_eps: 0.4
    epochs: 10
    gae_lambda: 0.8
    max_grad_norm: 0.5
    value_coef: 1.391858      # 2 x vf_coef 0.695929

  InvertedPendulum-v5:  # zoo: InvertedPendulum-v2
    <<: *sb3
    obs_normalization: true
    reward_scaling: true
    n_envs: 1
    steps: 1000000
    minibatch_size: 32        # zoo: batch_size 64 > the 32-step rollout: SB3 uses all 32
    n_steps: 32
    gamma: 0.999
    lr: 0.000222425
    entropy_coef: 1.37976e-07
    clip_eps: 0.4
    epochs: 5
    gae_lambda: 0.9
    max_grad_norm: 0.3
    value_coef: 0.39632       # 2 x vf_coef 0.19816

  Reacher-v5:  # zoo: Reacher-v2
    <<: *sb3
    obs_normalization: true
    reward_scaling: true
    n_envs: 1
    steps: 1000000
    minibatch_size: 32
    n_steps: 512
    gamma: 0.9
    lr: 0.000104019
    entropy_coef: 7.52585e-08
    clip_eps: 0.3
    epochs: 5
    gae_lambda: 1.0
    max_grad_norm: 0.9
    value_coef: 1.900736      # 2 x vf_coef 0.950368

  Walker2d-v5:  # zoo: Walker2d-v4
    <<: *sb3
    obs_normalization: true
    reward_scaling: true
    n_envs: 1
    steps: 1000000
    minibatch_size: 32
    n_steps: 512
    gamma: 0.99
    lr: 5.05041e-05
    entropy_coef: 0.000585045
    clip_eps: 0.1
    epochs: 20
    gae_lambda: 0.95
    max_grad_norm: 1.0
    value_coef: 1.743846      # 2 x vf_coef 0.871923
