"""Making gymnasium 1.x environments for pglab's agents, and reading what agents need from them.

:func:`make_env` is ``gymnasium.make`` plus the wrappers every pglab run wants: episode
statistics always (``info["episode"]`` holds the return ``r`` and length ``l`` when an episode
ends) and, optionally, running observation normalisation. Its errors are ``ValueError`` with
a message that says what to do: a misspelt id gets the close registered ids, a missing
version gets the registered versions, a missing optional dependency gets the pip extra.

The wrapper's statistics are plain numpy arrays (:func:`obs_normalization_state`), so an
env snapshot (`pglab.envs.state`) stores them without pickle and a restored env gets them
back with :func:`set_obs_normalization_state`. pglab's training loops do not normalise in
the env: both hold a `pglab.data.ObsNormalizer` per seed, which also normalises
evaluation observations and the final observations of vector envs.

Structured observations: a ``Dict`` or ``Tuple`` observation space of ``Box`` (at most 2-D),
``Discrete`` and ``MultiBinary`` entries (gymnasium's goal-conditioned
``{observation, achieved_goal, desired_goal}`` envs, say) is flattened by :func:`make_env`
with ``gymnasium.wrappers.FlattenObservation`` (``gymnasium.spaces.flatten``: the entries'
values in order, one-hot for the ``Discrete`` ones), so every deep agent sees one vector;
:func:`observation_structure` describes such a space as JSON (the format is
`pglab.policy`'s), which a run records so that its loaded policy flattens the env's own
observations the same way. Images (a ``Box`` of 3 or more dimensions) and deeper nesting
are refused by the agents' checks with a message naming the space and what pglab supports.

:func:`continuous_spec` checks that an env is one the continuous-control agents can drive
(a flat ``Box`` observation, a bounded 1-D ``Box`` action) and returns the dimensions and
bounds they are built from.

References:
    Towers, M. et al. (2024). Gymnasium: A Standard Interface for Reinforcement Learning
    Environments. arXiv:2407.17032.
"""

from __future__ import annotations

import difflib
import json
from dataclasses import dataclass, fields
from typing import Any

import gymnasium
import numpy as np
from gymnasium import error as gym_error
from gymnasium import spaces
from gymnasium.wrappers import (FlattenObservation, NormalizeObservation,
                                RecordEpisodeStatistics, TimeLimit)
from gymnasium.wrappers.vector import NormalizeObservation as VectorNormalizeObservation

from pglab.envs.functional import (
    BRAX_PREFIX,
    JAX_PREFIX,
    FunctionalEnv,
    brax_unavailable_message,
    functional_env,
    functional_twin_specs,
    jax_env_spec,
)

__all__ = ["EnvSpec", "continuous_spec", "flattened_structure", "flattens", "list_env_ids",
           "make_env", "make_functional_env", "obs_normalization_state", "observation_structure",
           "set_obs_normalization_state"]

# gymnasium's own env families and the pip extra that brings each one's dependencies.
_EXTRAS = {"mujoco": "mujoco", "box2d": "box2d", "classic_control": "classic-control",
           "toy_text": "toy-text"}
_STATE_KEYS = ("mean", "var", "count")


def list_env_ids(prefix: str = "") -> list[str]:
    """Sorted ids of every registered environment whose id starts with ``prefix``.

    Args:
        prefix: Case-insensitive prefix, e.g. ``"half"`` or ``"phys2d/"``; empty lists all.

    Returns:
        The matching ids of ``gymnasium.registry``, sorted.
    """
    lowered = prefix.lower()
    return sorted(k for k in gymnasium.registry if k.lower().startswith(lowered))


