"""A `pglab.theory.mdp.FiniteMDP` as a gymnasium env, and theory.md §7's two-state problem.

The observation is the state index (``Discrete(S)``), the action an index (``Discrete(A)``);
``reset`` draws s_0 ~ ρ, and ``step(a)`` pays r[s, a] and moves to s' ~ P[s, a, ·], so the
expected discounted return of a policy π from ``reset`` is the exact V^π(ρ) of
`pglab.theory.evaluation.value` (up to the truncation below). γ is the MDP's, but the env
does not discount: it is there for the agent (``env.unwrapped.gamma``).

Horizon. A discounted MDP has no terminal states, so ``terminated`` is always False and
episodes end by **truncation** after ``horizon`` steps. The default is the effective horizon
H = ⌈ln(1e-3)/ln γ⌉, the first H with γ^H ≤ 1e-3: the steps cut off carry at most 0.1 % of
the discounted weight Σ_t γ^t (688 steps for γ = 0.99, 66 for γ = 0.9, 1 for γ = 0). The
env truncates by itself rather than through a registered ``TimeLimit`` because the horizon
depends on γ, which ``pglab/FiniteMDP-v0`` only learns at ``make`` time; a ``TimeLimit``
from ``make(..., max_episode_steps=T)`` still works on top (the shorter limit wins).
The exact value of the truncated problem is V^π(ρ) − γ^H ρᵀP_π^H V^π.

Masked actions. A FiniteMDP may forbid some actions in some states (``mdp.mask``); taking
one raises ValueError, since the MDP does not define what it does (its rows of P and r are
stored as zeros). ``info["action_mask"]`` (int8 [A], 1 = allowed, the convention of
gymnasium's toy-text envs) gives the allowed actions of the state just entered, so
``env.action_space.sample(mask=info["action_mask"])`` draws only allowed ones.

Registered ids:

* ``pglab/TwoState-v0``: Kakade's stay/switch problem, pglab's instance (theory.md §7,
  `pglab.theory.mdp.two_state`): γ = 0.99, stay pays 1 in s1 and 2 in s2, ρ = δ_{s1}.
  Keyword arguments ``gamma``, ``stay_rewards`` and ``horizon`` are passed through.
* ``pglab/FiniteMDP-v0``: any MDP, given as ``mdp=`` (a `FiniteMDP`) or ``path=`` (an
  ``.npz`` written by `FiniteMDP.save`).

The env itself is numpy only: the MDP's arrays are copied to float64 numpy arrays once.

References:
    Puterman, "Markov Decision Processes" (1994), §6.1 (discounted MDPs); Kakade (2001),
    "A natural policy gradient", NIPS 14 (the two-state problem); theory.md §0 and §7.
"""

from __future__ import annotations

import math
import numbers
import os
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from pglab.theory.mdp import FiniteMDP, two_state

__all__ = ["FINITE_MDP_ID", "TWO_STATE_ID", "FiniteMDPEnv", "effective_horizon",
           "two_state_env"]

TWO_STATE_ID = "pglab/TwoState-v0"
FINITE_MDP_ID = "pglab/FiniteMDP-v0"

# The discounted weight the default horizon may cut off (see effective_horizon).
HORIZON_TAIL = 1e-3


def effective_horizon(gamma: float, tail: float = HORIZON_TAIL) -> int:
    """The smallest H ≥ 1 with γ^H ≤ tail: truncating there drops ≤ tail of Σ_t γ^t.

    Args:
        gamma: discount in [0, 1).
        tail: the fraction of the discounted weight allowed to be cut off, in (0, 1).

    Returns:
        H = max(1, ⌈ln(tail)/ln γ⌉); 1 for γ = 0.
    """
    gamma, tail = float(gamma), float(tail)
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma is {gamma}, must be in [0, 1)")
    if not 0.0 < tail < 1.0:
        raise ValueError(f"tail is {tail}, must be in (0, 1)")
    if gamma == 0.0:
        return 1
    h = max(1, math.ceil(math.log(tail) / math.log(gamma)))
    # ceil of a rounded quotient can land one short; the definition is what counts.
    return h + 1 if gamma**h > tail else h


def _cdf(p: np.ndarray) -> np.ndarray:
    """Cumulative sums along the last axis, normalised so the last entry is exactly 1.

    With u ~ U[0, 1), ``searchsorted(cdf, u, side="right")`` is then an index with
    probability p (inverse-CDF sampling): a zero-probability index owns an empty interval,
    and no u can fall past the end, so rounding never selects an impossible state.
    """
    c = np.cumsum(p, axis=-1)
    total = c[..., -1:]
    # Masked (s, a) rows are all zero; give them any valid CDF, they are never sampled.
    c = np.where(total > 0, c / np.where(total > 0, total, 1.0), 1.0)
    c[..., -1] = 1.0
    return c


