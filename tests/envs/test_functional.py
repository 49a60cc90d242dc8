"""The jax: envs (pglab.envs.functional): pglab's functional twins step for step against the
numpy envs (same state, action and draw give the same next state, reward and termination),
sampled frequencies against P, the host view against gymnasium's FunctionalJaxEnv, exact
snapshots, jit/vmap, and the errors of unknown ids."""

import json
import re
import warnings

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.envs.functional_jax_env import FunctionalJaxEnv
from gymnasium.utils.env_checker import check_env

from pglab.envs import (
    env_state,
    list_jax_env_ids,
    make_env,
    make_functional_env,
    restore_env_state,
)
from pglab.envs.finite import FiniteMDPEnv
from pglab.envs.functional import functional_reset, functional_step
from pglab.envs.lqr import LQREnv
from pglab.theory.mdp import FiniteMDP, random_mdp

# An unstable 2-D LQR that leaves |x_i| <= 30 within a few dozen steps, and m0 != 1.
LQR_KW = {"A": [[1.2, 0.3], [-0.2, 1.1]], "B": [[1.0], [0.5]], "Q": [[2.0, 0.5], [0.5, 1.0]],
          "R": [[0.3]], "m0": 2.5, "x_bound": 30.0}


@pytest.fixture(scope="module")
def sparse_mdp(masked_mdp) -> FiniteMDP:
    """`masked_mdp` with zero-probability next states (ties in the CDF) and ρ not uniform."""
    P = np.array(masked_mdp.P)
    P[:, :, 1] = 0.0
    P[0, 0, :] = [0.0, 0.0, 1.0, 0.0, 0.0]
    P = P / np.where(P.sum(-1, keepdims=True) > 0, P.sum(-1, keepdims=True), 1.0)
    return FiniteMDP(P, masked_mdp.r, masked_mdp.gamma, [0.5, 0.0, 0.25, 0.0, 0.25],
                     masked_mdp.mask)


def _episode(env, actions, seed):
    out = [env.reset(seed=seed)]
    for a in actions:
        out.append(env.step(a))
        if out[-1][2] or out[-1][3]:
            break
    return out


def _same(a, b):
    """Equal steps: values, and types (an int observation is an int, arrays keep dtype)."""
    assert len(a) == len(b)
    for x, y in zip(a, b):
        for u, v in zip(x, y):
            if isinstance(u, dict):
                assert u.keys() == v.keys()
                for k in u:
                    if k == "episode":  # RecordEpisodeStatistics: its wall time differs
                        assert (u[k]["r"], u[k]["l"]) == (v[k]["r"], v[k]["l"])
                        continue
                    np.testing.assert_array_equal(u[k], v[k])
                    assert np.asarray(u[k]).dtype == np.asarray(v[k]).dtype
            else:
                assert type(u) is type(v)
                np.testing.assert_array_equal(u, v)
                assert np.asarray(u).dtype == np.asarray(v).dtype


# ------------------------------------------------------------------------ finite MDP

def test_finite_mdp_draw_for_draw_against_the_numpy_env(sparse_mdp):
    twin = FiniteMDPEnv(sparse_mdp, horizon=7)
    env = make_functional_env("jax:pglab/FiniteMDP-v0", mdp=sparse_mdp, horizon=7)
    f = env.env
    assert env.max_episode_steps == 7 and f.horizon == 7 and f.gamma == twin.gamma
    assert (f.observation_space, f.action_space) == (twin.observation_space, twin.action_space)
    # Record the numpy env's draws: its generator is default_rng(seed)'s stream.
    draws, pick = np.random.default_rng(3), np.random.default_rng(4)
    s, info = twin.reset(seed=3)
    starts, steps = [(draws.random(), s)], []
    for _ in range(60):
        a = int(pick.choice(np.flatnonzero(info["action_mask"])))
        s2, r, term, trunc, info = twin.step(a)
        steps.append((s, a, draws.random(), s2, r, info["action_mask"]))
        assert not term and trunc == (twin.get_state()["t"] == 7)
        s = s2
        if trunc:
            s, info = twin.reset()
            starts.append((draws.random(), s))
    u0, s0 = map(np.array, zip(*starts))
    s, a, u, s2, r, mask = map(np.array, zip(*steps))
    assert {int(x) for x in s2} == {0, 2, 3, 4}  # state 1 has probability 0

    def step(s, a, u):
        n = f.transition_from_uniform(s, a, u)
        return n, f.reward(s, a, n, None), f.transition_info(s, a, n)["action_mask"]

    with jax.enable_x64(True):  # the numpy env's float64 draws, unrounded
        got0, got = jax.jit(lambda u0, s, a, u: (jax.vmap(f.initial_from_uniform)(u0),
                                                 jax.vmap(step)(s, a, u)))(u0, s, a, u)
    np.testing.assert_array_equal(got0, s0)
    for g, want in zip(got, (s2, r, mask)):
        np.testing.assert_array_equal(g, want)
    assert got[0].dtype == jnp.int32 and got[2].dtype == jnp.int8


