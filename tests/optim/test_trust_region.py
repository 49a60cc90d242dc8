"""NPG/TRPO machinery (theory.md §8): Fisher-vector products against explicit Hessians and
the closed-form Gaussian Fisher, conjugate gradient against a dense solve, the natural step's
KL budget, the line search's first admissible step, and NPG on a tabular softmax policy
against the theory lab's closed form A/(1−γ)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from pglab.losses import categorical_kl, gaussian_kl, gaussian_log_prob, surrogate_objective
from pglab.optim import (
    backtracking_line_search, conjugate_gradient, fisher_vector_product, natural_step,
    tree_vdot,
)
from pglab.theory import evaluate, softmax_policy
from pglab.theory.gradients import fisher_softmax, softmax_gradient
from pglab.theory.methods import hyper, make_method

sg = jax.lax.stop_gradient

# --- a tiny Gaussian MLP policy: obs 3 → tanh 4 → mean 2, state-independent log σ ----------

N_OBS = 16


def _init_params(seed):
    rng = np.random.default_rng(seed)
    return {"w1": rng.normal(size=(3, 4)) * 0.8, "b1": rng.normal(size=4) * 0.3,
            "w2": rng.normal(size=(4, 2)) * 0.8, "b2": rng.normal(size=2) * 0.3,
            "log_std": rng.normal(size=2) * 0.4}


def _policy(params, obs):
    h = jnp.tanh(obs @ params["w1"] + params["b1"])
    return h @ params["w2"] + params["b2"], params["log_std"]


# Module constants are made at import, before conftest.py's per-test float64 scope.
with jax.enable_x64(True):
    PARAMS0 = _init_params(0)
    THETA0, UNRAVEL = ravel_pytree(PARAMS0)        # the flat vector [28]
    OBS = np.random.default_rng(1).normal(size=(N_OBS, 3))
    MEAN0, LOG_STD0 = (np.asarray(x) for x in _policy(PARAMS0, OBS))


def _mean_kl_tree(params):
    """Ê_s KL(π_old(·|s) ‖ π_θ(·|s)) with π_old's parameters held as constants."""
    mean, log_std = _policy(params, OBS)
    return jnp.mean(gaussian_kl(MEAN0, LOG_STD0, mean, log_std))


def _mean_kl_flat(theta):
    return _mean_kl_tree(UNRAVEL(theta))


def _mean_kl_stop_gradient(theta):
    """The form an agent writes: KL(stop_gradient(π_θ) ‖ π_θ), the same Hessian at θ_old."""
    mean, log_std = _policy(UNRAVEL(theta), OBS)
    return jnp.mean(gaussian_kl(sg(mean), sg(log_std), mean, log_std))


def _gaussian_fisher_closed_form(theta):
    """F = Ê_s[J_sᵀ Σ⁻¹ J_s] for the mean (J_s = ∂μ(s)/∂θ) plus 2 on each log σ_i: the Fisher
    of N(μ, diag σ²) is Σ⁻¹ in μ and 2 in log σ_i, with no cross terms."""
    jac_mean = jax.jit(jax.jacobian(lambda t: _policy(UNRAVEL(t), OBS)[0]))(theta)  # [N, 2, 28]
    jac_ls = jax.jit(jax.jacobian(lambda t: UNRAVEL(t)["log_std"]))(theta)          # [2, 28]
    inv_var = np.exp(-2.0 * LOG_STD0)
    f_mean = np.einsum("nip,i,niq->pq", jac_mean, inv_var, jac_mean) / N_OBS
    return f_mean + 2.0 * np.asarray(jac_ls).T @ np.asarray(jac_ls)


with jax.enable_x64(True):
    HESSIAN = np.asarray(jax.jit(jax.hessian(_mean_kl_flat))(THETA0))


