"""eNAC and REINFORCE on the scalar LQR against the closed forms of `pglab.theory.lqr`, the
simulation against the gym env, and theory.md §7's vanilla-vs-natural result with samples."""

import gymnasium as gym
import numpy as np
import pytest

import pglab.envs  # noqa: F401  (registers pglab/LQR-v0)
from pglab.agents.nac import (
    enac_gradient,
    env_rollouts,
    episode_features,
    nac_vs_reinforce,
    plot_nac_vs_reinforce,
    reinforce_gradient,
    sample_rollouts,
    simulate,
    start_basis,
)
from pglab.envs.lqr import ENV_ID, scalar_lqr_env_kwargs
from pglab.theory.lqr import (
    ScalarLQR,
    gradient_path,
    lqr_fisher,
    lqr_gradient,
    lqr_return,
    natural_gradient,
    optimal_gain,
)

LQR = ScalarLQR()  # A=B=Q=1, R=0.1, γ=0.9, m₀=1 (theory.md §7)
K, SIGMA, T = -0.5, 0.8, 50  # theory.md §7's check point; γ^{2T} ≈ 3e-5


@pytest.fixture(scope="module")
def batches():
    """40 independent batches of 500 episodes at (K, SIGMA): the batch-to-batch spread of an
    estimator gives its standard error without any formula."""
    rng = np.random.default_rng(0)
    out = []
    for _ in range(40):
        ro = sample_rollouts(LQR, K, SIGMA, 500, T, rng)
        out.append(episode_features(ro.states, ro.actions, ro.rewards, K, SIGMA, LQR.gamma))
    return out


def _mean_se(samples):
    samples = np.asarray(samples)
    return samples.mean(0), samples.std(0, ddof=1) / np.sqrt(len(samples))


def test_enac_converges_to_the_natural_gradient(batches):
    ng = np.asarray(natural_gradient(LQR, K, SIGMA))  # (−0.6978, −0.6606)
    # Peters & Schaal's eNAC: the constant baseline J.
    w, J = zip(*(enac_gradient(f.phi, f.returns) for f in batches), strict=True)
    (w_mean, w_se), (J_mean, J_se) = _mean_se(w), _mean_se(J)
    assert np.all(np.abs(w_mean - ng) < 3.5 * w_se), (w_mean, w_se, ng)
    assert np.all(w_se < 0.03 * np.abs(ng))
    assert abs(J_mean - float(lqr_return(LQR, K, SIGMA, horizon=T))) < 3.5 * J_se
    # With the exact start-state baseline [1, x₀²] the fit has no noise left but the
    # truncation: every single batch of 500 episodes is within 0.2 % of F⁻¹∇J.
    for f in batches:
        w, _ = enac_gradient(f.phi, f.returns, start_basis(f.x0))
        np.testing.assert_allclose(w, ng, rtol=2e-3)


def test_enac_normal_equations_are_gamma_squared_weighted(batches):
    """E[φφᵀ] is the Fisher with γ² in place of γ, and E[φR] = E[φφᵀ] F⁻¹∇J is not ∇J."""
    F2 = np.asarray(lqr_fisher(ScalarLQR(gamma=LQR.gamma**2), K, SIGMA, horizon=T))
    gram, gram_se = _mean_se([f.phi.T @ f.phi / len(f.phi) for f in batches])
    assert np.all(np.abs(gram - F2) < 3.5 * gram_se + 1e-12), (gram, F2)
    ng = np.asarray(natural_gradient(LQR, K, SIGMA))
    g2, g2_se = _mean_se([reinforce_gradient(f.phi, f.returns) for f in batches])
    assert np.all(np.abs(g2 - F2 @ ng) < 3.5 * g2_se), (g2, F2 @ ng)
    grad = np.asarray(lqr_gradient(LQR, K, SIGMA, horizon=T))
    assert np.all(np.abs(g2 - grad) > 0.4 * np.abs(grad))  # about half of ∇J here


