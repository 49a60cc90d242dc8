"""What the on-policy agents share: the config fields, the policy head, the agent interface.

An on-policy agent is a bundle of pure functions (`OnPolicyAgent`); the loop
`pglab.training.onpolicy` collects a rollout with ``explore`` and hands it whole to
``update``. The rollout is a dict of arrays, time-major::

    obs        [T, E, o]   observations the actions were taken in (normalised if enabled)
    action     [T, E, a]   sampled actions, *before* clipping to the action box (float32),
               [T, E]      or action indices (int32) for a Discrete action space
    reward     [T, E]      rewards (scaled if reward scaling is on)
    next_obs   [T, E, o]   the true next observation of each step: on an episode end the
                           final observation, before the automatic reset
    terminated [T, E]      the episode ended in a terminal state: no bootstrap
    truncated  [T, E]      the episode was cut (time limit): bootstrap from V(next_obs)
    episode_start [T, E]   obs[t] is the first observation of an episode

Everything an update needs from the old policy (log-probabilities, values) it recomputes
from the state it is given, so the rollout carries no agent internals.

The "code-level optimisations" Engstrom et al. (2020) studied are independent switches;
``code_level_optimizations`` sets all of them at once, and a switch given explicitly wins
over it, so PPO and PPO-M ("minimal": none of them) are one flag apart.

References:
    Engstrom et al., "Implementation Matters in Deep Policy Gradients: A Case Study on PPO
    and TRPO", ICLR 2020. Andrychowicz et al., "What Matters in On-Policy Reinforcement
    Learning? A Large-Scale Empirical Study", ICLR 2021.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import optax

from pglab.config import check_choice, check_int, check_real, check_sizes
from pglab.losses import (categorical_entropy, categorical_kl, categorical_log_prob,
                          gaussian_entropy, gaussian_kl, gaussian_log_prob)
from pglab.networks import (ACTIVATIONS, CategoricalPolicyNet, FlatModule, GaussianPolicyNet,
                            ValueNet, flat_module)

Rollout = dict[str, jax.Array]
Metrics = dict[str, jax.Array]

# Switches that follow `code_level_optimizations` unless set explicitly.
SWITCHES = ("orthogonal_init", "obs_normalization", "reward_scaling",
            "advantage_normalization", "lr_annealing", "gradient_clipping")


@dataclass(frozen=True)
class OnPolicyConfig:
    """Settings every on-policy agent has. Subclasses set the defaults of their paper."""

    n_envs: int = 1
    """Environments stepped in parallel per seed (gymnasium vector env)."""
    n_steps: int = 2048
    """Steps per env per rollout; a rollout holds n_steps · n_envs transitions."""
    gamma: float = 0.99
    """Discount factor in [0, 1)."""
    gae_lambda: float = 0.95
    """λ of GAE(λ) in [0, 1]: 0 is the one-step TD advantage, 1 the Monte Carlo one."""
    policy_hidden: tuple[int, ...] = (64, 64)
    """Policy hidden layer sizes (PPO paper, MuJoCo: 64, 64)."""
    value_hidden: tuple[int, ...] = (64, 64)
    """Value network hidden layer sizes (PPO paper: 64, 64)."""
    activation: str = "tanh"
    """Hidden activation (PPO paper: tanh)."""
    log_std_init: float = 0.0
    """Initial log σ of a Gaussian policy (state-independent; baselines: 0)."""
    code_level_optimizations: bool = True
    """Master switch of the Engstrom et al. (2020) details below; each switch left unset follows it."""
    orthogonal_init: bool | None = None
    """Orthogonal weights, gain √2 hidden, 0.01 policy output, 1 value output."""
    obs_normalization: bool | None = None
    """Running mean/std observation normalisation (shared by a seed's envs), clipped to ±obs_clip."""
    reward_scaling: bool | None = None
    """Divide rewards by the running std of the discounted return, clipped to ±reward_clip."""
    advantage_normalization: bool | None = None
    """Normalise advantages to zero mean, unit std per (mini)batch."""
    lr_annealing: bool | None = None
    """Decay the learning rate linearly to 0 over the run."""
    gradient_clipping: bool | None = None
    """Clip the global gradient norm at max_grad_norm."""
    max_grad_norm: float = 0.5
    """Global norm gradient clipping threshold (baselines: 0.5)."""
    obs_clip: float = 10.0
    """Normalised observations are clipped to ±obs_clip (baselines VecNormalize: 10)."""
    reward_clip: float = 10.0
    """Scaled rewards are clipped to ±reward_clip (baselines VecNormalize: 10)."""

    def __post_init__(self):
        check_int("n_envs", self.n_envs, 1, 4096)
        check_int("n_steps", self.n_steps, 1)
        check_real("gamma", self.gamma, 0, 1, hi_open=True)
        check_real("gae_lambda", self.gae_lambda, 0, 1)
        check_sizes("policy_hidden", self.policy_hidden)
        check_sizes("value_hidden", self.value_hidden)
        check_choice("activation", self.activation, ACTIVATIONS)
        check_real("log_std_init", self.log_std_init, -20, 2)
        if not isinstance(self.code_level_optimizations, bool):
            raise ValueError(f"code_level_optimizations must be true or false, got "
                             f"{self.code_level_optimizations!r}")
        for name in SWITCHES + self.extra_switches():
            value = getattr(self, name)
            if value is not None and not isinstance(value, bool):
                raise ValueError(f"{name} must be true, false or null (follow "
                                 f"code_level_optimizations), got {value!r}")
        check_real("max_grad_norm", self.max_grad_norm, 0, None, lo_open=True)
        check_real("obs_clip", self.obs_clip, 0, None, lo_open=True)
        check_real("reward_clip", self.reward_clip, 0, None, lo_open=True)

    def on(self, switch: str) -> bool:
        """Whether a code-level switch is on: its own value, or the master flag if unset."""
        value = getattr(self, switch)
        return self.code_level_optimizations if value is None else value

    @classmethod
    def extra_switches(cls) -> tuple[str, ...]:
        """Further switches of a subclass that follow ``code_level_optimizations``."""
        return ()

    @property
    def batch_size(self) -> int:
        """Transitions per rollout and seed."""
        return self.n_steps * self.n_envs

    def check_minibatch(self, name: str) -> None:
        """A minibatch field must be ≥ 1 and divide the rollout (minibatches are equal)."""
        check_int(name, getattr(self, name), 1)
        if self.batch_size % getattr(self, name):
            raise ValueError(f"{name} ({getattr(self, name)}) must divide n_steps · n_envs = "
                             f"{self.n_steps} · {self.n_envs} = {self.batch_size}")


@dataclass(frozen=True)
class ActionSpec:
    """What a policy head needs of an action space."""

    discrete: bool
    dim: int
    """Number of actions (Discrete) or the action vector's length (Box)."""


class PolicyHead(NamedTuple):
    """A policy network and the distribution functions over its outputs.

    ``dist(params, obs)`` returns the distribution's parameters (logits, or (mean,
    log_std)); the other functions take those.
    """

    net: FlatModule
    discrete: bool
    dist: Callable[[jax.Array, jax.Array], Any]
    log_prob: Callable[[Any, jax.Array], jax.Array]
    entropy: Callable[[Any], jax.Array]
    kl: Callable[[Any, Any], jax.Array]
    """kl(p, q) = KL(p ‖ q), per observation."""
    sample: Callable[[jax.Array, Any], jax.Array]
    mode: Callable[[Any], jax.Array]


def policy_head(cfg: OnPolicyConfig, obs_dim: int, action: ActionSpec) -> PolicyHead:
    obs0 = jnp.zeros((obs_dim,), jnp.float32)
    if action.discrete:
        net = flat_module(CategoricalPolicyNet(cfg.policy_hidden, action.dim, cfg.activation,
                                               cfg.on("orthogonal_init")), obs0)
        return PolicyHead(
            net=net, discrete=True, dist=net.apply,
            log_prob=categorical_log_prob,
            entropy=categorical_entropy,
            kl=categorical_kl,
            sample=lambda key, logits: jax.random.categorical(key, logits).astype(jnp.int32),
            mode=lambda logits: jnp.argmax(logits, axis=-1).astype(jnp.int32))
    net = flat_module(GaussianPolicyNet(cfg.policy_hidden, action.dim, cfg.activation,
                                        cfg.on("orthogonal_init"), cfg.log_std_init), obs0)
    return PolicyHead(
        net=net, discrete=False, dist=net.apply,
        log_prob=lambda d, a: gaussian_log_prob(d[0], d[1], a),
        entropy=lambda d: gaussian_entropy(d[1]),
        kl=lambda p, q: gaussian_kl(p[0], p[1], q[0], q[1]),
        sample=lambda key, d: d[0] + jnp.exp(d[1]) * jax.random.normal(key, d[0].shape,
                                                                        d[0].dtype),
        mode=lambda d: d[0])


def value_net(cfg: OnPolicyConfig, obs_dim: int) -> FlatModule:
    return flat_module(ValueNet(cfg.value_hidden, cfg.activation, cfg.on("orthogonal_init")),
                       jnp.zeros((obs_dim,), jnp.float32))


class OnPolicyAgent(NamedTuple):
    """The functions the on-policy loop calls (all pure; the loop vmaps them over seeds).

    Attributes:
        config: the agent's frozen config.
        policy: the policy head (network and distribution functions).
        init: key -> state; the state holds at least ``policy`` (flat parameters) and
            ``key``.
        explore: (state, obs [E, o]) -> (state, action): a sample of the current policy.
        act: (state, obs [E, o]) -> action: the deterministic action (mean or argmax) used
            in evaluation.
        update: (state, rollout, lr_fraction) -> (state, metrics); ``lr_fraction`` in (0, 1]
            multiplies the learning rates (linear annealing when enabled, else 1).
    """

    config: Any
    policy: PolicyHead
    init: Callable
    explore: Callable
    act: Callable
    update: Callable


def explore_fn(policy: PolicyHead) -> Callable:
    def explore(state, obs):
        key, sub = jax.random.split(state["key"])
        action = policy.sample(sub, policy.dist(state["policy"], obs))
        return {**state, "key": key}, action
    return explore


def act_fn(policy: PolicyHead) -> Callable:
    def act(state, obs):
        return policy.mode(policy.dist(state["policy"], obs))
    return act


def flatten_time(x: jax.Array) -> jax.Array:
    """[T, E, ...] -> [T·E, ...]."""
    return x.reshape((x.shape[0] * x.shape[1],) + x.shape[2:])


def normalize(adv: jax.Array) -> jax.Array:
    """Zero mean, unit std (the 1e-8 keeps a constant batch finite)."""
    return (adv - adv.mean()) / (adv.std() + 1e-8)


def gradient_chain(cfg: OnPolicyConfig, *transforms: optax.GradientTransformation
                   ) -> optax.GradientTransformation:
    """Global-norm clipping (if enabled) in front of ``transforms`` (the descent direction,
    without the learning rate: the update scales by −lr·lr_fraction itself)."""
    head = (optax.clip_by_global_norm(cfg.max_grad_norm),) if cfg.on("gradient_clipping") else ()
    return optax.chain(*head, *transforms)


def apply_lr(updates: Any, lr: float, lr_fraction: jax.Array) -> Any:
    """Scale a direction by −lr·lr_fraction (linear annealing passes the remaining fraction)."""
    return jax.tree.map(lambda u: -lr * lr_fraction * u, updates)


def minibatch_epochs(key: jax.Array, carry: Any, batch: dict, epochs: int, minibatch_size: int,
                     step: Callable[[Any, dict], tuple[Any, Metrics]]) -> tuple[Any, Metrics]:
    """``epochs`` passes of ``step`` over shuffled minibatches of ``batch`` (all in lax.scan).

    ``batch`` leaves are [N, ...] with N a multiple of ``minibatch_size``. Returns the final
    carry and the metrics of the last minibatch averaged... over all minibatches.
    """
    n = jax.tree.leaves(batch)[0].shape[0]
    n_mb = n // minibatch_size

    def epoch(carry, key):
        perm = jax.random.permutation(key, n)
        shuffled = jax.tree.map(lambda x: x[perm].reshape((n_mb, minibatch_size) + x.shape[1:]),
                                batch)
        return jax.lax.scan(step, carry, shuffled)

    carry, metrics = jax.lax.scan(epoch, carry, jax.random.split(key, epochs))
    return carry, jax.tree.map(jnp.mean, metrics)


def fit_value(key: jax.Array, value: FlatModule, params: jax.Array, opt_state: Any,
              tx: optax.GradientTransformation, lr: float, lr_fraction: jax.Array,
              obs: jax.Array, returns: jax.Array, epochs: int, minibatch_size: int
              ) -> tuple[jax.Array, Any, jax.Array]:
    """Regress V on the returns: ``epochs`` passes of minibatch steps of ``tx`` on
    ½(V(s) − R)² (the separate value fitting of TRPO and of REINFORCE's baseline).

    Shapes: obs [N, o], returns [N]. Returns (params, opt_state, mean value loss).
    """
    from pglab.losses import value_loss

    def step(carry, mb):
        p, opt = carry
        loss, grads = jax.value_and_grad(
            lambda q: value_loss(value.apply(q, mb["obs"]), mb["ret"]))(p)
        direction, opt = tx.update(grads, opt, p)
        return (optax.apply_updates(p, apply_lr(direction, lr, lr_fraction)), opt), loss

    (params, opt_state), loss = minibatch_epochs(
        key, (params, opt_state), {"obs": obs, "ret": returns}, epochs, minibatch_size, step)
    return params, opt_state, loss


def explained_variance(returns: jax.Array, values: jax.Array) -> jax.Array:
    """1 − Var[R − V]/Var[R]: 1 is a perfect value function, 0 a constant one."""
    return 1.0 - jnp.var(returns - values) / (jnp.var(returns) + 1e-8)
