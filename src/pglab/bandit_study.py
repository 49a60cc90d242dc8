"""The TD3-ALD paper's continuous-bandit illustration: action noise vs a Langevin actor.

A one-step, one-dimensional continuous bandit whose reward r(a) has a broad, low local
maximum and a narrow, high global one (a sum of Gaussian bumps). An actor a = θ (a single
parameter) follows the deterministic policy gradient ∂r_w(a)/∂a|_{a=θ} of a small MLP
critic r_w regressed on the (a, r(a)) pairs it has observed. Two ways to explore are
compared with everything else — critic, replay buffer, step counts, actor step size and
RMSProp preconditioner — shared:

* ``"action-noise"`` (TD3's recipe): collect a = clip(θ + N(0, σ²)), update θ by RMSProp
  on −r_w(θ). Exploration happens in the data; the actor itself is deterministic.
* ``"langevin"`` (TD3-ALD): collect the unperturbed a = θ, update θ by RMSProp-
  preconditioned SGLD (`pglab.optim.sgld.preconditioned_sgld`) on −r_w(θ), annealing
  β_t = β t^(−0.25). Exploration happens in the actor's parameter.

`optax.rmsprop` (ε inside the square root) is exactly the drift of preconditioned SGLD, so
the strategies differ only in *where* the noise enters. Why action noise stays local: the
DPG actor does gradient ascent on r_w, so once θ sits on a maximum of r_w it stays there
however good the critic is — noisy data can only move it through critic *errors*, and σ =
0.1 shows the critic nothing of a bump 1.1 away. The Langevin actor's noise, √(2η) C^(−1/2)ξ,
grows where the critic's gradient is small (C ≈ |∂r_w/∂a|/β_t), as on a broad, flat peak:
θ itself leaves the basin, the critic learns wherever θ goes, and the drift (≈ η per step
under RMSProp whatever the slope) carries θ up the higher bump, whose steep, narrow peak
keeps the noise small. Roughly, the spread around a peak of curvature k is √(β_t/k): wide
on the local bump (k ≈ 5.6), narrow on the global one (k ≈ 100), and annealing shrinks both.

Measured with the defaults (`BanditConfig`; 10⁴ steps, tol = 0.1): over seeds 0–119 the
Langevin actor ended on the global maximum in 82 % of runs (within 0.03 of a* on average)
and the action-noise actor in none; every one of those ended on the local maximum. Over
seeds 0–49, action noise with σ ∈ {0.05, 0.2, 0.3, 0.5, 1} (the paper's σ grid reaches 1)
hit it in 0, 4, 14, 6 and 2 % of runs, and only through early critic errors. The Langevin
actor needs a temperature far above the paper's MuJoCo grid (β ∈ 1e-4 … 1e-10): with
β = 0.03 it hit it in 2 %, with 0.3 in 20 %, with 1 and 3 in 70 %; see `BanditConfig`.

The environment (`pglab.envs.bandit`) is pure (deterministic, stateless, one step), so the
study does not step `ContinuousBanditEnv` from Python: `reward_fn` *is* its step, and whole
runs are one jitted `lax.scan`, vmapped over seeds (ARCHITECTURE.md, "Seeds are a batch
axis"). The gymnasium env is there for the generic agents and loops
(``pglab/ContinuousBandit-v0``).

Everything is float32 explicitly, whatever JAX's default float (a caller inside
`pglab.theory.float64_scope`, or with JAX_ENABLE_X64 set): the hit rates above are
float32 measurements.

References:
    Kamalaruban, Tekin, Rolland, Cevher, "Reinforcement Learning with Langevin Dynamics"
    (TD3-ALD), §4 (continuous-bandit illustration), eqs. 5–7 and 12. Silver et al. (2014),
    "Deterministic policy gradient algorithms", ICML. theory.md §10.
"""

from __future__ import annotations

import dataclasses
import functools
import io
import math
import numbers
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

from pglab.envs.bandit import DEFAULT_BUMPS, ContinuousBanditEnv, bump_reward, check_bumps
from pglab.io import atomic_write
from pglab.optim.sgld import preconditioned_sgld

