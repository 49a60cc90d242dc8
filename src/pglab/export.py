"""`pglab export`: a run directory's noiseless policy as a file other programs run.

    pglab export runs/pendulum --out policy.npz                 # numpy only: pglab.policy
    pglab export runs/pendulum --out policy.jax --format jax    # jax.export (StableHLO)
    pglab export runs/pendulum --out policy.onnx --format onnx  # ONNX, pip install 'pglab[onnx]'

Every format computes what `pglab.load_policy` computes — frozen observation normalisation,
the actor's noiseless action, the map to the env's action space — and takes a batch of raw
observations ``[b, o]`` (indices ``[b]`` for a Discrete observation space):

* ``npz``: `pglab.policy.NumpyPolicy`'s file (arrays and JSON metadata, no pickle); it runs
  with numpy alone, normalising as `load_policy` does and running the network in float64.
* ``jax``: ``jax.export``'s serialised StableHLO of the same forward pass (traced from
  `pglab.policy.forward` with jax.numpy, in float32), for CPU and CUDA, with a symbolic
  batch size: ``jax.export.deserialize(data).call(obs)``. Actions are float32, indices int32.
* ``onnx``: the same function converted by jax2onnx, input ``obs`` and output ``action``
  with a dynamic batch axis; onnxruntime runs it.

Before writing, the file is read back and checked against `load_policy` on random
observations, so a file is only written if it reproduces the run's policy.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Literal

import numpy as np
import tyro

from pglab.io import atomic_write
from pglab.policy import ACTION_MAPS, FORMAT, VERSION, NumpyPolicy

__all__ = ["Export", "FORMATS", "export", "export_policy", "portable_policy",
           "jax_function", "jax_artifact", "run_jax_artifact", "onnx_model", "run_onnx_model",
           "require_onnx", "check_against", "check_observations"]

FORMATS = ("npz", "jax", "onnx")
FormatName = Literal[FORMATS]  # type: ignore[valid-type]

# How far (relative and absolute) an exported file's actions may be from load_policy's
# before export refuses to write it: a bug is far larger; float32 kernels that sum in
# another order are ~1e-6 apart on a trained (400, 300) actor.
_TOLERANCE = 1e-5
_CHECK_OBSERVATIONS = 16


@dataclass(frozen=True)
class Export:
    """Write a run directory's noiseless policy as a portable file."""

    run_dir: tyro.conf.Positional[Path]
    """A run directory written by `pglab train` (the one holding config.json)."""
    out: Path
    """The file to write."""
    format: FormatName = "npz"
    """npz: numpy only (pglab.policy.NumpyPolicy); jax: serialised jax.export (StableHLO); onnx: ONNX via jax2onnx (pip install 'pglab[onnx]')."""
    step: int | None = None
    """Checkpoint step to export (default: the newest)."""


def require_onnx() -> tuple[Any, Any]:
    """(jax2onnx.to_onnx, onnxruntime), or the error that names the extra to install."""
    try:
        import onnxruntime
        from jax2onnx import to_onnx
    except ImportError:
        raise ValueError("--format onnx needs the ONNX extra: pip install 'pglab[onnx]' "
                         "(jax2onnx and onnxruntime); --format npz and --format jax need "
                         "nothing more") from None
    return to_onnx, onnxruntime


# --------------------------------------------------------------------------- from a run


