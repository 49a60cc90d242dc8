# TD3: tuned settings per env, in pglab's field names (`pglab train --hyperparams zoo`).
#
# Sources:
#   rl-baselines3-zoo's hyperparams/td3.yml, as released in rl-zoo3 2.9.2 (PyPI,
#   2026-10-26; read 2026-12-18): every entry but the three below.
#   Fujimoto, van Hoof, Meger, "Addressing Function Approximation Error in Actor-Critic
#   Methods", ICML 2018, https://arxiv.org/abs/1802.09477, §6.1 and Appendix C:
#   InvertedPendulum, InvertedDoublePendulum and Reacher, which the zoo does not list.
#
# How the zoo's fields map (SB3's TD3 defaults fill the fields an entry leaves out):
#   n_timesteps     -> steps (the budget the entry was tuned for; --steps overrides it)
#   learning_rate   -> actor_lr and critic_lr (SB3 uses one rate for both)
#   buffer_size, batch_size, gamma, tau, train_freq, gradient_steps -> the same names
#   learning_starts -> learning_starts: SB3 acts uniformly at random and does not update
#                      for that many steps, pglab's random_steps=None coupling. SB3's default
#                      is 100 (pglab's 10 000), so entries without it say 100.
#   noise_type 'normal' / 'ornstein-uhlenbeck', noise_std -> exploration gaussian / ou,
#                      exploration_sigma. SB3 adds the noise to the action rescaled to
#                      [-1, 1], so its std is in half-ranges, pglab's unit; OU's theta 0.15
#                      and dt 0.01 are SB3's and pglab's defaults.
#   policy_kwargs net_arch=[400, 300] -> actor_hidden and critic_hidden (relu, as SB3's).
#   policy: 'MlpPolicy' -> pglab's MLP actor and twin critics.
# Equal on both sides, not repeated: policy_delay 2, target noise 0.2 clipped at 0.5
# (half-ranges), Adam, two critics. SB3's default batch size is 256 (pglab's 100, the TD3
# paper's), so every zoo entry says its batch size.
#
# The MuJoCo entries were tuned on v4 and are applied unchanged to gymnasium's v5 tasks,
# not retuned. LunarLanderContinuous is left out: pglab's envs do not include Box2D.

source: https://pypi.org/project/rl-zoo3/2.9.2/ (rl_zoo3/hyperparams/td3.yml, from https://github.com/DLR-RM/rl-baselines3-zoo); https://arxiv.org/abs/1802.09477
date: "2026-10-26 (rl-zoo3 2.9.2); 2018-07 (TD3 paper, ICML 2018)"

common:
  # The zoo's mujoco-defaults (HalfCheetah-v4 and the MuJoCo entries that merge it).
  zoo_mujoco: &zoo_mujoco
    steps: 1000000
    learning_starts: 10000
    exploration: gaussian     # noise_type: normal
    exploration_sigma: 0.1
    train_freq: 1
    gradient_steps: 1
    actor_lr: 0.001
    critic_lr: 0.001
    batch_size: 256
    actor_hidden: [400, 300]
    critic_hidden: [400, 300]
  # The TD3 paper: pglab's TD3 defaults are its settings (400-300 relu, Adam 1e-3, batch
  # 100, tau 0.005, N(0, 0.1), 1e6 steps) but for the random warm-up, 1000 steps on every
  # task but HalfCheetah and Ant.
  td3_paper: &td3_paper
    steps: 1000000
    learning_starts: 1000
    actor_hidden: [400, 300]
    critic_hidden: [400, 300]
    actor_lr: 0.001
    critic_lr: 0.001
    batch_size: 100
    tau: 0.005
    gamma: 0.99
    exploration: gaussian
    exploration_sigma: 0.1
    policy_noise: 0.2
    noise_clip: 0.5
    policy_delay: 2

envs:
  # --- classic control ---
  MountainCarContinuous-v0:  # "Tuned"
    steps: 300000
    exploration: ou           # noise_type: ornstein-uhlenbeck
    exploration_sigma: 0.5
    gradient_steps: 1
    train_freq: 1
    actor_lr: 0.001
    critic_lr: 0.001
    batch_size: 256
    learning_starts: 100      # SB3's default
    actor_hidden: [400, 300]
    critic_hidden: [400, 300]

  Pendulum-v1:
    steps: 20000
    gamma: 0.98
    buffer_size: 200000
    learning_starts: 10000
    exploration: gaussian
    exploration_sigma: 0.1
    gradient_steps: 1
    train_freq: 1
    actor_lr: 0.001
    critic_lr: 0.001
    batch_size: 256           # SB3's default
    actor_hidden: [400, 300]
    critic_hidden: [400, 300]

  # --- MuJoCo ---
  HalfCheetah-v5:  # zoo: HalfCheetah-v4
    <<: *zoo_mujoco
  Ant-v5:  # zoo: Ant-v4
    <<: *zoo_mujoco
  Hopper-v5:  # zoo: Hopper-v4
    <<: *zoo_mujoco
  Walker2d-v5:  # zoo: Walker2d-v4
    <<: *zoo_mujoco
  Humanoid-v5:  # zoo: Humanoid-v4
    <<: *zoo_mujoco
    steps: 2000000
  Swimmer-v5:  # zoo: Swimmer-v4 ("Tuned")
    <<: *zoo_mujoco
    gamma: 0.9999

  InvertedPendulum-v5:  # TD3 paper (InvertedPendulum-v1)
    <<: *td3_paper
  InvertedDoublePendulum-v5:  # TD3 paper (InvertedDoublePendulum-v1)
    <<: *td3_paper
  Reacher-v5:  # TD3 paper (Reacher-v1)
    <<: *td3_paper