__all__ = ["STRATEGIES", "BanditConfig", "Critic", "bandit_study", "critic_value",
           "dpg_gradient", "plot_bandit", "run_bandit"]

STRATEGIES = ("action-noise", "langevin")


# ---------------------------------------------------------------------------------------
# configuration


def _pos(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, numbers.Real) or not (
            math.isfinite(float(v)) and float(v) > 0):
        raise ValueError(f"{name} must be finite and > 0, got {v!r}")
    return float(v)


def _pos_int(name: str, v: Any) -> int:
    if isinstance(v, bool) or not isinstance(v, numbers.Integral) or int(v) < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
    return int(v)


@dataclasses.dataclass(frozen=True)
class BanditConfig:
    """Settings of the continuous-bandit study; both strategies share all but σ and β.

    The defaults are the ones the study reports (see `bandit_study`). γ_rms = 0.99 and
    δ = 1e-8 are the baselines' RMSProp settings and Adam 1e-3 the paper's critic (theory.md
    §10); σ = 0.1 is TD3's exploration noise. The paper's main text gives no actor learning
    rate; η = 3e-3 lets θ cross the interval (≈ η per step under RMSProp) in a few hundred
    steps. β = 1.5 is far above the paper's MuJoCo grid (1e-4 … 1e-10): here the critic's
    slopes are O(1) and the noise std per step is ≈ √(2ηβ_t / |∂r_w/∂a|), so at β = 0.03
    the Langevin actor almost never leaves the local basin (2 % of 50 seeds reach a*; 20 %
    at β = 0.3, 70 % at β = 1 and at β = 3, 82 % at 1.5 over 120 seeds). β_1 = 1.5 annealed
    by t^(−0.25) over 10⁴ steps ends at β_T ≈ 0.15: hot enough early to leave the broad
    local bump, cold enough late to stay within ~0.03 of the narrow global one. Shorter runs
    cool less (6000 steps: ~72 %); a faster actor (η = 1e-2) outruns the critic, and its
    first steps then follow the random initial critic, which lands even action noise on the
    global bump in ~30 % of seeds.
    """

    steps: int = 10_000
    """Environment steps per run; one critic and one actor update per step."""
    sigma: float = 0.1
    """Action-noise standard deviation σ > 0 (strategy "action-noise" only)."""
    beta: float = 1.5
    """Langevin temperature β > 0 at t = 1 (strategy "langevin" only)."""
    anneal_r: float = 0.25
    """Exponent r ∈ [0, 1] of the annealing β_t = β t^(−r) (the paper's 0.25)."""
    lr: float = 3e-3
    """Actor learning rate η > 0, RMSProp and preconditioned SGLD alike."""
    rms_decay: float = 0.99
    """RMSProp decay γ_rms ∈ [0, 1), both actor optimisers."""
    eps: float = 1e-8
    """δ ≥ 0 inside the RMSProp square root, both actor optimisers."""
    critic_lr: float = 1e-3
    """Adam learning rate > 0 of the critic."""
    hidden: tuple[int, ...] = (32, 32)
    """Hidden layer widths of the tanh MLP critic."""
    buffer_size: int = 512
    """Replay ring capacity ≥ 1 (most recent (a, r) pairs)."""
    batch_size: int = 64
    """Critic minibatch size ≥ 1, drawn uniformly from the filled part of the ring."""
    theta0: float = 0.0
    """Initial actor parameter θ₀ (the interval's centre by default), in [low, high]."""
    tol: float = 0.1
    """|a_final − a*| < tol counts as reaching the global maximum; tol > 0."""
    low: float = -1.0
    """Lower end of the action interval."""
    high: float = 1.0
    """Upper end of the action interval, > low."""
    bumps: tuple[tuple[float, float, float], ...] = DEFAULT_BUMPS
    """(centre, height, width) of the reward's Gaussian bumps (see `ContinuousBanditEnv`)."""

    def __post_init__(self):
        for name in ("steps", "buffer_size", "batch_size"):
            object.__setattr__(self, name, _pos_int(name, getattr(self, name)))
        for name in ("sigma", "beta", "lr", "critic_lr", "tol"):
            object.__setattr__(self, name, _pos(name, getattr(self, name)))
        r = self.anneal_r
        if isinstance(r, bool) or not isinstance(r, numbers.Real) or not 0 <= float(r) <= 1:
            raise ValueError(f"anneal_r must lie in [0, 1], got {r!r}")
        d = self.rms_decay
        if isinstance(d, bool) or not isinstance(d, numbers.Real) or not 0 <= float(d) < 1:
            raise ValueError(f"rms_decay must lie in [0, 1), got {d!r}")
        e = self.eps
        if isinstance(e, bool) or not isinstance(e, numbers.Real) or not (
                math.isfinite(float(e)) and float(e) >= 0):
            raise ValueError(f"eps must be finite and >= 0, got {e!r}")
        try:
            hidden = tuple(int(h) for h in self.hidden)
        except (TypeError, ValueError):
            raise ValueError(f"hidden must be a sequence of widths >= 1, "
                             f"got {self.hidden!r}") from None
        if not hidden or min(hidden) < 1:
            raise ValueError(f"hidden must be a non-empty sequence of widths >= 1, "
                             f"got {self.hidden!r}")
        object.__setattr__(self, "hidden", hidden)
        object.__setattr__(self, "bumps", check_bumps(self.bumps))
        low, high = float(self.low), float(self.high)
        if not (math.isfinite(low) and math.isfinite(high) and low < high):
            raise ValueError(f"low and high must be finite with low < high, "
                             f"got {self.low!r}, {self.high!r}")
        t0 = float(self.theta0)
        if not low <= t0 <= high:
            raise ValueError(f"theta0 must lie in [low, high] = [{low}, {high}], got {t0!r}")
        for name, v in (("anneal_r", float(r)), ("rms_decay", float(d)), ("eps", float(e)),
                        ("low", low), ("high", high), ("theta0", t0)):
            object.__setattr__(self, name, v)

    def env(self) -> ContinuousBanditEnv:
        """The `ContinuousBanditEnv` with this config's interval and bumps."""
        return ContinuousBanditEnv(self.low, self.high, self.bumps)


