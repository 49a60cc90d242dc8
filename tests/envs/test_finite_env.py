"""pglab/TwoState-v0 and pglab/FiniteMDP-v0: the gymnasium API, sampled transitions and
start states against P and ρ, Monte Carlo returns against exact values, masks, snapshots."""

import json
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from scipy import stats

from pglab.envs import env_state, make_env, restore_env_state
from pglab.envs.finite import (
    FINITE_MDP_ID,
    TWO_STATE_ID,
    FiniteMDPEnv,
    effective_horizon,
)
from pglab.theory.evaluation import (
    policy_matrices,
    softmax_policy,
    uniform_policy,
    v_pi,
)
from pglab.theory.mdp import random_mdp, two_state, two_state_initial_logits


def _no_warnings(fn, *args, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checker reports problems as warnings
        fn(*args, **kw)


def test_check_env_passes_without_warnings(mdp):
    _no_warnings(check_env, gym.make(TWO_STATE_ID).unwrapped)
    _no_warnings(check_env, gym.make(FINITE_MDP_ID, mdp=mdp).unwrapped)
    # Without a spec the checker cannot re-make the env for its render check: skip that.
    _no_warnings(check_env, FiniteMDPEnv(mdp), skip_render_check=True)


def test_two_state_dynamics_by_hand():
    env = gym.make(TWO_STATE_ID)
    u = env.unwrapped
    assert u.gamma == 0.99 and u.horizon == 688 and env.spec.max_episode_steps is None
    assert env.observation_space == gym.spaces.Discrete(2)
    assert env.action_space == gym.spaces.Discrete(2)
    s, info = env.reset(seed=0)
    assert s == 0 and type(s) is int  # ρ = δ_{s1}
    np.testing.assert_array_equal(info["action_mask"], [1, 1])
    steps = [env.step(a)[:2] for a in (0, 1, 0, 0, 1, 1)]
    assert steps == [(0, 1.0), (1, 0.0), (1, 2.0), (1, 2.0), (0, 0.0), (1, 0.0)]


def test_horizon_truncates_and_never_terminates():
    assert [effective_horizon(g) for g in (0.99, 0.9, 0.5, 0.0)] == [688, 66, 10, 1]
    for g in (0.99, 0.9, 0.37):
        h = effective_horizon(g)
        assert g**h <= 1e-3 < g ** (h - 1)
    env = gym.make(TWO_STATE_ID, gamma=0.9, horizon=5)
    env.reset(seed=0)
    flags = [env.step(0)[2:4] for _ in range(5)]
    assert flags == [(False, False)] * 4 + [(False, True)]
    # A TimeLimit on top: the shorter limit wins.
    env = make_env(TWO_STATE_ID, max_episode_steps=3)
    env.reset(seed=0)
    assert [env.step(0)[3] for _ in range(3)] == [False, False, True]


def _chi2_pvalue(counts: np.ndarray, probs: np.ndarray) -> float:
    """Pearson's test of counts [..., K] against probabilities [..., K], pooled over rows;
    cells of probability 0 must have count 0 and are left out."""
    assert not counts[probs == 0].any()
    n = counts.sum(-1, keepdims=True)
    expected = n * probs
    keep = probs > 0
    stat = (((counts - expected) ** 2)[keep] / expected[keep]).sum()
    dof = keep.sum() - probs.reshape(-1, probs.shape[-1]).shape[0]
    return float(stats.chi2.sf(stat, dof))


def test_transition_frequencies_match_P():
    mdp = random_mdp(4, 3, gamma=0.9, seed=7, concentration=0.5)
    P = np.array(mdp.P)
    P[0, 1] = [0.0, 0.5, 0.0, 0.5]  # some impossible next states too
    mdp = type(mdp)(P, mdp.r, mdp.gamma, mdp.rho)
    env = FiniteMDPEnv(mdp)
    env.reset(seed=0)
    r_table = np.asarray(mdp.r)
    n = 2000
    counts = np.zeros_like(P)
    for s in range(4):
        for a in range(3):
            for _ in range(n):
                env.set_state({"s": s, "t": 0})
                s2, r, *_ = env.step(a)
                counts[s, a, s2] += 1
                assert r == r_table[s, a]
    assert _chi2_pvalue(counts, P) > 1e-3
    np.testing.assert_allclose(counts / n, P, atol=0.04)


def test_start_states_follow_rho(mdp):
    rho = np.array([0.1, 0.0, 0.2, 0.3, 0.4])
    env = FiniteMDPEnv(mdp.with_rho(rho))
    env.reset(seed=0)
    counts = np.bincount([env.reset()[0] for _ in range(20_000)], minlength=5)
    assert counts[1] == 0
    assert _chi2_pvalue(counts, rho) > 1e-3


def _mc_return(env, pi, episodes, rng):
    """Mean and standard error of Σ_t γ^t r_t under the policy table pi [S, A]."""
    gamma = env.gamma
    returns = np.empty(episodes)
    cdf = np.cumsum(pi, axis=1)
    for j in range(episodes):
        s, _ = env.reset(seed=0 if j == 0 else None)
        total, disc, done = 0.0, 1.0, False
        while not done:
            a = min(int(np.searchsorted(cdf[s], rng.random(), side="right")), pi.shape[1] - 1)
            s, r, terminated, truncated, _ = env.step(a)
            total += disc * r
            disc *= gamma
            done = terminated or truncated
        returns[j] = total
    return returns.mean(), returns.std(ddof=1) / np.sqrt(episodes)


def _truncated_value(pi, mdp, horizon):
    """V_H(ρ) = V(ρ) − γ^H ρᵀ P_π^H V: the value of the first H steps, exactly."""
    v = np.asarray(v_pi(pi, mdp))
    P_pi = np.asarray(policy_matrices(pi, mdp)[0])
    rho = np.asarray(mdp.rho)
    g = float(mdp.gamma)
    return float(rho @ v - g**horizon * rho @ np.linalg.matrix_power(P_pi, horizon) @ v)


def test_monte_carlo_return_on_two_state_matches_exact_value():
    env = gym.make(TWO_STATE_ID, gamma=0.9).unwrapped  # no wrappers: faster steps
    mdp = env.mdp
    # theory.md §7's initial policy: π(stay|s1) = 0.95, π(switch|s2) = 0.95.
    pi = np.asarray(softmax_policy(two_state_initial_logits(), mdp))
    mean, se = _mc_return(env, pi, 1500, np.random.default_rng(0))
    exact = _truncated_value(pi, mdp, env.horizon)
    assert abs(mean - exact) < 3 * se, (mean, se, exact)
    assert se < 0.01 * exact


def test_monte_carlo_return_on_a_random_mdp(mdp):
    env = gym.make(FINITE_MDP_ID, mdp=mdp, horizon=40).unwrapped
    pi = np.asarray(uniform_policy(mdp))
    mean, se = _mc_return(env, pi, 1500, np.random.default_rng(1))
    exact = _truncated_value(pi, mdp, 40)
    assert abs(mean - exact) < 3 * se, (mean, se, exact)
    assert se < 0.01 * exact


def test_masked_actions_raise_and_info_carries_the_mask(masked_mdp):
    env = FiniteMDPEnv(masked_mdp)
    env.reset(seed=0)
    env.set_state({"s": 0, "t": 0})
    with pytest.raises(ValueError, match=r"action 2 is masked in state 0.*allowed actions: "
                                         r"\[0, 1\]"):
        env.step(2)
    env.set_state({"s": 4, "t": 0})
    with pytest.raises(ValueError, match="masked in state 4"):
        env.step(1)
    s, _, _, _, info = env.step(0)
    np.testing.assert_array_equal(info["action_mask"], np.asarray(masked_mdp.mask[s]))
    assert info["action_mask"].dtype == np.int8
    # Sampling through the mask only draws allowed actions, so a random agent never fails.
    s, info = env.reset(seed=1)
    for _ in range(500):
        a = env.action_space.sample(mask=info["action_mask"])
        assert masked_mdp.mask[s, a]
        s, _, _, truncated, info = env.step(a)
        if truncated:
            s, info = env.reset()


def test_bad_actions_are_rejected(mdp):
    env = FiniteMDPEnv(mdp)
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(0)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must be in \[0, 3\)"):
        env.step(3)
    for bad in (0.5, True, np.array([0, 1])):
        with pytest.raises(ValueError, match="integer action index"):
            env.step(bad)
    assert env.step(np.int64(1))[0] in range(5)


def test_path_argument_loads_a_saved_mdp(masked_mdp, tmp_path):
    path = tmp_path / "mdp.npz"
    masked_mdp.save(path)
    env = gym.make(FINITE_MDP_ID, path=str(path))
    u = env.unwrapped
    np.testing.assert_array_equal(np.asarray(u.mdp.P), np.asarray(masked_mdp.P))
    np.testing.assert_array_equal(np.asarray(u.mdp.mask), np.asarray(masked_mdp.mask))
    assert u.horizon == effective_horizon(0.9) == 66


@pytest.mark.parametrize("kwargs, match", [
    ({}, "exactly one of mdp="),
    ({"mdp": "x", "path": "y"}, "exactly one of mdp="),
    ({"mdp": np.eye(2)}, "mdp must be a pglab.theory.mdp.FiniteMDP"),
    ({"path": "/nonexistent/mdp.npz"}, "does not exist"),
    ({"mdp": two_state(), "horizon": 0}, "horizon must be None"),
    ({"mdp": two_state(), "horizon": 2.5}, "horizon must be None"),
    ({"mdp": two_state(), "render_mode": "human"}, "render_mode must be None"),
])
def test_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FiniteMDPEnv(**kwargs)
    if "render_mode" not in kwargs:
        with pytest.raises(ValueError, match=match):
            gym.make(FINITE_MDP_ID, **kwargs)


def test_snapshot_continues_bit_identically(mdp):
    def run(env, actions):
        out = []
        for a in actions:
            s, r, terminated, truncated, _ = env.step(a)
            out.append((s, r, terminated, truncated))
            if truncated:
                out.append(env.reset()[0])
        return out

    a = make_env(FINITE_MDP_ID, seed=0, mdp=mdp, horizon=7)
    a.reset(seed=3)
    actions = np.random.default_rng(0).integers(0, 3, size=40).tolist()
    run(a, actions[:4])
    snap = json.loads(json.dumps(env_state(a), allow_nan=False))
    b = make_env(FINITE_MDP_ID, seed=0, mdp=mdp, horizon=7)
    restore_env_state(b, snap)
    assert run(a, actions[4:]) == run(b, actions[4:])  # across truncations and resets
    with pytest.raises(ValueError, match=r"state\['s'\] must be in \[0, 5\)"):
        a.unwrapped.set_state({"s": 5, "t": 0})