def test_fvp_equals_explicit_hessian_and_closed_form_fisher(rng):
    # The Hessian of the KL at θ_old is the Fisher information.
    np.testing.assert_allclose(HESSIAN, _gaussian_fisher_closed_form(THETA0),
                               rtol=1e-10, atol=1e-12)
    fvp = jax.jit(fisher_vector_product(_mean_kl_flat, THETA0))
    fvp_sg = jax.jit(fisher_vector_product(_mean_kl_stop_gradient, THETA0))
    fvp_damped = jax.jit(fisher_vector_product(_mean_kl_flat, THETA0, damping=0.1))
    for _ in range(3):
        v = rng.normal(size=THETA0.shape)
        np.testing.assert_allclose(fvp(v), HESSIAN @ v, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(fvp_sg(v), HESSIAN @ v, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(fvp_damped(v), HESSIAN @ v + 0.1 * v, rtol=1e-10,
                                   atol=1e-12)


def test_fvp_on_a_pytree_of_params(rng):
    fvp_tree = jax.jit(fisher_vector_product(_mean_kl_tree, PARAMS0))
    v_flat = rng.normal(size=THETA0.shape)
    out = fvp_tree(UNRAVEL(v_flat))
    assert jax.tree.structure(out) == jax.tree.structure(PARAMS0)
    np.testing.assert_allclose(ravel_pytree(out)[0], HESSIAN @ v_flat, rtol=1e-10, atol=1e-12)
    # float32 parameters give float32 products (v is cast to the parameters' dtypes).
    p32 = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), PARAMS0)
    out32 = jax.jit(fisher_vector_product(_mean_kl_tree, p32, damping=1e-3))(UNRAVEL(v_flat))
    assert all(x.dtype == jnp.float32 for x in jax.tree.leaves(out32))
    np.testing.assert_allclose(ravel_pytree(out32)[0], HESSIAN @ v_flat + 1e-3 * v_flat,
                               rtol=2e-4, atol=2e-4)
    with pytest.raises(ValueError, match="damping"):
        fisher_vector_product(_mean_kl_tree, PARAMS0, damping=-1.0)


# --- conjugate gradient ------------------------------------------------------------------


def _spd(rng, n=20):
    m = rng.normal(size=(n, n))
    return m @ m.T / n + 0.5 * np.eye(n)


def test_conjugate_gradient_solves_spd_system(rng):
    a = _spd(rng)
    b = rng.normal(size=20)
    ref = np.linalg.solve(a, b)
    x = conjugate_gradient(lambda v: a @ v, b, iters=60, tol=1e-13)
    np.testing.assert_allclose(x, ref, rtol=1e-9, atol=1e-10)
    # The iteration cap is honoured: three steps are far from the solution.
    x3 = conjugate_gradient(lambda v: a @ v, b, iters=3)
    assert np.linalg.norm(a @ x3 - b) > 1e-3 * np.linalg.norm(b)
    solve = jax.jit(lambda rhs: conjugate_gradient(lambda v: a @ v, rhs, iters=60, tol=1e-13))
    np.testing.assert_allclose(solve(b), ref, rtol=1e-9, atol=1e-10)


def test_conjugate_gradient_on_a_pytree(rng):
    a = _spd(rng)
    b = rng.normal(size=20)
    _, unravel = ravel_pytree({"u": np.zeros(8), "w": np.zeros((3, 4))})

    def matvec(tree):
        return unravel(a @ ravel_pytree(tree)[0])

    x = conjugate_gradient(matvec, unravel(b), iters=60, tol=1e-13)
    assert set(x) == {"u", "w"} and x["w"].shape == (3, 4)
    np.testing.assert_allclose(ravel_pytree(x)[0], np.linalg.solve(a, b), rtol=1e-9, atol=1e-10)


def test_conjugate_gradient_validates():
    with pytest.raises(ValueError, match="iters"):
        conjugate_gradient(lambda v: v, jnp.ones(2), iters=0)
    with pytest.raises(ValueError, match="tol"):
        conjugate_gradient(lambda v: v, jnp.ones(2), tol=-1.0)


# --- the natural step --------------------------------------------------------------------


def test_natural_step_spends_exactly_the_kl_budget(rng):
    f = _spd(rng, 6)
    g = rng.normal(size=6)
    s = np.linalg.solve(f, g)
    step = natural_step(s, lambda v: f @ v, 0.01)
    np.testing.assert_allclose(0.5 * step @ f @ step, 0.01, rtol=1e-12)
    coef = np.asarray(step) / s
    np.testing.assert_allclose(coef, np.full(6, coef[0]), rtol=1e-12)
    assert coef[0] > 0
    np.testing.assert_allclose(coef[0], np.sqrt(2 * 0.01 / (s @ f @ s)), rtol=1e-12)
    # Degenerate quadratic forms give no step rather than NaN.
    np.testing.assert_array_equal(natural_step(np.zeros(6), lambda v: f @ v, 0.01), 0.0)
    np.testing.assert_array_equal(natural_step(s, lambda v: -v, 0.01), 0.0)
    with pytest.raises(ValueError, match="max_kl"):
        natural_step(s, lambda v: f @ v, 0.0)


def test_natural_step_on_pytree_keeps_dtypes():
    direction = {"a": jnp.ones(2, jnp.float32), "b": jnp.full((2, 2), 2.0, jnp.float32)}
    step = natural_step(direction, lambda v: jax.tree.map(lambda x: 3.0 * x, v), 0.05)
    assert all(x.dtype == jnp.float32 for x in jax.tree.leaves(step))
    np.testing.assert_allclose(0.5 * 3.0 * tree_vdot(step, step), 0.05, rtol=1e-6)