# ---------------------------------------------------------------------------------------
# critic and deterministic policy gradient


class Critic(nn.Module):
    """r_w(a): a tanh MLP from a scalar action to a scalar reward estimate (float32)."""

    hidden: tuple[int, ...] = (32, 32)

    @nn.compact
    def __call__(self, a: jax.Array) -> jax.Array:
        """Args: a: actions [B]. Returns: r_w(a), [B]."""
        x = a.astype(jnp.float32)[..., None]
        for width in self.hidden:
            x = nn.tanh(nn.Dense(width, dtype=jnp.float32, param_dtype=jnp.float32)(x))
        return nn.Dense(1, dtype=jnp.float32, param_dtype=jnp.float32)(x)[..., 0]


@functools.partial(jax.jit, static_argnames=("hidden",))
def critic_value(params: Any, a: jax.Array, hidden: tuple[int, ...] = (32, 32)) -> jax.Array:
    """r_w(a) for actions ``a`` of any shape (elementwise), float32."""
    a = jnp.asarray(a, jnp.float32)
    return Critic(tuple(hidden)).apply(params, a.reshape(-1)).reshape(a.shape)


@functools.partial(jax.jit, static_argnames=("hidden",))
def dpg_gradient(params: Any, theta: jax.Array, hidden: tuple[int, ...] = (32, 32)) -> jax.Array:
    """The deterministic policy gradient ∂r_w(a)/∂a at a = θ (μ_θ = θ, so ∇_θ μ_θ = 1).

    Args:
        params: critic parameters.
        theta: actor parameters, any shape (elementwise).
        hidden: the critic's hidden widths.

    Returns:
        dr_w/da evaluated at each θ, the shape of ``theta``, float32.

    References:
        Silver et al. (2014), eq. 6; TD3-ALD paper eq. 3.
    """
    theta = jnp.asarray(theta, jnp.float32)
    grad = jax.vmap(jax.grad(lambda a: critic_value(params, a, hidden)))
    return grad(theta.reshape(-1)).reshape(theta.shape)


