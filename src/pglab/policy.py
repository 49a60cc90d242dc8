"""A trained policy as plain arrays, run with numpy alone: `NumpyPolicy`.

    from pglab.policy import NumpyPolicy

    policy = NumpyPolicy.load("policy.npz")     # written by `pglab export RUN_DIR --out ...`
    action = policy(obs)                        # [o] or [B, o] in, action(s) out

A policy file holds what `pglab.load_policy` applies to an observation: the observation
normaliser's moments (frozen), the actor's weights and architecture, and the map from the
network's output to the env's action space. It is an ``.npz`` without pickled objects
(``np.load(path, allow_pickle=False)`` reads it):

    metadata                      0-d str array, JSON (below)
    dense_{i}.kernel / .bias      [in, out] / [out], float32; i = 0 … len(hidden)
    layer_norm_{i}.scale / .bias  [hidden[i]], float32, after hidden Dense i (layer_norm)
    obs_mean, obs_var             [o], in the dtype the run kept them (normalised runs)
    act_low, act_high             [a], float64 (Box actions)

    metadata = {"format": "pglab.policy", "version": 1, "algo", "env_id", "step",
                "obs_dim", "act_dim", "discrete",
                "network": {"hidden": [...], "activation", "layer_norm", "head"},
                "observation": {"one_hot": null | [n, start], "flatten": null | structure,
                                "dtype", "normalize", "clip"},
                "action": {"map": "clip" | "rescale" | "index", "dtype"}}

``observation.dtype`` is what raw observations become before the normaliser (float32 for
on-policy runs, float64 off-policy, as each loop feeds its normaliser), ``clip`` its
bound (null: unclipped); ``action.dtype`` is the env's action dtype (int64 indices).

Structured observations: ``observation.flatten`` (null, or absent in older files, for flat
observation spaces) describes the ``Dict`` or ``Tuple`` observation space the run's env
flattened (`pglab.envs.make.observation_structure`)::

    {"type": "Dict", "spaces": [[key, entry], ...]}  or  {"type": "Tuple", "spaces": [entry, ...]}
    entry: {"type": "Box", "shape", "dtype"} | {"type": "Discrete", "n", "start"}
           | {"type": "MultiBinary", "shape"}

With it, a policy takes what the env returns — a mapping of the Dict's keys, or a tuple for
a Tuple, one observation or a batch as a vector env stacks them (each entry with a leading
batch axis) — and flattens it as ``gymnasium.spaces.flatten`` does (`flatten_structured`:
the entries in order, Box and MultiBinary values cast to their dtype and raveled, Discrete
ones one-hot); any other array is taken as the flat vector itself, ``[o]`` or ``[B, o]``
(what `pglab.envs.make_env`'s envs return). The JAX and ONNX exports take the flat vector.

Heads (the noiseless action of each actor of `pglab.networks`): ``gaussian`` — the mean of
the on-policy Gaussian (its log σ is not stored); ``categorical`` — the argmax of the
logits; ``deterministic`` — tanh of the output (DDPG/TD3/TD3-ALD); ``squashed_gaussian`` —
tanh of the first half of the output, the mean of SAC's pre-tanh Gaussian. Action maps, as
the loops step their envs: ``clip`` to the box (on-policy Gaussian), ``rescale`` from
[-1, 1] to the box (off-policy actors), ``index`` for Discrete actions.

The forward pass is written once over an array namespace ``xp``: `NumpyPolicy` runs it
with numpy (the network in float64 on the stored float32 weights, the normaliser as
`load_policy` does), and `pglab.export` traces it with ``jax.numpy`` in float32 for the
JAX and ONNX formats. This module imports numpy only (no JAX, no gymnasium), so a deployed policy needs neither.
"""

from __future__ import annotations

import io
import json
import math
from pathlib import Path
from typing import Any, BinaryIO, Mapping

import numpy as np

__all__ = ["NumpyPolicy", "FORMAT", "VERSION", "HEADS", "ACTIVATIONS", "ACTION_MAPS",
           "forward", "activation", "check_metadata", "flatten_structured", "structure_size"]

FORMAT = "pglab.policy"
VERSION = 1
HEADS = ("gaussian", "categorical", "deterministic", "squashed_gaussian")
ACTIVATIONS = ("relu", "tanh", "elu", "gelu", "silu")
ACTION_MAPS = {"gaussian": "clip", "categorical": "index", "deterministic": "rescale",
               "squashed_gaussian": "rescale"}

