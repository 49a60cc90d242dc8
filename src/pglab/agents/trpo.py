"""Natural policy gradient, truncated NPG and TRPO: one update, three configurations.

Per rollout, with GAE(λ) advantages Â and the old policy π_old held fixed:

1. g = ∇_θ L(θ) at θ_old, L(θ) = Ê[π_θ(a|s)/π_old(a|s) · Â] (the surrogate; its gradient
   at θ_old is the policy gradient);
2. s ≈ F⁻¹g by ``cg_iters`` conjugate-gradient steps on Fisher-vector products, which are
   Hessian-vector products of the mean KL Ê_s[KL(π_old ‖ π_θ)] by automatic
   differentiation (no matrix), damped by ``cg_damping``·I;
3. the step √(2δ / sᵀFs) · s puts the quadratic KL model on its bound δ (theory.md §8);
4. NPG/TNPG take it; TRPO backtracks θ_old + b^j·step, j = 0 … L−1, and accepts the
   first one that improves L and keeps the exact mean KL ≤ δ, else keeps θ_old;
5. the value function is fitted separately (minibatch Adam on the GAE returns).

NPG and TNPG differ only in how well step 2 solves the system: ``cg_iters`` large with
``cg_tol`` small is (damped) NPG, the default 10 iterations is the truncated NPG of Duan
et al. (2016).

References:
    Kakade, "A Natural Policy Gradient", NeurIPS 2001. Schulman, Levine, Moritz, Jordan,
    Abbeel, "Trust Region Policy Optimization", ICML 2015 (arXiv:1502.05477), §6 and App. C.
    Duan et al., "Benchmarking Deep RL for Continuous Control", ICML 2016 (TNPG).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import optax

from pglab.agents.onpolicy import (ActionSpec, OnPolicyAgent, OnPolicyConfig, act_fn,
                                   explained_variance, explore_fn, fit_value, flatten_time,
                                   gradient_chain, normalize, policy_head, value_net)
from pglab.config import check_int, check_real
from pglab.losses import gae, surrogate_objective
from pglab.optim import (backtracking_line_search, conjugate_gradient, fisher_vector_product,
                         natural_step)


@dataclass(frozen=True)
class TRPOConfig(OnPolicyConfig):
    """TRPO. Defaults: δ = 0.01 (TRPO paper, MuJoCo), 10 CG iterations with damping 0.1, line
    search b = 0.8 with 10 tries, λ = 0.98, value function by Adam 1e-3, 5 epochs of
    minibatch 64 (OpenAI baselines trpo_mpi), 2048 steps per rollout (as for PPO)."""

    max_kl: float = 0.01
    """Trust-region radius δ > 0 on the mean KL (TRPO paper: 0.01)."""
    cg_iters: int = 10
    """Conjugate-gradient iterations for F⁻¹g (baselines: 10)."""
    cg_damping: float = 0.1
    """λ in (F + λI) for conjugate gradient (baselines: 0.1)."""
    cg_tol: float = 1e-10
    """Relative residual at which conjugate gradient stops early."""
    line_search: bool = True
    """Backtracking line search on the surrogate and the exact KL (TRPO); false: NPG/TNPG."""
    backtrack_decay: float = 0.8
    """Shrink factor b in (0, 1) per line-search try (baselines: 0.8; TRPO paper: 0.5)."""
    max_backtracks: int = 10
    """Line-search tries L (baselines: 10)."""
    value_lr: float = 1e-3
    """Adam learning rate of the value function (baselines: 1e-3)."""
    value_epochs: int = 5
    """Passes of the value fit over each rollout (baselines: 5)."""
    value_minibatch_size: int = 64
    """Minibatch of the value fit (baselines: 64); must divide n_steps · n_envs."""
    gae_lambda: float = 0.98

    def __post_init__(self):
        super().__post_init__()
        check_real("max_kl", self.max_kl, 0, None, lo_open=True)
        check_int("cg_iters", self.cg_iters, 1)
        check_real("cg_damping", self.cg_damping, 0, None)
        check_real("cg_tol", self.cg_tol, 0, None)
        if not isinstance(self.line_search, bool):
            raise ValueError(f"line_search must be true or false, got {self.line_search!r}")
        check_real("backtrack_decay", self.backtrack_decay, 0, 1, lo_open=True, hi_open=True)
        check_int("max_backtracks", self.max_backtracks, 1)
        check_real("value_lr", self.value_lr, 0, None, lo_open=True)
        check_int("value_epochs", self.value_epochs, 1)
        self.check_minibatch("value_minibatch_size")


def npg_config() -> TRPOConfig:
    """(Truncated) natural policy gradient: TRPO's step without the line search."""
    return TRPOConfig(line_search=False)


