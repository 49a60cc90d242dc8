"""Exact, JSON-serialisable snapshots of an env's dynamic state, for mid-episode checkpoints.

An off-policy run that checkpoints in the middle of an episode must resume so that the
continuation is bit-identical to the run that was never interrupted. :func:`env_state`
walks the wrapper chain of a single (not vector) gymnasium env and records everything that
changes while it runs; :func:`restore_env_state` writes it into a freshly made env of the
same id and wrappers (``make_env(env_id, ...)`` with the same arguments)::

    state = env_state(env)                        # None if some part is unsupported
    text = json.dumps(state)                      # plain JSON: no pickle
    env2 = make_env(env_id, seed=..., normalize_obs=..., max_episode_steps=...)
    restore_env_state(env2, json.loads(text))     # env2 now continues exactly as env would

What is recorded:

* Wrappers (matched by exact type, outermost first): ``TimeLimit`` (elapsed steps),
  ``OrderEnforcing`` (has-reset flag), ``PassiveEnvChecker`` (which one-off checks have run),
  ``RecordEpisodeStatistics`` (return and length accumulators, episode count, the time since
  the episode started, the return/length/time queues), ``NormalizeObservation`` (running
  mean, variance and count via :func:`pglab.envs.make.obs_normalization_state`, the update
  flag) and ``Autoreset`` (its flag). A few wrappers that hold no dynamic state
  (``ClipAction``, ``RescaleAction``, ``FlattenObservation``, ``DtypeObservation``,
  ``ReshapeObservation``, ``RescaleObservation``, ``ClipReward``, ``FilterObservation``) are
  passed over. Any other wrapper, including subclasses of the ones above, makes the env
  unsupported: :func:`env_state` returns None.
* The unwrapped env's generator ``_np_random`` (its bit generator's state; None stays None)
  and ``_np_random_seed``.
* The unwrapped env's dynamics:

  - gymnasium's MuJoCo envs (subclasses of ``gymnasium.envs.mujoco.MujocoEnv`` defined in
    ``gymnasium.envs.mujoco``): the full integration state from
    ``mujoco.mj_getState(model, data, buf, mjSTATE_INTEGRATION)`` (time, qpos, qvel, act,
    history, warm start, ctrl, applied forces, mocap, equality flags, user and plugin data,
    plastic state), plus copies of the derived, fixed-size ``MjData`` arrays (body, geom and
    site poses, com-based quantities, forces, sensor data, ...). Restoring calls
    ``mj_setState``, then ``mj_forward``, then writes the derived arrays back: after an
    ``mj_step`` they describe the state *before* the last substep (MuJoCo computes them
    before integrating), and envs such as Ant, Humanoid, Reacher and Pusher read them before
    stepping to compute the reward, so recomputing them from the current state would change
    the next reward. Models with MuJoCo's sleeping enabled (``mjENBL_SLEEP``) are
    unsupported, since which trees are asleep is not part of any ``mjtState``.
  - Classic control (``Pendulum``, ``MountainCarContinuous``, ``MountainCar``, ``CartPole``,
    ``Acrobot``): ``state`` and the other per-episode attributes (Pendulum's ``last_u``,
    CartPole's ``steps_beyond_terminated``).
  - Any other env class that defines ``get_state()`` and ``set_state(state)`` (the pglab
    convention for its own envs): ``get_state()`` returns a dict with string keys of the
    env's per-episode attributes (values may be None, bools, ints, floats, strings, numpy
    arrays and scalars, and tuples, lists and string-keyed dicts of these), and
    ``set_state(state)`` puts such a dict back. The env's ``_np_random`` is handled here and
    should be left out. Other env classes are unsupported.
* The samplers of ``env.action_space`` and ``env.observation_space`` (so
  ``env.action_space.sample()`` continues the same sequence) when they are fundamental
  spaces or ``Tuple``/``Dict`` of them; other space types are left as they are.

Not recorded: rendering state, the PassiveEnvChecker's pending comparison data (the
one-off data-reuse warning is checked against a placeholder instead), MuJoCo's contact and
constraint (``efc_*``) arrays and solver statistics (recomputed by the next step before
anything reads them), and configuration (model options, constructor arguments). A
snapshot of a closed env is not meaningful.

The format: the snapshot is a dict of JSON types only (no floats at all, so
``json.dumps(state, allow_nan=False)`` works). Values are encoded as themselves when they are
None, bools, ints (of any size) or strings; otherwise as a dict with a ``"type"`` key:
``{"type": "float", "hex": float.hex(x)}``, ``{"type": "ndarray" | "npscalar", "dtype":
dtype.str, "shape": [...], "data": base64 of the raw C-order bytes}``, and ``"tuple"``,
``"list"``, ``"deque"`` (with ``"maxlen"``), ``"dict"`` holding encoded ``"items"``. Every
value round-trips bit for bit, NaN payloads included.
"""