# ---------------------------------------------------------------------------------------
# one run as a pure scan


class _State(NamedTuple):
    theta: jax.Array           # [] float32, the actor parameter = the action
    langevin: jax.Array        # [] bool, which strategy this run follows
    rms: Any                   # optax.rmsprop state ("action-noise" actor)
    sgld: Any                  # preconditioned-SGLD state ("langevin" actor)
    critic: Any                # critic parameters
    critic_opt: Any            # Adam state
    buf_a: jax.Array           # [N] float32 ring of collected actions
    buf_r: jax.Array           # [N] float32 their rewards
    count: jax.Array           # [] int32, transitions stored so far
    key: jax.Array             # typed PRNG key for action noise and minibatches


def _optimisers(cfg: BanditConfig):
    # ε inside the square root in both, so RMSProp is exactly the drift of preconditioned
    # SGLD at β = 1: the strategies then differ only in where the noise enters.
    rms = optax.rmsprop(cfg.lr, decay=cfg.rms_decay, eps=cfg.eps, eps_in_sqrt=True)
    sgld = preconditioned_sgld(cfg.lr, cfg.beta, anneal_r=cfg.anneal_r,
                               rms_decay=cfg.rms_decay, eps=cfg.eps)
    return rms, sgld, optax.adam(cfg.critic_lr)


def _init(cfg: BanditConfig, key: jax.Array, langevin: jax.Array) -> _State:
    k_critic, k_sgld, k_run = jax.random.split(key, 3)
    rms, sgld, adam = _optimisers(cfg)
    theta = jnp.asarray(cfg.theta0, jnp.float32)
    critic = Critic(cfg.hidden).init(k_critic, jnp.zeros([1], jnp.float32))
    n = cfg.buffer_size
    # One seed = one key for everything; the SGLD noise key is derived from it, and the
    # critic's initialisation is the same for both strategies (a paired comparison).
    return _State(theta, jnp.asarray(langevin, bool), rms.init(theta),
                  sgld.init(theta)._replace(key=k_sgld), critic, adam.init(critic),
                  jnp.zeros([n], jnp.float32), jnp.zeros([n], jnp.float32),
                  jnp.zeros([], jnp.int32), k_run)


def _step(cfg: BanditConfig, state: _State, _: Any):
    """Collect one (a, r(a)), update the critic once (Adam, MSE), then the actor once.

    Both strategies live in one program, selected by ``state.langevin``: a strategy is then
    data rather than code, so one compilation serves every (strategy, seed) pair of a study
    and both are vmapped together. Each step draws the same random numbers either way.
    """
    rms, sgld, adam = _optimisers(cfg)
    k_noise, k_batch, key = jax.random.split(state.key, 3)
    low, high = jnp.float32(cfg.low), jnp.float32(cfg.high)
    # TD3 explores in the data (a = θ + N(0, σ²)); TD3-ALD collects the unperturbed θ and
    # explores through the actor's update instead.
    sigma = jnp.where(state.langevin, jnp.float32(0), jnp.float32(cfg.sigma))
    a = jnp.clip(state.theta + sigma * jax.random.normal(k_noise, (), jnp.float32), low, high)
    r = bump_reward(a, cfg.bumps)
    n = cfg.buffer_size
    slot = state.count % n
    buf_a, buf_r = state.buf_a.at[slot].set(a), state.buf_r.at[slot].set(r)
    count = state.count + 1

    idx = jax.random.randint(k_batch, (cfg.batch_size,), 0, jnp.minimum(count, n))

    def critic_loss(w):
        return jnp.mean((critic_value(w, buf_a[idx], cfg.hidden) - buf_r[idx]) ** 2)

    c_upd, critic_opt = adam.update(jax.grad(critic_loss)(state.critic), state.critic_opt)
    critic = optax.apply_updates(state.critic, c_upd)

    # The actor maximises r_w(θ): optax minimises, so it is handed −∂r_w/∂a (theory.md §10).
    g = -dpg_gradient(critic, state.theta, cfg.hidden)
    u_rms, rms_state = rms.update(g, state.rms, state.theta)
    u_sgld, sgld_state = sgld.update(g, state.sgld, state.theta)
    # Both optimiser states advance on the same gradient; only the selected update moves θ,
    # so the other state is inert (neither feeds back into anything).
    u = jnp.where(state.langevin, u_sgld, u_rms)
    # Projection onto the interval keeps a = θ a valid action; a clip inside r_w(clip(θ))
    # would instead zero the gradient and strand θ outside.
    theta = jnp.clip(state.theta + u, low, high).astype(jnp.float32)
    new = _State(theta, state.langevin, rms_state, sgld_state, critic, critic_opt,
                 buf_a, buf_r, count, key)
    return new, (theta, a, r)


