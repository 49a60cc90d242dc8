"""pglab/LQR-v0: the gymnasium API, the dynamics against a hand computation, Monte Carlo
returns against `pglab.theory.lqr.lqr_return`, exact snapshots and validation."""

import json
import re
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from pglab.envs import env_state, make_env, restore_env_state
from pglab.envs.lqr import ENV_ID, LQREnv, scalar_lqr_env_kwargs
from pglab.theory.lqr import ScalarLQR, lqr_return

# check_env's advice that an unbounded observation space or an action range other than
# [-1, 1] may be unusual; both are deliberate (see pglab.envs.lqr's docstring).
ADVISORY = re.compile(r"infinity\. This is probably too (low|high)|symmetric and normalized")

TWO_D = {"A": [[0.9, 0.2], [-0.1, 1.1]], "B": [[1.0], [0.5]], "Q": [[2.0, 0.5], [0.5, 1.0]],
             "R": [[0.3]]}


def _check_env_warnings(env, **kw) -> list[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, **kw)
    return [str(w.message) for w in caught]


@pytest.mark.parametrize("kwargs", [{}, TWO_D, {"A": np.eye(3), "B": np.ones((3, 2)),
                                                     "Q": np.eye(3), "R": np.eye(2)}])
def test_check_env_passes_with_only_advisory_warnings(kwargs):
    env = gym.make(ENV_ID, **kwargs)
    assert env.spec.max_episode_steps == 200
    messages = _check_env_warnings(env.unwrapped)
    assert messages and all(ADVISORY.search(m) for m in messages), messages
    # Without a spec the checker cannot re-make the env for its render check: skip that.
    messages = _check_env_warnings(LQREnv(**kwargs), skip_render_check=True)
    assert all(ADVISORY.search(m) for m in messages), messages


def test_defaults_are_the_scalar_instance_and_episodes_truncate():
    env = gym.make(ENV_ID)
    u = env.unwrapped
    assert (u.A, u.B, u.Q, u.R, u.m0) == (1.0, 1.0, 1.0, 0.1, 1.0)
    assert u.observation_space.shape == (1,) and u.observation_space.dtype == np.float32
    assert u.action_space.shape == (1,) and np.all(u.action_space.high == 10.0)
    obs, _ = env.reset(seed=3)
    for t in range(200):
        obs, _, terminated, truncated, _ = env.step(np.array([-0.9 * obs[0]], np.float32))
        assert not terminated
        assert truncated == (t == 199)


def test_dynamics_and_reward_match_a_hand_computation():
    env = LQREnv(**TWO_D, obs_dtype="float64")
    assert (env.state_dim, env.action_dim) == (2, 1)
    obs, _ = env.reset(seed=0, options={"x0": [1.0, -2.0]})
    np.testing.assert_array_equal(obs, [1.0, -2.0])
    obs, r, terminated, truncated, info = env.step(np.array([0.5]))
    # xᵀQx = 2·1 + 2·0.5·(1)(−2) + 1·4 = 4, uᵀRu = 0.3·0.25 = 0.075;
    # Ax = (0.9 − 0.4, −0.1 − 2.2) = (0.5, −2.3), Bu = (0.5, 0.25).
    assert r == pytest.approx(-4.075, abs=1e-12)
    np.testing.assert_allclose(obs, [1.0, -2.05], atol=1e-12)
    assert not terminated and not truncated and info == {}
    # The next reward uses the new state: −(2·1 + 2·0.5·1·(−2.05) + 2.05²) − 0.3·1.
    _, r2, *_ = env.step(np.array([-1.0]))
    assert r2 == pytest.approx(-(2.0 - 2.05 + 2.05**2) - 0.3, abs=1e-12)


