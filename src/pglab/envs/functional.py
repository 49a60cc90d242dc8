"""JAX-native envs: pure functions over pytrees, in gymnasium 1.4's functional interface.

A functional env (``gymnasium.experimental.functional.FuncEnv``) holds no state: ``initial``
draws a state from a key, ``transition`` maps (state, action, key) to the next state, and
``observation``, ``reward``, ``terminal``, ``state_info`` and ``transition_info`` read
states. Every method is pure, so a loop can ``jax.jit`` the env together with the agent and
``jax.vmap`` it over seeds or parameters (``params``, a pytree, defaults to the env's own).

The envs, all named ``jax:<id>`` (see `list_jax_env_ids`):

* ``jax:pglab/LQR-v0``, ``jax:pglab/TwoState-v0``, ``jax:pglab/FiniteMDP-v0``: the
  functional twins of pglab's own envs (`LQRFunctional`, `two_state_functional`,
  `FiniteMDPFunctional`). They take the same keyword arguments, are validated by the same
  code (each builds its numpy twin once and keeps the twin's validated arrays), and step
  identically: from the same state, action and random draw they give the same next state,
  reward, termination, observation encoding and spaces. The draws themselves differ
  (``jax.random`` against numpy), so ``initial_from_uniform``/``transition_from_uniform``
  (finite MDP: inverse-CDF sampling on the twin's own CDFs) and ``initial_from_normal``
  (LQR, whose transition is deterministic) expose the dynamics as functions of the draw.
* ``jax:<id>`` for gymnasium's own functional JAX envs (those in the ``phys2d`` and
  ``tabular`` namespaces, e.g. ``jax:phys2d/CartPole-v1``, ``jax:phys2d/Pendulum-v0``),
  as gymnasium defines them.

Precision: the envs compute in JAX's default float, float32 unless inside
`pglab.theory.precision.float64_scope` (``jax.enable_x64``); in that scope the pglab twins
match their numpy versions bit for bit (the numpy LQR keeps its state in float64).

Two views of each id:

* `FunctionalHostEnv` (what ``pglab.envs.make_env("jax:...")`` returns, inside the usual
  wrappers): a gymnasium ``Env`` stepping the functional env from Python, one jitted call
  per reset and step, with numpy observations (an ``int`` for a ``Discrete`` space, as the
  numpy twins give) and numpy info, so the host loops train on it unchanged. Its keys
  follow gymnasium's ``FunctionalJaxEnv`` exactly (``reset(seed=s)`` starts from
  ``PRNGKey(s)``; each reset and step splits off one key), and it snapshots exactly
  (``get_state``/``set_state``, the `pglab.envs.state` convention).
* `FunctionalEnv` (``pglab.envs.make_functional_env("jax:...")``): the functional env itself
  and the episode length a loop must truncate at, for a loop that compiles env and agent
  together. `functional_reset` and `functional_step` are one reset and one step of it, as
  ``FunctionalJaxEnv`` computes them.

Truncation. Functional envs have no time limit of their own; a loop counts steps. The
limit is the registered one of the twin (200 for ``pglab/LQR-v0``, 500 for
``phys2d/CartPole-v1``), applied by gymnasium's ``TimeLimit``; a finite MDP truncates at its
``horizon`` (the twin's, the effective horizon of γ by default) like `FiniteMDPEnv`, and a
``max_episode_steps`` given to ``make_env`` can only shorten it.

Actions. Under ``jit`` an env cannot raise, and an out-of-range index is clamped silently,
so pglab's functional envs define ``check_action``, which `FunctionalHostEnv` calls before
each step: it refuses what the numpy twins refuse (a wrong shape, a non-finite LQR action,
an out-of-range or masked finite-MDP action), with their messages.

References:
    Towers, M. et al. (2024), "Gymnasium: A Standard Interface for Reinforcement Learning
    Environments", arXiv:2407.17032 (gymnasium.experimental.functional, FuncEnv);
    Lu, C. et al. (2022), "Discovered Policy Optimisation", NeurIPS (PureJaxRL: env and
    agent in one compiled program).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any, NamedTuple

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.envs.functional_jax_env import FunctionalJaxEnv
from gymnasium.envs.registration import EnvSpec, load_env_creator
from gymnasium.experimental.functional import FuncEnv

from pglab.envs.finite import FINITE_MDP_ID, TWO_STATE_ID, FiniteMDPEnv
from pglab.envs.lqr import ENV_ID as LQR_ID
from pglab.envs.lqr import LQREnv
from pglab.theory.mdp import FiniteMDP, two_state

__all__ = ["BRAX_PREFIX", "GYMNASIUM_FUNCTIONAL_NAMESPACES", "JAX_PREFIX",
           "FiniteMDPFunctional", "FiniteMDPParams", "FunctionalEnv", "FunctionalHostEnv",
           "LQRFunctional", "LQRParams", "brax_unavailable_message", "functional_env",
           "functional_reset", "functional_step", "functional_twin_specs", "host_env",
           "jax_env_spec", "list_jax_env_ids", "two_state_functional"]

JAX_PREFIX = "jax:"
BRAX_PREFIX = "brax:"
# Where gymnasium 1.4 registers its functional JAX envs (phys2d: CartPole, Pendulum;
# tabular: Blackjack, CliffWalking). An id there counts only if its entry point is a
# FunctionalJaxEnv (checked), so a numpy env added to these namespaces is not listed.
GYMNASIUM_FUNCTIONAL_NAMESPACES = ("phys2d", "tabular")


# ------------------------------------------------------------------------ finite MDP

class FiniteMDPParams(NamedTuple):
    """A finite MDP's arrays as the functional env reads them (a pytree: vmappable)."""

    P_cdf: Any
    """[S, A, S] cumulative transition probabilities (last entry exactly 1)."""
    rho_cdf: Any
    """[S] cumulative initial distribution."""
    r: Any
    """[S, A] rewards."""
    mask: Any
    """[S, A] bool, the allowed actions."""