@functools.lru_cache(maxsize=32)
def _compiled(cfg: BanditConfig):
    """A jitted function (keys [B], langevin [B] bool) → (θ_0 … θ_T [B, T+1], actions
    [B, T], rewards [B, T], final critic parameters with a leading [B] axis)."""

    def one(key, langevin):
        state = _init(cfg, key, langevin)
        final, (theta, a, r) = jax.lax.scan(functools.partial(_step, cfg), state, None,
                                            length=cfg.steps)
        return jnp.concatenate([state.theta[None], theta]), a, r, final.critic

    return jax.jit(jax.vmap(one))


def _check_seeds(seeds: Any) -> np.ndarray:
    seeds = np.asarray(seeds)
    if seeds.ndim != 1 or seeds.size == 0 or not np.issubdtype(seeds.dtype, np.integer) \
            or seeds.min() < 0 or seeds.max() >= 2 ** 32:
        raise ValueError(f"seeds must be a non-empty 1-D sequence of ints in [0, 2**32), "
                         f"got {seeds!r}")
    return seeds.astype(np.int64)


def _check_strategies(strategies: Sequence[str]) -> tuple[str, ...]:
    strategies = tuple(strategies)
    if not strategies or any(s not in STRATEGIES for s in strategies):
        raise ValueError(f"strategies must be a non-empty sequence drawn from {STRATEGIES}, "
                         f"got {strategies!r}")
    return strategies


def _simulate(cfg: BanditConfig, strategies: tuple[str, ...],
              seeds: np.ndarray) -> dict[str, dict[str, Any]]:
    """Every (strategy, seed) pair as one vmapped batch; results split per strategy."""
    n_seeds = len(seeds)
    all_seeds = np.tile(seeds, len(strategies))
    langevin = np.repeat([s == "langevin" for s in strategies], n_seeds)
    keys = jax.vmap(jax.random.key)(jnp.asarray(all_seeds, jnp.uint32))
    theta, a, r, critic = jax.device_get(_compiled(cfg)(keys, jnp.asarray(langevin)))
    a_star, _ = cfg.env().global_max
    out = {}
    for i, s in enumerate(strategies):
        rows = slice(i * n_seeds, (i + 1) * n_seeds)
        final = theta[rows, -1].astype(np.float32)
        out[s] = {
            "theta": theta[rows].astype(np.float32),
            "actions": a[rows].astype(np.float32),
            "rewards": r[rows].astype(np.float32),
            "final_action": final,
            "final_reward": bump_reward(final.astype(np.float64), cfg.bumps),
            "reached_global": np.abs(final.astype(np.float64) - a_star) < cfg.tol,
            "critic": jax.tree_util.tree_map(lambda x, rows=rows: x[rows], critic),
        }
    return out