from __future__ import annotations

import base64
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium import wrappers as gw

from pglab.envs.make import obs_normalization_state, set_obs_normalization_state

__all__ = ["env_state", "restore_env_state", "supports_state"]

FORMAT = "pglab.env_state/1"


class _Unsupported(Exception):
    """Raised inside env_state when some part of the env cannot be snapshotted."""


# --------------------------------------------------------------------------- value codec

def _encode(v: Any) -> Any:
    """Encode a value as JSON types only, exactly (see the module docstring)."""
    if v is None or isinstance(v, (bool, str)):
        return v
    # numpy scalars first: np.float64 is a subclass of float and must keep its type.
    if isinstance(v, (np.ndarray, np.generic)):
        a = np.asarray(v)
        if a.dtype.hasobject or a.dtype.fields is not None or a.dtype.kind not in "biufc":
            raise _Unsupported(f"a numpy value of dtype {a.dtype}")
        return {"type": "ndarray" if isinstance(v, np.ndarray) else "npscalar",
                "dtype": a.dtype.str, "shape": list(a.shape),
                "data": base64.b64encode(np.ascontiguousarray(a).tobytes()).decode("ascii")}
    if isinstance(v, int):
        return int(v)
    if isinstance(v, float):
        return {"type": "float", "hex": float(v).hex()}
    if isinstance(v, tuple):
        return {"type": "tuple", "items": [_encode(x) for x in v]}
    if isinstance(v, list):
        return {"type": "list", "items": [_encode(x) for x in v]}
    if isinstance(v, deque):
        return {"type": "deque", "maxlen": v.maxlen, "items": [_encode(x) for x in v]}
    if isinstance(v, dict):
        if not all(isinstance(k, str) for k in v):
            raise _Unsupported("a dict with non-string keys")
        return {"type": "dict", "items": {k: _encode(x) for k, x in v.items()}}
    raise _Unsupported(f"a value of type {type(v).__name__}")


def _decode(v: Any, where: str = "state") -> Any:
    """Inverse of :func:`_encode`; ValueError naming ``where`` for malformed input."""
    if v is None or isinstance(v, (bool, int, str)):
        return v
    if not isinstance(v, dict) or "type" not in v:
        raise ValueError(f"{where}: malformed env state value {v!r}")
    kind = v["type"]
    try:
        if kind == "float":
            return float.fromhex(v["hex"])
        if kind in ("ndarray", "npscalar"):
            dtype = np.dtype(v["dtype"])
            shape = tuple(int(s) for s in v["shape"])
            raw = base64.b64decode(v["data"], validate=True)
            if dtype.hasobject or len(raw) != dtype.itemsize * int(np.prod(shape)):
                raise ValueError("byte count does not match dtype and shape")
            a = np.frombuffer(raw, dtype=dtype).reshape(shape).copy()
            return a if kind == "ndarray" else a[()]
        if kind == "tuple":
            return tuple(_decode(x, where) for x in v["items"])
        if kind == "list":
            return [_decode(x, where) for x in v["items"]]
        if kind == "deque":
            return deque((_decode(x, where) for x in v["items"]), maxlen=v["maxlen"])
        if kind == "dict":
            return {str(k): _decode(x, where) for k, x in v["items"].items()}
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise ValueError(f"{where}: malformed encoded {kind!r} value: {e}") from e
    raise ValueError(f"{where}: unknown encoded value type {kind!r}")