def _sample_index(cdf: jax.Array, u: jax.Array) -> jax.Array:
    """Inverse-CDF sampling, as `FiniteMDPEnv` does it: the index i with cdf[i-1] ≤ u < cdf[i]."""
    return jnp.searchsorted(cdf, u, side="right").astype(jnp.int32)


class ParamsFuncEnv(FuncEnv):
    """A functional env whose methods read every number from ``params`` (None: the env's
    ``default_params``), so one compiled step serves all envs of one `structure`."""

    def structure(self) -> tuple:
        """What a compiled step depends on besides ``params``: shapes and dtypes."""
        raise NotImplementedError


class FiniteMDPFunctional(ParamsFuncEnv):
    """`FiniteMDPEnv` as a functional env: the state is the state index (int32 scalar).

    Args: those of `FiniteMDPEnv` (``mdp`` or ``path``, ``horizon``), validated by it.

    Attributes:
        mdp, gamma, horizon: as `FiniteMDPEnv`'s. ``horizon`` is where episodes truncate.

    References:
        Puterman (1994), §6.1; theory.md §0.
    """

    def __init__(self, mdp: FiniteMDP | None = None, path: Any = None,
                 horizon: int | None = None):
        twin = FiniteMDPEnv(mdp=mdp, path=path, horizon=horizon)
        self.mdp, self.gamma, self.horizon = twin.mdp, twin.gamma, twin.horizon
        self.observation_space = twin.observation_space
        self.action_space = twin.action_space
        # The twin's own CDFs, so both draw the same index from the same u.
        self._params = FiniteMDPParams(*twin.sampling_tables())
        super().__init__()

    def get_default_params(self, **kwargs) -> FiniteMDPParams:
        return self._params

    def structure(self) -> tuple:
        return (self.observation_space.n, self.action_space.n)

    def _p(self, params: FiniteMDPParams | None) -> FiniteMDPParams:
        return self.default_params if params is None else params

    def initial_from_uniform(self, u: jax.Array, params: FiniteMDPParams | None = None):
        """s_0 ~ ρ from the uniform draw u ∈ [0, 1)."""
        return _sample_index(jnp.asarray(self._p(params).rho_cdf), u)

    def transition_from_uniform(self, state: jax.Array, action: jax.Array, u: jax.Array,
                                params: FiniteMDPParams | None = None):
        """s' ~ P[s, a, ·] from the uniform draw u ∈ [0, 1)."""
        return _sample_index(jnp.asarray(self._p(params).P_cdf)[state, action], u)

    def initial(self, rng, params=None):
        return self.initial_from_uniform(jax.random.uniform(rng), params)

    def transition(self, state, action, rng, params=None):
        return self.transition_from_uniform(state, action, jax.random.uniform(rng), params)

    def observation(self, state, rng, params=None):
        return state

    def reward(self, state, action, next_state, rng, params=None):
        return jnp.asarray(self._p(params).r)[state, action]

    def terminal(self, state, rng, params=None):
        return jnp.asarray(False)  # discounted: episodes end by truncation only

    def state_info(self, state, params=None) -> dict:
        """``action_mask`` (int8 [A], 1 = allowed) of the state, as `FiniteMDPEnv` gives it."""
        return {"action_mask": jnp.asarray(self._p(params).mask)[state].astype(jnp.int8)}

    def transition_info(self, state, action, next_state, params=None) -> dict:
        return self.state_info(next_state, params)

    def check_action(self, state: Any, action: Any) -> None:
        """Refuse, on the host, the actions `FiniteMDPEnv.step` refuses (same messages)."""
        a = np.asarray(action)
        if a.shape != () or not np.issubdtype(a.dtype, np.integer):
            raise ValueError(f"action must be an integer action index, got {action!r}")
        a, s = int(a), int(state)
        if not 0 <= a < self.action_space.n:
            raise ValueError(f"action must be in [0, {self.action_space.n}), got {a}")
        mask = np.asarray(self.default_params.mask)
        if not mask[s, a]:
            allowed = np.flatnonzero(mask[s]).tolist()
            raise ValueError(f"action {a} is masked in state {s} (the MDP does not define "
                             f"it there); allowed actions: {allowed} (info['action_mask'])")


