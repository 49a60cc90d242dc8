"""Observation normalisation and reward scaling against independent computations."""

import numpy as np
from gymnasium.wrappers.utils import RunningMeanStd

from pglab.data.normalize import ObsNormalizer, RewardScaler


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