def make_env(env_id: str, seed: int | None = None, *, normalize_obs: bool = False,
             max_episode_steps: int | None = None, render_mode: str | None = None,
             flatten_obs: bool = True, **kwargs: Any) -> gymnasium.Env:
    """Make a registered gymnasium env with episode statistics and optional obs normalisation.

    The wrappers, innermost first: whatever ``gymnasium.make`` applies (``TimeLimit``, the
    passive env checker, order enforcing), then ``RecordEpisodeStatistics`` (so the recorded
    return is the env's own reward), then ``FlattenObservation`` if ``flatten_obs`` and the
    observation space is one pglab flattens (:func:`flattens`: a ``Dict`` or ``Tuple`` of
    ``Box``, ``Discrete`` and ``MultiBinary`` spaces), then ``NormalizeObservation`` if
    ``normalize_obs`` (so it normalises the flat vector).

    Seeding: when ``seed`` is given the action and observation spaces' samplers are seeded
    with it, so ``env.action_space.sample()`` is reproducible. The env itself is *not*
    reset here: the caller's first ``env.reset(seed=seed)`` seeds the env's own generator
    (resetting here would also feed one observation into the normalisation statistics
    behind the caller's back). Nothing global is seeded.

    Args:
        env_id: A registered id such as ``"HalfCheetah-v5"``; see :func:`list_env_ids`. A
            ``jax:`` id (``"jax:phys2d/CartPole-v1"``, ``"jax:pglab/LQR-v0"``; see
            `pglab.envs.functional.list_jax_env_ids`) makes a JAX-native env's host view,
            `pglab.envs.functional.FunctionalHostEnv`, in the same wrappers.
        seed: Non-negative seed for the spaces' samplers, or None to leave them unseeded.
        normalize_obs: Apply ``gymnasium.wrappers.NormalizeObservation`` (running mean and
            variance, updated on every reset and step until frozen).
        max_episode_steps: Positive time limit overriding the registered one, or None to
            keep the registered one.
        render_mode: One of the env's ``metadata["render_modes"]``, or None.
        flatten_obs: Flatten a structured observation space pglab supports (what every
            deep agent needs); False keeps the env's own observations. Other spaces are
            left as they are either way.
        **kwargs: Passed to ``gymnasium.make`` and on to the env's constructor.

    Returns:
        The wrapped env.

    Raises:
        ValueError: If the id is not registered (the message suggests close ids or the
            registered versions), an optional dependency of the env is missing (the message
            names the package and the pip extra), or an argument is out of range.
    """
    if not isinstance(env_id, str) or not env_id:
        raise ValueError(f"env_id must be a non-empty string such as 'Pendulum-v1', got "
                         f"{env_id!r}; pglab.envs.list_env_ids() lists the registered ids.")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))
                             or seed < 0):
        raise ValueError(f"seed must be None or a non-negative integer, got {seed!r}.")
    if max_episode_steps is not None and (
            isinstance(max_episode_steps, bool)
            or not isinstance(max_episode_steps, (int, np.integer)) or max_episode_steps < 1):
        raise ValueError(f"max_episode_steps must be None (keep the registered limit) or a "
                         f"positive integer, got {max_episode_steps!r}.")
    # gymnasium reads "jax:X" as "import the module jax, then make X": jax: ids go by spec.
    target = _jax_spec(env_id) if env_id.startswith((JAX_PREFIX, BRAX_PREFIX)) else env_id
    try:
        env = gymnasium.make(target,
                             max_episode_steps=None if max_episode_steps is None
                             else int(max_episode_steps),
                             # Only when set: envs without a render_mode argument exist.
                             **({} if render_mode is None else {"render_mode": render_mode}),
                             **kwargs)
    except (gym_error.UnregisteredEnv, gym_error.DeprecatedEnv) as e:
        raise ValueError(_unknown_id_message(env_id)) from e
    except (gym_error.DependencyNotInstalled, ImportError) as e:
        raise ValueError(_missing_dependency_message(env_id, e)) from e

    # gymnasium only warns about an unsupported render mode and then renders nothing.
    modes = env.metadata.get("render_modes", [])
    if render_mode is not None and render_mode not in modes:
        env.close()
        raise ValueError(f"render_mode {render_mode!r} is not supported by {env_id!r}; its "
                         f"render modes are {sorted(modes)} (or None for no rendering).")

    env = RecordEpisodeStatistics(env)
    if flatten_obs and flattens(env.observation_space):
        env = FlattenObservation(env)
    if normalize_obs:
        if not isinstance(env.observation_space, spaces.Box):
            space = env.observation_space
            env.close()
            raise ValueError(f"normalize_obs=True needs a Box observation space (or a Dict or "
                             f"Tuple that flatten_obs=True flattens); {env_id!r} has {space}. "
                             f"Wrap it in gymnasium.wrappers.FlattenObservation first, or pass "
                             f"normalize_obs=False.")
        env = NormalizeObservation(env)
    if seed is not None:
        env.action_space.seed(int(seed))
        env.observation_space.seed(int(seed))
    return env