def two_state_functional(gamma: float = 0.99, stay_rewards: tuple[float, float] = (1.0, 2.0),
                         horizon: int | None = None) -> FiniteMDPFunctional:
    """Theory.md §7's stay/switch problem as a functional env (`pglab.envs.finite.two_state_env`'s
    twin). References: Kakade (2001); theory.md §7."""
    return FiniteMDPFunctional(two_state(gamma, stay_rewards), horizon=horizon)


# ------------------------------------------------------------------------------- LQR

class LQRParams(NamedTuple):
    """An LQR's matrices as the functional env reads them (a pytree: vmappable)."""

    A: Any
    """[n, n]"""
    B: Any
    """[n, m]"""
    Q: Any
    """[n, n]"""
    R: Any
    """[m, m]"""
    m0: Any
    """Variance of each coordinate of x_0."""
    x_bound: Any
    """Terminate when some |x_i| exceeds it or x is not finite; inf never terminates."""


class LQRFunctional(ParamsFuncEnv):
    """`LQREnv` as a functional env: the state is x (JAX's default float, [n]).

    x' = Ax + Bu (no noise: the transition ignores its key), reward −xᵀQx − uᵀRu of the state
    the step starts in, termination when x leaves the box |x_i| ≤ x_bound or stops being
    finite, observation x in ``obs_dtype`` (as far as JAX's precision mode allows). The
    action is applied unclipped, as `LQREnv` does.

    Args: those of `LQREnv` (``A``, ``B``, ``Q``, ``R``, ``m0``, ``x_bound``, ``action_bound``,
        ``state_dim``, ``action_dim``, ``obs_dtype``), validated by it.

    References:
        Anderson & Moore (1990), ch. 2; Peters & Schaal (2008), §4; theory.md §7.
    """

    def __init__(self, **kwargs: Any):
        twin = LQREnv(**kwargs)
        self.state_dim, self.action_dim = twin.state_dim, twin.action_dim
        self.obs_dtype = twin.obs_dtype
        self.observation_space = twin.observation_space
        self.action_space = twin.action_space
        self._params = LQRParams(twin.A, twin.B, twin.Q, twin.R, np.float64(twin.m0),
                                 np.float64(np.inf if twin.x_bound is None else twin.x_bound))
        super().__init__()

    def get_default_params(self, **kwargs) -> LQRParams:
        return self._params

    def structure(self) -> tuple:
        return (self.state_dim, self.action_dim, self.obs_dtype.str)

    def _p(self, params: LQRParams | None, dtype: Any) -> LQRParams:
        p = self.default_params if params is None else params
        return LQRParams(*(jnp.asarray(v, dtype) for v in p))

    def _u(self, action: Any, dtype: Any) -> jax.Array:
        return jnp.asarray(action, dtype).reshape(self.action_dim)

    def initial_from_normal(self, z: jax.Array, params: LQRParams | None = None):
        """x_0 = √m0 · z from a standard normal draw z [n] (`LQREnv.reset`'s formula)."""
        z = jnp.asarray(z)
        return jnp.sqrt(self._p(params, z.dtype).m0) * z

    def initial(self, rng, params=None):
        return self.initial_from_normal(jax.random.normal(rng, (self.state_dim,)), params)

    def transition(self, state, action, rng=None, params=None):
        p = self._p(params, state.dtype)
        return p.A @ state + p.B @ self._u(action, state.dtype)

    def observation(self, state, rng=None, params=None):
        return state.astype(jax.dtypes.canonicalize_dtype(self.obs_dtype))

    def reward(self, state, action, next_state, rng=None, params=None):
        p, u = self._p(params, state.dtype), self._u(action, state.dtype)
        return -(state @ p.Q @ state) - (u @ p.R @ u)

    def terminal(self, state, rng=None, params=None):
        bound = self._p(params, state.dtype).x_bound
        # `not <=` rather than `>`: a NaN state terminates too (unless there is no bound).
        return jnp.isfinite(bound) & ~jnp.all(jnp.abs(state) <= bound)

    def check_action(self, state: Any, action: Any) -> None:
        """Refuse, on the host, the actions `LQREnv.step` refuses (same messages)."""
        u = np.asarray(action, dtype=np.float64)
        if u.size != self.action_dim or u.ndim > 1:
            raise ValueError(f"action must be a vector of {self.action_dim} number(s), got "
                             f"shape {u.shape}")
        if not np.all(np.isfinite(u)):
            raise ValueError(f"action must be finite, got {u.reshape(-1).tolist()}")


