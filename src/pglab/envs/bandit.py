"""The TD3-ALD paper's continuous bandit (§4) as a gymnasium env: one step, one action.

The reward r(a) is a sum of Gaussian bumps (`bump_reward`); the default landscape has a
broad, low local maximum and a narrow, high global one, so an actor that follows the local
slope from the middle of the interval settles on the wrong peak. `ContinuousBanditEnv` is
registered as ``pglab/ContinuousBandit-v0`` for the generic agents and loops; the paper's
illustration on it, action noise against a Langevin actor, is `pglab.bandit_study`.

References:
    Kamalaruban, Tekin, Rolland, Cevher, "Reinforcement Learning with Langevin Dynamics"
    (TD3-ALD), §4 (continuous-bandit illustration).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, ClassVar

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

__all__ = ["DEFAULT_BUMPS", "ENV_ID", "ContinuousBanditEnv", "bump_reward", "check_bumps"]

ENV_ID = "pglab/ContinuousBandit-v0"

# (centre, height, width) of each Gaussian bump. The local bump is broad and centred left of
# the middle, so from θ₀ = 0 the slope points left (r'(0) ≈ −0.69 while the global bump
# contributes ~1e-6): a greedy actor climbs the local peak. The global bump is twice as
# high but 3x narrower and 1.1 away, far outside a σ = 0.1 action-noise neighbourhood;
# between them r falls to ≈ 0.02 near a = 0.27.
DEFAULT_BUMPS: tuple[tuple[float, float, float], ...] = ((-0.5, 0.5, 0.3), (0.6, 1.0, 0.1))

# ---------------------------------------------------------------------------------------
# the reward landscape


def check_bumps(bumps: Any) -> tuple[tuple[float, float, float], ...]:
    """``bumps`` as (centre, height, width) float triples, each finite with height and width
    > 0; raises ValueError naming ``bumps`` otherwise."""
    try:
        out = tuple((float(c), float(h), float(w)) for c, h, w in bumps)
    except (TypeError, ValueError):
        raise ValueError(f"bumps must be a sequence of (centre, height, width) triples, "
                         f"got {bumps!r}") from None
    if not out:
        raise ValueError("bumps must hold at least one (centre, height, width) triple")
    for c, h, w in out:
        if not all(math.isfinite(x) for x in (c, h, w)) or h <= 0 or w <= 0:
            raise ValueError(f"bumps: each triple needs a finite centre and height > 0, "
                             f"width > 0, got {(c, h, w)!r}")
    return out


def bump_reward(a: Any, bumps: Sequence[tuple[float, float, float]] = DEFAULT_BUMPS) -> Any:
    """r(a) = Σ_k h_k exp(−(a − c_k)² / (2 w_k²)), elementwise.

    Args:
        a: actions, any shape; a jax array (or tracer) is evaluated with `jax.numpy` in its
            own dtype, anything else with numpy (float64 unless a float32 array is given).
        bumps: (centre c_k, height h_k, width w_k) triples.

    Returns:
        Rewards of the shape of ``a``, a jax array for jax input and numpy otherwise.
    """
    if isinstance(a, jax.Array):
        xp, a = jnp, a if jnp.issubdtype(a.dtype, jnp.floating) else a.astype(jnp.float32)
    else:
        xp, a = np, np.asarray(a, dtype=np.result_type(np.asarray(a).dtype, np.float32))
    out = xp.zeros_like(a)
    for c, h, w in bumps:
        # Constants are Python floats, so they take the dtype of ``a`` (no float64 promotion).
        out = out + h * xp.exp(-((a - c) ** 2) * (0.5 / (w * w)))
    return out


def _maxima(bumps, low: float, high: float) -> list[tuple[float, float]]:
    """All local maxima (a, r(a)) of the bump sum on [low, high], boundaries included."""
    from scipy.optimize import minimize_scalar

    # Grid spacing well under the narrowest width, then a bounded 1-D refinement in each
    # bracketing cell: exact to ~1e-10 even where overlapping bumps shift a peak off c_k.
    w_min = min(w for _, _, w in bumps)
    n = int(min(max(20 * (high - low) / w_min, 2001), 200_001))
    grid = np.linspace(low, high, n)
    r = bump_reward(grid, bumps)
    left = np.concatenate([[-np.inf], r[:-1]])
    right = np.concatenate([r[1:], [-np.inf]])
    found = []
    for i in np.flatnonzero((r > left) & (r >= right)):
        if 0 < i < n - 1:
            res = minimize_scalar(lambda x: -float(bump_reward(x, bumps)),
                                  bounds=(grid[i - 1], grid[i + 1]), method="bounded",
                                  options={"xatol": 1e-12})
            a = float(res.x)
        else:  # r decreases into the interval: the boundary itself is a local maximum
            a = float(grid[i])
        found.append((a, float(bump_reward(a, bumps))))
    return found


class ContinuousBanditEnv(gym.Env):
    """A one-step continuous bandit with a multimodal reward (TD3-ALD paper §4).

    Every episode is one step: the observation is the constant vector [0.], the action a
    (clipped to [low, high]) earns r(a) = `bump_reward` (a, bumps), and the episode ends
    (``terminated=True``). The reward is deterministic, so ``seed`` only seeds the action
    space's sampler. ``info`` holds the clipped ``action`` and its ``regret`` r* − r(a).

    Args:
        low: lower end of the action interval.
        high: upper end, > low.
        bumps: (centre, height, width) triples of the Gaussian bumps; the default has a
            broad local maximum near a = −0.5 (r = 0.5) and a narrow global one at
            a = 0.6 (r = 1). Its maxima must be isolated: exactly one global one.
        render_mode: only ``None`` (nothing to render).

    Attributes:
        global_max: (a*, r(a*)), the argmax of r on the interval and its value.
        local_maxima: the other local maxima (a, r(a)), boundaries included, by action.

    Raises:
        ValueError: on an empty or non-finite interval, bad bumps, or a landscape whose two
            highest maxima tie (no unique global maximum).

    References:
        Kamalaruban, Tekin, Rolland, Cevher, "Reinforcement Learning with Langevin
        Dynamics", §4.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self, low: float = -1.0, high: float = 1.0,
                 bumps: Sequence[tuple[float, float, float]] = DEFAULT_BUMPS,
                 render_mode: str | None = None):
        low, high = float(low), float(high)
        if not (math.isfinite(low) and math.isfinite(high) and low < high):
            raise ValueError(f"low and high must be finite with low < high, got {low}, {high}")
        if render_mode is not None:
            raise ValueError(f"render_mode must be None, got {render_mode!r}")
        self.render_mode = render_mode
        self.low, self.high = low, high
        self.bumps = check_bumps(bumps)
        maxima = _maxima(self.bumps, low, high)
        ranked = sorted(maxima, key=lambda m: -m[1])
        if len(ranked) > 1 and ranked[0][1] - ranked[1][1] < 1e-9 * max(1.0, ranked[0][1]):
            raise ValueError(f"bumps: the global maximum must be unique, got maxima {ranked}")
        self.global_max: tuple[float, float] = ranked[0]
        self.local_maxima: tuple[tuple[float, float], ...] = tuple(
            m for m in maxima if m != self.global_max)
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.action_space = spaces.Box(low, high, shape=(1,), dtype=np.float32)
        self._obs = np.zeros(1, dtype=np.float32)

    def reward_fn(self, a: Any) -> Any:
        """r(a) on actions of any shape, numpy or jax (see `bump_reward`); no clipping."""
        return bump_reward(a, self.bumps)

    def get_state(self) -> dict:
        """Nothing to save: every episode is one step (the `pglab.envs.state` convention)."""
        return {}

    def set_state(self, state: dict) -> None:
        del state

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.action_space.seed(seed)
        return self._obs.copy(), {}

    def step(self, action):
        # Out-of-range actions are clipped, not rejected: exploration noise may overshoot.
        a = float(np.clip(np.asarray(action, dtype=np.float64).reshape(-1)[0],
                          self.low, self.high))
        r = float(self.reward_fn(a))
        return self._obs.copy(), r, True, False, {"action": a,
                                                   "regret": self.global_max[1] - r}


if ENV_ID not in gym.registry:  # re-imports (e.g. importlib.reload) must not re-register
    gym.register(id=ENV_ID, entry_point="pglab.envs.bandit:ContinuousBanditEnv")