def test_two_dimensional_actions_and_scalar_shorthands():
    env = LQREnv(A=0.5, B=2.0, Q=1.0, R=0.2, state_dim=2, action_dim=2, obs_dtype="float64")
    np.testing.assert_array_equal(env.B, 2.0 * np.eye(2))
    env.reset(seed=0, options={"x0": [1.0, 2.0]})
    obs, r, *_ = env.step(np.array([0.1, -0.1]))
    np.testing.assert_allclose(obs, [0.5 + 0.2, 1.0 - 0.2])
    assert r == pytest.approx(-(1.0 + 4.0) - 0.2 * 0.02)


def test_actions_beyond_the_declared_bound_are_not_clipped():
    env = LQREnv(obs_dtype="float64")
    env.reset(seed=0, options={"x0": [0.0]})
    obs, r, *_ = env.step(np.array([50.0]))  # the action space says ±10
    assert obs[0] == 50.0 and r == pytest.approx(-0.1 * 2500.0)


def test_divergence_terminates_at_x_bound():
    env = LQREnv(A=2.0, x_bound=100.0)
    env.reset(seed=0, options={"x0": [1.0]})
    flags = [env.step(np.zeros(1))[2] for _ in range(7)]
    assert flags == [False] * 6 + [True]  # x = 2, 4, ..., 64 ≤ 100 < 128
    env = LQREnv(A=2.0, x_bound=None)
    env.reset(seed=0, options={"x0": [1.0]})
    assert not any(env.step(np.zeros(1))[2] for _ in range(50))
    env = LQREnv(A=1e305)  # an overflow to inf terminates too, without numpy warnings
    env.reset(seed=0, options={"x0": [1e5]})
    obs, r, terminated, _, _ = env.step(np.zeros(1))
    assert terminated and np.isinf(obs[0]) and np.isfinite(r)


def test_initial_state_distribution():
    env = LQREnv(state_dim=2, A=1.0, B=[[1.0], [0.0]], m0=2.5)
    env.reset(seed=0)
    x0 = np.array([env.reset()[0] for _ in range(20_000)], dtype=np.float64)
    np.testing.assert_allclose(x0.mean(0), 0.0, atol=4 * np.sqrt(2.5 / 20_000))
    np.testing.assert_allclose(x0.var(0), 2.5, rtol=0.05)


def test_monte_carlo_return_matches_closed_form():
    lqr = ScalarLQR(A=1.1, B=0.8, Q=0.5, R=0.2, gamma=0.9, m0=2.0)
    k, sigma, T, episodes = -0.8, 0.5, 50, 1000
    env = gym.make(ENV_ID, max_episode_steps=T, **scalar_lqr_env_kwargs(lqr))
    rng = np.random.default_rng(0)
    disc = lqr.gamma ** np.arange(T)
    returns = np.empty(episodes)
    for j in range(episodes):
        obs, _ = env.reset(seed=0 if j == 0 else None)
        rewards = []
        done = False
        while not done:
            u = k * float(obs[0]) + sigma * rng.standard_normal()
            obs, r, terminated, truncated, _ = env.step(np.array([u]))
            rewards.append(r)
            done = terminated or truncated
        assert len(rewards) == T and not terminated
        returns[j] = disc @ np.array(rewards)
    mean, se = returns.mean(), returns.std(ddof=1) / np.sqrt(episodes)
    exact = float(lqr_return(lqr, k, sigma, horizon=T))
    assert abs(mean - exact) < 3 * se, (mean, se, exact)
    assert se < 0.03 * abs(exact)  # the check has teeth


def test_scalar_lqr_env_kwargs_round_trip_through_json():
    lqr = ScalarLQR(A=0.7, B=-1.5, Q=2.0, R=0.4, gamma=0.95, m0=3.0)
    kw = json.loads(json.dumps(scalar_lqr_env_kwargs(lqr)))
    env = LQREnv(**kw)
    assert (env.A[0, 0], env.B[0, 0], env.Q[0, 0], env.R[0, 0], env.m0) == (
        0.7, -1.5, 2.0, 0.4, 3.0)