# ------------------------------------------------------------------------------ generators

_BIT_GENERATORS = {c.__name__: c for c in (np.random.PCG64, np.random.PCG64DXSM,
                                           np.random.MT19937, np.random.Philox,
                                           np.random.SFC64)}


def _rng_state(gen: Any) -> Any:
    if gen is None:
        return None
    if type(gen) is not np.random.Generator:
        raise _Unsupported(f"a random generator of type {type(gen).__name__}")
    bg = gen.bit_generator
    if _BIT_GENERATORS.get(type(bg).__name__) is not type(bg):
        raise _Unsupported(f"a bit generator of type {type(bg).__name__}")
    return _encode(bg.state)


def _make_rng(enc: Any, where: str) -> np.random.Generator | None:
    state = _decode(enc, where)
    if state is None:
        return None
    cls = _BIT_GENERATORS.get(state.get("bit_generator") if isinstance(state, dict) else None)
    if cls is None:
        raise ValueError(f"{where}: unsupported or malformed generator state {state!r}")
    bg = cls()
    try:
        bg.state = state
    except (TypeError, ValueError, KeyError) as e:
        raise ValueError(f"{where}: malformed generator state: {e}") from e
    return np.random.Generator(bg)


_FUNDAMENTAL_SPACES = (spaces.Box, spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary,
                       spaces.Text)


def _subspaces(space: Any) -> list | None:
    if isinstance(space, spaces.Tuple):
        return list(space.spaces)
    if isinstance(space, spaces.Dict):
        return [space.spaces[k] for k in space.spaces]
    return None


def _space_state(space: Any) -> Any:
    """Sampler state of a space (and its subspaces), or None where it is not captured."""
    if type(space) in _FUNDAMENTAL_SPACES:
        return {"rng": _rng_state(space._np_random)}
    subs = _subspaces(space)
    if subs is not None and type(space) in (spaces.Tuple, spaces.Dict):
        return {"rng": _rng_state(space._np_random), "subspaces": [_space_state(s) for s in subs]}
    return None


def _prepare_space(space: Any, st: Any, where: str) -> list[Callable[[], None]]:
    if st is None:
        return []
    if not isinstance(st, dict) or "rng" not in st:
        raise ValueError(f"{where}: malformed space state")
    gen = _make_rng(st["rng"], where)
    actions = [lambda: setattr(space, "_np_random", gen)]
    subs = _subspaces(space)
    if "subspaces" in st:
        if subs is None or len(subs) != len(st["subspaces"]):
            raise ValueError(f"{where}: the saved space had {len(st['subspaces'])} subspaces, "
                             f"this env's {type(space).__name__} has "
                             f"{0 if subs is None else len(subs)}")
        for i, (s, sst) in enumerate(zip(subs, st["subspaces"], strict=True)):
            actions += _prepare_space(s, sst, f"{where}[{i}]")
    elif type(space) not in _FUNDAMENTAL_SPACES:
        raise ValueError(f"{where}: the saved space state does not fit this env's "
                         f"{type(space).__name__}")
    return actions


# -------------------------------------------------------------------------------- wrappers

def _check_equal(where: str, what: str, saved: Any, here: Any) -> None:
    if saved != here:
        raise ValueError(f"{where}: the state was saved with {what}={saved!r} but this env "
                         f"has {what}={here!r}; make the env with the same arguments.")


def _time_limit_get(w: gw.TimeLimit) -> dict:
    return {"elapsed_steps": _encode(w._elapsed_steps),
            "max_episode_steps": _encode(w._max_episode_steps)}