def _parse_id(env_id: str) -> tuple[str | None, str]:
    """(namespace, name) of an id, tolerating ids gymnasium itself would not parse."""
    try:
        namespace, name, _ = gymnasium.envs.registration.parse_env_id(env_id.split(":")[-1])
    except gym_error.Error:
        return None, env_id
    return namespace, name


def _quoted(ids: list[str]) -> str:
    """'a', 'b' or 'c'."""
    q = [f"'{i}'" for i in ids]
    return q[0] if len(q) == 1 else ", ".join(q[:-1]) + " or " + q[-1]


def _unknown_id_message(env_id: str, registry: Any = None, prefix: str = "",
                        lister: str = "pglab.envs.list_env_ids()") -> str:
    """Message for an id gymnasium does not know: other versions first, then close ids.

    ``registry`` (default gymnasium's) maps ids to specs; ``prefix`` is put before the ids
    it suggests (``"jax:"``, whose ids are the registered ids of their twins with it);
    ``lister`` is the call that lists the known ids.
    """
    registry = gymnasium.registry if registry is None else registry
    namespace, name = _parse_id(env_id)
    key = ((namespace or "").lower(), name.lower())
    versions = sorted((s for s in registry.values()
                       if ((s.namespace or "").lower(), s.name.lower()) == key),
                      key=lambda s: (s.version is not None, s.version or 0))
    if versions:
        ids = [prefix + s.id for s in versions]
        family = f"{versions[-1].namespace}/{versions[-1].name}" if versions[-1].namespace \
            else versions[-1].name
        return (f"unknown environment id {env_id!r}: {prefix + family!r} is registered only "
                f"as {_quoted(ids)}; did you mean {ids[-1]!r} (the newest)?")
    by_lower = {k.lower(): k for k in registry}
    close = difflib.get_close_matches(env_id.lower().removeprefix(prefix), list(by_lower), n=3,
                                      cutoff=0.6)
    hint = (f"did you mean {_quoted([prefix + by_lower[c] for c in close])}?" if close else
            f"{lister} lists the registered ids.")
    return f"unknown environment id {env_id!r}; {hint}"


def _jax_spec(env_id: str) -> gymnasium.envs.registration.EnvSpec:
    """The host env's spec of a ``jax:`` id; ValueError for an unknown one or a ``brax:`` id."""
    if env_id.startswith(BRAX_PREFIX):
        raise ValueError(brax_unavailable_message(env_id))
    spec = jax_env_spec(env_id)
    if spec is None:
        raise ValueError(_unknown_id_message(env_id, functional_twin_specs(), JAX_PREFIX,
                                             "pglab.envs.list_jax_env_ids()"))
    return spec


def make_functional_env(env_id: str, **kwargs: Any) -> FunctionalEnv:
    """The functional env of a ``jax:`` id, for a loop that compiles env and agent together.

    Args:
        env_id: A ``jax:`` id, e.g. ``"jax:phys2d/CartPole-v1"``; see
            `pglab.envs.functional.list_jax_env_ids`.
        **kwargs: Passed to the env's constructor (those of its numpy twin for pglab's).

    Returns:
        The `pglab.envs.functional.FunctionalEnv`: the env and its episode length.

    Raises:
        ValueError: If the id is not a ``jax:`` id (the message suggests close ones), is a
            ``brax:`` id, or an argument is out of range.
    """
    if not isinstance(env_id, str) or not env_id.startswith((JAX_PREFIX, BRAX_PREFIX)):
        raise ValueError(f"make_functional_env needs a 'jax:' id such as "
                         f"'jax:phys2d/CartPole-v1', got {env_id!r}; "
                         f"pglab.envs.list_jax_env_ids() lists them.")
    _jax_spec(env_id)
    return functional_env(env_id, **kwargs)


