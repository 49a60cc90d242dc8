"""The deterministic-actor family: DDPG, TD3 and TD3-ALD, one update with three configs.

Algorithm box (Fujimoto, van Hoof, Meger 2018, Alg. 1; theory.md §10):

    y     = r + γ(1 − terminated) min_i Q'_i(s', clip(μ'(s') + clip(ε, −c, c)))
    critic: minimise Σ_i mean (Q_i(s, a) − y)²                      every update
    actor : ascend  mean Q_1(s, μ_θ(s)) with the actor optimiser     every d-th update
    targets: Polyak averaging with τ                                 with the actor

DDPG (the TD3 paper's "OurDDPG") is n_critics = 1, no smoothing, d = 1. TD3-ALD (Kamalaruban
et al., eq. 12) is TD3 whose actor optimiser is `preconditioned_sgld` on −Ĵ_b: nothing else
changes, so it is `actor_optimizer="langevin"` here, not another agent.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from pglab.agents.base import (Agent, actor_optimizer, f32, no_metrics, no_op_adapt,
                               no_op_episode_start, polyak, with_key)
from pglab.config import check_choice, check_int, check_real, check_sizes
from pglab.exploration import (GaussianActionNoise, OrnsteinUhlenbeckNoise, action_distance,
                               adapted_stddev, perturb_params)
from pglab.losses import clipped_double_q_target, smoothed_target_action
from pglab.networks import ACTIVATIONS, DeterministicActor, EnsembleCritic, flat_module
from pglab.optim.sgld import annealed_inverse_temperature, preconditioned_sgld_terms

EXPLORATION = ("none", "gaussian", "ou", "param")
ACTOR_OPTIMIZERS = ("adam", "rmsprop", "langevin")


@dataclass(frozen=True)
class TD3Config:
    """TD3 (and, through its fields, DDPG and TD3-ALD). Defaults are the TD3 paper's.

    Sources: Fujimoto, van Hoof, Meger (2018), arXiv 1802.09477, §6.1 and Appendix C
    (architecture, Adam 1e-3, batch 100, τ = 0.005, N(0, 0.1) exploration, σ̃ = 0.2, c = 0.5,
    d = 2). The random warm-up is the loop's (`LoopConfig.learning_starts`/`random_steps`;
    the paper: 10k steps on HalfCheetah/Ant and 1k elsewhere; pglab's default 10k
    everywhere). Langevin fields: Kamalaruban et al. ("Reinforcement Learning with Langevin
    Dynamics") §3, eqs. 5–7, 12; r = 0.25 is theirs. γ_rms = 0.99 and δ = 1e-8 (inside the
    square root, accumulator from 0) are pglab's own choice where the paper's main text is
    silent — not Baselines' (A2C: decay 0.99, ε = 1e-5) nor TF1's (decay 0.9, ε = 1e-10,
    accumulator from 1); theory.md §10. Parameter noise: Plappert et al. (2017),
    arXiv 1706.01905.
    """

    actor_hidden: tuple[int, ...] = (400, 300)
    """Actor hidden layer sizes (TD3 paper: 400, 300)."""
    critic_hidden: tuple[int, ...] = (400, 300)
    """Critic hidden layer sizes (TD3 paper: 400, 300)."""
    activation: str = "relu"
    """Hidden activation: relu, tanh, elu, gelu or silu (TD3 paper: relu)."""
    actor_optimizer: str = "adam"
    """adam, rmsprop, or langevin (RMSProp-preconditioned SGLD: TD3-ALD)."""
    actor_lr: float = 1e-3
    """Actor learning rate η (TD3 paper: Adam 1e-3)."""
    critic_lr: float = 1e-3
    """Critic Adam learning rate (TD3 paper: 1e-3)."""
    rms_decay: float = 0.99
    """γ_rms of the RMSProp / Langevin preconditioner, in [0, 1)."""
    rms_eps: float = 1e-8
    """δ added inside the preconditioner's square root, >= 0."""
    beta: float = 1e-4
    """Langevin (inverse) temperature β at t = 1, > 0 (TD3-ALD grid: 1e-4 … 1e-10)."""
    anneal_r: float = 0.25
    """Annealing exponent r in β_t = β t^(−r), in [0, 1] (TD3-ALD: 0.25)."""
    gamma: float = 0.99
    """Discount γ in [0, 1)."""
    tau: float = 0.005
    """Target Polyak rate τ in (0, 1] (TD3 paper: 0.005)."""
    batch_size: int = 100
    """Minibatch size (TD3 paper: 100)."""
    n_critics: int = 2
    """Critics whose minimum forms the target: 2 for TD3, 1 for DDPG."""
    policy_noise: float = 0.2
    """Target smoothing std σ̃ in half-ranges (TD3: 0.2; 0 disables smoothing)."""
    noise_clip: float = 0.5
    """Target smoothing clip c in half-ranges (TD3: 0.5)."""
    policy_delay: int = 2
    """Critic updates per actor/target update d (TD3: 2; DDPG: 1)."""
    exploration: str = "gaussian"
    """Collection noise: none, gaussian, ou (Ornstein–Uhlenbeck) or param (adaptive parameter noise)."""
    exploration_sigma: float | None = 0.1
    """σ of Gaussian/OU action noise in half-ranges, or σ₀ of parameter noise (TD3: 0.1);
    None (parameter noise only): σ₀ = param_noise_target, Baselines' adaptive-param_δ."""
    ou_theta: float = 0.15
    """OU mean reversion θ (Lillicrap et al.: 0.15)."""
    ou_dt: float = 1e-2
    """OU time step dt (baselines: 1e-2)."""
    param_noise_target: float = 0.2
    """Parameter noise: target action distance δ (Plappert et al.: 0.2)."""
    param_noise_adapt_every: int = 50
    """Parameter noise: env steps between σ adaptations (Plappert et al.: 50)."""
    param_noise_coefficient: float = 1.01
    """Parameter noise: multiplicative adaptation step α > 1 (Plappert et al.: 1.01)."""
    actor_layer_norm: bool | None = None
    """LayerNorm after each actor hidden layer; None means on exactly when exploration=param."""

    def __post_init__(self):
        check_sizes("actor_hidden", self.actor_hidden)
        check_sizes("critic_hidden", self.critic_hidden)
        check_choice("activation", self.activation, ACTIVATIONS)
        check_choice("actor_optimizer", self.actor_optimizer, ACTOR_OPTIMIZERS)
        check_real("actor_lr", self.actor_lr, 0, None, lo_open=True)
        check_real("critic_lr", self.critic_lr, 0, None, lo_open=True)
        check_real("rms_decay", self.rms_decay, 0, 1, hi_open=True)
        check_real("rms_eps", self.rms_eps, 0, None)
        check_real("beta", self.beta, 0, None, lo_open=True)
        check_real("anneal_r", self.anneal_r, 0, 1)
        check_real("gamma", self.gamma, 0, 1, hi_open=True)
        check_real("tau", self.tau, 0, 1, lo_open=True)
        check_int("batch_size", self.batch_size, 1)
        check_int("n_critics", self.n_critics, 1, 10)
        check_real("policy_noise", self.policy_noise, 0, None)
        check_real("noise_clip", self.noise_clip, 0, None)
        check_int("policy_delay", self.policy_delay, 1)
        check_choice("exploration", self.exploration, EXPLORATION)
        if self.exploration_sigma is None:
            if self.exploration != "param":
                raise ValueError("exploration_sigma may be null (σ₀ = param_noise_target) "
                                 f"only with exploration=param, not {self.exploration!r}")
        else:
            check_real("exploration_sigma", self.exploration_sigma, 0, None,
                       lo_open=self.exploration == "param")
        check_real("ou_theta", self.ou_theta, 0, None)
        check_real("ou_dt", self.ou_dt, 0, None, lo_open=True)
        check_real("param_noise_target", self.param_noise_target, 0, None, lo_open=True)
        check_int("param_noise_adapt_every", self.param_noise_adapt_every, 1)
        check_real("param_noise_coefficient", self.param_noise_coefficient, 1, None,
                   lo_open=True)

    @property
    def initial_param_noise(self) -> float:
        """σ₀ of parameter noise: exploration_sigma, or δ where that is None."""
        if self.exploration_sigma is None:
            return self.param_noise_target
        return self.exploration_sigma

    @property
    def layer_norm(self) -> bool:
        if self.actor_layer_norm is None:
            return self.exploration == "param"
        return self.actor_layer_norm