# ------------------------------------------------------------ one reset, one step

def _with(params: Any) -> tuple:
    # gymnasium's own envs default `params` to a class, not None: pass it only when given.
    return () if params is None else (params,)


def functional_reset(env: FuncEnv, key: jax.Array, params: Any = None) -> tuple:
    """A fresh episode from ``key``, as ``FunctionalJaxEnv.reset`` computes it.

    Returns:
        ``(state, observation, info)``.
    """
    p = _with(params)
    state = env.initial(key, *p)
    return state, env.observation(state, key, *p), env.state_info(state, *p)


def functional_step(env: FuncEnv, state: Any, action: Any, key: jax.Array,
                    params: Any = None) -> tuple:
    """One step with ``key``, as ``FunctionalJaxEnv.step`` computes it (one key for all parts).

    Returns:
        ``(next_state, observation, reward, terminated, info)``; the observation, termination
        and info are those of ``next_state``, the reward that of (state, action, next_state).
    """
    p = _with(params)
    next_state = env.transition(state, action, key, *p)
    obs = env.observation(next_state, key, *p)
    reward = env.reward(state, action, next_state, key, *p)
    terminated = env.terminal(next_state, key, *p)
    return next_state, obs, reward, terminated, env.transition_info(state, action, next_state,
                                                                    *p)


class _Compiled:
    """A functional env as a static argument of the host's jitted reset and step: equal by
    `ParamsFuncEnv.structure` (their numbers are passed as data), by identity otherwise."""

    __slots__ = ("env", "key")

    def __init__(self, env: FuncEnv):
        self.env = env
        self.key = (type(env), env.structure()) if isinstance(env, ParamsFuncEnv) else env

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _Compiled) and other.key == self.key

    def __hash__(self) -> int:
        return hash(self.key)