def _missing_dependency_message(env_id: str, exc: BaseException) -> str:
    """Message for an env whose constructor failed on an import."""
    spec = gymnasium.registry.get(env_id)
    entry = spec.entry_point if spec is not None and isinstance(spec.entry_point, str) else ""
    parts = entry.split(":")[0].split(".")
    family = parts[2] if len(parts) > 2 and parts[:2] == ["gymnasium", "envs"] else None
    extra = _EXTRAS.get(family or "")
    cause = exc if isinstance(exc, ImportError) else exc.__cause__ or exc.__context__
    package = getattr(cause, "name", None)
    if package is None and not isinstance(exc, gym_error.DependencyNotInstalled):
        # A bare ImportError is gymnasium's way of retiring an env (e.g. the mujoco-py based
        # Hopper-v3), not a missing package: point at the versions that are registered.
        namespace, name = _parse_id(env_id)
        others = [s.id for s in gymnasium.registry.values()
                  if (s.namespace, s.name) == (namespace, name) and s.id != env_id]
        hint = f" Other registered versions: {_quoted(sorted(others))}." if others else ""
        return f"environment {env_id!r} could not be made: {exc}{hint}"
    install = (f'install it with pip install "gymnasium[{extra}]"' if extra else
               "install the package the original error names")
    return (f"environment {env_id!r} needs the optional package {package or extra!r}, which "
            f"is not installed; {install}. The original error was: {exc}")


def _find_normalizer(env: Any) -> Any | None:
    """The outermost (single or vector) NormalizeObservation wrapper of env, or None."""
    while env is not None:
        if isinstance(env, (NormalizeObservation, VectorNormalizeObservation)):
            return env
        if not isinstance(env, (gymnasium.Wrapper, gymnasium.vector.VectorWrapper)):
            return None
        env = env.env
    return None


def env_name(env: Any) -> str:
    """The env's registered id if it has one, else its unwrapped class name."""
    spec = getattr(env, "spec", None)
    if spec is not None and getattr(spec, "id", None):
        return repr(spec.id)
    return f"the {type(getattr(env, 'unwrapped', env)).__name__} env"


def obs_normalization_state(env: Any) -> dict[str, np.ndarray] | None:
    """Copies of the running observation statistics, for checkpoints and evaluation envs.

    Args:
        env: An env, possibly wrapped, made with ``normalize_obs=True`` (a vector env with
            ``gymnasium.wrappers.vector.NormalizeObservation`` works too).

    Returns:
        ``{"mean": [obs_dim], "var": [obs_dim], "count": []}`` as numpy arrays (copies, so
        later steps do not change them), or None if env has no NormalizeObservation wrapper.
    """
    norm = _find_normalizer(env)
    if norm is None:
        return None
    rms = norm.obs_rms
    return {"mean": np.array(rms.mean, copy=True), "var": np.array(rms.var, copy=True),
            "count": np.array(rms.count, dtype=np.float64)}


def set_obs_normalization_state(env: Any, state: dict[str, Any]) -> None:
    """Restore running observation statistics saved by :func:`obs_normalization_state`.

    The arrays are copied in, keeping their floating dtype, so an env restored from a
    checkpoint normalises (and goes on updating) exactly as the saved env would have.

    Args:
        env: An env with a NormalizeObservation wrapper (``make_env(..., normalize_obs=True)``).
        state: ``{"mean", "var", "count"}`` with ``mean`` and ``var`` of the observation
            shape, ``var`` non-negative and ``count`` a positive scalar.

    Raises:
        ValueError: If env has no NormalizeObservation wrapper, a key is missing or extra, a
            shape does not match the env's observation shape, or a value is out of range.
    """
    norm = _find_normalizer(env)
    if norm is None:
        raise ValueError(f"{env_name(env)} has no NormalizeObservation wrapper, so there are "
                         f"no observation statistics to set; make it with "
                         f"make_env(..., normalize_obs=True).")
    if not isinstance(state, dict) or set(state) != set(_STATE_KEYS):
        got = sorted(state) if isinstance(state, dict) else type(state).__name__
        raise ValueError(f"observation normalisation state must be a dict with exactly the "
                         f"keys {list(_STATE_KEYS)}, got {got}.")
    shape = np.shape(norm.obs_rms.mean)
    arrays = {}
    for key in ("mean", "var"):
        a = np.array(state[key], copy=True)
        if not np.issubdtype(a.dtype, np.floating):
            a = a.astype(np.asarray(norm.obs_rms.mean).dtype)
        if a.shape != shape:
            raise ValueError(f"observation normalisation state[{key!r}] has shape {a.shape} "
                             f"but {env_name(env)} has observations of shape {shape}; the "
                             f"state was saved from a different environment.")
        if not np.all(np.isfinite(a)) or (key == "var" and np.any(a < 0)):
            raise ValueError(f"observation normalisation state[{key!r}] must be finite"
                             f"{' and non-negative' if key == 'var' else ''}, got {a}.")
        arrays[key] = a
    count = np.asarray(state["count"])
    if count.shape != () or not np.isfinite(count) or not count > 0:
        raise ValueError(f"observation normalisation state['count'] must be a positive finite "
                         f"scalar, got {state['count']!r}.")
    norm.obs_rms.mean, norm.obs_rms.var = arrays["mean"], arrays["var"]
    norm.obs_rms.count = float(count)