def test_finite_mdp_sampled_frequencies_match_p_and_rho(sparse_mdp):
    f = make_functional_env("jax:pglab/FiniteMDP-v0", mdp=sparse_mdp).env
    n = 4000
    s0, s1 = jax.jit(lambda key: jax.vmap(lambda k: (f.initial(k), f.transition(2, 1, k)))(
        jax.random.split(key, n)))(jax.random.key(0))
    for got, p in ((s0, np.asarray(sparse_mdp.rho)), (s1, np.asarray(sparse_mdp.P)[2, 1])):
        freq = np.bincount(np.asarray(got), minlength=5) / n
        np.testing.assert_array_less(np.abs(freq - p), 5 * np.sqrt(p * (1 - p) / n) + 1e-12)


def test_two_state_host_env_equals_the_numpy_env_for_a_whole_episode():
    jax_env, np_env = make_env("jax:pglab/TwoState-v0"), make_env("pglab/TwoState-v0")
    assert jax_env.spec.id == "jax:pglab/TwoState-v0" and jax_env.spec.max_episode_steps is None
    assert (jax_env.observation_space, jax_env.action_space) == \
        (np_env.observation_space, np_env.action_space)
    assert (jax_env.unwrapped.horizon, make_functional_env("jax:pglab/TwoState-v0").env.gamma) \
        == (np_env.unwrapped.horizon, np_env.unwrapped.gamma) == (688, 0.99)
    actions = np.random.default_rng(0).integers(0, 2, size=700)  # deterministic dynamics
    episode = _episode(jax_env, actions, seed=1)
    _same(episode, _episode(np_env, actions, seed=1))
    assert len(episode) == 689 and episode[-1][3]  # truncated at the horizon


def test_vector_envs_of_jax_ids_are_their_host_envs():
    """The on-policy loop's `make_vec_env`: gymnasium alone would read ``jax:X`` as "import
    jax, make X" and give pglab's ids their numpy twins."""
    from pglab.envs.functional import FunctionalHostEnv
    from pglab.envs.vector import make_vec_env

    vec = make_vec_env("jax:pglab/TwoState-v0", 2)
    try:
        assert all(isinstance(e.unwrapped, FunctionalHostEnv) for e in vec.envs)
        obs, _ = vec.reset(seed=1)
        np_obs, _ = make_env("pglab/TwoState-v0").reset(seed=1)
        assert obs.shape == (2,) and obs[0] == np_obs
    finally:
        vec.close()


def test_host_env_draws_the_keys_of_gymnasiums_functional_jax_env():
    mdp = random_mdp(2, 2)  # stochastic, so every step's key shows
    ours = make_env("jax:pglab/FiniteMDP-v0", mdp=mdp)
    f = make_functional_env("jax:pglab/FiniteMDP-v0", mdp=mdp).env
    f.transform(jax.jit)
    theirs = FunctionalJaxEnv(f)
    actions = np.random.default_rng(0).integers(0, 2, size=40)
    a, b = _episode(ours, actions, seed=3), _episode(theirs, actions, seed=3)
    assert len(a) == len(b) == 41 and len({x[0] for x in a}) == 2
    for x, y in zip(a, b):
        assert x[0] == int(y[0]) and x[1:-1] == tuple(y[1:-1])


def test_finite_mdp_truncation_and_refused_actions_as_the_numpy_env(masked_mdp):
    # (The host envs here are all 2-state, 2-action MDPs: one compiled reset and step.)
    for limit, length in ((None, 7), (5, 5), (10, 7)):  # a time limit only shortens
        for env_id in ("jax:pglab/TwoState-v0", "pglab/TwoState-v0"):
            env = make_env(env_id, horizon=7, max_episode_steps=limit)
            episode = _episode(env, [0] * 20, seed=0)
            assert len(episode) - 1 == length and episode[-1][3], (env_id, limit)
    # Under jit a bad index would be clamped: the host refuses what the numpy env refuses.
    f = make_functional_env("jax:pglab/FiniteMDP-v0", mdp=masked_mdp).env
    np_env = FiniteMDPEnv(masked_mdp)
    for s, bad in ((0, 2), (4, 1), (0, 3), (0, -1), (0, 0.5), (0, np.array([0, 1]))):
        np_env.set_state({"s": s, "t": 0})
        with pytest.raises(ValueError) as want:
            np_env.step(bad)
        with pytest.raises(ValueError, match=re.escape(str(want.value))):
            f.check_action(jnp.int32(s), bad)
    jax_env = make_env("jax:pglab/TwoState-v0")
    jax_env.reset(seed=0)
    with pytest.raises(ValueError, match=r"must be in \[0, 2\)"):
        jax_env.step(2)