def _run(env, actions):
    out = []
    for a in actions:
        obs, r, terminated, truncated, _ = env.step(a)
        out.append((obs.tobytes(), float(r).hex(), terminated, truncated))
        if terminated or truncated:
            obs, _ = env.reset()
            out.append((obs.tobytes(), "reset"))
    return out


def test_snapshot_continues_bit_identically():
    kw = dict(TWO_D, max_episode_steps=12)
    a = make_env(ENV_ID, seed=0, **kw)
    a.reset(seed=7)
    rng = np.random.default_rng(1)
    actions = [rng.normal(size=1).astype(np.float32) for _ in range(40)]
    _run(a, actions[:5])
    snap = json.loads(json.dumps(env_state(a), allow_nan=False))
    b = make_env(ENV_ID, seed=0, **kw)
    restore_env_state(b, snap)
    # 35 more steps cross two truncations and resets: the generator travels too.
    assert _run(a, actions[5:]) == _run(b, actions[5:])


def test_get_state_set_state_round_trip():
    env = LQREnv(**TWO_D)
    assert env.get_state() == {"x": None}
    env.reset(seed=0)
    env.step(np.array([0.3]))
    state = env.get_state()
    rng_state = env.np_random.bit_generator.state
    first = _run(env, [np.array([0.1]), np.array([-0.2])])
    env.set_state(state)
    env.np_random.bit_generator.state = rng_state
    assert _run(env, [np.array([0.1]), np.array([-0.2])]) == first
    with pytest.raises(ValueError, match=r"state\['x'\] must have shape \(2,\)"):
        env.set_state({"x": np.zeros(3)})


@pytest.mark.parametrize("kwargs, match", [
    ({"A": [[1.0, 0.0, 0.0]]}, r"A must have shape \(1, 1\)"),
    ({"A": np.eye(2), "B": [[1.0]]}, r"B must have shape \(2, 1\)"),
    ({"A": [1.0, 2.0]}, "A must be a scalar or a 2-D matrix"),
    ({"A": np.eye(2), "B": 1.0, "R": np.eye(3)}, "a scalar stands for B·I only when it is square"),
    ({"A": [["a"]]}, "A must be a number or a matrix"),
    ({"A": float("nan")}, "A must have finite entries"),
    ({"A": np.eye(2), "B": [[1.0], [0.0]], "Q": [[1.0, 0.5], [0.0, 1.0]]}, "Q must be symmetric"),
    ({"Q": -1.0}, "Q must be positive semi-definite"),
    ({"R": 0.0}, "R must be positive definite"),
    ({"B": [[1.0, 0.0]], "R": [[1.0, 1.0], [1.0, 1.0]]}, "R must be positive definite"),
    ({"m0": 0.0}, "m0 must be a finite number > 0"),
    ({"m0": -1.0}, "m0 must be a finite number > 0"),
    ({"m0": float("inf")}, "m0 must be a finite number > 0"),
    ({"x_bound": 0.0}, "x_bound must be a finite number > 0"),
    ({"action_bound": -1.0}, "action_bound must be a finite number > 0"),
    ({"state_dim": 0}, "state_dim must be None"),
    ({"state_dim": 2, "A": np.eye(3)}, r"A must have shape \(2, 2\)"),
    ({"obs_dtype": "int32"}, "obs_dtype must be 'float32' or 'float64'"),
    ({"render_mode": "human"}, "render_mode must be None"),
])
def test_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        LQREnv(**kwargs)


def test_step_and_reset_validation():
    env = LQREnv(**TWO_D)
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(np.zeros(1))
    with pytest.raises(ValueError, match=r"options\['x0'\] must be 2 finite numbers"):
        env.reset(options={"x0": [1.0]})
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must be a vector of 1 number"):
        env.step(np.zeros(2))
    with pytest.raises(ValueError, match="action must be finite"):
        env.step(np.array([np.nan]))
