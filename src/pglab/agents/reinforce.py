"""REINFORCE: the Monte Carlo policy gradient, with reward-to-go and an optional baseline.

Per rollout, one gradient step on −Ê[log π(a_t|s_t) · Ψ_t] with

* Ψ_t = G_t, the discounted reward-to-go Σ_{k≥t} γ^{k−t} r_k (``reward_to_go=True``), or
  G_0 of the step's episode, the whole episode's discounted return (``False``);
* minus V(s_t) when ``baseline=True``; V is then fitted to the returns by minibatch Adam.

Monte Carlo returns need whole episodes, and a fixed-length rollout cuts them. With a
baseline, a cut episode (time limit or rollout end) is bootstrapped from V(s_cut). Without
one nothing can stand in for the missing rewards, so those steps are left out of the
gradient: the tail of an episode still running when the rollout ends, and, for
``reward_to_go=False``, also the steps of an episode that began before the rollout (its G_0
is unknown). A time-limit truncation without a baseline counts as the episode's end.

References:
    Williams, "Simple statistical gradient-following algorithms for connectionist
    reinforcement learning", Machine Learning 8 (1992). Sutton & Barto (2018), §13.3–13.4
    (REINFORCE with baseline).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import optax

from pglab.agents.onpolicy import (ActionSpec, OnPolicyAgent, OnPolicyConfig, act_fn,
                                   apply_lr, explained_variance, explore_fn, fit_value,
                                   flatten_time, gradient_chain, policy_head,
                                   value_net)
from pglab.config import check_int, check_real
from pglab.losses import discounted_returns


@dataclass(frozen=True)
class ReinforceConfig(OnPolicyConfig):
    """REINFORCE. Defaults: reward-to-go with a learned baseline, Adam 1e-3 for the policy
    and the baseline (Sutton & Barto's REINFORCE with baseline; the value fit as for TRPO),
    2048 steps per rollout; the PPO-specific code-level optimisations are off."""

    code_level_optimizations: bool = False
    reward_to_go: bool = True
    """Weight each step by the return from that step on (true) or by its whole episode's return."""
    baseline: bool = True
    """Subtract a learned state-value baseline V(s_t)."""
    lr: float = 1e-3
    """Adam learning rate of the policy."""
    value_lr: float = 1e-3
    """Adam learning rate of the baseline."""
    value_epochs: int = 5
    """Passes of the baseline fit over each rollout."""
    value_minibatch_size: int = 64
    """Minibatch of the baseline fit; must divide n_steps · n_envs."""

    def __post_init__(self):
        super().__post_init__()
        for name in ("reward_to_go", "baseline"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be true or false, got {getattr(self, name)!r}")
        check_real("lr", self.lr, 0, None, lo_open=True)
        check_real("value_lr", self.value_lr, 0, None, lo_open=True)
        check_int("value_epochs", self.value_epochs, 1)
        self.check_minibatch("value_minibatch_size")


def episode_masks(episode_start: jax.Array, done: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(started, finished) [T, B]: whether step t's episode began inside the rollout, and
    whether it ends inside it (``done`` at t or later, before any other episode end)."""
    def forward(prev, xs):
        start, prev_done = xs
        s = start | (prev & ~prev_done)
        return s, s

    prev_done = jnp.concatenate([jnp.zeros_like(done[:1]), done[:-1]])
    _, started = jax.lax.scan(forward, jnp.zeros_like(done[0]), (episode_start, prev_done))

    def backward(later, d):
        # Step t's episode ends at t, or it continues into t + 1 and ends when that one does.
        f = d | later
        return f, f

    _, finished = jax.lax.scan(backward, jnp.zeros_like(done[0]), done, reverse=True)
    return started, finished


def episode_returns(returns: jax.Array, episode_start: jax.Array) -> jax.Array:
    """G_0 of each step's episode, [T, B]: the reward-to-go at the episode's first step,
    carried forward (meaningful only where the episode started inside the rollout)."""
    def forward(g0, xs):
        g, start = xs
        g0 = jnp.where(start, g, g0)
        return g0, g0

    _, out = jax.lax.scan(forward, returns[0], (returns, episode_start))
    return out


def make_reinforce(cfg: ReinforceConfig, obs_dim: int, action: ActionSpec) -> OnPolicyAgent:
    policy = policy_head(cfg, obs_dim, action)
    value = value_net(cfg, obs_dim)
    tx = gradient_chain(cfg, optax.scale_by_adam())
    value_tx = gradient_chain(cfg, optax.scale_by_adam())

    def init(key):
        k_pi, k_v, key = jax.random.split(key, 3)
        obs0 = jnp.zeros((obs_dim,), jnp.float32)
        p, v = policy.net.init(k_pi, obs0), value.init(k_v, obs0)
        return {"policy": p, "opt": tx.init(p), "value": v, "value_opt": value_tx.init(v),
                "key": key}

    def update(state, rollout, lr_fraction):
        done = rollout["terminated"] | rollout["truncated"]
        values = value.apply(state["value"], rollout["obs"])
        if cfg.baseline:
            bootstrap = value.apply(state["value"], rollout["next_obs"])
            mask = jnp.ones_like(done)
        else:
            # Zero bootstrap: a time-limit cut counts as the episode's end, and the steps of
            # episodes the rollout does not hold whole are masked out below.
            bootstrap = jnp.zeros_like(values)
            started, finished = episode_masks(rollout["episode_start"], done)
            mask = finished & (started | cfg.reward_to_go)
        returns = discounted_returns(rollout["reward"], rollout["terminated"],
                                     rollout["truncated"], bootstrap, cfg.gamma)
        psi = returns if cfg.reward_to_go else episode_returns(returns,
                                                               rollout["episode_start"])
        if cfg.baseline:
            psi = psi - values
        obs, act = flatten_time(rollout["obs"]), flatten_time(rollout["action"])
        w = flatten_time(mask).astype(jnp.float32)
        psi = jax.lax.stop_gradient(flatten_time(psi))
        if cfg.on("advantage_normalization"):
            mean = jnp.sum(psi * w) / jnp.maximum(w.sum(), 1.0)
            std = jnp.sqrt(jnp.sum(jnp.square(psi - mean) * w) / jnp.maximum(w.sum(), 1.0))
            psi = (psi - mean) / (std + 1e-8)

        def loss_fn(p):
            d = policy.dist(p, obs)
            logp = policy.log_prob(d, act)
            loss = -jnp.sum(logp * psi * w) / jnp.maximum(w.sum(), 1.0)
            return loss, policy.entropy(d).mean()

        (loss, entropy), grads = jax.value_and_grad(loss_fn, has_aux=True)(state["policy"])
        direction, opt = tx.update(grads, state["opt"], state["policy"])
        new_policy = optax.apply_updates(state["policy"], apply_lr(direction, cfg.lr,
                                                                   lr_fraction))
        key, k_value = jax.random.split(state["key"])
        ret = flatten_time(returns)
        v, v_opt, v_loss = state["value"], state["value_opt"], jnp.zeros((), jnp.float32)
        if cfg.baseline:
            v, v_opt, v_loss = fit_value(k_value, value, v, v_opt, value_tx, cfg.value_lr,
                                         lr_fraction, obs, ret, cfg.value_epochs,
                                         cfg.value_minibatch_size)
        metrics = {"policy_loss": loss, "entropy": entropy, "value_loss": v_loss,
                   "grad_norm": optax.tree.norm(grads), "lr": cfg.lr * lr_fraction,
                   "explained_variance": explained_variance(ret, flatten_time(values))}
        return {"policy": new_policy, "opt": opt, "value": v, "value_opt": v_opt,
                "key": key}, metrics

    return OnPolicyAgent(config=cfg, policy=policy, init=init, explore=explore_fn(policy),
                         act=act_fn(policy), update=update)