@dataclass(frozen=True, eq=False)
class EnvSpec:
    """What a continuous-control agent needs to know about an env's spaces.

    Not to be confused with ``gymnasium.envs.registration.EnvSpec`` (the registry entry).
    """

    obs_dim: int
    """Length of the flat observation vector."""
    act_dim: int
    """Length of the action vector."""
    act_low: np.ndarray
    """Lower action bounds, float32 [act_dim] (read-only)."""
    act_high: np.ndarray
    """Upper action bounds, float32 [act_dim] (read-only)."""
    max_episode_steps: int | None
    """Time limit of an episode, or None if the env has none."""
    flatten: dict | None = None
    """The `observation_structure` of the Dict or Tuple observation space the env flattens
    into the vector (`flattened_structure`), or None if its observations are flat."""

    def __post_init__(self):
        for name in ("obs_dim", "act_dim"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"EnvSpec.{name} must be a positive integer, got {v!r}.")
            object.__setattr__(self, name, int(v))
        for name in ("act_low", "act_high"):
            a = np.array(getattr(self, name), dtype=np.float32)
            if a.shape != (self.act_dim,) or not np.all(np.isfinite(a)):
                raise ValueError(f"EnvSpec.{name} must be a finite array of shape "
                                 f"({self.act_dim},), got {getattr(self, name)!r}.")
            a.flags.writeable = False  # shared by every agent built from this spec
            object.__setattr__(self, name, a)
        if np.any(self.act_low > self.act_high):
            raise ValueError(f"EnvSpec.act_low must not exceed act_high, got act_low="
                             f"{self.act_low} and act_high={self.act_high}.")
        m = self.max_episode_steps
        if m is not None and (isinstance(m, bool) or not isinstance(m, (int, np.integer))
                              or m < 1):
            raise ValueError(f"EnvSpec.max_episode_steps must be None or a positive integer, "
                             f"got {m!r}.")
        object.__setattr__(self, "max_episode_steps", None if m is None else int(m))
        if self.flatten is not None and not isinstance(self.flatten, dict):
            raise ValueError(f"EnvSpec.flatten must be None or an observation_structure dict, "
                             f"got {self.flatten!r}.")

    # Arrays make the generated __eq__ ambiguous, so compare (and hash) by value explicitly.
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, EnvSpec):
            return NotImplemented
        return all(np.array_equal(getattr(self, f.name), getattr(other, f.name))
                   for f in fields(self))

    def __hash__(self) -> int:
        return hash((self.obs_dim, self.act_dim, self.act_low.tobytes(),
                     self.act_high.tobytes(), self.max_episode_steps,
                     json.dumps(self.flatten, sort_keys=True)))


def _max_episode_steps(env: Any) -> int | None:
    """The env's time limit: from its spec, else from a TimeLimit wrapper, else None."""
    spec = getattr(env, "spec", None)
    if spec is not None and spec.max_episode_steps is not None:
        return spec.max_episode_steps
    while isinstance(env, gymnasium.Wrapper):
        if isinstance(env, TimeLimit):
            return env._max_episode_steps  # gymnasium 1.x exposes it only privately
        env = env.env
    return None


# ----------------------------------------------------------------- structured observations

# The entries pglab flattens in a Dict or Tuple observation space; a Box of more dimensions
# is an image (height, width, channels), which an MLP over its flat pixels serves badly.
STRUCTURED_ENTRIES = (spaces.Box, spaces.Discrete, spaces.MultiBinary)
MAX_ENTRY_DIMS = 2