def _time_limit_prepare(w: gw.TimeLimit, s: dict, where: str) -> Callable[[], None]:
    _check_equal(where, "max_episode_steps", _decode(s["max_episode_steps"], where),
                 w._max_episode_steps)
    elapsed = _decode(s["elapsed_steps"], where)
    return lambda: setattr(w, "_elapsed_steps", elapsed)


def _order_get(w: gw.OrderEnforcing) -> dict:
    return {"has_reset": bool(w._has_reset)}


def _order_prepare(w: gw.OrderEnforcing, s: dict, where: str) -> Callable[[], None]:
    has_reset = bool(s["has_reset"])
    return lambda: setattr(w, "_has_reset", has_reset)


_CHECKER_FLAGS = ("checked_reset", "checked_step", "checked_render", "checked_data_reuse")


def _checker_get(w: gw.PassiveEnvChecker) -> dict:
    return {k: bool(getattr(w, k)) for k in _CHECKER_FLAGS}


def _checker_prepare(w: gw.PassiveEnvChecker, s: dict, where: str) -> Callable[[], None]:
    flags = {k: bool(s[k]) for k in _CHECKER_FLAGS}

    def apply() -> None:
        for k, v in flags.items():
            setattr(w, k, v)
        # The pending data-reuse check compares object identity with data the saved env
        # returned; that cannot travel, so it is checked against a placeholder sharing nothing.
        pending = flags["checked_reset"] and not flags["checked_data_reuse"]
        w._previous_data = (None, None) if pending else None

    return apply


def _stats_get(w: gw.RecordEpisodeStatistics) -> dict:
    start = w.episode_start_time
    return {"episode_count": int(w.episode_count),
            "episode_returns": _encode(w.episode_returns),
            "episode_lengths": _encode(w.episode_lengths),
            # perf_counter's origin is per process, so store the time since the start.
            "episode_elapsed": None if start == -1 else _encode(time.perf_counter() - start),
            "time_queue": _encode(w.time_queue), "return_queue": _encode(w.return_queue),
            "length_queue": _encode(w.length_queue), "stats_key": w._stats_key}


def _stats_prepare(w: gw.RecordEpisodeStatistics, s: dict, where: str) -> Callable[[], None]:
    _check_equal(where, "stats_key", s["stats_key"], w._stats_key)
    queues = {k: _decode(s[k], where) for k in ("time_queue", "return_queue", "length_queue")}
    for k, q in queues.items():
        if not isinstance(q, deque):
            raise ValueError(f"{where}: {k} must be an encoded deque")  # noqa: TRY004
        _check_equal(where, f"{k} length (buffer_length)", q.maxlen, getattr(w, k).maxlen)
    count = int(s["episode_count"])
    returns = _decode(s["episode_returns"], where)
    lengths = _decode(s["episode_lengths"], where)
    elapsed = _decode(s["episode_elapsed"], where)

    def apply() -> None:
        w.episode_count, w.episode_returns, w.episode_lengths = count, returns, lengths
        w.episode_start_time = -1 if elapsed is None else time.perf_counter() - elapsed
        w.time_queue, w.return_queue, w.length_queue = (
            queues["time_queue"], queues["return_queue"], queues["length_queue"])

    return apply


def _norm_get(w: gw.NormalizeObservation) -> dict:
    return {"obs_rms": _encode(obs_normalization_state(w)),
            "update_running_mean": bool(w.update_running_mean),
            "epsilon": _encode(w.epsilon)}


def _norm_prepare(w: gw.NormalizeObservation, s: dict, where: str) -> Callable[[], None]:
    _check_equal(where, "epsilon", _decode(s["epsilon"], where), w.epsilon)
    rms = _decode(s["obs_rms"], where)
    shape = np.shape(w.obs_rms.mean)
    if not isinstance(rms, dict) or np.shape(rms.get("mean")) != shape:
        raise ValueError(f"{where}: the saved observation statistics do not have this env's "
                         f"observation shape {shape}")
    update = bool(s["update_running_mean"])

    def apply() -> None:
        set_obs_normalization_state(w, rms)
        w.update_running_mean = update

    return apply


