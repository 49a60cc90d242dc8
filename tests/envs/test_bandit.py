"""The continuous bandit of the TD3-ALD paper (§4): env contract, landscape, DPG, the study."""

import warnings

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from pglab.envs.bandit import (
    ENV_ID,
    BanditConfig,
    ContinuousBanditEnv,
    bandit_study,
    bump_reward,
    critic_value,
    dpg_gradient,
    plot_bandit,
    run_bandit,
)

# 16 seeds: enough that the hit-rate gap asserted below is far from chance. During
# development, over seeds 0–119 the Langevin actor reached the global maximum in 82 % of
# runs and action noise in none; every disjoint set of 12 of those seeds had a gap of at
# least 0.67 (Binomial(16, 0.82) falls below the asserted 0.4 with probability ~1e-4).
# The study costs ~4 s of compiling and ~5 s of running on one core.
STUDY_SEEDS = list(range(16))


@pytest.fixture(scope="module")
def study():
    return bandit_study(STUDY_SEEDS)


def test_check_env_passes_and_id_is_registered():
    env = gym.make(ENV_ID)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checker reports problems as warnings
        check_env(env.unwrapped)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (1,) and obs.dtype == np.float32 and np.all(obs == 0)
    obs, r, terminated, truncated, _ = env.step(np.array([0.6], np.float32))
    assert terminated and not truncated
    assert r == pytest.approx(float(bump_reward(0.6)))
    # Out-of-range actions are clipped to the interval before scoring.
    _, r_out, *_ = env.step(np.array([5.0], np.float32))
    assert r_out == pytest.approx(float(bump_reward(1.0)))
    # A configurable interval passes the checker too, bar its advice to use [-1, 1].
    with pytest.warns(UserWarning, match="symmetric and normalized"):
        check_env(ContinuousBanditEnv(0.0, 2.0, ((0.5, 0.5, 0.3), (1.6, 1.0, 0.1))),
                  skip_render_check=True)


def test_maxima_are_where_stated_by_grid_search():
    env = ContinuousBanditEnv()
    grid = np.linspace(-1.0, 1.0, 200_001)
    r = env.reward_fn(grid)
    a_star, r_star = env.global_max
    assert abs(grid[np.argmax(r)] - a_star) < 2e-5
    assert r_star == pytest.approx(r.max(), abs=1e-9)
    assert a_star == pytest.approx(0.6, abs=1e-3)  # the narrow bump, barely shifted
    # Interior local maxima of the grid, other than the global one.
    inner = np.flatnonzero((r[1:-1] > r[:-2]) & (r[1:-1] >= r[2:])) + 1
    others = [i for i in inner if abs(grid[i] - a_star) > 1e-3]
    assert len(env.local_maxima) == len(others) == 1
    (a_loc, r_loc), = env.local_maxima
    assert abs(grid[others[0]] - a_loc) < 2e-5 and a_loc == pytest.approx(-0.5, abs=1e-3)
    assert r_loc < r_star - 0.4  # clearly worse
    # The centre lies in the local basin: greedy ascent from θ₀ = 0 goes left.
    assert r[100_000 - 10] > r[100_000] > r[100_000 + 10]
    # numpy and jax agree, and jax keeps float32.
    a32 = jnp.linspace(-1.0, 1.0, 101, dtype=jnp.float32)
    out = bump_reward(a32)
    assert out.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(out), bump_reward(np.asarray(a32, np.float64)),
                               rtol=1e-5, atol=1e-6)


def test_validation_names_the_field():
    with pytest.raises(ValueError, match="sigma"):
        BanditConfig(sigma=0.0)
    with pytest.raises(ValueError, match="theta0"):
        BanditConfig(theta0=2.0)
    with pytest.raises(ValueError, match="rms_decay"):
        BanditConfig(rms_decay=1.0)
    with pytest.raises(ValueError, match="strategy"):
        run_bandit("epsilon-greedy", 0)
    with pytest.raises(ValueError, match="unique"):
        ContinuousBanditEnv(bumps=((-0.5, 1.0, 0.1), (0.5, 1.0, 0.1)))
    with pytest.raises(ValueError, match="low and high"):
        ContinuousBanditEnv(1.0, -1.0)


