"""The continuous bandit of the TD3-ALD paper (§4) as an env: contract, landscape, checks."""

import warnings

import gymnasium as gym
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from pglab.envs.bandit import ENV_ID, ContinuousBanditEnv, bump_reward, check_bumps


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
    with pytest.raises(ValueError, match="unique"):
        ContinuousBanditEnv(bumps=((-0.5, 1.0, 0.1), (0.5, 1.0, 0.1)))
    with pytest.raises(ValueError, match="low and high"):
        ContinuousBanditEnv(1.0, -1.0)
    with pytest.raises(ValueError, match="bumps: each triple"):
        check_bumps([(0.0, 1.0, 0.0)])
    with pytest.raises(ValueError, match="at least one"):
        ContinuousBanditEnv(bumps=())
    assert check_bumps([(0, 1, 2)]) == ((0.0, 1.0, 2.0),)
