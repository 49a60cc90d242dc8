"""SGLD and preconditioned SGLD: exact formulas, the stationary law on a quadratic, annealing,
determinism, pytrees/dtypes/jit and argument validation (theory.md §10)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from pglab.optim import (
    PreconditionedSGLDState, SGLDState, annealed_inverse_temperature, langevin_noise,
    preconditioned_sgld, preconditioned_sgld_terms, sgld,
)


def _noise_sequence(seed, like, steps):
    """The noise of each of `steps` updates, rebuilt by hand from the documented rule:
    key ← split(key) → (key, sub); one key per leaf from split(sub, n_leaves)."""
    leaves, treedef = jax.tree_util.tree_flatten(like)
    key = jax.random.key(seed)
    out = []
    for _ in range(steps):
        key, sub = jax.random.split(key)
        keys = jax.random.split(sub, len(leaves))
        out.append(jax.tree_util.tree_unflatten(
            treedef, [np.asarray(jax.random.normal(k, x.shape, x.dtype))
                      for k, x in zip(keys, leaves)]))
    return out


# (1) the exact update formula ---------------------------------------------------------------

def test_sgld_update_matches_hand_computation():
    eta, beta, r = 0.1, 2.0, 0.25
    params = {"w": jnp.array([1.0, -2.0])}
    grads = {"w": jnp.array([0.5, 3.0])}
    opt = sgld(eta, beta=beta, anneal_r=r, seed=7)
    state = opt.init(params)
    xis = _noise_sequence(7, params, 2)

    u1, state = opt.update(grads, state)
    # t = 1: β_1 = β = 2, drift −η/β·g = −0.05·g, diffusion √(2η) = √0.2.
    expected1 = -0.05 * np.array([0.5, 3.0]) + math.sqrt(0.2) * xis[0]["w"]
    np.testing.assert_allclose(u1["w"], expected1, rtol=1e-12, atol=1e-12)

    u2, state = opt.update(grads, state)
    beta2 = 2.0 * 2.0 ** -0.25  # t = 2
    expected2 = -(0.1 / beta2) * np.array([0.5, 3.0]) + math.sqrt(0.2) * xis[1]["w"]
    np.testing.assert_allclose(u2["w"], expected2, rtol=1e-12, atol=1e-12)
    assert int(state.count) == 2


def test_sgld_learning_rate_schedule_indexed_from_zero():
    sched = optax.piecewise_constant_schedule(0.1, {1: 0.5})  # 0.1 at count 0, 0.05 after
    params = jnp.array([0.0])
    g = jnp.array([1.0])
    opt = sgld(sched, beta=1.0, anneal_r=0.0, seed=3)
    state = opt.init(params)
    xis = _noise_sequence(3, params, 2)
    u1, state = opt.update(g, state)
    u2, state = opt.update(g, state)
    np.testing.assert_allclose(u1, -0.1 + math.sqrt(0.2) * xis[0], rtol=1e-12)
    np.testing.assert_allclose(u2, -0.05 + math.sqrt(0.1) * xis[1], rtol=1e-12)


# (2) the stationary law N(0, βA⁻¹) on f = ½θᵀAθ -------------------------------------------

def test_sgld_stationary_law_on_quadratic():
    a = np.array([1.0, 4.0])                     # A = diag(1, 4)
    beta, eta = 0.5, 1e-2
    n_chains, steps = 50_000, 600               # relaxation time β/(η a_min) = 50 steps
    opt = sgld(eta, beta=beta, anneal_r=0.0, seed=11)
    theta0 = jnp.zeros((n_chains, 2))            # each row one independent chain from θ = 0
    a_j = jnp.asarray(a)

    @jax.jit
    def run(theta):
        def step(carry, _):
            theta, state = carry
            u, state = opt.update(theta * a_j, state)   # ∇f = Aθ
            return (optax.apply_updates(theta, u), state), None
        (theta, _), _ = jax.lax.scan(step, (theta, opt.init(theta)), None, length=steps)
        return theta

    theta = np.asarray(run(theta0))
    mean, cov = theta.mean(0), np.cov(theta.T)
    var_theory = beta / a                                    # βA⁻¹
    # Exact stationary variance of the Euler chain θ' = (1 − ηa/β)θ + √(2η)ξ.
    var_euler = var_theory / (1.0 - eta * a / (2.0 * beta))

    np.testing.assert_array_less(np.abs(mean), 5 * np.sqrt(var_theory / n_chains))
    assert abs(cov[0, 1]) < 5 * np.sqrt(var_theory[0] * var_theory[1] / n_chains)
    # Monte Carlo: sd of a sample variance is √(2/N) ≈ 0.63 %; 5σ ≈ 3.2 %.
    np.testing.assert_allclose(np.diag(cov), var_euler, rtol=5 * math.sqrt(2 / n_chains))
    # Against the continuous-time law: MC plus the O(η) bias ηa/(2β) ≤ 4 %. Misplacing β
    # (noise × β, drift × β, or no β) changes the variance by a factor ≥ 2 and fails here.
    np.testing.assert_allclose(np.diag(cov), var_theory, rtol=0.08)


# (3) preconditioned SGLD against an independent numpy implementation of eqs. 5–7 (update (5), accumulator (6), preconditioner (7)) ------------

@pytest.mark.parametrize("rms_decay", [0.0, 0.9, 0.999])
def test_preconditioned_sgld_matches_numpy_reference(rms_decay):
    eta, beta, r, delta, seed, steps = 0.05, 0.3, 0.25, 1e-3, 5, 6
    A = np.array([[2.0, 0.5], [0.5, 1.0]])
    b = np.array([1.0, -1.0])
    params = {"x": jnp.array([0.7, -0.2]), "y": jnp.array(0.4)}
    opt = preconditioned_sgld(eta, beta, anneal_r=r, rms_decay=rms_decay, eps=delta, seed=seed)
    xis = _noise_sequence(seed, params, steps)

    def grad(p):  # f = ½xᵀAx + bᵀx + y²   (so the gradients change every step)
        return {"x": A @ p["x"] + b, "y": 2.0 * p["y"]}

    p_np = {k: np.asarray(v) for k, v in params.items()}
    f_np = {k: np.zeros_like(v) for k, v in p_np.items()}
    p_jx, state = params, opt.init(params)
    for t in range(1, steps + 1):
        beta_t = beta * t ** (-r)
        g = grad(p_np)
        drift_np, noise_np = {}, {}
        for k in p_np:
            gt = g[k] / beta_t                                          # g̃_t
            f_np[k] = rms_decay * f_np[k] + (1 - rms_decay) * gt * gt   # (6)
            C = np.sqrt(f_np[k] + delta)                                # (7)
            drift_np[k] = -eta * gt / C
            noise_np[k] = np.sqrt(2 * eta) * C ** -0.5 * xis[t - 1][k]
            p_np[k] = p_np[k] + drift_np[k] + noise_np[k]               # (5)
        g_jx = grad(p_jx)
        u, new_state = opt.update(g_jx, state)
        drift, noise = preconditioned_sgld_terms(g_jx, state, new_state, eta, beta, r, delta)
        state = new_state
        p_jx = optax.apply_updates(p_jx, u)
        for k in p_np:
            np.testing.assert_allclose(p_jx[k], p_np[k], rtol=1e-10, atol=1e-12)
            np.testing.assert_allclose(state.nu[k], f_np[k], rtol=1e-10, atol=1e-12)
            np.testing.assert_allclose(drift[k], drift_np[k], rtol=1e-10, atol=1e-12)
            np.testing.assert_allclose(noise[k], noise_np[k], rtol=1e-10, atol=1e-12)
    assert isinstance(state, PreconditionedSGLDState) and int(state.count) == steps


# (4) annealing -------------------------------------------------------------------------------

def test_annealed_inverse_temperature_values():
    sched = annealed_inverse_temperature(2.0, r=0.25)
    got = np.asarray([sched(t) for t in (1, 16, 81)])
    np.testing.assert_allclose(got, [2.0, 1.0, 2.0 / 3.0], rtol=1e-12)
    assert float(sched(0)) == 2.0                        # t = 0 convention: β_0 := β
    assert float(annealed_inverse_temperature(3.0, r=0.0)(1000)) == 3.0
    np.testing.assert_allclose(annealed_inverse_temperature(1.0, r=1.0)(8), 0.125)


# (5) determinism -----------------------------------------------------------------------------

@pytest.mark.parametrize("make", [lambda s: sgld(0.1, beta=1.0, seed=s),
                                  lambda s: preconditioned_sgld(0.1, 1.0, seed=s)])
def test_determinism(make):
    params = {"a": jnp.ones(3), "b": jnp.zeros((2, 2))}
    grads = jax.tree_util.tree_map(lambda x: 0.3 * jnp.ones_like(x), params)

    def two_updates(seed):
        opt = make(seed)
        state = opt.init(params)
        u1, state = opt.update(grads, state)
        u2, _ = opt.update(grads, state)
        return np.concatenate([np.ravel(x) for x in jax.tree_util.tree_leaves((u1, u2))])

    first = two_updates(0)
    np.testing.assert_array_equal(first, two_updates(0))
    assert not np.allclose(first, two_updates(1))
    # The key advances: the second update's noise differs from the first's.
    half = first.size // 2
    assert not np.allclose(first[:half], first[half:])
    # A typed key works as a seed and equals its int seed.
    np.testing.assert_array_equal(first, two_updates(jax.random.key(0)))


# (6) jit, nested pytrees, dtypes ------------------------------------------------------------

@pytest.mark.parametrize("x64", [False, True])
@pytest.mark.parametrize("make", [lambda: sgld(1e-2, beta=0.1, seed=2),
                                  lambda: preconditioned_sgld(1e-2, 0.1, seed=2)])
def test_jit_nested_float32(make, x64):
    # float32 parameters stay float32 whatever the default float (x64: float64).
    with jax.enable_x64(x64):
        params = {"dense_0": {"kernel": jnp.full((3, 2), 0.5, jnp.float32),
                              "bias": jnp.zeros((2,), jnp.float32)},
                  "head": {"kernel": jnp.ones((2, 1), jnp.float32)}}
        grads = jax.tree_util.tree_map(lambda x: x + 1.0, params)
        opt = make()
        state = opt.init(params)
        u_eager, s_eager = opt.update(grads, state)
        u_jit, s_jit = jax.jit(opt.update)(grads, state)
        for x, y in zip(jax.tree_util.tree_leaves(u_eager), jax.tree_util.tree_leaves(u_jit)):
            np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-7)
        assert jax.tree_util.tree_structure(u_jit) == jax.tree_util.tree_structure(params)
        new_params = optax.apply_updates(params, u_jit)
        for tree in (u_eager, u_jit, new_params) + ((s_jit.nu,) if hasattr(s_jit, "nu") else ()):
            assert all(x.dtype == jnp.float32 for x in jax.tree_util.tree_leaves(tree))
        assert s_jit.count.dtype == jnp.int32 and int(s_jit.count) == 1
        np.testing.assert_array_equal(jax.random.key_data(s_eager.key),
                                      jax.random.key_data(s_jit.key))
        # Noise in float32 too.
        noise = langevin_noise(jax.random.key(0), params)
        assert all(x.dtype == jnp.float32 for x in jax.tree_util.tree_leaves(noise))
        assert isinstance(sgld(0.1).init(params), SGLDState)


# (7) validation ------------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs, field", [
    (dict(learning_rate=0.0), "learning_rate"),
    (dict(learning_rate=-1e-3), "learning_rate"),
    (dict(learning_rate=1e-3, beta=0.0), "beta"),
    (dict(learning_rate=1e-3, beta=-1.0), "beta"),
    (dict(learning_rate=1e-3, anneal_r=-0.1), "anneal_r"),
    (dict(learning_rate=1e-3, anneal_r=1.5), "anneal_r"),
    (dict(learning_rate=1e-3, seed=1.5), "seed"),
])
@pytest.mark.parametrize("which", ["sgld", "preconditioned"])
def test_bad_arguments_raise(kwargs, field, which):
    kwargs = dict(kwargs)
    if which == "sgld":
        with pytest.raises(ValueError, match=field):
            sgld(**kwargs)
    else:
        kwargs.setdefault("beta", 1.0)
        with pytest.raises(ValueError, match=field):
            preconditioned_sgld(**kwargs)


@pytest.mark.parametrize("rms_decay", [-0.1, 1.0, 1.2])
def test_bad_rms_decay_and_eps(rms_decay):
    with pytest.raises(ValueError, match="rms_decay"):
        preconditioned_sgld(1e-3, 1.0, rms_decay=rms_decay)
    with pytest.raises(ValueError, match="eps"):
        preconditioned_sgld(1e-3, 1.0, eps=-1e-8)


def test_schedule_validation():
    with pytest.raises(ValueError, match="beta"):
        annealed_inverse_temperature(0.0)
    with pytest.raises(ValueError, match="^r must"):
        annealed_inverse_temperature(1.0, r=2.0)