def make_trpo(cfg: TRPOConfig, obs_dim: int, action: ActionSpec) -> OnPolicyAgent:
    policy = policy_head(cfg, obs_dim, action)
    value = value_net(cfg, obs_dim)
    value_tx = gradient_chain(cfg, optax.scale_by_adam())

    def init(key):
        k_pi, k_v, key = jax.random.split(key, 3)
        obs0 = jnp.zeros((obs_dim,), jnp.float32)
        v = value.init(k_v, obs0)
        return {"policy": policy.net.init(k_pi, obs0), "value": v,
                "value_opt": value_tx.init(v), "key": key}

    def update(state, rollout, lr_fraction):
        values = value.apply(state["value"], rollout["obs"])
        next_values = value.apply(state["value"], rollout["next_obs"])
        adv, ret = gae(rollout["reward"], values, next_values, rollout["terminated"],
                       rollout["truncated"], cfg.gamma, cfg.gae_lambda)
        obs, act = flatten_time(rollout["obs"]), flatten_time(rollout["action"])
        adv, ret, values = flatten_time(adv), flatten_time(ret), flatten_time(values)
        if cfg.on("advantage_normalization"):
            adv = normalize(adv)
        theta = state["policy"]
        old = jax.lax.stop_gradient(policy.dist(theta, obs))
        old_log_prob = policy.log_prob(old, act)

        def surrogate(p):
            return surrogate_objective(policy.log_prob(policy.dist(p, obs), act),
                                       old_log_prob, adv)

        def mean_kl(p):
            return policy.kl(old, policy.dist(p, obs)).mean()

        g = jax.grad(surrogate)(theta)
        fvp = fisher_vector_product(mean_kl, theta, cfg.cg_damping)
        direction = conjugate_gradient(fvp, g, cfg.cg_iters, cfg.cg_tol)
        step = natural_step(direction, fvp, cfg.max_kl)
        if cfg.line_search:
            found = backtracking_line_search(surrogate, mean_kl, theta, step, cfg.max_kl,
                                             cfg.backtrack_decay, cfg.max_backtracks)
            new_theta, accepted, fraction = found.params, found.accepted, found.step_fraction
        else:
            new_theta = theta + step
            accepted, fraction = jnp.asarray(True), jnp.asarray(1.0, jnp.float32)
        key, k_value = jax.random.split(state["key"])
        v_params, v_opt, v_loss = fit_value(k_value, value, state["value"], state["value_opt"],
                                            value_tx, cfg.value_lr, lr_fraction, obs, ret,
                                            cfg.value_epochs, cfg.value_minibatch_size)
        new_dist = policy.dist(new_theta, obs)
        metrics = {"policy_loss": -surrogate(new_theta),
                   "surrogate_improvement": surrogate(new_theta) - surrogate(theta),
                   "kl": mean_kl(new_theta), "line_search_accepted": accepted.astype(jnp.float32),
                   "step_fraction": fraction.astype(jnp.float32), "value_loss": v_loss,
                   "entropy": policy.entropy(new_dist).mean(),
                   "explained_variance": explained_variance(ret, values),
                   "grad_norm": jnp.linalg.norm(g), "lr": cfg.value_lr * lr_fraction}
        return {"policy": new_theta, "value": v_params, "value_opt": v_opt, "key": key}, metrics

    return OnPolicyAgent(config=cfg, policy=policy, init=init, explore=explore_fn(policy),
                         act=act_fn(policy), update=update)