def _config(config: BanditConfig | None, overrides: dict[str, Any]) -> BanditConfig:
    base = BanditConfig() if config is None else config
    fields = {f.name for f in dataclasses.fields(BanditConfig)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(f"unknown BanditConfig field(s) {unknown}; valid: {sorted(fields)}")
    return dataclasses.replace(base, **overrides)


def run_bandit(strategy: str, seed: int, config: BanditConfig | None = None,
               **overrides: Any) -> dict[str, Any]:
    """One run of the continuous-bandit illustration.

    Args:
        strategy: ``"action-noise"`` (collect θ + N(0, σ²), RMSProp actor) or
            ``"langevin"`` (collect θ, preconditioned-SGLD actor with β_t = β t^(−r)).
        seed: int in [0, 2**32); seeds the critic's initialisation, the action noise or
            the SGLD noise, and the minibatches.
        config: base settings (default `BanditConfig()`).
        **overrides: `BanditConfig` fields to replace, e.g. ``steps=1000, sigma=0.2``.

    Returns:
        A dict with ``strategy``, ``seed``, ``theta`` (θ_0 … θ_T, numpy float32 [T+1]),
        ``actions`` and ``rewards`` (the collected pairs, [T]), ``final_action`` (θ_T),
        ``final_reward`` (r(θ_T)), ``reached_global`` (|θ_T − a*| < tol), ``critic`` (the
        final critic parameters, numpy; evaluate with `critic_value`), ``a_star``,
        ``r_star`` and ``config`` (the resolved settings as a dict).

    Raises:
        ValueError: on an unknown strategy, a bad seed or an invalid setting.

    References:
        Kamalaruban, Tekin, Rolland, Cevher, "Reinforcement Learning with Langevin
        Dynamics", §4 and eq. 12.
    """
    cfg = _config(config, overrides)
    if strategy not in STRATEGIES:
        raise ValueError(f"strategy must be one of {STRATEGIES}, got {strategy!r}")
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) \
            or not 0 <= seed < 2 ** 32:
        raise ValueError(f"seed must be an int in [0, 2**32), got {seed!r}")
    out = _simulate(cfg, _check_strategies([strategy]), _check_seeds([seed]))[strategy]
    a_star, r_star = cfg.env().global_max
    return {
        "strategy": strategy, "seed": int(seed),
        "theta": out["theta"][0], "actions": out["actions"][0], "rewards": out["rewards"][0],
        "final_action": float(out["final_action"][0]),
        "final_reward": float(out["final_reward"][0]),
        "reached_global": bool(out["reached_global"][0]),
        "critic": jax.tree_util.tree_map(lambda x: x[0], out["critic"]),
        "a_star": a_star, "r_star": r_star, "config": dataclasses.asdict(cfg),
    }


def bandit_study(seeds: Sequence[int] | int = 20, config: BanditConfig | None = None,
                 strategies: Sequence[str] = STRATEGIES, **overrides: Any) -> dict[str, Any]:
    """Both strategies over the same seeds: every (strategy, seed) run in one vmapped program.

    With the defaults (`BanditConfig`: 10⁴ steps, σ = 0.1, β = 1.5, η = 3e-3, landscape
    `DEFAULT_BUMPS`) the Langevin actor ends within tol = 0.1 of the global maximum in
    82 % of seeds and the action-noise actor in none (measured over seeds 0–49 and, 82.5 %,
    over 0–119); see the module docstring for why.

    Args:
        seeds: the seeds, or an int n meaning ``range(n)``; the same seeds serve every
            strategy (as in the paper's protocol).
        config: base settings (default `BanditConfig()`).
        strategies: which of `STRATEGIES` to run.
        **overrides: `BanditConfig` fields to replace.

    Returns:
        A dict with ``config`` (resolved settings), ``seeds`` [S], ``a_star``, ``r_star``,
        ``local_maxima`` (list of (a, r)), ``landscape`` (``a`` and ``r`` on a grid, for
        plotting) and ``results``: strategy → dict of ``theta`` [S, T+1], ``actions``,
        ``rewards`` [S, T], ``final_action`` [S], ``final_reward`` [S], ``reached_global``
        [S] bool, ``critic`` (final critic parameters, leaves [S, ...]) and ``hit_rate``
        (fraction of seeds reaching the global maximum).

    Raises:
        ValueError: on an unknown strategy, bad seeds or an invalid setting.

    References:
        Kamalaruban, Tekin, Rolland, Cevher, "Reinforcement Learning with Langevin
        Dynamics", §4.
    """
    cfg = _config(config, overrides)
    if isinstance(seeds, numbers.Integral) and not isinstance(seeds, bool):
        seeds = list(range(_pos_int("seeds", seeds)))
    seeds = _check_seeds(seeds)
    strategies = _check_strategies(strategies)
    env = cfg.env()
    results = _simulate(cfg, strategies, seeds)
    for out in results.values():
        out["hit_rate"] = float(np.mean(out["reached_global"]))
    grid = np.linspace(cfg.low, cfg.high, 801)
    return {
        "config": dataclasses.asdict(cfg), "seeds": seeds,
        "a_star": env.global_max[0], "r_star": env.global_max[1],
        "local_maxima": list(env.local_maxima),
        "landscape": {"a": grid, "r": env.reward_fn(grid)},
        "results": results,
    }