def _entries(space: spaces.Dict | spaces.Tuple) -> list[tuple[str, Any]]:
    """(how a message names it, subspace) of each entry, in flattening order."""
    if isinstance(space, spaces.Dict):
        return [(repr(k), s) for k, s in space.spaces.items()]
    return [(str(i), s) for i, s in enumerate(space.spaces)]


def _structure_problem(space: spaces.Dict | spaces.Tuple) -> tuple[str, str] | None:
    """(what is wrong, what to do) for a Dict or Tuple pglab does not flatten, else None."""
    if isinstance(space, spaces.Dict) and not all(isinstance(k, str) for k in space.spaces):
        return ("its keys are not all strings", "Wrap the env in a gymnasium.ObservationWrapper "
                "whose Dict has string keys.")
    entries = _entries(space)
    if not entries:
        return "it has no entries", "Give the env an observation."
    for label, sub in entries:
        if isinstance(sub, (spaces.Dict, spaces.Tuple)):
            return (f"its entry {label} is itself a {type(sub).__name__}, and pglab flattens "
                    f"one level of nesting", "Wrap the env in a gymnasium.ObservationWrapper "
                    "that gives one Dict or Tuple of such spaces (or flatten it all yourself "
                    "with gymnasium.wrappers.FlattenObservation; the policy then takes the "
                    "flat vector).")
        if not isinstance(sub, STRUCTURED_ENTRIES):
            return (f"its entry {label} is a {type(sub).__name__}", "Wrap the env in a "
                    "gymnasium.ObservationWrapper that encodes that entry as a Box.")
        if isinstance(sub, spaces.Box) and len(sub.shape) > MAX_ENTRY_DIMS:
            return _image_problem(f"its entry {label} is", sub)
    return None


def _image_problem(what: str, box: spaces.Box) -> tuple[str, str]:
    return (f"{what} a Box of shape {box.shape}, an image as far as pglab can tell",
            "pglab has no convolutional encoder: wrap the env in a gymnasium.ObservationWrapper "
            "that turns the pixels into features (or in gymnasium.wrappers.FlattenObservation "
            "to feed the raw pixels as one vector, if that is really wanted).")


def flattens(space: Any) -> bool:
    """Whether pglab flattens ``space`` for its agents: a ``Dict`` (string keys) or ``Tuple``
    of ``Box`` (at most 2-D), ``Discrete`` and ``MultiBinary`` spaces, one level deep."""
    return isinstance(space, (spaces.Dict, spaces.Tuple)) and _structure_problem(space) is None


def observation_structure(space: spaces.Dict | spaces.Tuple) -> dict:
    """The JSON description of a space pglab flattens, as `pglab.policy` reads it:
    ``{"type": "Dict", "spaces": [[key, entry], ...]}`` or ``{"type": "Tuple", "spaces":
    [entry, ...]}`` in flattening order, each entry ``{"type": "Box", "shape", "dtype"}``,
    ``{"type": "Discrete", "n", "start"}`` or ``{"type": "MultiBinary", "shape"}``.

    Raises:
        ValueError: If pglab does not flatten ``space`` (:func:`flattens`).
    """
    if not flattens(space):
        raise ValueError(f"pglab does not flatten the observation space {space}")

    def entry(s: Any) -> dict:
        if isinstance(s, spaces.Discrete):
            return {"type": "Discrete", "n": int(s.n), "start": int(s.start)}
        shape = [int(d) for d in s.shape]
        if isinstance(s, spaces.MultiBinary):
            return {"type": "MultiBinary", "shape": shape}
        return {"type": "Box", "shape": shape, "dtype": np.dtype(s.dtype).name}

    if isinstance(space, spaces.Dict):
        return {"type": "Dict", "spaces": [[k, entry(s)] for k, s in space.spaces.items()]}
    return {"type": "Tuple", "spaces": [entry(s) for s in space.spaces]}


def flattened_structure(env: Any) -> dict | None:
    """The :func:`observation_structure` of the space that ``env``'s ``FlattenObservation``
    wrapper (:func:`make_env`'s) flattens, or None if env flattens no Dict or Tuple."""
    while isinstance(env, gymnasium.Wrapper):
        if type(env) is FlattenObservation and flattens(env.env.observation_space):
            return observation_structure(env.env.observation_space)
        env = env.env
    return None