def _actor_arrays(tree: dict, hidden: tuple[int, ...], layer_norm: bool,
                  extra: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """A `pglab.networks.MLP`'s flax parameters as the policy file's arrays; any parameter
    left over (a network this exporter does not know) is an error, not silently dropped."""
    params = dict(tree["params"])
    mlp = dict(params.pop("MLP_0"))
    for name in extra:
        params.pop(name)
    out = {}
    for i in range(len(hidden) + 1):
        dense = mlp.pop(f"Dense_{i}")
        out[f"dense_{i}.kernel"] = np.asarray(dense["kernel"], np.float32)
        out[f"dense_{i}.bias"] = np.asarray(dense["bias"], np.float32)
        if layer_norm and i < len(hidden):
            norm = mlp.pop(f"LayerNorm_{i}")
            out[f"layer_norm_{i}.scale"] = np.asarray(norm["scale"], np.float32)
            out[f"layer_norm_{i}.bias"] = np.asarray(norm["bias"], np.float32)
    if mlp or params:
        raise ValueError(f"the actor has parameters pglab's exporter does not know: "
                         f"{', '.join(sorted([*mlp, *params]))}")
    return out


def portable_policy(run_dir: str | Path, step: int | None = None) -> NumpyPolicy:
    """The noiseless policy of a run directory's newest checkpoint (or the one at ``step``)
    as a `NumpyPolicy`, checked against `pglab.load_policy`.

    Raises:
        ValueError: what `load_policy` raises (not a run directory, several seeds, no such
            checkpoint), or a run from before pglab wrote ``spaces.json``.
    """
    return _from_run(run_dir, step)[0]


def _from_run(run_dir: str | Path, step: int | None) -> tuple[NumpyPolicy, Any]:
    """(the `NumpyPolicy`, the `pglab.Policy` it was checked against)."""
    from pglab.agents import ALGORITHMS
    from pglab.api import load_policy
    from pglab.settings import resume_run_spec
    from pglab.training.checkpoint import list_checkpoints
    from pglab.training.group import SPACES_NAME
    from pglab.training.rundir import read_json

    reference = load_policy(run_dir, step)   # validates the directory and the step
    run_dir = Path(run_dir)
    if not (run_dir / SPACES_NAME).exists():
        raise ValueError(f"{run_dir} has no {SPACES_NAME}: it is a run from before pglab "
                         f"wrote that file, which pglab export cannot read (pglab eval and "
                         f"pglab.load_policy still can)")
    spaces = read_json(run_dir / SPACES_NAME)
    spec = resume_run_spec(run_dir, cpu="none")
    ckpt = dict(list_checkpoints(run_dir / "checkpoints"))[reference.step]
    host = read_json(ckpt / "loop.json")
    on_policy = ALGORITHMS[spec.algo].family == "on-policy"
    module, tree = _actor(spec, spaces, ckpt, on_policy)
    head, layer_norm, extra = _head(module, spec.algo)
    hidden = tuple(int(h) for h in module.hidden)
    arrays = _actor_arrays(tree, hidden, layer_norm, extra)
    observation = _observation(spec, host, spaces, on_policy, arrays)
    if not spaces["discrete"]:
        arrays["act_low"] = np.asarray(spaces["act_low"], np.float64)
        arrays["act_high"] = np.asarray(spaces["act_high"], np.float64)
    meta = {
        "format": FORMAT, "version": VERSION, "algo": spec.algo, "env_id": spec.env_id,
        "step": reference.step, "obs_dim": spaces["obs_dim"], "act_dim": spaces["act_dim"],
        "discrete": bool(spaces["discrete"]),
        "network": {"hidden": list(hidden), "activation": module.activation,
                    "layer_norm": layer_norm, "head": head},
        "observation": observation,
        "action": {"map": ACTION_MAPS[head],
                   "dtype": "int64" if spaces["discrete"] else spaces["action_dtype"]},
    }
    policy = NumpyPolicy(meta, arrays, str(run_dir))
    check_against(reference, policy, "npz")
    return policy, reference


def _actor(spec: Any, spaces: dict, ckpt: Path, on_policy: bool) -> tuple[Any, dict]:
    """(the actor's flax module, its parameter tree) from checkpoint ``ckpt``, loaded as
    `pglab.load_policy` loads the agent state."""
    import jax

    from pglab.training.checkpoint import load_pytree

    if on_policy:
        from pglab.agents.onpolicy import ActionSpec
        from pglab.training.onpolicy import programs

        progs = programs(spec.algo, spec.agent, spaces["obs_dim"],
                         ActionSpec(spaces["discrete"], spaces["act_dim"]))
        net = progs.agent.policy.net
    else:
        from pglab.training.offpolicy import programs

        progs = programs(spec.algo, spec.agent, spaces["obs_dim"], spaces["act_dim"])
        net = progs.agent.networks["actor"]
    template = progs.typed(jax.tree_util.tree_map(lambda x: x[0], progs.init_states([0])))
    state, _ = load_pytree(template, ckpt / "agent.npz")
    return net.module, net.tree(state["policy"] if on_policy else state.actor)


def _head(module: Any, algo: str) -> tuple[str, bool, tuple[str, ...]]:
    """(head, layer_norm, parameters outside the MLP that the noiseless action ignores)."""
    from pglab.networks import (CategoricalPolicyNet, DeterministicActor, GaussianPolicyNet,
                                TanhGaussianActor)

    if isinstance(module, GaussianPolicyNet):
        return "gaussian", False, ("log_std",)   # the noiseless action is the mean
    if isinstance(module, CategoricalPolicyNet):
        return "categorical", False, ()
    if isinstance(module, DeterministicActor):
        return "deterministic", bool(module.layer_norm), ()
    if isinstance(module, TanhGaussianActor):
        return "squashed_gaussian", False, ()
    raise ValueError(f"pglab export does not know {algo}'s actor ({type(module).__name__})")


def _observation(spec: Any, host: dict, spaces: dict, on_policy: bool,
                 arrays: dict[str, np.ndarray]) -> dict:
    """The metadata of the frozen observation normaliser, as `pglab.load_policy` builds it
    from the checkpoint; its moments go into ``arrays``."""
    from pglab.data import ObsNormalizer
    from pglab.data.normalize import norm_from_json

    obs_dim = spaces["obs_dim"]
    if on_policy:   # observations become float32, then float64 moments, clipped
        norm = ObsNormalizer(obs_dim, spec.agent.obs_clip, spec.agent.on("obs_normalization"))
        norm.load_state_dict(host["obs_norm"])
        dtype = "float32"
    else:           # float32 moments, float64 arithmetic, unclipped
        norm = None
        if host.get("obs_normalization"):
            norm = ObsNormalizer.wrapper_compatible(obs_dim)
            norm.set_moments(norm_from_json(host["obs_normalization"]))
        dtype = "float64"
    normalize = norm is not None and norm.enabled
    if normalize:
        arrays["obs_mean"] = np.array(norm.rms.mean, copy=True)
        arrays["obs_var"] = np.array(norm.rms.var, copy=True)
    return {"one_hot": spaces["one_hot"], "flatten": spaces.get("flatten"), "dtype": dtype,
            "normalize": normalize,
            "clip": norm.clip if normalize else None}


def check_observations(policy: NumpyPolicy, n: int = _CHECK_OBSERVATIONS,
                       seed: int = 0) -> np.ndarray:
    """``n`` random raw observations for ``policy``: normal with std 3 (beyond the ±1 of
    most normalised coordinates, into the clip), or indices of a one-hot space."""
    rng = np.random.default_rng(seed)
    one_hot = policy.metadata["observation"]["one_hot"]
    if one_hot is not None:
        size, start = one_hot
        return rng.integers(start, start + size, size=n)
    return 3.0 * rng.standard_normal((n, policy.obs_dim))


def check_against(reference: Callable[[np.ndarray], np.ndarray], policy: Any, fmt: str,
                  call: Callable[[np.ndarray], np.ndarray] | None = None) -> None:
    """Raise ValueError unless ``call`` (default: ``policy``) gives ``reference``'s actions on
    `check_observations` within 1e-5 (indices exactly); ``fmt`` names the format."""
    obs = check_observations(policy)
    want = np.asarray(reference(obs))
    got = np.asarray((call or policy)(obs))
    if policy.discrete:
        ok = got.shape == want.shape and np.array_equal(got.astype(np.int64), want)
    else:
        ok = got.shape == want.shape and np.allclose(got, want, rtol=_TOLERANCE,
                                                     atol=_TOLERANCE)
    if not ok:
        worst = np.max(np.abs(got.astype(np.float64) - want)) if got.shape == want.shape \
            else f"shape {got.shape} vs {want.shape}"
        raise ValueError(f"the {fmt} export of {policy.algo} does not reproduce "
                         f"load_policy's actions (largest difference {worst}); please report "
                         f"this as a pglab bug")


# --------------------------------------------------------------------------- formats


def jax_function(policy: NumpyPolicy) -> tuple[Callable, Any]:
    """(f, input spec): `pglab.policy.forward` over jax.numpy in float32 with ``policy``'s
    arrays as constants, and the ``jax.ShapeDtypeStruct`` of its input with a symbolic
    batch dimension ``b``. ``f`` returns float32 actions, or int32 indices."""
    import jax
    import jax.numpy as jnp

    from pglab.policy import forward

    meta = {**policy.metadata,
            "observation": {**policy.metadata["observation"], "dtype": "float32"},
            "action": {**policy.metadata["action"],
                       "dtype": "int32" if policy.discrete else "float32"}}
    arrays = {k: jnp.asarray(v, jnp.float32) for k, v in policy.arrays.items()}

    def act(obs: jax.Array) -> jax.Array:
        return forward(jnp, meta, arrays, obs)

    if meta["observation"]["one_hot"] is not None:
        shape, dtype = jax.export.symbolic_shape("b"), jnp.int32
    else:
        shape, dtype = jax.export.symbolic_shape(f"b, {policy.obs_dim}"), jnp.float32
    return act, jax.ShapeDtypeStruct(shape, dtype)


def jax_artifact(policy: NumpyPolicy, platforms: tuple[str, ...] = ("cpu", "cuda")
                 ) -> bytes:
    """The serialised ``jax.export.Exported`` of `jax_function` for ``platforms``."""
    import jax

    act, spec = jax_function(policy)
    exported = jax.export.export(jax.jit(act), platforms=platforms)(spec)
    return bytes(exported.serialize())


def run_jax_artifact(data: bytes) -> Callable[[np.ndarray], np.ndarray]:
    """A numpy callable of a serialised artefact (what a user writes to run one)."""
    import jax

    exported = jax.export.deserialize(bytearray(data))
    dtype = exported.in_avals[0].dtype
    return lambda obs: np.asarray(exported.call(np.asarray(obs, dtype)))


def onnx_model(policy: NumpyPolicy) -> bytes:
    """`jax_function` converted to ONNX by jax2onnx: input ``obs``, output ``action``, a
    dynamic batch axis ``b``."""
    to_onnx, _ = require_onnx()
    act, spec = jax_function(policy)
    model = to_onnx(act, [spec], model_name=f"pglab_{policy.algo}_policy",
                    input_names=["obs"], output_names=["action"])
    return model.SerializeToString()


def run_onnx_model(data: bytes) -> Callable[[np.ndarray], np.ndarray]:
    """A numpy callable of a serialised ONNX model, run by onnxruntime on the CPU."""
    _, onnxruntime = require_onnx()
    session = onnxruntime.InferenceSession(data, providers=["CPUExecutionProvider"])
    inp = session.get_inputs()[0]
    dtype = np.int32 if "int" in inp.type else np.float32
    return lambda obs: session.run(None, {inp.name: np.asarray(obs, dtype)})[0]


def export_policy(run_dir: str | Path, out: str | Path, format: str = "npz",
                  step: int | None = None) -> NumpyPolicy:
    """Write ``run_dir``'s policy (newest checkpoint, or ``step``) to ``out`` in ``format``
    (`FORMATS`), after checking the file's actions against `pglab.load_policy`; returns the
    policy written (its ``step``, ``algo``, ``env_id``).

    Raises:
        ValueError: an unknown format, what `portable_policy` raises, a missing ONNX extra.
    """
    if format not in FORMATS:
        raise ValueError(f"format must be one of {', '.join(FORMATS)}, got {format!r}")
    if format == "onnx":
        require_onnx()
    policy, reference = _from_run(run_dir, step)
    if format == "npz":
        data = policy.to_bytes()
        check_against(reference, NumpyPolicy.load(io.BytesIO(data)), "npz")
    else:
        data = jax_artifact(policy) if format == "jax" else onnx_model(policy)
        call = run_jax_artifact(data) if format == "jax" else run_onnx_model(data)
        check_against(reference, policy, format, call)
    atomic_write(out, data)
    return policy


def export(cfg: Export) -> int:
    """`pglab export`'s handler."""
    policy = export_policy(cfg.run_dir, cfg.out, cfg.format, cfg.step)
    print(f"wrote {cfg.out} ({cfg.format}): {policy.algo} on {policy.env_id}, "
          f"{cfg.run_dir} @ step {policy.step}")
    return 0
