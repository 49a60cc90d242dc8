"""GAE and Monte-Carlo returns against plain Python loops, with terminations and truncations
kept apart (the truncated steps bootstrap from a next value that is *not* the next row's)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pglab.losses import discounted_returns, gae

T, B = 7, 5


def _rollout(seed):
    """Random [T, B] data with terminations, truncations and next values that differ from
    values[t+1] exactly where an episode ends (as with an auto-resetting vector env)."""
    rng = np.random.default_rng(seed)
    rewards = rng.normal(size=(T, B))
    values = rng.normal(size=(T, B))
    terminated = np.zeros((T, B), bool)
    truncated = np.zeros((T, B), bool)
    terminated[[1, 4, 2, 5], [0, 1, 3, 3]] = True
    truncated[[2, 0, 3, 6], [1, 2, 2, 4]] = True
    truncated[5, 0] = terminated[5, 0] = True  # both at once: terminal wins
    done = terminated | truncated
    next_values = np.empty((T, B))
    next_values[:-1] = values[1:]
    next_values[-1] = rng.normal(size=B)          # the bootstrap at the rollout end
    # Final observations of ended episodes: their own values, unrelated to values[t+1].
    next_values[done] = rng.normal(size=done.sum()) + 3.0
    return rewards, values, next_values, terminated, truncated


def _gae_loop(r, v, nv, term, trunc, gamma, lam):
    adv = np.zeros((T, B))
    for b in range(B):
        a_next = 0.0
        for t in reversed(range(T)):
            nonterm = 0.0 if term[t, b] else 1.0
            nondone = 0.0 if (term[t, b] or trunc[t, b]) else 1.0
            delta = r[t, b] + gamma * nonterm * nv[t, b] - v[t, b]
            a_next = delta + gamma * lam * nondone * a_next
            adv[t, b] = a_next
    return adv, adv + v


def _mc_loop(r, term, trunc, boot, gamma):
    g = np.zeros((T, B))
    for b in range(B):
        for t in range(T):
            # Forward sum to the end of the episode, then bootstrap if it was cut.
            total, disc, k = 0.0, 1.0, t
            while True:
                total += disc * r[k, b]
                disc *= gamma
                if term[k, b]:
                    break
                if trunc[k, b] or k == T - 1:
                    total += disc * boot[k, b]
                    break
                k += 1
            g[t, b] = total
    return g


gae_jit = jax.jit(gae)
mc_jit = jax.jit(discounted_returns)


@pytest.mark.parametrize("gamma, lam", [(0.99, 0.95), (0.9, 0.0), (0.5, 1.0), (1.0, 0.7)])
def test_gae_matches_python_loop(gamma, lam):
    r, v, nv, term, trunc = _rollout(0)
    adv, ret = gae_jit(r, v, nv, term, trunc, gamma, lam)
    adv_ref, ret_ref = _gae_loop(r, v, nv, term, trunc, gamma, lam)
    np.testing.assert_allclose(adv, adv_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(ret, ret_ref, rtol=1e-12, atol=1e-12)


def test_gae_lambda_zero_is_td_error_and_truncation_bootstraps():
    r, v, nv, term, trunc = _rollout(1)
    adv, _ = gae(r, v, nv, term, trunc, 0.9, 0.0)
    np.testing.assert_allclose(adv, r + 0.9 * (~term) * nv - v, rtol=1e-12, atol=1e-12)
    # A truncated-but-not-terminated step uses its own final-observation value.
    t, b = 2, 1
    assert trunc[t, b] and not term[t, b]
    assert abs(nv[t, b] - v[t + 1, b]) > 1.0
    np.testing.assert_allclose(adv[t, b], r[t, b] + 0.9 * nv[t, b] - v[t, b], rtol=1e-12)


def test_gae_accepts_0_1_flags_and_keeps_float32():
    r, v, nv, term, trunc = _rollout(2)
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    adv, ret = gae(f32(r), f32(v), f32(nv), term.astype(np.float32), trunc.astype(np.int32),
                   0.99, 0.95)
    assert adv.dtype == jnp.float32 and ret.dtype == jnp.float32
    adv_ref, _ = _gae_loop(r, v, nv, term, trunc, 0.99, 0.95)
    np.testing.assert_allclose(adv, adv_ref, rtol=1e-5, atol=1e-5)
    g = discounted_returns(f32(r), term, trunc, f32(nv), 0.99)
    assert g.dtype == jnp.float32


@pytest.mark.parametrize("gamma", [0.99, 0.6])
def test_discounted_returns_match_python_loop(gamma):
    r, _, nv, term, trunc = _rollout(3)
    np.testing.assert_allclose(mc_jit(r, term, trunc, nv, gamma),
                               _mc_loop(r, term, trunc, nv, gamma), rtol=1e-12, atol=1e-12)
    zeros = np.zeros((T, B))
    np.testing.assert_allclose(mc_jit(r, term, trunc, zeros, gamma),
                               _mc_loop(r, term, trunc, zeros, gamma), rtol=1e-12, atol=1e-12)


def test_discounted_returns_equal_gae_lambda_one():
    r, v, nv, term, trunc = _rollout(4)
    done = term | trunc
    # The identity needs next_values[t] == values[t+1] inside episodes, which _rollout has.
    inside = ~done[:-1]
    np.testing.assert_array_equal(nv[:-1][inside], v[1:][inside])
    for gamma in (0.99, 0.7):
        _, ret = gae_jit(r, v, nv, term, trunc, gamma, 1.0)
        np.testing.assert_allclose(mc_jit(r, term, trunc, nv, gamma), ret,
                                   rtol=1e-12, atol=1e-12)


def test_gamma_and_lambda_are_validated():
    r, v, nv, term, trunc = _rollout(5)
    with pytest.raises(ValueError, match="gamma"):
        gae(r, v, nv, term, trunc, 1.5, 0.9)
    with pytest.raises(ValueError, match="lam"):
        gae(r, v, nv, term, trunc, 0.9, -0.1)
    with pytest.raises(ValueError, match="gamma"):
        discounted_returns(r, term, trunc, nv, -1.0)