def test_check_env_passes_on_the_host_envs():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(make_env("jax:pglab/FiniteMDP-v0", mdp=random_mdp(2, 2)).unwrapped)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(make_env("jax:pglab/LQR-v0").unwrapped)
    # the numpy LQR's advisory warnings only (unbounded observations, action range)
    assert all(re.search(r"infinity|symmetric and normalized", str(w.message))
               for w in caught), [str(w.message) for w in caught]


# ------------------------------------------------------------------------------- LQR

def test_lqr_step_for_step_against_the_numpy_env():
    kwargs = LQR_KW
    twin = LQREnv(**kwargs, obs_dtype="float64")
    env = make_functional_env("jax:pglab/LQR-v0", **kwargs, obs_dtype="float64")
    f = env.env
    assert env.max_episode_steps == 200
    assert (f.observation_space, f.action_space) == (twin.observation_space, twin.action_space)
    x, _ = twin.reset(seed=5)
    us = 3.0 * np.random.default_rng(1).normal(size=(80, 1))
    A, B, Q, R = (np.abs(m) for m in (twin.A, twin.B, twin.Q, twin.R))
    eps = np.finfo(np.float64).eps
    with jax.enable_x64(True):
        z = np.random.default_rng(5).standard_normal(twin.state_dim)  # the numpy env's draw
        np.testing.assert_array_equal(f.initial_from_normal(z), x)
        step = jax.jit(lambda s, u: functional_step(f, s, u, jax.random.key(0)))
        for t, u in enumerate(us):
            x_before = x
            x, r, term, trunc, _ = twin.step(u)
            _, obs, r_jax, term_jax, info = step(jnp.asarray(x_before), u)
            assert obs.dtype == jnp.float64 and info == {} and not trunc
            # Same formulas, rounded differently: XLA may fuse multiply-adds and order the
            # sums of its products otherwise than numpy, so each agrees to a few ulps of
            # the magnitudes of its terms (the transition is deterministic: no draw).
            ax, au = np.abs(x_before), np.abs(u)
            assert np.all(np.abs(np.asarray(obs) - x) <= 4 * eps * (A @ ax + B @ au)), t
            np.testing.assert_allclose(r_jax, r, rtol=0, atol=8 * eps * (ax @ Q @ ax + au @ R @ au))
            assert bool(term_jax) == term, t
            if term:
                break
    assert term and t > 3  # the unstable LQR leaves the box
    # x_bound=None never terminates, not even on a non-finite state.
    f = make_functional_env("jax:pglab/LQR-v0", x_bound=None).env
    assert not bool(f.terminal(jnp.array([jnp.nan])))


def test_lqr_host_env_limits_spaces_and_refused_actions():
    jax_env, np_env = make_env("jax:pglab/LQR-v0"), make_env("pglab/LQR-v0")
    assert jax_env.spec.max_episode_steps == np_env.spec.max_episode_steps == 200
    assert (jax_env.observation_space, jax_env.action_space) == \
        (np_env.observation_space, np_env.action_space)
    episode = _episode(jax_env, [np.zeros(1, np.float32)] * 250, seed=0)
    assert len(episode) == 201 and episode[-1][3] and not episode[-1][2]
    assert episode[0][0].dtype == np.float32 and type(episode[1][1]) is float
    np_env.reset(seed=0)
    for bad in ([1.0, 2.0], [np.inf], [[1.0]]):
        with pytest.raises(ValueError) as want:
            np_env.step(np.asarray(bad))
        with pytest.raises(ValueError, match=re.escape(str(want.value))):
            jax_env.step(np.asarray(bad))