def check_flat_observations(env: gymnasium.Env, algo: str) -> None:
    """Refuse an observation space that is not a 1-D Box, saying what would make one: one
    paragraph naming the space, why, and what pglab supports."""
    obs = env.observation_space
    if isinstance(obs, spaces.Box) and len(obs.shape) == 1 and obs.shape[0] >= 1:
        return
    name = env_name(env)
    problem = None
    if isinstance(obs, spaces.Box) and len(obs.shape) > MAX_ENTRY_DIMS:
        problem = _image_problem("it is", obs)
    elif isinstance(obs, (spaces.Dict, spaces.Tuple)):
        problem = _structure_problem(obs)
        if problem is None:   # an env pglab's make_env did not make
            raise ValueError(f"{algo} needs a flat vector observation; {name} has {obs}, "
                             f"which pglab flattens: make the env with pglab.envs.make_env "
                             f"(it wraps such spaces in gymnasium.wrappers.FlattenObservation, "
                             f"one-hot for the Discrete entries).")
    if problem is not None:
        why, advice = problem
        raise ValueError(
            f"{algo} needs a flat vector observation, and {name} has {obs}: {why}. pglab's "
            f"deep agents are MLPs over one vector; they take a 1-D Box, or a Dict or Tuple of "
            f"Box (at most {MAX_ENTRY_DIMS}-D), Discrete and MultiBinary spaces, which pglab "
            f"flattens with gymnasium.wrappers.FlattenObservation (one-hot for the Discrete "
            f"entries; the run records the structure, so pglab.load_policy takes the env's "
            f"own observations). {advice}")
    # FlattenObservation handles these (one-hot for the discrete ones), not Graph/Text/...
    flattenable = isinstance(obs, (spaces.Box, spaces.Discrete, spaces.MultiDiscrete,
                                   spaces.MultiBinary))
    hint = ("wrap the env in gymnasium.wrappers.FlattenObservation (one-hot for discrete "
            "parts) to get one" if flattenable else
            "pglab has no wrapper that flattens this space")
    raise ValueError(f"{algo} needs a flat vector observation, a 1-D Box; "
                     f"{name} has {obs}: {hint}.")


def continuous_spec(env: gymnasium.Env, algo: str = "this agent") -> EnvSpec:
    """Check env suits a continuous-control agent and return its dimensions and bounds.

    Args:
        env: A single (not vector) gymnasium env, possibly wrapped.
        algo: The agent's name for error messages, e.g. ``"DDPG/TD3/SAC"``.

    Returns:
        The :class:`EnvSpec` of env.

    Raises:
        ValueError: If the observation space is not a 1-D ``Box`` (the message suggests
            ``gymnasium.wrappers.FlattenObservation`` where it applies, and names what pglab
            supports for images and nested spaces) or the action space is not a 1-D ``Box``
            of floats with finite bounds.
    """
    name = env_name(env)
    check_flat_observations(env, algo)
    obs = env.observation_space
    act = env.action_space
    if not isinstance(act, spaces.Box):
        # ValueError, not TypeError: pglab reports every config/space mismatch as ValueError.
        raise ValueError(  # noqa: TRY004
            f"a continuous (Box) action space is required by {algo}; {name} has {act}. Use an "
            f"on-policy agent with a categorical policy for discrete actions, or choose a "
            f"continuous-action env such as 'Pendulum-v1' or 'HalfCheetah-v5'.")
    if len(act.shape) != 1 or act.shape[0] < 1 or not np.issubdtype(act.dtype, np.floating):
        raise ValueError(f"{algo} needs a 1-D Box action space of floats; {name} has {act}.")
    if not (np.all(np.isfinite(act.low)) and np.all(np.isfinite(act.high))):
        raise ValueError(f"{algo} squashes or clips actions into the action bounds, so they "
                         f"must be finite; {name} has {act} with low={act.low} and "
                         f"high={act.high}. Wrap it in a gymnasium.ActionWrapper whose "
                         f"action_space is a bounded Box.")
    return EnvSpec(obs_dim=int(obs.shape[0]), act_dim=int(act.shape[0]),
                   act_low=act.low, act_high=act.high,
                   max_episode_steps=_max_episode_steps(env), flatten=flattened_structure(env))