# ---------------------------------------------------------------------------------------
# figure

_COLOURS = {"action-noise": "tab:orange", "langevin": "tab:blue"}
_LABELS = {"action-noise": "action noise + RMSProp", "langevin": "Langevin (pSGLD)"}


def plot_bandit(study: dict[str, Any], path: str | os.PathLike) -> Path:
    """Write the study's figure as a PNG: the landscape with final actions, and θ_t per seed.

    Top: r(a) with the global (star) and local (triangles) maxima and, below the curve, one
    marker per seed at its final action, one row per strategy. Bottom: θ_t against t for
    every seed, one colour per strategy, with a* and the local maxima as dashed lines.

    Args:
        study: the output of `bandit_study`.
        path: where to write (parent folders are created; the write is atomic).

    Returns:
        The path written.
    """
    # matplotlib's object API with no pyplot: no global backend switch, nothing left open.
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 7), layout="constrained")
    top, bottom = fig.subplots(2, 1, height_ratios=(1, 1.3))
    land = study["landscape"]
    top.plot(land["a"], land["r"], color="black", lw=1.5, label="r(a)")
    top.plot([study["a_star"]], [study["r_star"]], "*", ms=14, color="gold", mec="black",
             label=f"global max a* = {study['a_star']:.3f}")
    for i, (a, r) in enumerate(study["local_maxima"]):
        top.plot([a], [r], "v", ms=9, color="grey", mec="black",
                 label="local max" if i == 0 else None)
    r_max = float(np.max(land["r"]))
    for row, (s, res) in enumerate(study["results"].items()):
        y = -0.08 * r_max * (row + 1)
        fa = np.asarray(res["final_action"])
        top.plot(fa, np.full_like(fa, y), "|", ms=14, mew=1.5, color=_COLOURS.get(s),
                 label=f"final θ, {_LABELS.get(s, s)} ({res['hit_rate']:.0%} global)")
    top.set_xlabel("action a")
    top.set_ylabel("reward r(a)")
    top.set_xlim(study["config"]["low"], study["config"]["high"])
    top.set_title("Continuous bandit (TD3-ALD §4): final actions per seed")
    top.legend(fontsize=8, loc="upper left")

    for s, res in study["results"].items():
        theta = np.asarray(res["theta"])
        # ≤ ~2000 points per line: the figure looks the same and renders 5x faster.
        stride = max(1, theta.shape[1] // 2000)
        t = np.arange(theta.shape[1])[::stride]
        # The deterministic action-noise paths overlap almost exactly: draw them on top.
        z, alpha = (3, 0.9) if s == "action-noise" else (2, 0.35)
        for i, row in enumerate(theta[:, ::stride]):
            bottom.plot(t, row, color=_COLOURS.get(s), lw=0.8, alpha=alpha, zorder=z,
                        label=_LABELS.get(s, s) if i == 0 else None)
    bottom.axhline(study["a_star"], color="gold", ls="--", lw=1, label="a*")
    for i, (a, _) in enumerate(study["local_maxima"]):
        bottom.axhline(a, color="grey", ls="--", lw=1, label="local max" if i == 0 else None)
    bottom.set_xlabel("step t")
    bottom.set_ylabel("actor parameter θ_t = a")
    bottom.set_ylim(study["config"]["low"] - 0.05, study["config"]["high"] + 0.05)
    # Below the axes: the paths fill the whole panel.
    bottom.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=4)

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    return atomic_write(path, buf.getvalue())