@pytest.mark.parametrize("start", [False, True])
def test_reinforce_estimates_the_gradient(batches, start):
    grad = np.asarray(lqr_gradient(LQR, K, SIGMA, horizon=T))  # (−9.45, −20.52)
    est = [reinforce_gradient(f.score_sum, f.returns,
                              baseline_features=start_basis(f.x0) if start else None)
           for f in batches]
    mean, se = _mean_se(est)
    assert np.all(np.abs(mean - grad) < 3.5 * se), (mean, se, grad)
    assert np.all(se < 0.05 * np.abs(grad))


def test_reinforce_leave_one_out_baseline():
    rng = np.random.default_rng(3)
    phi, R = rng.normal(size=(7, 2)), rng.normal(size=7)
    loo = np.array([R[j] - np.delete(R, j).mean() for j in range(7)])
    np.testing.assert_allclose(reinforce_gradient(phi, R), (phi * loo[:, None]).mean(0))
    np.testing.assert_allclose(reinforce_gradient(phi, R, baseline=False),
                               (phi * R[:, None]).mean(0))
    x0 = rng.normal(size=7)
    B = np.stack([np.ones(7), x0**2], axis=1)
    loo = np.array([R[j] - B[j] @ np.linalg.lstsq(np.delete(B, j, 0), np.delete(R, j),
                                                  rcond=None)[0] for j in range(7)])
    np.testing.assert_allclose(reinforce_gradient(phi, R, baseline_features=start_basis(x0)),
                               (phi * loo[:, None]).mean(0))


def test_simulation_agrees_with_the_gym_env():
    lqr = ScalarLQR(A=1.05, B=0.7, Q=0.5, R=0.3, gamma=0.9, m0=2.0)
    k, sigma = -0.9, 0.4
    # float64 observations: the same arithmetic, so equal to rounding. float32 ones round the
    # state the policy sees (the env's own state stays float64), so agree to ~1e-7 only.
    for dtype, tol in (("float64", 1e-12), ("float32", 1e-5)):
        env = gym.make(ENV_ID, max_episode_steps=30, obs_dtype=dtype,
                       **scalar_lqr_env_kwargs(lqr))
        ro = env_rollouts(env, k, sigma, 20, np.random.default_rng(0), seed=0)
        assert ro.mask.all() and ro.states.shape == (20, 30)
        sim = simulate(lqr, k, ro.states[:, 0], ro.actions - k * ro.states)
        for x, y in ((sim.states, ro.states), (sim.actions, ro.actions),
                     (sim.rewards, ro.rewards)):
            np.testing.assert_allclose(x, y, rtol=tol, atol=tol)


def test_env_rollouts_pad_terminated_episodes_and_features_honour_the_mask():
    lqr = ScalarLQR(A=3.0, gamma=0.9)
    env = gym.make(ENV_ID, max_episode_steps=40, x_bound=50.0, **scalar_lqr_env_kwargs(lqr))
    ro = env_rollouts(env, 0.0, 0.5, 6, np.random.default_rng(1), seed=0)
    lengths = ro.mask.sum(1)
    assert lengths.min() < 40 and np.all(ro.mask == (np.arange(ro.mask.shape[1]) < lengths[:, None]))
    f = episode_features(ro.states, ro.actions, ro.rewards, 0.0, 0.5, 0.9, mask=ro.mask)
    j, n = int(np.argmin(lengths)), int(lengths.min())
    g = episode_features(ro.states[j:j + 1, :n], ro.actions[j:j + 1, :n],
                         ro.rewards[j:j + 1, :n], 0.0, 0.5, 0.9)
    np.testing.assert_allclose(f.phi[j], g.phi[0])
    np.testing.assert_allclose(f.score_sum[j], g.score_sum[0])
    np.testing.assert_allclose(f.returns[j], g.returns[0])


@pytest.fixture(scope="module")
def comparison():
    return nac_vs_reinforce(seed=0)


