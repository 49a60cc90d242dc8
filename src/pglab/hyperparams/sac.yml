# SAC: tuned settings per env, in pglab's field names (`pglab train --hyperparams zoo`).
#
# Source: rl-baselines3-zoo's hyperparams/sac.yml, as released in rl-zoo3 2.9.2 (PyPI,
# 2026-10-26; read 2026-12-18). Neither the zoo nor the SAC papers (Haarnoja et al. 2018a,
# 2018b) have InvertedPendulum, InvertedDoublePendulum or Reacher: none here.
#
# How the zoo's fields map (SB3's SAC defaults fill the fields an entry leaves out):
#   n_timesteps     -> steps (the budget the entry was tuned for; --steps overrides it)
#   learning_rate   -> actor_lr, critic_lr and alpha_lr (SB3 uses one rate for all three)
#   buffer_size, batch_size, gamma, tau, train_freq, gradient_steps -> the same names
#   learning_starts -> learning_starts: SB3 acts uniformly at random and does not update
#                      for that many steps, pglab's random_steps=None coupling. SB3's default
#                      is 100 (pglab's 10 000), so entries without it say 100.
#   ent_coef 'auto' (SB3's default) -> learn_alpha: true, initial_alpha 1.0, target entropy
#                      -dim(A): pglab's defaults. A number -> learn_alpha: false, initial_alpha
#                      that number.
#   policy_kwargs net_arch=[64, 64] -> actor_hidden and critic_hidden (relu, as SB3's).
#   use_sde, log_std_init, use_expln: pglab has no generalized state-dependent exploration
#                      (gSDE); its actor is a tanh-Gaussian with a state-dependent std. Such
#                      entries are kept without it.
#   policy: 'MlpPolicy' -> pglab's MLP actor and twin critics.
# Equal on both sides, not repeated: Adam 3e-4, batch 256, tau 0.005, gamma 0.99,
# (256, 256) relu networks, two critics, one update per env step.
#
# The MuJoCo entries were tuned on v4 and are applied unchanged to gymnasium's v5 tasks,
# not retuned. LunarLanderContinuous is left out: pglab's envs do not include Box2D.

source: https://pypi.org/project/rl-zoo3/2.9.2/ (rl_zoo3/hyperparams/sac.yml, from https://github.com/DLR-RM/rl-baselines3-zoo)
date: "2026-10-26"

common:
  # The zoo's mujoco-defaults (HalfCheetah-v4 and the MuJoCo entries that merge it).
  zoo_mujoco: &zoo_mujoco
    steps: 1000000
    learning_starts: 10000

envs:
  # --- classic control ---
  MountainCarContinuous-v0:  # "Tuned" (with gSDE, which pglab lacks)
    steps: 50000
    actor_lr: 0.0003
    critic_lr: 0.0003
    alpha_lr: 0.0003
    buffer_size: 50000
    batch_size: 512
    learn_alpha: false        # ent_coef: 0.1, fixed
    initial_alpha: 0.1
    train_freq: 32
    gradient_steps: 32
    gamma: 0.9999
    tau: 0.01
    learning_starts: 0
    actor_hidden: [64, 64]    # policy_kwargs net_arch=[64, 64]
    critic_hidden: [64, 64]
    # zoo: use_sde: True, log_std_init=-3.67, use_expln=True -- not carried over

  Pendulum-v1:
    steps: 20000
    actor_lr: 0.001
    critic_lr: 0.001
    alpha_lr: 0.001
    learning_starts: 100      # SB3's default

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
  Swimmer-v5:  # zoo: Swimmer-v4
    <<: *zoo_mujoco
    gamma: 0.999