class FiniteMDPEnv(gym.Env):
    """A finite discounted MDP as a gymnasium env (see the module docstring).

    Args:
        mdp: the `pglab.theory.mdp.FiniteMDP` to run; exactly one of ``mdp`` and ``path``.
        path: an ``.npz`` file written by `FiniteMDP.save` (read with `FiniteMDP.load`,
            which never unpickles).
        horizon: truncate episodes after this many steps (an integer ≥ 1); default
            `effective_horizon` (γ).
        render_mode: only None (nothing to render).

    Attributes:
        mdp: the FiniteMDP.
        gamma: its discount (float), for the agent.
        horizon: the truncation horizon in use.

    Raises:
        ValueError: if neither or both of ``mdp`` and ``path`` are given, ``mdp`` is not a
            FiniteMDP, the file is not a valid MDP (`FiniteMDP.load`'s message), or
            ``horizon`` is not an integer ≥ 1.

    References:
        Puterman (1994), §6.1; theory.md §0.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self, mdp: FiniteMDP | None = None, path: str | os.PathLike | None = None,
                 horizon: int | None = None, render_mode: str | None = None):
        if render_mode is not None:
            raise ValueError(f"render_mode must be None (FiniteMDPEnv renders nothing), got "
                             f"{render_mode!r}")
        self.render_mode = render_mode
        if (mdp is None) == (path is None):
            raise ValueError("FiniteMDPEnv needs exactly one of mdp= (a "
                             "pglab.theory.mdp.FiniteMDP) and path= (an .npz written by "
                             f"FiniteMDP.save), got mdp={mdp!r} and path={path!r}")
        if path is not None:
            mdp = FiniteMDP.load(path)
        elif not isinstance(mdp, FiniteMDP):
            raise ValueError(f"mdp must be a pglab.theory.mdp.FiniteMDP, got "
                             f"{type(mdp).__name__}")
        self.mdp = mdp
        self.gamma = float(mdp.gamma)
        if horizon is None:
            horizon = effective_horizon(self.gamma)
        if isinstance(horizon, bool) or not isinstance(horizon, numbers.Integral) \
                or int(horizon) < 1:
            raise ValueError(f"horizon must be None (the effective horizon of γ) or an "
                             f"integer >= 1, got {horizon!r}")
        self.horizon = int(horizon)
        self._P = np.asarray(mdp.P, dtype=np.float64)
        self._r = np.asarray(mdp.r, dtype=np.float64)
        self._rho = np.asarray(mdp.rho, dtype=np.float64)
        self._mask = np.asarray(mdp.mask, dtype=bool)
        self._P_cdf, self._rho_cdf = _cdf(self._P), _cdf(self._rho)
        S, A = self._r.shape
        self.observation_space = spaces.Discrete(S)
        self.action_space = spaces.Discrete(A)
        self._s: int | None = None
        self._t = 0

    def sampling_tables(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The arrays this env samples from: the transition and start CDFs (inverse-CDF
        sampling, last entry exactly 1), the rewards r[s, a] and the action mask, all as
        float64/bool numpy arrays. A twin that must draw the same index from the same
        uniform (`pglab.envs.functional`) uses these rather than recomputing them."""
        return self._P_cdf, self._rho_cdf, self._r, self._mask

    # --- the pglab.envs.state convention: the current state and the step count ---
    def get_state(self) -> dict:
        """The current state index (None before the first reset) and the steps taken."""
        return {"s": self._s, "t": self._t}

    def set_state(self, state: dict) -> None:
        s, t = state["s"], int(state["t"])
        if s is not None:
            s = int(s)
            if not 0 <= s < self.observation_space.n:
                raise ValueError(f"state['s'] must be in [0, {self.observation_space.n}), "
                                 f"got {s}")
        if t < 0:
            raise ValueError(f"state['t'] must be >= 0, got {t}")
        self._s, self._t = s, t

    def _draw(self, cdf: np.ndarray) -> int:
        return int(np.searchsorted(cdf, self.np_random.random(), side="right"))

    def _info(self) -> dict:
        return {"action_mask": self._mask[self._s].astype(np.int8)}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Draw s_0 ~ ρ and start counting steps from 0."""
        super().reset(seed=seed)
        self._s, self._t = self._draw(self._rho_cdf), 0
        return self._s, self._info()

    def step(self, action):
        if self._s is None:
            raise RuntimeError("FiniteMDPEnv.step called before reset")
        a = np.asarray(action)
        if a.shape != () or not np.issubdtype(a.dtype, np.integer):
            raise ValueError(f"action must be an integer action index, got {action!r}")
        a = int(a)
        if not 0 <= a < self.action_space.n:
            raise ValueError(f"action must be in [0, {self.action_space.n}), got {a}")
        s = self._s
        if not self._mask[s, a]:
            allowed = np.flatnonzero(self._mask[s]).tolist()
            raise ValueError(f"action {a} is masked in state {s} (the MDP does not define "
                             f"it there); allowed actions: {allowed} (info['action_mask'])")
        reward = float(self._r[s, a])
        self._s = self._draw(self._P_cdf[s, a])
        self._t += 1
        return self._s, reward, False, self._t >= self.horizon, self._info()


def two_state_env(gamma: float = 0.99, stay_rewards: tuple[float, float] = (1.0, 2.0),
                  horizon: int | None = None, render_mode: str | None = None) -> FiniteMDPEnv:
    """Theory.md §7's stay/switch problem (`pglab.theory.mdp.two_state`) as an env.

    State 0 is s1, 1 is s2; action 0 stays (reward stay_rewards[s]), action 1 switches
    (reward 0). ρ = δ_{s1}. The default horizon is 688 steps for γ = 0.99.

    References:
        Kakade (2001); theory.md §7.
    """
    return FiniteMDPEnv(two_state(gamma, stay_rewards), horizon=horizon,
                        render_mode=render_mode)


# Re-imports (e.g. importlib.reload) must not re-register. No max_episode_steps: the env
# truncates at its own horizon (see the module docstring).
if TWO_STATE_ID not in gym.registry:
    gym.register(id=TWO_STATE_ID, entry_point="pglab.envs.finite:two_state_env")
if FINITE_MDP_ID not in gym.registry:
    gym.register(id=FINITE_MDP_ID, entry_point="pglab.envs.finite:FiniteMDPEnv")