@functools.partial(jax.jit, static_argnums=0)
def _host_reset(c: _Compiled, params: Any, rng: jax.Array) -> tuple:
    key, rng = jax.random.split(rng)  # FunctionalJaxEnv: `rng, self.rng = split(self.rng)`
    return (rng, *functional_reset(c.env, key, params))


@functools.partial(jax.jit, static_argnums=0)
def _host_step(c: _Compiled, params: Any, state: Any, action: Any, rng: jax.Array) -> tuple:
    key, rng = jax.random.split(rng)
    return (rng, *functional_step(c.env, state, action, key, params))


# --------------------------------------------------------------------- the host view

class FunctionalHostEnv(FunctionalJaxEnv):
    """A functional env as an ordinary gymnasium env with numpy in and out (the host loops').

    Reset and step are each one jitted call (`functional_reset`/`functional_step` with the
    key split inside), with the keys of gymnasium's ``FunctionalJaxEnv``, so both give the
    same episodes from the same seed. Observations come back as numpy arrays in the
    observation space's dtype, or a Python ``int`` for a ``Discrete`` space; info values as
    numpy arrays; the reward as a float and the termination as a bool.

    Args:
        func_env: the functional env.
        horizon: truncate after this many steps (None: never; gymnasium's ``TimeLimit``
            usually does it). A finite MDP's own horizon.
        metadata: the env's metadata (its ``render_modes``); ``"jax"`` is set False, since
            this env returns numpy arrays.
        render_mode: one of ``metadata["render_modes"]`` or None.

    Raises:
        ValueError: for a render mode the env does not have.
    """

    def __init__(self, func_env: FuncEnv, *, horizon: int | None = None,
                 metadata: dict | None = None, render_mode: str | None = None):
        metadata = {"render_modes": [], **(metadata or {}), "jax": False}
        if render_mode is not None and render_mode not in metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not supported by "
                             f"{type(func_env).__name__}; its render modes are "
                             f"{sorted(metadata['render_modes'])} (or None for no rendering).")
        super().__init__(func_env, metadata=metadata, render_mode=render_mode)
        self.horizon = horizon
        self.state = None
        self._t = 0
        self._compiled = _Compiled(func_env)
        # gymnasium's envs default params to constants of their own: pass none, as
        # FunctionalJaxEnv does. pglab's take theirs as data (one device copy per precision).
        self._params = func_env.default_params if isinstance(func_env, ParamsFuncEnv) else None
        self._device_params: dict[bool, Any] = {}

    def _params_here(self) -> Any:
        if self._params is None:
            return None
        x64 = bool(jax.config.jax_enable_x64)  # thread-local inside jax.enable_x64
        if x64 not in self._device_params:
            self._device_params[x64] = jax.device_put(self._params)
        return self._device_params[x64]

    def _obs(self, obs: Any) -> Any:
        space = self.observation_space
        if isinstance(space, spaces.Discrete):
            return int(obs)
        if isinstance(space, spaces.Box):
            return np.asarray(obs, dtype=space.dtype)
        return jax.tree.map(np.asarray, obs)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode; ``seed`` restarts the key stream at ``PRNGKey(seed)``."""
        gymnasium.Env.reset(self, seed=seed)
        if seed is not None:
            self.rng = jax.random.PRNGKey(seed)
        self.rng, self.state, obs, info = _host_reset(self._compiled, self._params_here(),
                                                      self.rng)
        self._t = 0
        obs, info = jax.device_get((obs, info))
        return self._obs(obs), info

    def step(self, action: Any):
        if self.state is None:
            raise RuntimeError(f"{type(self).__name__}.step called before reset")
        check = getattr(self.func_env, "check_action", None)
        if check is not None:
            check(self.state, action)
        self.rng, self.state, obs, reward, terminated, info = _host_step(
            self._compiled, self._params_here(), self.state, np.asarray(action), self.rng)
        self._t += 1
        obs, reward, terminated, info = jax.device_get((obs, reward, terminated, info))
        truncated = self.horizon is not None and self._t >= self.horizon
        return self._obs(obs), float(reward), bool(terminated), truncated, info

    # --- the pglab.envs.state convention: the functional state, the key, the step count ---
    def get_state(self) -> dict:
        """The state's leaves and the key as numpy arrays (None before the first reset)."""
        leaves = None if self.state is None else [np.asarray(x)
                                                  for x in jax.tree.leaves(self.state)]
        return {"state": leaves, "rng": np.asarray(self.rng), "t": self._t}

    def set_state(self, state: dict) -> None:
        rng = np.asarray(state["rng"])
        if rng.shape != np.shape(self.rng) or rng.dtype != np.asarray(self.rng).dtype:
            raise ValueError(f"state['rng'] must be a {np.asarray(self.rng).dtype} array of "
                             f"shape {np.shape(self.rng)}, got {rng.dtype} {rng.shape}")
        t = int(state["t"])
        if t < 0:
            raise ValueError(f"state['t'] must be >= 0, got {t}")
        leaves = state["state"]
        if leaves is None:
            self.state = None
        else:
            shapes = jax.eval_shape(functools.partial(_host_reset, self._compiled),
                                    self._params_here(), self.rng)[1]
            want = jax.tree.leaves(shapes)
            if len(leaves) != len(want) or any(
                    np.shape(x) != w.shape or np.asarray(x).dtype != w.dtype
                    for x, w in zip(leaves, want)):
                raise ValueError(f"state['state'] must be arrays of shapes and dtypes "
                                 f"{[(w.shape, str(w.dtype)) for w in want]}")
            self.state = jax.tree.unflatten(jax.tree.structure(shapes),
                                            [jnp.asarray(x) for x in leaves])
        self.rng, self._t = jnp.asarray(rng), t


