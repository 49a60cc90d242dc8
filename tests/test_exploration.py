"""Exploration noise (theory.md §10): OU, Gaussian, adaptive parameter noise."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pglab.exploration import (GaussianActionNoise, OrnsteinUhlenbeckNoise, action_distance,
                               adapted_stddev, is_layer_norm_path, perturb_params,
                               rng_from_json, rng_state_to_json)


def _run(noise, steps):
    return np.stack([noise.sample() for _ in range(steps)])


# ---------------------------------------------------------------- Ornstein–Uhlenbeck

@pytest.mark.parametrize("theta,sigma,dt,burn,steps", [
    (0.15, 0.2, 1e-2, 4000, 30000),   # the DDPG defaults: AR(1) coefficient 0.9985
    (1.0, 0.5, 0.1, 200, 5000),       # fast mixing; σ²dt/(1−φ²) differs from σ²/(2θ) by 5 %
])
def test_ou_stationary_variance(theta, sigma, dt, burn, steps):
    dim = 256  # independent chains: many samples from few (Python-level) steps
    noise = OrnsteinUhlenbeckNoise(dim, theta=theta, sigma=sigma, dt=dt, seed=1)
    _run(noise, burn)
    xs = _run(noise, steps)
    expected = sigma ** 2 * dt / (1 - (1 - theta * dt) ** 2)
    np.testing.assert_allclose(noise.stationary_variance(), expected)
    assert np.var(xs) == pytest.approx(expected, rel=0.04)
    if theta == 1.0:
        # Distinguishes the discrete formula from the continuous-time σ²/(2θ) (5.3 % apart).
        assert abs(np.var(xs) / (sigma ** 2 / (2 * theta)) - 1) > 0.03


def test_ou_mean_reversion_deterministic():
    # With σ = 0 the recursion is x_t − μ = (1 − θdt)^t (x_0 − μ) exactly.
    noise = OrnsteinUhlenbeckNoise(2, theta=0.5, sigma=0.0, dt=0.1, mu=[1.0, -2.0])
    noise.x = np.array([5.0, 3.0])
    xs = _run(noise, 50)
    t = np.arange(1, 51)[:, None]
    np.testing.assert_allclose(xs - noise.mu, 0.95 ** t * (np.array([5.0, 3.0]) - noise.mu),
                               rtol=1e-12)


def test_ou_long_run_mean_is_mu():
    noise = OrnsteinUhlenbeckNoise(64, theta=1.0, sigma=0.5, dt=0.1, mu=0.7, seed=3)
    noise.x = np.full(64, -4.0)  # start far away; must revert
    _run(noise, 200)
    xs = _run(noise, 3000)
    # std of the mean ≈ sqrt(var·(1+φ)/(1−φ)/N) ≈ 0.006 here
    assert np.mean(xs) == pytest.approx(0.7, abs=0.03)


def test_ou_reset_and_correlation():
    noise = OrnsteinUhlenbeckNoise(3, mu=[0.1, 0.2, 0.3], seed=0)
    first = noise.sample()
    np.testing.assert_allclose(first - noise.mu, 0.2 * np.sqrt(1e-2) *
                               np.random.default_rng(0).standard_normal(3))
    _run(noise, 100)
    assert not np.allclose(noise.x, noise.mu)
    noise.reset()
    np.testing.assert_array_equal(noise.x, [0.1, 0.2, 0.3])
    # consecutive samples are strongly correlated (that is the point of OU noise)
    xs = _run(OrnsteinUhlenbeckNoise(1, theta=1.0, sigma=0.5, dt=0.1, seed=2), 5000)[:, 0]
    assert np.corrcoef(xs[:-1], xs[1:])[0, 1] == pytest.approx(0.9, abs=0.03)


def test_ou_state_dict_round_trip_continues_identically():
    a = OrnsteinUhlenbeckNoise(4, theta=0.3, sigma=[0.1, 0.2, 0.3, 0.4], dt=0.05, mu=0.5, seed=7)
    _run(a, 37)
    sd = a.state_dict()
    json.dumps(sd["rng_state"])  # JSON-serialisable, no pickle
    assert all(isinstance(v, (np.ndarray, int, float, str)) for v in sd.values())
    # through an allow_pickle=False .npz, as a checkpoint would store it
    import io
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) for k, v in sd.items()})
    buf.seek(0)
    with np.load(buf, allow_pickle=False) as z:
        loaded = {k: z[k][()] if z[k].ndim == 0 else z[k] for k in z.files}
    b = OrnsteinUhlenbeckNoise(4, seed=999)
    b.load_state_dict(loaded)
    np.testing.assert_array_equal(_run(a, 20), _run(b, 20))


def test_ou_validation():
    with pytest.raises(ValueError, match="sigma"):
        OrnsteinUhlenbeckNoise(2, sigma=-0.1)
    with pytest.raises(ValueError, match="theta"):
        OrnsteinUhlenbeckNoise(2, theta=-1.0)
    with pytest.raises(ValueError, match="dt"):
        OrnsteinUhlenbeckNoise(2, dt=0.0)
    with pytest.raises(ValueError, match="dim"):
        OrnsteinUhlenbeckNoise(0)
    with pytest.raises(ValueError, match="mu"):
        OrnsteinUhlenbeckNoise(2, mu=[1.0, 2.0, 3.0])
    a = OrnsteinUhlenbeckNoise(2)
    with pytest.raises(ValueError, match="dim"):
        a.load_state_dict(OrnsteinUhlenbeckNoise(3).state_dict())


# ---------------------------------------------------------------- Gaussian

def test_gaussian_mean_std_and_determinism():
    noise = GaussianActionNoise(3, sigma=[0.1, 0.5, 2.0], seed=4)
    xs = _run(noise, 20000)
    assert xs.shape == (20000, 3)
    assert np.all(np.abs(xs.mean(0)) < 4 * np.array([0.1, 0.5, 2.0]) / np.sqrt(2e4))
    np.testing.assert_allclose(xs.std(0), [0.1, 0.5, 2.0], rtol=0.03)
    assert abs(np.corrcoef(xs[:-1, 0], xs[1:, 0])[0, 1]) < 0.03  # uncorrelated in time
    noise.reset()  # no-op, must not fail or rewind
    np.testing.assert_array_equal(_run(GaussianActionNoise(3, [0.1, 0.5, 2.0], seed=4), 5),
                                  xs[:5])
    sd = noise.state_dict()
    other = GaussianActionNoise(3, 1.0, seed=0)
    other.load_state_dict(sd)
    np.testing.assert_array_equal(_run(noise, 5), _run(other, 5))


def test_gaussian_validation():
    with pytest.raises(ValueError, match="sigma"):
        GaussianActionNoise(2, sigma=-1.0, seed=0)
    with pytest.raises(ValueError, match="dim"):
        GaussianActionNoise(0, sigma=0.1, seed=0)


def test_rng_json_round_trip_mt19937():
    g = np.random.Generator(np.random.MT19937(5))
    g.random(3)
    h = rng_from_json(rng_state_to_json(g))
    np.testing.assert_array_equal(g.random(4), h.random(4))
    with pytest.raises(ValueError, match="rng_state"):
        rng_from_json(json.dumps({"bit_generator": "os"}))


# ---------------------------------------------------------------- adaptive parameter noise

def test_adapted_stddev_both_directions_under_jit():
    rule = jax.jit(adapted_stddev)
    sigma, target, alpha = jnp.float32(0.2), jnp.float32(0.1), jnp.float32(1.5)
    shrunk = rule(sigma, jnp.float32(0.3), target, alpha)             # too far: shrink
    assert shrunk.dtype == jnp.float32 and float(shrunk) == pytest.approx(0.2 / 1.5)
    assert float(rule(shrunk, jnp.float32(0.05), target, alpha)) == pytest.approx(0.2)  # grow
    # d = δ grows: the rule shrinks only when d > δ, strictly.
    assert float(rule(sigma, target, target, alpha)) == pytest.approx(0.3)
    # Vmapped over seeds, each lane adapts on its own distance.
    lanes = jax.vmap(adapted_stddev, (0, 0, None, None))(
        jnp.full(3, 0.2, jnp.float32), jnp.array([0.3, 0.1, 0.0], jnp.float32), target, alpha)
    np.testing.assert_allclose(lanes, [0.2 / 1.5, 0.3, 0.3], rtol=1e-6)


def test_action_distance_hand_numbers():
    a = jnp.array([[0.0, 0.0], [1.0, 1.0]])
    b = jnp.array([[3.0, 4.0], [1.0, 1.0]])
    # ‖a−b‖² = 25 and 0; /dim = 12.5 and 0; mean 6.25; sqrt 2.5
    assert float(action_distance(a, b)) == pytest.approx(2.5)
    assert float(jax.jit(action_distance)(a, b)) == pytest.approx(2.5)
    # One state [dim]: ‖(0, 0, 3)‖² / 3 = 3.
    assert float(action_distance(jnp.array([1.0, 2.0, 3.0]), jnp.array([1.0, 2.0, 0.0]))) \
        == pytest.approx(np.sqrt(3.0))


def _params():
    return {"Dense_0": {"kernel": jnp.ones((100, 100), jnp.float32),
                        "bias": np.zeros(100, np.float64)},
            "LayerNorm_0": {"scale": jnp.ones(100, jnp.float32),
                            "bias": jnp.zeros(100, jnp.float32)},
            "block": {"ln": {"scale": jnp.ones(7)}, "layer_norm": {"bias": jnp.zeros(7)},
                      "dense": {"kernel": jnp.zeros((100, 100), jnp.bfloat16)}},
            "step": jnp.array(3, jnp.int32)}


def test_perturb_params_skips_layer_norm_and_keeps_dtypes():
    params = _params()
    out = perturb_params(params, jax.random.PRNGKey(0), 0.3)
    assert jax.tree_util.tree_structure(out) == jax.tree_util.tree_structure(params)
    for a, b in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(out)):
        assert jnp.asarray(a).dtype == jnp.asarray(b).dtype
    for name in ("scale", "bias"):
        np.testing.assert_array_equal(out["LayerNorm_0"][name], params["LayerNorm_0"][name])
    np.testing.assert_array_equal(out["block"]["ln"]["scale"], 1.0)
    np.testing.assert_array_equal(out["block"]["layer_norm"]["bias"], 0.0)
    assert int(out["step"]) == 3
    d = np.asarray(out["Dense_0"]["kernel"] - params["Dense_0"]["kernel"], np.float64)
    assert d.std() == pytest.approx(0.3, rel=0.03) and abs(d.mean()) < 0.01
    assert np.std(np.asarray(out["Dense_0"]["bias"])) == pytest.approx(0.3, rel=0.25)
    d2 = np.asarray(out["block"]["dense"]["kernel"], np.float64)
    assert d2.std() == pytest.approx(0.3, rel=0.03)
    # independent noise per leaf
    assert abs(np.corrcoef(d.ravel(), d2.ravel())[0, 1]) < 0.05
    # two same-shape, same-dtype leaves get different noise
    twin = perturb_params({"a": jnp.zeros(1000), "b": jnp.zeros(1000)}, jax.random.PRNGKey(0), 1.0)
    assert abs(np.corrcoef(twin["a"], twin["b"])[0, 1]) < 0.15
    # input untouched
    np.testing.assert_array_equal(params["Dense_0"]["kernel"], 1.0)


def test_perturb_params_determinism_and_rng_forms():
    params = _params()
    a = perturb_params(params, jax.random.PRNGKey(1), 0.1)
    b = perturb_params(params, jax.random.PRNGKey(1), 0.1)
    c = perturb_params(params, jax.random.PRNGKey(2), 0.1)
    np.testing.assert_array_equal(a["Dense_0"]["kernel"], b["Dense_0"]["kernel"])
    assert not np.array_equal(a["Dense_0"]["kernel"], c["Dense_0"]["kernel"])
    g1 = perturb_params(params, np.random.default_rng(0), 0.1)
    g2 = perturb_params(params, np.random.default_rng(0), 0.1)
    np.testing.assert_array_equal(g1["Dense_0"]["kernel"], g2["Dense_0"]["kernel"])
    np.testing.assert_array_equal(perturb_params(params, 5, 0.1)["Dense_0"]["kernel"],
                                  perturb_params(params, 5, 0.1)["Dense_0"]["kernel"])
    z = perturb_params(params, 0, 0.0)
    np.testing.assert_array_equal(z["Dense_0"]["kernel"], params["Dense_0"]["kernel"])
    # skip=None perturbs layer norm too
    every = perturb_params(params, 0, 0.1, skip=None)
    assert not np.array_equal(every["LayerNorm_0"]["scale"], params["LayerNorm_0"]["scale"])
    with pytest.raises(ValueError, match="stddev"):
        perturb_params(params, 0, -0.1)


def test_is_layer_norm_path():
    assert is_layer_norm_path(("actor", "LayerNorm_1", "scale"))
    assert is_layer_norm_path(("ln_f", "bias")) and is_layer_norm_path(("ln2", "scale"))
    assert not is_layer_norm_path(("Dense_0", "kernel"))
    assert not is_layer_norm_path(("linear", "kernel"))  # "ln" only as a whole name
