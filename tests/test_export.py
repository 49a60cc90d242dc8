"""`pglab export`: every actor family's exported policy (numpy npz, jax.export, ONNX) gives
`pglab.load_policy`'s actions; the npz runs without JAX; bad inputs are one-paragraph errors.

One tiny run per kind of actor, trained once for the module: on-policy Gaussian (A2C's
head is PPO's, TRPO's and REINFORCE's) with clipped observation normalisation, on-policy
categorical, TD3's deterministic actor with LayerNorm and normalised observations
(DDPG/TD3-ALD share it), and SAC's squashed Gaussian. The off-policy runs stop before
learning_starts (no update is compiled): their actors are the initial ones, which is all
the export needs, and their normalisers have still seen every observation.
"""

import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import pglab
from pglab.cli import main
from pglab.export import check_against, export_policy, jax_function, portable_policy
from pglab.policy import ACTIVATIONS, NumpyPolicy, activation

_OFF = {"learning_starts": 1000, "critic_hidden": [8], "batch_size": 8,
        "max_episode_steps": 20}
_ON = {"n_steps": 4, "n_envs": 1, "value_hidden": [8], "max_episode_steps": 20}
RUNS = {
    # name: (algo, env, steps, eval_every, settings, expected head)
    "gaussian": ("a2c", "Pendulum-v1", 4, 4,
                 {**_ON, "policy_hidden": [8], "activation": "elu",
                  "obs_normalization": True, "obs_clip": 1.5}, "gaussian"),
    "categorical": ("a2c", "CartPole-v1", 4, 4,
                    {**_ON, "policy_hidden": [8], "activation": "relu"}, "categorical"),
    "deterministic": ("td3", "Pendulum-v1", 20, 10,
                      {**_OFF, "actor_hidden": [8, 8], "activation": "tanh",
                       "actor_layer_norm": True, "normalize_obs": True}, "deterministic"),
    "squashed": ("sac", "Pendulum-v1", 20, 20,
                 {**_OFF, "actor_hidden": [8], "activation": "silu"}, "squashed_gaussian"),
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("export-runs")
    out = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)   # "learning_starts ≥ steps": meant
        for name, (algo, env, steps, every, settings, _) in RUNS.items():
            out[name] = pglab.train(algo, env, out=root / name, steps=steps, eval_every=every,
                                    eval_episodes=1, config=settings, quiet=True)[0].dir
    return out


def observations(run_dir: Path, n: int = 16, seed: int = 1) -> np.ndarray:
    """Random raw observations, wide enough to reach the normalisers' clip (n = 16: the
    batch size of export's own check, so load_policy compiles no new shape)."""
    obs_dim = json.loads((run_dir / "spaces.json").read_text())["obs_dim"]
    return 3.0 * np.random.default_rng(seed).standard_normal((n, obs_dim))


def assert_same_actions(got, want):
    """Indices equal; continuous actions within 1e-6 (absolute, and relative)."""
    got, want = np.asarray(got), np.asarray(want)
    assert got.shape == want.shape
    if want.dtype.kind == "i":
        np.testing.assert_array_equal(got, want)
    else:
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("name", list(RUNS))
def test_npz_policy_gives_load_policys_actions(runs, name, tmp_path, capsys):
    run_dir, head = runs[name], RUNS[name][-1]
    path = tmp_path / "policy.npz"
    assert main(["export", str(run_dir), "--out", str(path)]) == 0
    assert f"wrote {path} (npz)" in capsys.readouterr().out

    with np.load(path, allow_pickle=False) as z:   # plain arrays and a JSON string
        meta = json.loads(str(z["metadata"][()]))
        assert all(z[k].dtype != object for k in z.files)
    assert meta["network"]["head"] == head and meta["algo"] == RUNS[name][0]
    assert meta["network"]["layer_norm"] == (name == "deterministic")
    assert meta["observation"]["normalize"] == (name in ("gaussian", "deterministic"))

    policy, reference = NumpyPolicy.load(path), pglab.load_policy(run_dir)
    assert policy.step == reference.step and policy.discrete == reference.discrete
    obs = observations(run_dir)
    want = reference(obs)
    got = policy(obs)
    assert got.dtype == want.dtype
    assert_same_actions(got, want)
    assert_same_actions(policy(obs[3]), reference(obs[3]))   # one observation
    if head == "categorical":
        assert set(want.tolist()) == {0, 1}
    else:
        assert np.ptp(want) > 0.1   # the comparison above is not between near-constants
    if head == "gaussian":   # the normaliser's clip (obs_clip 1.5) binds on some of them
        mean, var = policy.arrays["obs_mean"], policy.arrays["obs_var"]
        assert policy.metadata["observation"]["clip"] == 1.5
        assert np.any(np.abs((obs - mean) / np.sqrt(var + 1e-8)) > 1.5)