def ddpg_config(**overrides: Any) -> TD3Config:
    """DDPG as the TD3 paper re-implements it ("OurDDPG", §6.1): one critic, no target
    smoothing, actor and targets updated every step; otherwise TD3's settings."""
    return dataclasses.replace(TD3Config(n_critics=1, policy_noise=0.0, policy_delay=1),
                               **overrides)


def td3_ald_config(**overrides: Any) -> TD3Config:
    """TD3-ALD: TD3 with the annealed preconditioned Langevin actor and no action noise."""
    return dataclasses.replace(TD3Config(actor_optimizer="langevin", exploration="none"),
                               **overrides)


class ParamNoise(NamedTuple):
    stddev: jax.Array       # current σ of the weight perturbation
    perturbed: Any          # the perturbed actor used while collecting
    distance: jax.Array     # action distance measured at the last adaptation


class TD3Hyper(NamedTuple):
    """The hyperparameters the TD3-ALD study grids over, held in the state as traced leaves.

    Configs that differ only in these share one compiled program (`pglab.training.offpolicy`
    keys its cache on the config with them reset), so a sweep compiles once per
    configuration and env rather than once per grid point, and grid points can be vmapped
    like seeds.
    """

    beta: jax.Array                 # Langevin temperature β at t = 1
    exploration_sigma: jax.Array    # σ₀ of parameter noise (action noise lives on the host)
    #                                 (`TD3Config.initial_param_noise`: δ where σ₀ is tied)
    param_noise_target: jax.Array   # δ of the parameter-noise adaptation