def test_functional_env_vmaps_over_keys_and_params():
    f = make_functional_env("jax:pglab/LQR-v0", **LQR_KW).env
    # params are data: LQRs of one shape are lanes of one program (here Q and 2Q).
    p = f.default_params
    p2 = p._replace(Q=2.0 * p.Q)
    params = jax.tree.map(lambda a, b: np.stack([a, b, a, b]), p, p2)
    actions = np.array([[0.5], [0.5], [-1.0], [-1.0]], np.float32)

    def reset_step(key, action, params):
        state, obs, _ = functional_reset(f, key, params)
        return (obs, *functional_step(f, state, action, key, params)[1:4])

    x0, x1, r, term = jax.jit(lambda key, a, p: jax.vmap(reset_step)(
        jnp.repeat(jax.random.split(key, 2), 2, axis=0), a, p))(jax.random.key(1), actions,
                                                                 params)
    x0, x1, r = (np.asarray(v, np.float64) for v in (x0, x1, r))
    assert np.array_equal(x0[0], x0[1]) and not np.array_equal(x0[0], x0[2])  # one key a pair
    for i, Q in enumerate([p.Q, p2.Q] * 2):  # each lane is its own LQR
        u = actions[i].astype(np.float64)
        np.testing.assert_allclose(x1[i], p.A @ x0[i] + p.B @ u, rtol=1e-5)
        np.testing.assert_allclose(r[i], -(x0[i] @ Q @ x0[i]) - u @ p.R @ u, rtol=1e-5)
    assert not np.asarray(term).any()


# --------------------------------------------------------------- gymnasium's envs

def test_cartpole_host_env_equals_gymnasiums_functional_jax_env():
    ours = make_env("jax:phys2d/CartPole-v1")
    theirs = gym.make("phys2d/CartPole-v1")
    assert ours.spec.max_episode_steps == theirs.spec.max_episode_steps == 500
    assert (ours.observation_space, ours.action_space) == \
        (theirs.observation_space, theirs.action_space)
    actions = np.random.default_rng(0).integers(0, 2, size=100)
    a, b = _episode(ours, actions, seed=7), _episode(theirs, actions, seed=7)
    assert len(a) == len(b) > 5 and a[-1][2]
    for x, y in zip(a, b):
        assert type(x[0]) is np.ndarray and x[0].dtype == np.float32
        np.testing.assert_array_equal(x[0], y[0])
        assert x[1:-1] == tuple(y[1:-1])
    pendulum, theirs = make_env("jax:phys2d/Pendulum-v0"), gym.make("phys2d/Pendulum-v0")
    assert pendulum.spec.max_episode_steps == theirs.spec.max_episode_steps == 200
    assert (pendulum.observation_space, pendulum.action_space) == \
        (theirs.observation_space, theirs.action_space)


def test_host_env_snapshot_continues_bit_for_bit():
    def make():
        return make_env("jax:pglab/FiniteMDP-v0", seed=0, mdp=random_mdp(2, 2), horizon=9)

    actions = np.random.default_rng(0).integers(0, 2, size=17)
    env = make()
    env.reset(seed=2)
    for a in actions[:5]:
        env.step(a)
    copy = make()
    restore_env_state(copy, json.loads(json.dumps(env_state(env))))
    episodes = [_steps(e, actions[5:]) for e in (env, copy)]
    _same(*episodes)
    assert any(step[3] for step in episodes[0] if len(step) == 5)  # across a reset


def _steps(env, actions):
    out = []
    for a in actions:
        out.append(env.step(a))
        if out[-1][3]:
            out.append(env.reset())
    return out


# ----------------------------------------------------------------- ids and errors

def test_ids_and_the_errors_of_unknown_ones():
    ids = list_jax_env_ids()
    assert {"jax:pglab/LQR-v0", "jax:pglab/TwoState-v0", "jax:pglab/FiniteMDP-v0",
            "jax:phys2d/CartPole-v1", "jax:phys2d/Pendulum-v0"} <= set(ids)
    assert list_jax_env_ids("phys2d") == list_jax_env_ids("jax:PHYS2D") == \
        ["jax:phys2d/CartPole-v0", "jax:phys2d/CartPole-v1", "jax:phys2d/Pendulum-v0"]
    for make in (make_env, make_functional_env):
        with pytest.raises(ValueError, match="did you mean 'jax:phys2d/CartPole-v1'"):
            make("jax:phys2d/CartPol-v1")
        with pytest.raises(ValueError, match=r"only as 'jax:pglab/LQR-v0'; did you mean"):
            make("jax:pglab/LQR")
        with pytest.raises(ValueError, match=r"list_jax_env_ids\(\)"):
            make("jax:nothing-like-it")
        with pytest.raises(ValueError, match=r"pglab\[brax\].*not available yet"):
            make("brax:halfcheetah")
    with pytest.raises(ValueError, match="needs a 'jax:' id"):
        make_functional_env("CartPole-v1")
    with pytest.raises(ValueError, match="R must be positive definite"):
        make_env("jax:pglab/LQR-v0", R=-1.0)  # the numpy twin's validation
    with pytest.raises(ValueError, match="render_mode 'human' is not supported"):
        make_env("jax:pglab/TwoState-v0", render_mode="human")