# ObsNormalizer's ε under the root (pglab.data.normalize), flax LayerNorm's default ε.
_OBS_EPS = 1e-8
_LAYER_NORM_EPS = 1e-6
_GELU_C = math.sqrt(2.0 / math.pi)
_NETWORK_ARRAYS = ("dense_", "layer_norm_")


def activation(xp: Any, name: str, x: Any) -> Any:
    """`pglab.networks.ACTIVATIONS` over ``xp`` (flax's gelu is the tanh approximation)."""
    if name == "relu":
        return xp.maximum(x, 0.0)
    if name == "tanh":
        return xp.tanh(x)
    if name == "elu":
        return xp.where(x > 0, x, xp.expm1(xp.minimum(x, 0.0)))
    if name == "gelu":
        return x * (0.5 * (1.0 + xp.tanh(_GELU_C * (x + 0.044715 * (x ** 3)))))
    if name == "silu":
        return x / (1.0 + xp.exp(-x))
    raise ValueError(f"unknown activation {name!r}; pglab's are {', '.join(ACTIVATIONS)}")


def _layer_norm(xp: Any, x: Any, scale: Any, bias: Any) -> Any:
    """flax.linen.LayerNorm's arithmetic: the fast variance E[x²] − E[x]² (clipped at 0),
    then (x − μ)·(rsqrt(σ² + ε)·scale) + bias."""
    mean = xp.mean(x, axis=-1, keepdims=True)
    var = xp.maximum(xp.mean(x * x, axis=-1, keepdims=True) - mean * mean, 0.0)
    return (x - mean) * (scale / xp.sqrt(var + _LAYER_NORM_EPS)) + bias


def _entry_size(entry: Mapping) -> int:
    if entry["type"] == "Discrete":
        return int(entry["n"])
    if entry["type"] in ("Box", "MultiBinary"):
        return math.prod(int(d) for d in entry["shape"])
    raise ValueError(f"unknown observation entry type {entry['type']!r}")


def _entries(structure: Mapping) -> list[tuple[Any, Mapping]]:
    """(key or index, entry) of a structure, in flattening order."""
    if structure["type"] == "Dict":
        return [(str(k), e) for k, e in structure["spaces"]]
    if structure["type"] == "Tuple":
        return list(enumerate(structure["spaces"]))
    raise ValueError(f"unknown observation structure type {structure['type']!r}")


def structure_size(structure: Mapping) -> int:
    """Length of the flat vector a structure flattens into (KeyError/TypeError/ValueError
    for a malformed one)."""
    return sum(_entry_size(e) for _, e in _entries(structure))


def _flat_entry(entry: Mapping, x: Any, where: str) -> tuple[np.ndarray, bool]:
    """(one entry's values flattened, float64 [B, size], whether x was one observation)."""
    if entry["type"] == "Discrete":
        n, start = int(entry["n"]), int(entry["start"])
        a = np.asarray(x)
        if a.ndim > 1 or not (np.issubdtype(a.dtype, np.integer) or np.all(a == np.round(a))):
            raise ValueError(f"observation entry {where} must be an index of Discrete({n}, "
                             f"start={start}) or a batch [B] of them, got {x!r}")
        index = np.atleast_1d(a).astype(np.int64) - start
        if np.any((index < 0) | (index >= n)):
            raise ValueError(f"observation entry {where} is outside Discrete({n}, "
                             f"start={start}): {x!r}")
        return (index[:, None] == np.arange(n)[None, :]).astype(np.float64), a.ndim == 0
    shape = tuple(int(d) for d in entry["shape"])
    a = np.asarray(x, dtype=entry.get("dtype", "int8"))   # MultiBinary's dtype is int8
    if a.shape == shape:
        return a.reshape(1, -1).astype(np.float64), True
    if a.ndim == len(shape) + 1 and a.shape[1:] == shape:
        return a.reshape(len(a), -1).astype(np.float64), False
    raise ValueError(f"observation entry {where} must have shape {shape} (or [B, *{shape}] "
                     f"for a batch), got shape {a.shape}")