# -------------------------------------------------------------------------- the ids

# pglab's own functional envs, by the id of their numpy twin.
_PGLAB_FUNCTIONAL = {LQR_ID: LQRFunctional, TWO_STATE_ID: two_state_functional,
                     FINITE_MDP_ID: FiniteMDPFunctional}


def _gymnasium_functional_class(spec: EnvSpec) -> type | None:
    """The FunctionalJaxEnv class a registered spec makes, or None if it makes another env."""
    if spec.namespace not in GYMNASIUM_FUNCTIONAL_NAMESPACES or spec.entry_point is None:
        return None
    try:
        creator = (load_env_creator(spec.entry_point) if isinstance(spec.entry_point, str)
                   else spec.entry_point)
    except (ImportError, AttributeError, gymnasium.error.DependencyNotInstalled):
        return None
    return creator if isinstance(creator, type) and issubclass(creator, FunctionalJaxEnv) \
        else None


def functional_twin_specs() -> dict[str, EnvSpec]:
    """The registered gymnasium specs of the envs that have a ``jax:`` id, by their own id
    (``"pglab/LQR-v0"``, ``"phys2d/CartPole-v1"``, ...)."""
    out = {i: gymnasium.spec(i) for i in _PGLAB_FUNCTIONAL}
    for spec in list(gymnasium.registry.values()):
        if _gymnasium_functional_class(spec) is not None:
            out[spec.id] = spec
    return out


def list_jax_env_ids(prefix: str = "") -> list[str]:
    """Sorted ``jax:`` ids whose id (with or without ``jax:``) starts with ``prefix``
    (case-insensitive)."""
    p = prefix.lower().removeprefix(JAX_PREFIX)
    return sorted(JAX_PREFIX + i for i in functional_twin_specs() if i.lower().startswith(p))