def _critic_numpy(params, a):
    """The critic's forward pass re-done in float64 numpy, independent of flax."""
    layers = params["params"]
    x = np.asarray(a, np.float64)[:, None]
    names = sorted(layers, key=lambda n: int(n.split("_")[-1]))
    for i, name in enumerate(names):
        x = x @ np.asarray(layers[name]["kernel"], np.float64) \
            + np.asarray(layers[name]["bias"], np.float64)
        if i < len(names) - 1:
            x = np.tanh(x)
    return x[:, 0]


def test_dpg_gradient_matches_finite_differences_on_a_trained_critic(study):
    res = study["results"]["langevin"]
    params = jax.tree_util.tree_map(lambda x: x[0], res["critic"])
    theta = np.linspace(-0.9, 0.9, 19)
    h = 1e-5
    fd = (_critic_numpy(params, theta + h) - _critic_numpy(params, theta - h)) / (2 * h)
    g = np.asarray(dpg_gradient(params, jnp.asarray(theta, jnp.float32)))
    assert g.dtype == np.float32 and g.shape == theta.shape
    np.testing.assert_allclose(g, fd, rtol=1e-3, atol=1e-4)
    # The critic is trained: it fits r(a) where it has data (the final θ and around).
    a_fin = res["final_action"][0]
    near = np.linspace(a_fin - 0.02, a_fin + 0.02, 5)
    np.testing.assert_allclose(np.asarray(critic_value(params, jnp.asarray(near))),
                               bump_reward(near), atol=0.05)
    assert np.max(np.abs(g)) > 0.1  # not a flat, untrained network


def test_langevin_reaches_the_global_max_more_often_than_action_noise(study):
    langevin = study["results"]["langevin"]
    noise = study["results"]["action-noise"]
    n = len(STUDY_SEEDS)
    assert langevin["theta"].shape == noise["theta"].shape == (n, BanditConfig().steps + 1)
    assert langevin["theta"].dtype == np.float32
    np.testing.assert_array_equal(langevin["theta"][:, 0], 0.0)
    assert langevin["hit_rate"] == pytest.approx(np.mean(langevin["reached_global"]))
    # The paper's phenomenon, with a margin (measured: 0.82 against 0.00 over 120 seeds).
    assert langevin["hit_rate"] - noise["hit_rate"] >= 0.4
    # Action noise is not simply lost: its actor settles on the local maximum.
    a_loc = study["local_maxima"][0][0]
    assert np.mean(np.abs(noise["final_action"] - a_loc) < 0.05) >= 0.8
    # Langevin collects the unperturbed θ; action noise collects around it.
    np.testing.assert_array_equal(langevin["actions"], langevin["theta"][:, :-1])
    assert np.std(noise["actions"] - noise["theta"][:, :-1]) == pytest.approx(0.1, rel=0.05)


def test_run_bandit_matches_the_vmapped_study_for_its_seed(study):
    seed = STUDY_SEEDS[3]
    one = run_bandit("langevin", seed)
    assert set(one) >= {"strategy", "seed", "theta", "actions", "rewards", "final_action",
                        "final_reward", "reached_global", "critic", "a_star", "r_star",
                        "config"}
    steps = one["config"]["steps"]
    assert one["theta"].shape == (steps + 1,) and one["theta"].dtype == np.float32
    assert one["final_action"] == one["theta"][-1]
    assert one["reached_global"] == (abs(one["final_action"] - one["a_star"])
                                     < one["config"]["tol"])
    # Batched and single runs agree to float32 rounding, which the noisy dynamics amplify
    # over thousands of steps (seen: < 1e-6 for the first ~1000), so compare the start.
    batch = study["results"]["langevin"]["theta"][3]
    np.testing.assert_allclose(one["theta"][:1001], batch[:1001], atol=1e-4)


def test_plot_bandit_writes_a_png(study, tmp_path):
    path = plot_bandit(study, tmp_path / "figs" / "bandit.png")
    data = path.read_bytes()
    assert len(data) > 10_000 and data[:8] == b"\x89PNG\r\n\x1a\n"