def _autoreset_get(w: gw.Autoreset) -> dict:
    return {"autoreset": bool(w.autoreset)}


def _autoreset_prepare(w: gw.Autoreset, s: dict, where: str) -> Callable[[], None]:
    flag = bool(s["autoreset"])
    return lambda: setattr(w, "autoreset", flag)


_WRAPPERS: dict[type, tuple[Callable, Callable]] = {
    gw.TimeLimit: (_time_limit_get, _time_limit_prepare),
    gw.OrderEnforcing: (_order_get, _order_prepare),
    gw.PassiveEnvChecker: (_checker_get, _checker_prepare),
    gw.RecordEpisodeStatistics: (_stats_get, _stats_prepare),
    gw.NormalizeObservation: (_norm_get, _norm_prepare),
    gw.Autoreset: (_autoreset_get, _autoreset_prepare),
}
_STATELESS_WRAPPERS = frozenset(
    getattr(gw, n) for n in ("ClipAction", "RescaleAction", "FlattenObservation",
                             "DtypeObservation", "ReshapeObservation", "RescaleObservation",
                             "ClipReward", "FilterObservation") if hasattr(gw, n))


# ------------------------------------------------------------------------- unwrapped envs

def _classic_attrs() -> dict[type, tuple[str, ...]]:
    from gymnasium.envs.classic_control import (
        AcrobotEnv,
        CartPoleEnv,
        Continuous_MountainCarEnv,
        MountainCarEnv,
        PendulumEnv,
    )
    return {PendulumEnv: ("state", "last_u"), Continuous_MountainCarEnv: ("state",),
            MountainCarEnv: ("state",), CartPoleEnv: ("state", "steps_beyond_terminated"),
            AcrobotEnv: ("state",)}


def _mujoco_env_class() -> type | None:
    try:
        from gymnasium.envs.mujoco import MujocoEnv
    except ImportError:  # mujoco not installed
        return None
    return MujocoEnv


# Derived, fixed-size MjData arrays: what an env may read between steps (see the docstring).
_MJ_DERIVED = ("xpos", "xquat", "xmat", "xipos", "ximat", "xanchor", "xaxis", "geom_xpos",
               "geom_xmat", "site_xpos", "site_xmat", "cam_xpos", "cam_xmat", "light_xpos",
               "light_xdir", "subtree_com", "subtree_linvel", "subtree_angmom", "cinert",
               "cdof", "cdof_dot", "cvel", "cacc", "cfrc_int", "cfrc_ext", "crb", "qacc",
               "qacc_smooth", "act_dot", "qfrc_actuator", "qfrc_bias", "qfrc_passive",
               "qfrc_spring", "qfrc_damper", "qfrc_gravcomp", "qfrc_fluid", "qfrc_constraint",
               "qfrc_smooth", "qfrc_inverse", "actuator_force", "actuator_length",
               "actuator_velocity", "ten_length", "ten_velocity", "sensordata", "energy")


def _mujoco_sig() -> int:
    import mujoco
    return int(mujoco.mjtState.mjSTATE_INTEGRATION)


def _mujoco_get(u: Any) -> dict:
    import mujoco
    m, d = u.model, u.data
    if m.opt.enableflags & int(mujoco.mjtEnableBit.mjENBL_SLEEP):
        raise _Unsupported("a MuJoCo model with sleeping enabled")
    sig = _mujoco_sig()
    buf = np.empty(mujoco.mj_stateSize(m, sig), dtype=np.float64)
    mujoco.mj_getState(m, d, buf, sig)
    derived = {n: _encode(np.array(getattr(d, n), copy=True)) for n in _MJ_DERIVED
               if hasattr(d, n)}
    return {"signature": sig, "state": _encode(buf), "derived": derived}