def flatten_structured(structure: Mapping | None, obs: Any) -> tuple[np.ndarray, bool] | None:
    """A structured observation → ``(flat, single)``: the float64 batch ``[B, o]`` that
    ``gymnasium.spaces.flatten`` makes of each observation, and whether ``obs`` was one
    observation rather than a batch. None when ``structure`` is None or ``obs`` is not
    structured (not a mapping for a Dict, not a tuple for a Tuple): a flat vector.

    Raises:
        ValueError: A mapping without exactly the Dict's keys, a tuple of the wrong length,
            an entry of the wrong shape, a Discrete value out of range, or a batch whose
            entries disagree on the batch size.
    """
    if structure is None:
        return None
    dict_space = structure["type"] == "Dict"
    if not isinstance(obs, Mapping if dict_space else tuple):
        return None
    entries = _entries(structure)
    if dict_space:
        keys = [k for k, _ in entries]
        if set(obs) != set(keys):
            raise ValueError(f"the observation must be a mapping with exactly the keys "
                             f"{keys}, got {sorted(map(str, obs))}")
    elif len(obs) != len(entries):
        raise ValueError(f"the observation must be a tuple of {len(entries)} entries, got "
                         f"{len(obs)}")
    parts = [_flat_entry(e, obs[k], repr(k) if dict_space else str(k)) for k, e in entries]
    singles = {single for _, single in parts}
    sizes = {len(flat) for flat, _ in parts}
    if len(singles) > 1 or len(sizes) > 1:
        raise ValueError(f"the observation's entries must all be one observation or all a "
                         f"batch of the same size, got batch sizes "
                         f"{[None if single else len(flat) for flat, single in parts]}")
    return np.concatenate([flat for flat, _ in parts], axis=1), singles.pop()


def _observations(xp: Any, meta: Mapping, arrays: Mapping[str, Any], obs: Any) -> Any:
    """Raw observations [B, o] (or indices [B] with one_hot) → the network's input, float32:
    what `pglab.load_policy`'s preprocessing (`ObsNormalizer.__call__`) computes."""
    spec = meta["observation"]
    if spec["one_hot"] is not None:
        n, start = spec["one_hot"]
        obs = (obs[:, None] - start == xp.arange(n)[None, :])
    x = obs.astype(spec["dtype"])
    if not spec["normalize"]:
        return x.astype(np.float32)
    mean, var = arrays["obs_mean"], arrays["obs_var"]
    z = (x.astype(xp.result_type(x.dtype, mean.dtype)) - mean) / xp.sqrt(var + _OBS_EPS)
    if spec["clip"] is not None:
        z = xp.clip(z, -spec["clip"], spec["clip"])
    return z.astype(np.float32)


def _network(xp: Any, meta: Mapping, arrays: Mapping[str, Any], x: Any) -> Any:
    """The actor's noiseless output: a continuous action in the network's units [B, a]
    (the Gaussian's mean, or tanh(·) ∈ [-1, 1]) or an action index [B]. It computes in the
    dtype of the weights ``arrays`` holds."""
    net = meta["network"]
    n_hidden = len(net["hidden"])
    x = x.astype(arrays["dense_0.kernel"].dtype)
    for i in range(n_hidden + 1):
        x = x @ arrays[f"dense_{i}.kernel"] + arrays[f"dense_{i}.bias"]
        if i == n_hidden:
            break
        if net["layer_norm"]:
            x = _layer_norm(xp, x, arrays[f"layer_norm_{i}.scale"],
                            arrays[f"layer_norm_{i}.bias"])
        x = activation(xp, net["activation"], x)
    head = net["head"]
    if head == "gaussian":
        return x
    if head == "categorical":
        return xp.argmax(x, axis=-1)
    if head == "deterministic":
        return xp.tanh(x)
    if head == "squashed_gaussian":
        return xp.tanh(x[..., : meta["act_dim"]])
    raise ValueError(f"unknown head {head!r}; pglab's are {', '.join(HEADS)}")


def _actions(xp: Any, meta: Mapping, arrays: Mapping[str, Any], a: Any) -> Any:
    """The network's action → the env's action space, as the training loops map it."""
    kind, dtype = meta["action"]["map"], meta["action"]["dtype"]
    if kind == "index":
        return a.astype(dtype)
    low, high = arrays["act_low"], arrays["act_high"]
    if kind == "clip":   # Gaussian samples are clipped to the box (float32 bounds)
        return xp.clip(a, low.astype(np.float32), high.astype(np.float32)).astype(dtype)
    half = (high - low) / 2
    return (low + (a.astype(low.dtype) + 1.0) * half).astype(dtype)