def test_npz_policy_runs_without_jax(runs, tmp_path):
    run_dir = runs["deterministic"]
    path = tmp_path / "policy.npz"
    export_policy(run_dir, path)
    obs = observations(run_dir)
    code = f"""
import json, sys
import numpy as np
from pglab.policy import NumpyPolicy
policy = NumpyPolicy.load({str(path)!r})
obs = np.asarray(json.loads(sys.stdin.read()))
batch, single = policy(obs), policy(obs[0])
print(json.dumps({{"batch": batch.tolist(), "single": single.tolist(),
                  "loaded": [m for m in ("jax", "jaxlib", "flax", "gymnasium")
                             if m in sys.modules]}}))
"""
    res = subprocess.run([sys.executable, "-c", code], input=json.dumps(obs.tolist()),
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    out = json.loads(res.stdout)
    assert out["loaded"] == []
    want = pglab.load_policy(run_dir)(obs)
    assert_same_actions(np.asarray(out["batch"], np.float32), want)
    assert_same_actions(np.asarray(out["single"], np.float32), want[0])


def test_jax_artifact_round_trips_with_a_symbolic_batch(runs, tmp_path):
    import jax

    # The most involved actor; the ONNX test below runs every head through the same
    # jax function.
    run_dir = runs["deterministic"]
    path = tmp_path / "policy.jax"
    assert main(["export", str(run_dir), "--out", str(path), "--format", "jax"]) == 0
    exported = jax.export.deserialize(bytearray(path.read_bytes()))
    assert str(exported.in_avals[0].shape[0]) == "b"
    assert set(exported.platforms) == {"cpu", "cuda"}
    obs = observations(run_dir)
    want = pglab.load_policy(run_dir)(obs)
    for n in (3, 5):
        got = np.asarray(exported.call(obs[:n].astype(np.float32)))
        assert_same_actions(got, want[:n])


@pytest.fixture(scope="module")
def jax2onnx_plugins():
    """jax2onnx imports every plugin on its first conversion, and importing its equinox
    plugins builds and jits example models (~10 s of CPU here, more than this file's
    budget). pglab's policies are jax.numpy only: import just the jax.* plugins and mark the
    registry loaded while this module's tests run, then unmark it, so a later conversion in
    the process loads the rest. (pglab itself goes through jax2onnx's public to_onnx.)"""
    from jax2onnx.plugins import plugin_system as ps

    known = hasattr(ps, "_import_tree") and hasattr(ps, "_already_imported_plugins")
    if not known or ps._already_imported_plugins:
        yield
        return
    ps._import_tree(Path(ps.__file__).parent / "jax", "jax2onnx.plugins.jax")
    ps._already_imported_plugins = True
    try:
        yield
    finally:
        ps._already_imported_plugins = False


@pytest.mark.parametrize("name", list(RUNS))
def test_onnx_model_gives_load_policys_actions(runs, name, tmp_path, jax2onnx_plugins):
    import onnx
    import onnxruntime

    run_dir = runs[name]
    path = tmp_path / "policy.onnx"
    export_policy(run_dir, path, "onnx")
    model = onnx.load(str(path))
    (inp,), (out,) = model.graph.input, model.graph.output
    assert (inp.name, out.name) == ("obs", "action")
    assert inp.type.tensor_type.shape.dim[0].dim_param   # a symbolic batch axis
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    obs = observations(run_dir)
    want = pglab.load_policy(run_dir)(obs)
    for n in (3, 5):
        (got,) = session.run(None, {"obs": obs[:n].astype(np.float32)})
        assert_same_actions(got, want[:n])


def test_step_picks_the_checkpoint(runs, tmp_path):
    run_dir = runs["deterministic"]   # checkpoints at 10 and 20
    path = tmp_path / "first.npz"
    assert main(["export", str(run_dir), "--out", str(path), "--step", "10"]) == 0
    policy = NumpyPolicy.load(path)
    obs = observations(run_dir)
    assert policy.step == 10
    assert_same_actions(policy(obs), pglab.load_policy(run_dir, step=10)(obs))
    assert not np.allclose(policy(obs), pglab.load_policy(run_dir)(obs), atol=1e-3)


def test_the_check_before_writing_catches_a_wrong_policy(runs):
    run_dir = runs["squashed"]
    policy = portable_policy(run_dir)
    arrays = dict(policy.arrays)
    arrays["dense_1.bias"] = arrays["dense_1.bias"] + np.float32(1e-3)
    wrong = NumpyPolicy(policy.metadata, arrays)
    with pytest.raises(ValueError, match="does not reproduce load_policy's actions"):
        check_against(pglab.load_policy(run_dir), wrong, "npz")


def test_one_hot_observations_are_indices(runs):
    # A Discrete(3, start=1) observation space, fed one-hot as the on-policy loop does: the
    # Gaussian run's policy (obs_dim 3, normalised) read as one.
    policy = portable_policy(runs["gaussian"])
    meta = {**policy.metadata, "observation": {**policy.metadata["observation"],
                                               "one_hot": [3, 1]}}
    indexed = NumpyPolicy(meta, policy.arrays)
    np.testing.assert_array_equal(indexed(np.arange(1, 4)), policy(np.eye(3)))
    np.testing.assert_array_equal(indexed(2), policy(np.eye(3)[1]))

    import jax

    act, spec = jax_function(indexed)
    assert spec.dtype == np.int32 and spec.ndim == 1
    np.testing.assert_allclose(np.asarray(jax.jit(act)(np.arange(1, 4, dtype=np.int32))),
                               policy(np.eye(3)), rtol=0, atol=2e-6)


def test_numpy_activations_are_the_networks(rng):
    import jax

    from pglab.networks import ACTIVATIONS as NETWORK_ACTIVATIONS

    assert set(ACTIVATIONS) == set(NETWORK_ACTIVATIONS)
    x = (4.0 * rng.standard_normal(64)).astype(np.float32)
    want = jax.jit(lambda x: {n: NETWORK_ACTIVATIONS[n](x) for n in ACTIVATIONS})(x)
    for name in ACTIVATIONS:   # float32 both; XLA's expm1 (elu) is ~1e-7 off near 0
        np.testing.assert_allclose(activation(np, name, x), np.asarray(want[name]),
                                   rtol=2e-6, atol=1e-6, err_msg=name)


def test_a_damaged_or_foreign_file_is_refused(runs, tmp_path):
    policy = portable_policy(runs["categorical"])
    cases = {
        "version": ({**policy.metadata, "version": 2}, policy.arrays, "version 2"),
        "missing": (policy.metadata, {k: v for k, v in policy.arrays.items()
                                      if k != "dense_1.bias"}, "no array 'dense_1.bias'"),
        "shape": (policy.metadata, {**policy.arrays, "dense_0.bias": np.zeros(3)},
                  r"dense_0.bias has shape \(3,\), expected \(8,\)"),
        "extra": (policy.metadata, {**policy.arrays, "log_std": np.zeros(2)},
                  "unexpected arrays log_std"),
    }
    for meta, arrays, message in cases.values():
        with pytest.raises(ValueError, match=message):
            NumpyPolicy(meta, arrays, "f.npz")
    (tmp_path / "other.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable policy file"):
        NumpyPolicy.load(tmp_path / "other.npz")


def test_errors_are_one_paragraph(runs, tmp_path, capsys, monkeypatch):
    out = tmp_path / "p.npz"

    def fails(*args):
        assert main(["export", *map(str, args), "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert "Traceback" not in err and not out.exists()
        return err

    assert "is not a pglab run directory" in fails(tmp_path)
    for s in (0, 1):
        (tmp_path / "multi" / f"seed={s}").mkdir(parents=True)
        (tmp_path / "multi" / f"seed={s}" / "config.json").write_text("{}")
    assert "holds several seeds (seed=0, seed=1)" in fails(tmp_path / "multi")
    assert "no checkpoint at step 7" in fails(runs["squashed"], "--step", "7")
    with pytest.raises(ValueError, match="format must be one of npz, jax, onnx"):
        export_policy(runs["squashed"], out, "tflite")
    with pytest.raises(SystemExit) as e:   # tyro refuses a choice outside --format's
        main(["export", str(runs["squashed"]), "--out", str(out), "--format", "tflite"])
    assert e.value.code == 2
    capsys.readouterr()
    monkeypatch.setitem(sys.modules, "jax2onnx", None)   # the extra not installed
    assert "pip install 'pglab[onnx]'" in fails(runs["squashed"], "--format", "onnx")