def _mujoco_prepare(u: Any, s: dict, where: str) -> Callable[[], None]:
    import mujoco
    m, d = u.model, u.data
    sig = int(s["signature"])
    buf = _decode(s["state"], where)
    size = mujoco.mj_stateSize(m, sig)
    if not isinstance(buf, np.ndarray) or buf.dtype != np.float64 or buf.shape != (size,):
        raise ValueError(f"{where}: the saved MuJoCo state has shape {np.shape(buf)}, this "
                         f"model's state (signature {sig}) has {size} numbers; the state was "
                         f"saved from a different model.")
    derived = {}
    for n, enc in s["derived"].items():
        a = _decode(enc, where)
        here = getattr(d, n, None)
        if here is None or np.shape(a) != here.shape or a.dtype != here.dtype:
            raise ValueError(f"{where}: the saved MjData.{n} does not fit this model")
        derived[n] = a

    def apply() -> None:
        mujoco.mj_setState(m, d, buf, sig)
        mujoco.mj_forward(m, d)
        for n, a in derived.items():
            getattr(d, n)[...] = a

    return apply


def _kind(u: Any) -> str:
    """How the unwrapped env's dynamics are captured; _Unsupported if they are not."""
    if type(u) in _classic_attrs():
        return "classic"
    mujoco_cls = _mujoco_env_class()
    if mujoco_cls is not None and isinstance(u, mujoco_cls) and \
            type(u).__module__.startswith("gymnasium.envs.mujoco."):
        return "mujoco"
    if callable(getattr(u, "get_state", None)) and callable(getattr(u, "set_state", None)):
        return "get_state"
    raise _Unsupported(f"the unwrapped env class {type(u).__qualname__} (no get_state/"
                       f"set_state methods)")


def _unwrapped_get(u: Any) -> dict:
    kind = _kind(u)
    if kind == "classic":
        # An attribute set only by reset (Pendulum's state, say) is left out before it.
        data = {a: _encode(getattr(u, a)) for a in _classic_attrs()[type(u)]
                if hasattr(u, a)}
    elif kind == "mujoco":
        data = _mujoco_get(u)
    else:
        got = u.get_state()
        if not isinstance(got, dict):
            raise _Unsupported(f"{type(u).__qualname__}.get_state() returned "
                               f"{type(got).__name__}, not a dict")
        data = _encode(got)
    return {"kind": kind, "np_random": _rng_state(getattr(u, "_np_random", None)),
            "np_random_seed": _encode(getattr(u, "_np_random_seed", None)), "data": data}


def _unwrapped_prepare(u: Any, s: dict, where: str) -> Callable[[], None]:
    try:
        kind = _kind(u)
    except _Unsupported as e:
        raise ValueError(f"{where}: cannot restore into {e}") from None
    _check_equal(where, "kind", s["kind"], kind)
    gen = _make_rng(s["np_random"], f"{where}.np_random")
    seed = _decode(s["np_random_seed"], where)
    if kind == "classic":
        attrs = _classic_attrs()[type(u)]
        if not set(s["data"]) <= set(attrs):
            raise ValueError(f"{where}: saved attributes {sorted(s['data'])} but "
                             f"{type(u).__name__} has only {sorted(attrs)}")
        values = {a: _decode(s["data"][a], where) for a in s["data"]}

        def set_dynamics() -> None:
            for a in attrs:
                if a in values:
                    setattr(u, a, values[a])
                elif a in vars(u):  # absent when saved (before the first reset)
                    delattr(u, a)
    elif kind == "mujoco":
        set_dynamics = _mujoco_prepare(u, s["data"], where)
    else:
        got = _decode(s["data"], where)

        def set_dynamics() -> None:
            u.set_state(got)

    def apply() -> None:
        u._np_random = gen
        if hasattr(u, "_np_random_seed") or seed is not None:
            u._np_random_seed = seed
        set_dynamics()

    return apply


# ------------------------------------------------------------------------------ public API

def _chain(env: Any) -> tuple[list, Any]:
    wrappers = []
    while isinstance(env, gymnasium.Wrapper):
        wrappers.append(env)
        env = env.env
    return wrappers, env


def _env_id(env: Any) -> str | None:
    spec = getattr(env, "spec", None)
    return getattr(spec, "id", None)