def forward(xp: Any, meta: Mapping, arrays: Mapping[str, Any], obs: Any) -> Any:
    """A batch of raw observations [B, o] (indices [B] for one-hot observation spaces) →
    the env actions [B, a] (indices [B] for Discrete actions), computed with the array
    namespace ``xp`` (numpy or jax.numpy) from a policy file's metadata and arrays."""
    return _actions(xp, meta, arrays, _network(xp, meta, arrays,
                                               _observations(xp, meta, arrays, obs)))


def _expected_arrays(meta: Mapping) -> dict[str, tuple[int, ...]]:
    """name → shape of every array ``meta`` needs (KeyError/TypeError/ValueError if ``meta``
    lacks a field or holds the wrong kind of value)."""
    net, obs, act = meta["network"], meta["observation"], meta["action"]
    o, a, hidden = int(meta["obs_dim"]), int(meta["act_dim"]), [int(h) for h in net["hidden"]]
    for what, value, known in (("head", net["head"], HEADS),
                               ("activation", net["activation"], ACTIVATIONS)):
        if value not in known:
            raise ValueError(f"{what} {value!r}, expected one of {', '.join(known)}")
    if act["map"] != ACTION_MAPS[net["head"]]:
        raise ValueError(f"action map {act['map']!r} with head {net['head']!r}")
    if obs["one_hot"] is not None and int(obs["one_hot"][0]) != o:
        raise ValueError(f"one_hot over {obs['one_hot'][0]} values for obs_dim {o}")
    if obs.get("flatten") is not None:
        if obs["one_hot"] is not None:
            raise ValueError("both one_hot and flatten")
        if structure_size(obs["flatten"]) != o:
            raise ValueError(f"flatten makes {structure_size(obs['flatten'])} values for "
                             f"obs_dim {o}")
    for dtype in (obs["dtype"], act["dtype"]):
        np.dtype(dtype)   # TypeError for a name numpy does not know
    sizes = [o, *hidden, 2 * a if net["head"] == "squashed_gaussian" else a]
    shapes: dict[str, tuple[int, ...]] = {}
    for i in range(len(sizes) - 1):
        shapes[f"dense_{i}.kernel"] = (sizes[i], sizes[i + 1])
        shapes[f"dense_{i}.bias"] = (sizes[i + 1],)
        if net["layer_norm"] and i < len(hidden):
            shapes[f"layer_norm_{i}.scale"] = shapes[f"layer_norm_{i}.bias"] = (sizes[i + 1],)
    if obs["normalize"]:
        shapes["obs_mean"] = shapes["obs_var"] = (o,)
    if act["map"] != "index":
        shapes["act_low"] = shapes["act_high"] = (a,)
    return shapes


def check_metadata(meta: Mapping, arrays: Mapping[str, np.ndarray], source: str) -> None:
    """Raise ValueError naming ``source`` unless ``meta`` and ``arrays`` form a policy this
    module can run: its format and version, a known head and activation, and exactly the
    arrays they need, of the right shapes."""
    def fail(why: str) -> None:
        raise ValueError(f"{source}: not a pglab policy file this pglab can run ({why})")

    if meta.get("format") != FORMAT:
        fail(f"format {meta.get('format')!r}, expected {FORMAT!r}")
    if meta.get("version") != VERSION:
        fail(f"version {meta.get('version')!r}; this pglab reads version {VERSION}")
    try:
        expected = _expected_arrays(meta)
    except (KeyError, TypeError, ValueError) as e:
        fail(f"metadata: {e}" if isinstance(e, ValueError) else
             f"metadata: {type(e).__name__} {e}")
    for name, shape in expected.items():
        if name not in arrays:
            fail(f"no array {name!r}")
        if tuple(arrays[name].shape) != shape:
            fail(f"{name} has shape {tuple(arrays[name].shape)}, expected {shape}")
    extra = sorted(set(arrays) - set(expected))
    if extra:
        fail(f"unexpected arrays {', '.join(extra)}")