# --- backtracking line search ------------------------------------------------------------

with jax.enable_x64(True):
    OLD = {"a": jnp.array([0.5, -1.0]), "b": jnp.array([[1.0, 2.0, 0.0]])}
    STEP_DIR = {"a": jnp.array([0.1, 0.1]), "b": jnp.array([[0.1, -0.1, 0.1]])}  # ‖·‖² = 0.05


def _sqdist(p, q):
    return tree_vdot(jax.tree.map(jnp.subtract, p, q), jax.tree.map(jnp.subtract, p, q))


def _kl_quadratic(theta):
    return 0.5 * _sqdist(theta, OLD)


def _linear_objective(theta):
    return tree_vdot(STEP_DIR, theta)  # increases along STEP_DIR


def _first_admissible(objective, mean_kl, old, step, max_kl, decay, n):
    """Reference: a plain Python loop over candidates."""
    f_old = float(objective(old))
    for j in range(n):
        theta = jax.tree.map(lambda p, s: p + decay ** j * s, old, step)
        if float(objective(theta)) - f_old > 0 and float(mean_kl(theta)) <= max_kl:
            return j
    return None


def _check_accepted(res, j, old, step, decay, objective, mean_kl, max_kl):
    assert bool(res.accepted)
    np.testing.assert_allclose(res.step_fraction, decay ** j, rtol=1e-12)
    assert int(res.tries) == j + 1
    expected = jax.tree.map(lambda p, s: p + decay ** j * s, old, step)
    np.testing.assert_allclose(ravel_pytree(res.params)[0], ravel_pytree(expected)[0],
                               rtol=1e-12, atol=1e-15)
    assert float(mean_kl(res.params)) <= max_kl
    assert float(objective(res.params)) > float(objective(old))


def test_line_search_takes_first_step_inside_the_kl_bound():
    step = jax.tree.map(lambda x: x * np.sqrt(1.2), STEP_DIR)   # ½‖step‖² = 0.03 > δ = 0.01
    assert float(_kl_quadratic(jax.tree.map(jnp.add, OLD, step))) > 0.01
    j = _first_admissible(_linear_objective, _kl_quadratic, OLD, step, 0.01, 0.8, 10)
    assert j == 3  # 0.64^j · 0.03 ≤ 0.01 first at j = 3
    res = backtracking_line_search(_linear_objective, _kl_quadratic, OLD, step, 0.01)
    _check_accepted(res, j, OLD, step, 0.8, _linear_objective, _kl_quadratic, 0.01)


def test_line_search_takes_first_step_that_improves():
    # Concave objective with its peak at 0.2·step: improvement iff 0 < fraction < 0.4.
    peak = jax.tree.map(lambda p, s: p + 0.2 * s, OLD, STEP_DIR)
    objective = lambda t: -_sqdist(t, peak)  # noqa: E731
    j = _first_admissible(objective, _kl_quadratic, OLD, STEP_DIR, 10.0, 0.8, 10)
    assert j == 5  # 0.8^5 = 0.328 is the first power below 0.4
    res = backtracking_line_search(objective, _kl_quadratic, OLD, STEP_DIR, 10.0)
    _check_accepted(res, j, OLD, STEP_DIR, 0.8, objective, _kl_quadratic, 10.0)


def test_line_search_keeps_old_params_when_nothing_is_admissible():
    downhill = jax.tree.map(jnp.negative, STEP_DIR)
    res = backtracking_line_search(_linear_objective, _kl_quadratic, OLD, downhill, 1.0,
                                   decay=0.5, max_backtracks=7)
    assert not bool(res.accepted)
    assert int(res.tries) == 7 and float(res.step_fraction) == 0.0
    for new, old in zip(jax.tree.leaves(res.params), jax.tree.leaves(OLD)):
        np.testing.assert_array_equal(new, old)
    # A NaN objective is never accepted either.
    res = backtracking_line_search(lambda t: jnp.nan * _linear_objective(t), _kl_quadratic,
                                   OLD, STEP_DIR, 1.0)
    assert not bool(res.accepted)