TRACED_FIELDS = TD3Hyper._fields


def td3_hyper(cfg: TD3Config) -> TD3Hyper:
    return TD3Hyper(f32(cfg.beta), f32(cfg.initial_param_noise), f32(cfg.param_noise_target))


class TD3State(NamedTuple):
    """Networks are flat parameter vectors (see `pglab.networks.FlatModule`)."""

    actor: Any
    critic: Any
    target_actor: Any
    target_critic: Any
    actor_opt: Any
    critic_opt: Any
    key: jax.Array
    param_noise: ParamNoise | tuple  # () unless exploration == "param"
    hyper: TD3Hyper


def has_critic_only_updates(cfg: TD3Config) -> bool:
    """Delayed policy updates leave updates that touch only the critic (not DDPG's)."""
    return cfg.policy_delay > 1


def make_td3(cfg: TD3Config, obs_dim: int, act_dim: int) -> Agent:
    """Build the agent's pure functions for observation/action dimensions (o, a)."""
    obs0, act0 = jnp.zeros((1, obs_dim), jnp.float32), jnp.zeros((1, act_dim), jnp.float32)
    actor_net = flat_module(DeterministicActor(cfg.actor_hidden, act_dim, cfg.activation,
                                               cfg.layer_norm), obs0)
    critic_net = flat_module(EnsembleCritic(cfg.critic_hidden, cfg.activation, cfg.n_critics),
                             obs0, act0)
    # β enters eq. (12) only through g̃ = g / β_t, so the Langevin transformation runs at
    # β = 1 on g / β: the same update, with β a traced leaf of the state (see TD3Hyper).
    langevin = cfg.actor_optimizer == "langevin"
    actor_tx = actor_optimizer(cfg.actor_optimizer, cfg.actor_lr, rms_decay=cfg.rms_decay,
                               rms_eps=cfg.rms_eps, beta=1.0, anneal_r=cfg.anneal_r)
    critic_tx = optax.adam(cfg.critic_lr)
    uses_param_noise = cfg.exploration == "param"

    def init(key: jax.Array, hyper: TD3Hyper | None = None) -> TD3State:
        """A fresh state; ``hyper`` (default: the config's values) may be traced."""
        hyper = td3_hyper(cfg) if hyper is None else TD3Hyper(*map(f32, hyper))
        k_actor, k_critic, k_opt, k_noise, key = jax.random.split(key, 5)
        actor = actor_net.init(k_actor, obs0)
        critic = critic_net.init(k_critic, obs0, act0)
        noise: ParamNoise | tuple = ()
        if uses_param_noise:
            sigma0 = hyper.exploration_sigma
            noise = ParamNoise(sigma0, perturb(actor, k_noise, sigma0), f32(0.0))
        return TD3State(actor, critic, actor, critic, with_key(actor_tx.init(actor), k_opt),
                        critic_tx.init(critic), key, noise, hyper)

    def act(state: TD3State, obs: jax.Array) -> jax.Array:
        return actor_net.apply(state.actor, obs)

    def explore(state: TD3State, obs: jax.Array) -> tuple[TD3State, jax.Array]:
        params = state.param_noise.perturbed if uses_param_noise else state.actor
        return state, actor_net.apply(params, obs)

    def critic_loss(critic, state: TD3State, batch, key):
        next_action = actor_net.apply(state.target_actor, batch["next_obs"])
        if cfg.policy_noise > 0:
            next_action = smoothed_target_action(key, next_action, cfg.policy_noise,
                                                 cfg.noise_clip)
        next_q = critic_net.apply(state.target_critic, batch["next_obs"], next_action)
        y = jax.lax.stop_gradient(clipped_double_q_target(
            batch["reward"], batch["terminated"], next_q, cfg.gamma))
        q = critic_net.apply(critic, batch["obs"], batch["action"])          # [n, B]
        loss = jnp.sum(jnp.mean((q - y) ** 2, axis=-1))
        return loss, {"critic_loss": loss, "q_mean": jnp.mean(q[0])}

    def actor_loss(actor, critic, obs):
        q = critic_net.apply(critic, obs, actor_net.apply(actor, obs))[0]    # Q_1 only
        return -jnp.mean(q)

    def update(state: TD3State, batch, update_actor: bool):
        key, k_smooth = jax.random.split(state.key)
        grads, metrics = jax.grad(critic_loss, has_aux=True)(state.critic, state, batch,
                                                             k_smooth)
        updates, critic_opt = critic_tx.update(grads, state.critic_opt, state.critic)
        critic = optax.apply_updates(state.critic, updates)
        state = state._replace(critic=critic, critic_opt=critic_opt, key=key)
        if not update_actor:
            return state, metrics
        loss, grads = jax.value_and_grad(actor_loss)(state.actor, critic, batch["obs"])
        if langevin:
            grads = jax.tree_util.tree_map(lambda g: g / state.hyper.beta.astype(g.dtype),
                                           grads)
        updates, actor_opt = actor_tx.update(grads, state.actor_opt, state.actor)
        actor = optax.apply_updates(state.actor, updates)
        metrics = {**metrics, "actor_loss": loss}
        if langevin:
            metrics["beta_t"] = state.hyper.beta * annealed_inverse_temperature(
                1.0, cfg.anneal_r)(actor_opt.count).astype(jnp.float32)
            drift, noise = preconditioned_sgld_terms(grads, state.actor_opt, actor_opt,
                                                     cfg.actor_lr, 1.0, cfg.anneal_r,
                                                     cfg.rms_eps)
            # RMS(noise) / RMS(drift) of this step: ≫ 1 is a random walk, ≪ 1 plain RMSProp.
            metrics["langevin_noise_ratio"] = jnp.sqrt(
                jnp.sum(noise ** 2) / jnp.maximum(jnp.sum(drift ** 2), 1e-30))
        return state._replace(
            actor=actor, actor_opt=actor_opt,
            target_actor=polyak(state.target_actor, actor, cfg.tau),
            target_critic=polyak(state.target_critic, critic, cfg.tau)), metrics

    def perturb(flat: jax.Array, key: jax.Array, sigma: jax.Array) -> jax.Array:
        # Layer-aware (layer norm is skipped), so it works on the nested view.
        return actor_net.ravel(perturb_params(actor_net.tree(flat), key, sigma))

    def on_episode_start(state: TD3State, done: jax.Array) -> TD3State:
        # Plappert et al. draw a new perturbation of the *current* actor at each episode.
        key, sub = jax.random.split(state.key)
        fresh = perturb(state.actor, sub, state.param_noise.stddev)
        perturbed = jnp.where(done, fresh, state.param_noise.perturbed)
        return state._replace(key=key, param_noise=state.param_noise._replace(perturbed=perturbed))

    def adapt_exploration(state: TD3State, obs: jax.Array):
        key, sub = jax.random.split(state.key)
        sigma = state.param_noise.stddev
        probe = perturb(state.actor, sub, sigma)
        distance = action_distance(actor_net.apply(state.actor, obs),
                                   actor_net.apply(probe, obs))
        sigma = adapted_stddev(sigma, distance, state.hyper.param_noise_target,
                               cfg.param_noise_coefficient).astype(jnp.float32)
        state = state._replace(key=key, param_noise=state.param_noise._replace(
            stddev=sigma, distance=distance.astype(jnp.float32)))
        return state, exploration_metrics(state)

    def exploration_metrics(state: TD3State):
        return {"param_noise_stddev": state.param_noise.stddev,
                "param_noise_distance": state.param_noise.distance}

    def action_noise(seed: int, lane_cfg: TD3Config | None = None):
        # Host-side noise: a lane's own σ (its config may differ from the shared one in
        # the traced fields).
        sigma = (lane_cfg or cfg).exploration_sigma
        if cfg.exploration == "gaussian":
            return GaussianActionNoise(act_dim, sigma, seed=seed)
        if cfg.exploration == "ou":
            return OrnsteinUhlenbeckNoise(act_dim, theta=cfg.ou_theta, sigma=sigma,
                                          dt=cfg.ou_dt, seed=seed)
        return None

    return Agent(cfg, init, act, explore, update,
                 on_episode_start if uses_param_noise else no_op_episode_start,
                 adapt_exploration if uses_param_noise else no_op_adapt,
                 action_noise, policy_delay=cfg.policy_delay,
                 uses_param_noise=uses_param_noise,
                 adapt_every=cfg.param_noise_adapt_every,
                 networks={"actor": actor_net, "critic": critic_net},
                 exploration_metrics=exploration_metrics if uses_param_noise else no_metrics,
                 hyper=td3_hyper,
                 # explore reads the actor (or its perturbed copy); a critic-only update
                 # writes the critic, its optimiser and the key.
                 critic_step_keeps_policy=True)