class DeterministicPredict:
    """Stable-Baselines3's ``predict`` for a policy callable on observations; shared by
    `NumpyPolicy` and `pglab.Policy`."""

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, None]:
        """``(action, None)``. pglab policies are feed-forward and deterministic here, so
        ``state`` and ``episode_start`` are unused and ``deterministic=False`` is refused
        rather than silently ignored."""
        del state, episode_start
        if not deterministic:
            raise ValueError("pglab policies act deterministically (the noiseless "
                             "evaluation policy); call predict(obs, deterministic=True)")
        return self(observation), None


class NumpyPolicy(DeterministicPredict):
    """A trained policy that needs numpy only: `pglab.load_policy`'s noiseless action
    (observation normalisation, actor, action map) from a policy file.

    ``policy(obs)`` takes one observation ``[o]`` or a batch ``[B, o]`` (an index or
    indices ``[B]`` for a Discrete observation space, fed one-hot as in training; for a Dict
    or Tuple observation space, the env's own observation or a vector env's batch of them,
    or the flat vector, see the module docstring) and returns the action(s) in the env's
    action space.
    """

    def __init__(self, metadata: Mapping, arrays: Mapping[str, np.ndarray],
                 source: str = "<policy>"):
        arrays = {k: np.asarray(v) for k, v in arrays.items()}
        check_metadata(metadata, arrays, source)
        self.metadata = dict(metadata)
        self.arrays = arrays
        # The network runs in float64 on the float32 weights, so what is left of the
        # difference to load_policy is XLA's own float32 rounding (numpy's float32 matmuls
        # sum in another order: up to 3.5e-6 from load_policy on a trained (400, 300) TD3
        # actor, 1.3e-6 in float64).
        self._compute = {k: v.astype(np.float64) if k.startswith(_NETWORK_ARRAYS) else v
                         for k, v in arrays.items()}
        self.algo, self.env_id = metadata["algo"], metadata["env_id"]
        self.step = int(metadata["step"])
        self.discrete = bool(metadata["discrete"])
        self.obs_dim, self.act_dim = int(metadata["obs_dim"]), int(metadata["act_dim"])

    @classmethod
    def load(cls, file: str | Path | BinaryIO) -> "NumpyPolicy":
        """Read a policy file (`pglab export`'s npz format): a path or a binary file."""
        source = str(file) if isinstance(file, (str, Path)) else "<policy file>"
        try:
            with np.load(file, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except (OSError, ValueError) as e:
            raise ValueError(f"{source}: not a readable policy file ({e})") from None
        if "metadata" not in arrays:
            raise ValueError(f"{source}: not a pglab policy file (no metadata)")
        try:
            meta = json.loads(str(arrays.pop("metadata")[()]))
        except ValueError as e:
            raise ValueError(f"{source}: not a pglab policy file (metadata: {e})") from None
        return cls(meta, arrays, source)

    def to_bytes(self) -> bytes:
        """The policy file's contents: an npz of plain arrays, no pickled objects."""
        buffer = io.BytesIO()
        np.savez(buffer, metadata=np.asarray(json.dumps(self.metadata, sort_keys=True)),
                 **self.arrays)
        return buffer.getvalue()

    def save(self, path: str | Path) -> Path:
        """Write the policy file to ``path`` (exactly that name: no suffix is added)."""
        from pglab.io import atomic_write   # numpy-free, like this module
        return atomic_write(path, self.to_bytes())

    def __call__(self, obs: Any) -> np.ndarray:
        structured = flatten_structured(self.metadata["observation"].get("flatten"), obs)
        if structured is not None:
            batch, single = structured
        elif self.metadata["observation"]["one_hot"] is not None:
            x = np.asarray(obs, np.int64)
            single = x.ndim == 0
            batch = np.atleast_1d(x)
        else:
            x = np.asarray(obs, np.float64)
            single = x.ndim == 1
            batch = np.atleast_2d(x)
            if batch.ndim != 2 or batch.shape[1] != self.obs_dim:
                structure = self.metadata["observation"].get("flatten")
                also = "" if structure is None else (
                    f" (flat vectors), or the env's {structure['type']} observations (a "
                    f"{'mapping' if structure['type'] == 'Dict' else 'tuple'}, one or a batch)")
                raise ValueError(f"observations must be [{self.obs_dim}] or "
                                 f"[B, {self.obs_dim}]{also}, got shape {x.shape}")
        out = forward(np, self.metadata, self._compute, batch)
        return out[0] if single else out

    def __repr__(self) -> str:
        return f"NumpyPolicy({self.algo} on {self.env_id} @ step {self.step})"