def test_line_search_jits_and_validates():
    step = jax.tree.map(lambda x: x * np.sqrt(1.2), STEP_DIR)

    @jax.jit
    def search(old, full_step, max_kl):
        return backtracking_line_search(_linear_objective, _kl_quadratic, old, full_step,
                                        max_kl, decay=0.8, max_backtracks=10)

    res = search(OLD, step, 0.01)
    eager = backtracking_line_search(_linear_objective, _kl_quadratic, OLD, step, 0.01)
    assert int(res.tries) == int(eager.tries) == 4
    np.testing.assert_allclose(res.step_fraction, eager.step_fraction, rtol=1e-15)
    assert not bool(search(OLD, step, 1e-9).accepted)           # traced δ, tiny bound
    for kwargs, name in (({"max_kl": 0.0}, "max_kl"), ({"decay": 1.0}, "decay"),
                         ({"max_backtracks": 0}, "max_backtracks")):
        args = {"max_kl": 0.01, **kwargs}
        with pytest.raises(ValueError, match=name):
            backtracking_line_search(_linear_objective, _kl_quadratic, OLD, step, **args)


def test_trpo_step_on_the_gaussian_mlp(rng):
    """The whole chain on the MLP policy: g, s = F⁻¹g by CG, the natural step, the search."""
    actions = MEAN0 + np.exp(LOG_STD0) * rng.normal(size=MEAN0.shape)
    old_lp = gaussian_log_prob(MEAN0, LOG_STD0, actions)
    adv = rng.normal(size=N_OBS)

    def objective(theta):
        mean, log_std = _policy(UNRAVEL(theta), OBS)
        return surrogate_objective(gaussian_log_prob(mean, log_std, actions), old_lp, adv)

    @jax.jit
    def trpo(theta, max_kl):
        g = jax.grad(objective)(theta)
        fvp = fisher_vector_product(_mean_kl_flat, theta, damping=1e-3)
        s = conjugate_gradient(fvp, g, iters=10)
        full = natural_step(s, fvp, max_kl)
        return full, backtracking_line_search(objective, _mean_kl_flat, theta, full, max_kl)

    full, res = trpo(THETA0, 0.01)
    f = HESSIAN + 1e-3 * np.eye(THETA0.size)
    np.testing.assert_allclose(0.5 * full @ f @ full, 0.01, rtol=1e-9)
    j = _first_admissible(objective, _mean_kl_flat, THETA0, full, 0.01, 0.8, 10)
    assert j is not None
    _check_accepted(res, j, THETA0, full, 0.8, objective, _mean_kl_flat, 0.01)


# --- NPG on the tabular softmax = the theory lab's A/(1−γ) -------------------------------


def test_npg_on_tabular_softmax_matches_closed_form(mdp, rng):
    theta = jnp.asarray(rng.normal(size=(mdp.num_states, mdp.num_actions)))
    pi = softmax_policy(theta, mdp)
    _, _, adv, d = evaluate(pi, mdp, mdp.rho)
    grad = softmax_gradient(theta, mdp, mdp.rho)              # exact ∇_θ V(ρ)
    assert (np.asarray(d) > 0).all() and (np.asarray(pi) > 0).all()

    def mean_kl(t):                                          # Ê_{s~d_ρ} KL(π_θ ‖ π_t)
        return jnp.sum(d * categorical_kl(theta, t))

    fvp = jax.jit(fisher_vector_product(mean_kl, theta))
    # The KL Hessian is the theory lab's dense Fisher F_ρ = Σ_s d(s) Σ_a π ∇logπ ∇logπᵀ.
    f_dense = np.asarray(fisher_softmax(theta, mdp, mdp.rho))
    v = rng.normal(size=theta.shape)
    np.testing.assert_allclose(np.ravel(fvp(v)), f_dense @ v.ravel(), rtol=1e-10, atol=1e-13)

    # F is singular: each state's block d(s)(diag π_s − π_s π_sᵀ) kills the constants.
    # F (A/(1−γ)) = d π A/(1−γ) = ∇V because Σ_a π A = 0, so the solutions of F w = ∇V are
    # A/(1−γ) + c_s; CG from zero stays in range(F) (zero sum per state) and returns the
    # minimum-norm one, A/(1−γ) minus its per-state *uniform* mean.
    w = conjugate_gradient(fvp, grad, iters=30, tol=1e-12)
    target = np.asarray(adv) / (1.0 - float(mdp.gamma))
    np.testing.assert_allclose(np.asarray(w).sum(-1), 0.0, atol=1e-9)
    np.testing.assert_allclose(w, target - target.mean(-1, keepdims=True), rtol=1e-8,
                               atol=1e-8)
    # So the natural step moves the policy exactly as the theory lab's NPG step does.
    eta = 0.7
    new_state, _ = make_method("npg").step({"theta": theta}, mdp, hyper(mdp, step_size=eta))
    np.testing.assert_allclose(softmax_policy(theta + eta * w, mdp),
                               softmax_policy(new_state["theta"], mdp), rtol=1e-9, atol=1e-12)
