"""Observation normalisation and reward scaling against independent computations."""

import json

import numpy as np
import pytest
from gymnasium.wrappers.utils import RunningMeanStd

from pglab.data.normalize import ObsNormalizer, RewardScaler, norm_from_json, norm_to_json
from pglab.envs import make_env


def test_obs_normalizer_matches_running_moments_for_one_and_many_envs():
    rng = np.random.default_rng(0)
    for n_envs in (1, 4):
        norm, ref = ObsNormalizer(3), RunningMeanStd(shape=(3,))
        seen = []
        for _ in range(50):
            x = rng.normal(2.0, 3.0, size=(n_envs, 3))
            norm.update(x)
            ref.update(x)
            seen.append(x)
        np.testing.assert_array_equal(norm.rms.mean, ref.mean)  # the 1-env fast path is exact
        np.testing.assert_array_equal(norm.rms.var, ref.var)
        allx = np.concatenate(seen)
        np.testing.assert_allclose(norm.rms.mean, allx.mean(0), rtol=1e-3)
        z = norm(np.array([[2.0, 2.0, 2.0]]))
        expected = (2.0 - norm.rms.mean) / np.sqrt(norm.rms.var + 1e-8)
        np.testing.assert_allclose(z[0], expected, rtol=1e-6)


def test_reward_scaler_divides_by_the_discounted_return_std():
    rng = np.random.default_rng(1)
    gamma = 0.9
    scaler, ref = RewardScaler(1, gamma), RunningMeanStd(shape=())
    ret = 0.0
    for t in range(200):
        r = rng.normal()
        done = t % 37 == 36
        out = scaler(np.array([r]), np.array([done]))
        ret = gamma * ret + r
        ref.update(np.array([ret]))
        np.testing.assert_allclose(out[0], np.clip(r / np.sqrt(ref.var + 1e-8), -10, 10),
                                   rtol=1e-6)
        if done:
            ret = 0.0


@pytest.mark.parametrize("env_id", ["Pendulum-v1", "HalfCheetah-v5"])  # float32, float64 obs
def test_off_policy_normalizer_is_gymnasium_s_normalize_observation_bit_for_bit(env_id):
    """The off-policy loop's `ObsNormalizer.wrapper_compatible` replaced gymnasium's
    NormalizeObservation wrapper: same moments (float32 at first, widened by float64
    observations), same normalised observations, resets included; evaluation observations
    are normalised without updating, as the frozen wrapper did."""
    wrapped = make_env(env_id, seed=0, normalize_obs=True, max_episode_steps=30)
    raw_env = make_env(env_id, seed=0, max_episode_steps=30)
    norm = ObsNormalizer.wrapper_compatible(raw_env.observation_space.shape[0])

    def observe(raw):
        norm.update(raw[None])
        return norm(raw)

    got, want = observe(raw_env.reset(seed=3)[0]), wrapped.reset(seed=3)[0]
    for t in range(70):   # two resets
        np.testing.assert_array_equal(got, want)
        assert got.dtype == want.dtype == np.float32
        action = wrapped.action_space.sample()
        o, _, term, trunc, _ = raw_env.step(action)
        w, _, w_term, w_trunc, _ = wrapped.step(action)
        got, want = observe(o), w
        if trunc or term:
            assert w_trunc or w_term
            got, want = observe(raw_env.reset()[0]), wrapped.reset()[0]
    rms = wrapped.obs_rms   # NormalizeObservation is the outermost wrapper
    for ours, theirs in ((norm.rms.mean, rms.mean), (norm.rms.var, rms.var)):
        assert ours.dtype == theirs.dtype
        np.testing.assert_array_equal(ours, theirs)
    assert norm.rms.count == rms.count
    # frozen: evaluation observations
    wrapped.update_running_mean = False
    before = norm.moments()
    o = raw_env.reset(seed=9)[0]
    np.testing.assert_array_equal(norm(o), wrapped.reset(seed=9)[0])
    after = norm.moments()
    assert all(np.array_equal(before[k], after[k]) for k in before)


def test_moments_round_trip_through_json_with_their_dtypes():
    norm = ObsNormalizer.wrapper_compatible(3)
    norm.update(np.array([[1.0, 2.0, 3.0]], np.float32))
    back = ObsNormalizer.wrapper_compatible(3)
    back.set_moments(norm_from_json(json.loads(json.dumps(norm_to_json(norm.moments())))))
    for k in ("mean", "var"):
        assert getattr(back.rms, k).dtype == np.float32
        np.testing.assert_array_equal(getattr(back.rms, k), getattr(norm.rms, k))
    assert back.rms.count == norm.rms.count
    x = np.array([0.5, -1.0, 7.0], np.float32)
    np.testing.assert_array_equal(back(x), norm(x))
    assert norm_to_json(None) is None