def test_nac_finds_the_optimal_gain_while_reinforce_collapses_sigma(comparison):
    r, k_star = comparison, float(optimal_gain(LQR))
    nac, rf = r.nac, r.reinforce
    assert r.k_star == pytest.approx(k_star) and k_star == pytest.approx(-0.90755, abs=1e-5)
    assert nac.stop == rf.stop == "sigma_min"

    def first_below(run, s):
        return run.k[np.argmax(run.sigma < s)]

    # While σ is still large, eNAC is already near k*; REINFORCE has spent its steps on σ.
    assert abs(first_below(nac, 0.3) - k_star) < 0.1
    assert abs(first_below(rf, 0.3) - k_star) > 0.2
    # Where σ collapses: eNAC at k*, REINFORCE well short of it (exact paths: −0.907, −0.745).
    assert abs(nac.k[-1] - k_star) < 0.02
    assert rf.k[-1] - k_star > 0.05
    assert nac.J[-1] > rf.J[-1]
    # The sampled natural path is the exact one of pglab.theory.lqr.gradient_path.
    exact = gradient_path(LQR, -0.2, 1.0, "natural", step_length=0.05)
    assert nac.steps == exact.steps
    np.testing.assert_allclose(nac.k, exact.k, atol=0.01)
    np.testing.assert_allclose(nac.sigma, exact.sigma, atol=0.01)
    # J along the path from theory.md §7's closed form, written out here rather than through
    # lqr_return (which the path itself calls): M = (m₀ + γB²σ²/(1−γ)) / (1 − γa²).
    k, sig, g = np.asarray(nac.k), np.asarray(nac.sigma), LQR.gamma
    a = LQR.A + LQR.B * k
    m = (LQR.m0 + g * LQR.B ** 2 * sig ** 2 / (1 - g)) / (1 - g * a ** 2)
    np.testing.assert_allclose(nac.J, -(LQR.Q + LQR.R * k ** 2) * m - LQR.R * sig ** 2 / (1 - g),
                               rtol=1e-6)
    assert float(lqr_return(LQR, K, SIGMA)) == pytest.approx(-9.5806, abs=1e-4)  # theory.md


def test_comparison_is_deterministic_given_the_seed(comparison):
    again = nac_vs_reinforce(seed=0)
    for a, b in ((comparison.nac, again.nac), (comparison.reinforce, again.reinforce)):
        for x, y in zip(a, b, strict=True):
            if isinstance(x, np.ndarray):
                np.testing.assert_array_equal(x, y)
            else:
                assert x == y
    other = nac_vs_reinforce(seed=1, iterations=5)
    assert not np.array_equal(other.reinforce.k, comparison.reinforce.k[:6])


def test_plot(comparison, tmp_path):
    out = plot_nac_vs_reinforce(comparison, tmp_path / "nac.png")
    assert out.exists() and out.stat().st_size > 10_000


@pytest.mark.parametrize("kwargs, match", [
    ({"k0": 0.5}, "not a stable gain"),
    ({"sigma0": 1e-4}, "sigma0 must be > sigma_min"),
    ({"step_size": 0.0}, "step_size must be a finite number > 0"),
    ({"iterations": 0}, "iterations must be an integer >= 1"),
    ({"episodes_per_iter": 4}, "episodes_per_iter must be an integer >= 5"),
    ({"horizon": 0}, "horizon must be an integer >= 1"),
    ({"seed": -1}, "seed must be an integer >= 0"),
])
def test_comparison_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        nac_vs_reinforce(**kwargs)


def test_estimator_validation():
    with pytest.raises(ValueError, match="needs more episodes"):
        enac_gradient(np.zeros((3, 2)), np.zeros(3))
    with pytest.raises(ValueError, match=r"features must be \[N, d\] and returns \[N\]"):
        enac_gradient(np.zeros((5, 2)), np.zeros(4))
    with pytest.raises(ValueError, match="baseline_features must be"):
        reinforce_gradient(np.zeros((5, 2)), np.zeros(5), baseline_features=np.zeros(4))
    with pytest.raises(ValueError, match="share one shape"):
        episode_features(np.zeros((2, 3)), np.zeros((2, 4)), np.zeros((2, 3)), 0.0, 1.0, 0.9)
    with pytest.raises(ValueError, match="sigma must be > 0"):
        episode_features(np.zeros((2, 3)), np.zeros((2, 3)), np.zeros((2, 3)), 0.0, 0.0, 0.9)