def jax_env_spec(env_id: str) -> EnvSpec | None:
    """The gymnasium ``EnvSpec`` that makes the host env of a ``jax:`` id, or None if the id
    is not one. It is not registered (``gymnasium.make("jax:X")`` means "import the module
    jax, then make X"); ``gymnasium.make`` and ``gymnasium.make_vec`` take it directly. The
    time limit, reward threshold and keyword arguments are the twin's."""
    twin = functional_twin_specs().get(env_id.removeprefix(JAX_PREFIX)) \
        if env_id.startswith(JAX_PREFIX) else None
    if twin is None:
        return None
    return EnvSpec(id=env_id, entry_point="pglab.envs.functional:host_env",
                   kwargs={**twin.kwargs, "jax_id": env_id},
                   max_episode_steps=twin.max_episode_steps,
                   reward_threshold=twin.reward_threshold,
                   nondeterministic=twin.nondeterministic)


def _build(jax_id: str, kwargs: dict) -> tuple[FuncEnv, dict]:
    """(functional env, metadata) of a ``jax:`` id; KeyError if it is not one."""
    twin_id = jax_id.removeprefix(JAX_PREFIX) if jax_id.startswith(JAX_PREFIX) else None
    if twin_id in _PGLAB_FUNCTIONAL:
        return _PGLAB_FUNCTIONAL[twin_id](**kwargs), {"render_modes": []}
    cls = _gymnasium_functional_class(gymnasium.spec(twin_id)) if twin_id else None
    if cls is None:
        raise KeyError(jax_id)
    try:
        frozen = tuple(sorted(kwargs.items()))
        hash(frozen)
    except TypeError:
        return _gymnasium_func_env(cls, kwargs), dict(cls.metadata)
    return _shared_gymnasium_func_env(cls, frozen), dict(cls.metadata)


def _gymnasium_func_env(cls: type, kwargs: dict) -> FuncEnv:
    # gymnasium's entry points build the functional env (methods jitted) and wrap it.
    inner = cls(**kwargs)
    func_env = inner.func_env
    inner.close()
    return func_env


@functools.cache
def _shared_gymnasium_func_env(cls: type, frozen_kwargs: tuple) -> FuncEnv:
    """One functional env per class and arguments: it is stateless, and sharing it lets
    every host env of it share one compiled reset and step (they are keyed by identity)."""
    return _gymnasium_func_env(cls, dict(frozen_kwargs))


def host_env(jax_id: str, render_mode: str | None = None, **kwargs: Any) -> FunctionalHostEnv:
    """The entry point of `jax_env_spec`: the `FunctionalHostEnv` of a ``jax:`` id."""
    func_env, metadata = _build(jax_id, kwargs)
    return FunctionalHostEnv(func_env, horizon=getattr(func_env, "horizon", None),
                             metadata=metadata, render_mode=render_mode)


@dataclass(frozen=True)
class FunctionalEnv:
    """A ``jax:`` id's functional env, for a loop that compiles env and agent together."""

    env_id: str
    """The ``jax:`` id."""
    env: FuncEnv
    """The functional env (pure methods; see `functional_reset` and `functional_step`)."""
    max_episode_steps: int | None
    """Truncate episodes after this many steps (the twin's time limit, or a finite MDP's
    horizon); None: never."""


def functional_env(env_id: str, **kwargs: Any) -> FunctionalEnv:
    """The `FunctionalEnv` of a ``jax:`` id (`pglab.envs.make_functional_env` checks the id
    and says what to use instead).

    Raises:
        KeyError: if ``env_id`` is not a ``jax:`` id.
    """
    twin = functional_twin_specs()[env_id.removeprefix(JAX_PREFIX)] \
        if env_id.startswith(JAX_PREFIX) else None
    if twin is None:
        raise KeyError(env_id)
    func_env, _ = _build(env_id, {**twin.kwargs, **kwargs})
    limits = [n for n in (twin.max_episode_steps, getattr(func_env, "horizon", None))
              if n is not None]
    return FunctionalEnv(env_id, func_env, min(limits) if limits else None)


def brax_unavailable_message(env_id: str) -> str:
    """What to say about a ``brax:`` id while pglab has no Brax envs."""
    return (f"environment id {env_id!r} names a Brax env, which would come with the optional "
            f"extra pglab[brax]; that extra is not available yet (no Brax envs in this pglab). "
            f"Use a gymnasium id such as 'HalfCheetah-v5' on the host loop, or a JAX-native "
            f"'jax:' id (pglab.envs.list_jax_env_ids()).")