def env_state(env: gymnasium.Env) -> dict | None:
    """Snapshot everything that changes as ``env`` runs, as a JSON-serialisable dict.

    Args:
        env: A single gymnasium env, usually from :func:`pglab.envs.make_env`.

    Returns:
        The snapshot (lists, ints, strings, bools and None only; see the module docstring for
        what it holds), or None if some wrapper, the unwrapped env, its generator or one of
        its values is not supported.
    """
    if not isinstance(env, gymnasium.Env):
        return None
    wrappers, inner = _chain(env)
    try:
        wrapper_states = []
        for w in wrappers:
            if type(w) in _WRAPPERS:
                wrapper_states.append(_WRAPPERS[type(w)][0](w))
            elif type(w) in _STATELESS_WRAPPERS:
                wrapper_states.append(None)
            else:
                raise _Unsupported(f"wrapper {type(w).__qualname__}")
        unwrapped = _unwrapped_get(inner)
        space_states = {"action": _space_state(env.action_space),
                        "observation": _space_state(env.observation_space)}
    except _Unsupported:
        return None
    return {"format": FORMAT, "env_id": _env_id(env),
            "wrappers": [type(w).__name__ for w in wrappers] + [type(inner).__name__],
            "wrapper_states": wrapper_states, "unwrapped": unwrapped, "spaces": space_states}


def supports_state(env: Any) -> bool:
    """Whether :func:`env_state` can snapshot ``env`` (it returns a dict, not None)."""
    return env_state(env) is not None


def restore_env_state(env: gymnasium.Env, state: dict) -> None:
    """Put a snapshot from :func:`env_state` into ``env``, a freshly made env of the same id.

    Everything is checked before anything is written, so a failed restore leaves ``env``
    as it was.

    Args:
        env: An env made the same way as the saved one (same id, same wrappers, same time
            limit, normalisation and statistics buffer length).
        state: The snapshot, possibly after a JSON round trip.

    Raises:
        ValueError: If ``state`` is not such a snapshot, was saved from a different env id or
            wrapper chain (the message names both), or some part does not fit this env.
    """
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        got = state.get("format") if isinstance(state, dict) else type(state).__name__
        raise ValueError(f"not an env state of format {FORMAT!r} (got {got!r}); make one with "
                         f"pglab.envs.env_state(env).")
    here_id = _env_id(env)
    if state.get("env_id") != here_id:
        raise ValueError(f"env id mismatch: the state was saved from {state.get('env_id')!r} "
                         f"but this env is {here_id!r}.")
    wrappers, inner = _chain(env)
    chain = [type(w).__name__ for w in wrappers] + [type(inner).__name__]
    if state.get("wrappers") != chain:
        raise ValueError(f"wrapper chain mismatch for {here_id!r}: the state was saved with "
                         f"{state.get('wrappers')} but this env has {chain}; make it with the "
                         f"same make_env arguments (e.g. normalize_obs).")
    try:
        actions: list[Callable[[], None]] = []
        for i, (w, ws) in enumerate(zip(wrappers, state["wrapper_states"], strict=True)):
            where = f"wrapper {i} ({type(w).__name__})"
            if type(w) in _WRAPPERS:
                if not isinstance(ws, dict):
                    raise ValueError(f"{where}: missing state")
                actions.append(_WRAPPERS[type(w)][1](w, ws, where))
            elif type(w) not in _STATELESS_WRAPPERS:
                raise ValueError(f"{where}: this wrapper's state cannot be restored")
        actions.append(_unwrapped_prepare(inner, state["unwrapped"],
                                          f"unwrapped env ({type(inner).__name__})"))
        actions += _prepare_space(env.action_space, state["spaces"]["action"], "action_space")
        actions += _prepare_space(env.observation_space, state["spaces"]["observation"],
                                  "observation_space")
    except (KeyError, TypeError) as e:
        raise ValueError(f"malformed env state: missing or wrong entry {e}") from e
    for apply in actions:
        apply()
