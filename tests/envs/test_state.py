"""env_state / restore_env_state: a restored env continues bit-identically to the original."""

import json
import math

import gymnasium
import numpy as np
import pytest

from pglab.envs import env_state, make_env, restore_env_state, supports_state
from pglab.envs.state import _decode, _encode

MAX_STEPS = 30  # short episodes, so the compared stretch spans a truncation and a reset


def _actions(env, n, seed=1):
    space = env.unwrapped.action_space  # wrappers such as ClipAction widen theirs to ±inf
    rng = np.random.default_rng(seed)
    return [rng.uniform(space.low, space.high).astype(space.dtype) for _ in range(n)]


def _roundtrip(state):
    return json.loads(json.dumps(state, allow_nan=False))


def _has_float(x):
    if isinstance(x, float):
        return True
    if isinstance(x, dict):
        return any(_has_float(v) for v in x.values())
    if isinstance(x, list):
        return any(_has_float(v) for v in x)
    return False


def _assert_same_continuation(a, b, actions):
    """Step a and b with the same actions (resetting both, unseeded, at episode ends)."""
    episodes = 0
    for act in actions:
        oa, ra, ta, tra, ia = a.step(act)
        ob, rb, tb, trb, ib = b.step(act)
        assert oa.dtype == ob.dtype and np.array_equal(oa, ob)
        assert type(ra) is type(rb) and ra == rb
        assert (ta, tra) == (tb, trb)
        assert ("episode" in ia) == ("episode" in ib)
        if "episode" in ia:
            assert ia["episode"]["r"] == ib["episode"]["r"]
            assert ia["episode"]["l"] == ib["episode"]["l"]
        if ta or tra:
            episodes += 1
            oa, _ = a.reset()  # no seed: exercises the restored generator
            ob, _ = b.reset()
            assert np.array_equal(oa, ob)
    return episodes


@pytest.mark.parametrize(("env_id", "normalize_obs"), [
    ("Pendulum-v1", False),
    ("MountainCarContinuous-v0", False),
    ("HalfCheetah-v5", False),
    ("Hopper-v5", False),
    ("Hopper-v5", True),
    ("Ant-v5", False),  # reads MuJoCo's derived body poses before stepping
])
def test_restored_env_continues_identically(env_id, normalize_obs):
    a = make_env(env_id, seed=0, normalize_obs=normalize_obs, max_episode_steps=MAX_STEPS)
    a.reset(seed=0)
    k, n = 17, 60
    actions = _actions(a, k + n)
    for act in actions[:k]:
        *_, term, trunc, _ = a.step(act)
        if term or trunc:
            a.reset()
    state = env_state(a)
    assert state is not None and supports_state(a)
    assert not _has_float(state)  # every float is encoded exactly
    state = _roundtrip(state)

    b = make_env(env_id, seed=0, normalize_obs=normalize_obs, max_episode_steps=MAX_STEPS)
    restore_env_state(b, state)
    assert _assert_same_continuation(a, b, actions[k:]) >= 1
    np.testing.assert_array_equal(a.action_space.sample(), b.action_space.sample())
    for name in ("return_queue", "length_queue"):
        assert list(a.get_wrapper_attr(name)) == list(b.get_wrapper_attr(name))
    if normalize_obs:
        na, nb = a.obs_rms, b.obs_rms  # a and b are the NormalizeObservation wrappers
        assert np.array_equal(na.mean, nb.mean) and np.array_equal(na.var, nb.var)
        assert na.count == nb.count


def test_mujoco_integration_state_is_restored_exactly():
    import mujoco

    a = make_env("HalfCheetah-v5", seed=0)
    a.reset(seed=3)
    for act in _actions(a, 5):
        a.step(act)
    b = make_env("HalfCheetah-v5", seed=0)
    restore_env_state(b, _roundtrip(env_state(a)))
    sig = mujoco.mjtState.mjSTATE_INTEGRATION
    ua, ub = a.unwrapped, b.unwrapped
    sa = np.empty(mujoco.mj_stateSize(ua.model, sig))
    sb = np.empty_like(sa)
    mujoco.mj_getState(ua.model, ua.data, sa, sig)
    mujoco.mj_getState(ub.model, ub.data, sb, sig)
    assert sa.tobytes() == sb.tobytes()
    assert np.array_equal(ua.data.xpos, ub.data.xpos)


def test_snapshot_before_first_reset():
    a = make_env("Pendulum-v1", seed=0, max_episode_steps=MAX_STEPS)
    state = _roundtrip(env_state(a))
    assert state["unwrapped"]["np_random"] is None
    b = make_env("Pendulum-v1", seed=0, max_episode_steps=MAX_STEPS)
    restore_env_state(b, state)
    with pytest.raises(gymnasium.error.ResetNeeded):
        b.step(np.zeros(1, np.float32))
    oa, _ = a.reset(seed=5)
    ob, _ = b.reset(seed=5)
    assert np.array_equal(oa, ob)
    assert _assert_same_continuation(a, b, _actions(a, 40)) >= 1


def test_restore_into_used_env_overwrites_it():
    a = make_env("Pendulum-v1", seed=0, max_episode_steps=MAX_STEPS)
    a.reset(seed=0)
    for act in _actions(a, 10):
        a.step(act)
    b = make_env("Pendulum-v1", seed=7, max_episode_steps=MAX_STEPS)
    b.reset(seed=123)
    for act in _actions(b, 25, seed=9):
        b.step(act)
    restore_env_state(b, _roundtrip(env_state(a)))
    assert _assert_same_continuation(a, b, _actions(a, 50, seed=2)) >= 1


def test_wrong_env_id_raises():
    a = make_env("Pendulum-v1", seed=0)
    a.reset(seed=0)
    state = _roundtrip(env_state(a))
    b = make_env("MountainCarContinuous-v0", seed=0)
    with pytest.raises(ValueError, match="Pendulum-v1.*MountainCarContinuous-v0"):
        restore_env_state(b, state)


def test_wrong_wrapper_chain_raises():
    a = make_env("Pendulum-v1", seed=0)
    a.reset(seed=0)
    state = _roundtrip(env_state(a))
    b = make_env("Pendulum-v1", seed=0, normalize_obs=True)
    with pytest.raises(ValueError, match="wrapper chain.*NormalizeObservation"):
        restore_env_state(b, state)


def test_mismatched_time_limit_raises_and_changes_nothing():
    a = make_env("Pendulum-v1", seed=0, max_episode_steps=MAX_STEPS)
    a.reset(seed=0)
    state = _roundtrip(env_state(a))
    b = make_env("Pendulum-v1", seed=0, max_episode_steps=MAX_STEPS + 1)
    b.reset(seed=1)
    before = env_state(b)
    with pytest.raises(ValueError, match="max_episode_steps"):
        restore_env_state(b, state)
    after = env_state(b)
    for snap in (before, after):  # the time since the episode started moves on regardless
        snap["wrapper_states"][0].pop("episode_elapsed")
    assert after == before


def test_not_a_state_raises():
    b = make_env("Pendulum-v1", seed=0)
    with pytest.raises(ValueError, match="format"):
        restore_env_state(b, {"mean": [0.0]})


def test_unknown_stateful_wrapper_is_unsupported():
    env = gymnasium.wrappers.NormalizeReward(make_env("Pendulum-v1", seed=0))
    assert env_state(env) is None and not supports_state(env)

    class MyTimeLimit(gymnasium.wrappers.TimeLimit):  # a subclass may add state
        pass

    env = MyTimeLimit(make_env("Pendulum-v1", seed=0), max_episode_steps=5)
    assert env_state(env) is None


def test_stateless_wrapper_is_passed_over():
    a = gymnasium.wrappers.ClipAction(make_env("Pendulum-v1", seed=0, max_episode_steps=20))
    a.reset(seed=0)
    for act in _actions(a, 7):
        a.step(act)
    b = gymnasium.wrappers.ClipAction(make_env("Pendulum-v1", seed=0, max_episode_steps=20))
    restore_env_state(b, _roundtrip(env_state(a)))
    assert _assert_same_continuation(a, b, _actions(a, 30)) >= 1


class _Walk(gymnasium.Env):
    """A random walk with a per-episode attribute, with and without the get_state convention."""

    observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (1,), np.float64)
    action_space = gymnasium.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = self.np_random.normal(size=1)
        return self.x.copy(), {}

    def step(self, action):
        self.x = self.x + action + self.np_random.normal(size=1)
        return self.x.copy(), float(-abs(self.x[0])), False, False, {}


class _StatefulWalk(_Walk):
    def get_state(self):
        return {"x": self.x}

    def set_state(self, state):
        self.x = np.array(state["x"], copy=True)


def test_unwrapped_env_without_get_state_is_unsupported():
    env = gymnasium.wrappers.RecordEpisodeStatistics(_Walk())
    env.reset(seed=0)
    assert env_state(env) is None


def test_get_state_convention():
    a = gymnasium.wrappers.TimeLimit(gymnasium.wrappers.RecordEpisodeStatistics(
        _StatefulWalk()), max_episode_steps=10)
    a.reset(seed=0)
    acts = _actions(a, 30)
    for act in acts[:4]:
        a.step(act)
    b = gymnasium.wrappers.TimeLimit(gymnasium.wrappers.RecordEpisodeStatistics(
        _StatefulWalk()), max_episode_steps=10)
    restore_env_state(b, _roundtrip(env_state(a)))
    assert _assert_same_continuation(a, b, acts[4:]) >= 1


def test_codec_is_exact():
    nan_payload = np.frombuffer(np.uint64(0x7FF8_0000_DEAD_BEEF).tobytes(), np.float64)
    values = [None, True, 3, 2**130, -0.0, math.inf, 1 / 3, "s", np.float32(0.1),
              np.float64(0.2), np.int64(-5), np.bool_(True), nan_payload,
              np.arange(6, dtype=np.float32).reshape(2, 3), (1, [2.5, {"k": None}])]
    back = _decode(_roundtrip(_encode(values)))
    assert len(back) == len(values)
    for v, w in zip(values, back, strict=True):
        assert type(v) is type(w)
        if isinstance(v, (np.ndarray, np.generic)):
            assert v.dtype == w.dtype and v.shape == np.shape(w)
            assert np.asarray(v).tobytes() == np.asarray(w).tobytes()
        elif isinstance(v, float):
            assert v.hex() == w.hex()
        else:
            assert v == w
