"""Distributions against scipy/numpy closed forms, and the policy losses on hand-computed
numbers (theory.md §8)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import special, stats

from pglab.losses import (
    adaptive_kl_beta, categorical_entropy, categorical_kl, categorical_log_prob,
    clipped_surrogate_loss, gaussian_entropy, gaussian_kl, gaussian_log_prob, kl_penalty_loss,
    policy_gradient_loss, surrogate_objective, value_loss,
)

# --- diagonal Gaussian -------------------------------------------------------------------


def test_gaussian_log_prob_and_entropy_match_scipy(rng):
    mean = rng.normal(size=(6, 3))
    log_std = rng.normal(size=3) * 0.5          # state-independent, broadcast over the batch
    actions = rng.normal(size=(6, 3))
    std = np.exp(log_std)
    ref = stats.norm.logpdf(actions, loc=mean, scale=std).sum(-1)
    np.testing.assert_allclose(gaussian_log_prob(mean, log_std, actions), ref, rtol=1e-12)
    # Same density as the full multivariate normal with Σ = diag σ².
    mvn = stats.multivariate_normal(mean[0], np.diag(std ** 2))
    np.testing.assert_allclose(gaussian_log_prob(mean[0], log_std, actions[0]),
                               mvn.logpdf(actions[0]), rtol=1e-12)

    ent = gaussian_entropy(log_std, mean.shape)
    assert ent.shape == (6,)
    np.testing.assert_allclose(ent, np.full(6, stats.norm.entropy(scale=std).sum()), rtol=1e-12)
    np.testing.assert_allclose(gaussian_entropy(log_std), mvn.entropy(), rtol=1e-12)


def _kl_mvn(mp, cp, mq, cq):
    """KL(N(mp, cp) ‖ N(mq, cq)) for full covariances, the textbook formula."""
    k = mp.size
    iq = np.linalg.inv(cq)
    d = mq - mp
    return 0.5 * (np.trace(iq @ cp) + d @ iq @ d - k
                  + np.log(np.linalg.det(cq) / np.linalg.det(cp)))


def test_gaussian_kl_matches_full_covariance_formula(rng):
    mp, mq = rng.normal(size=(4, 3)), rng.normal(size=(4, 3))
    lp, lq = rng.normal(size=(4, 3)) * 0.7, rng.normal(size=(4, 3)) * 0.7
    kl = gaussian_kl(mp, lp, mq, lq)
    ref = [_kl_mvn(mp[i], np.diag(np.exp(2 * lp[i])), mq[i], np.diag(np.exp(2 * lq[i])))
           for i in range(4)]
    np.testing.assert_allclose(kl, ref, rtol=1e-10)
    np.testing.assert_array_equal(gaussian_kl(mp, lp, mp, lp), np.zeros(4))
    # KL ≥ 0 and asymmetric on random inputs.
    mp, mq = rng.normal(size=(200, 2)), rng.normal(size=(200, 2))
    lp, lq = rng.normal(size=(200, 2)), rng.normal(size=(200, 2))
    kl = np.asarray(gaussian_kl(mp, lp, mq, lq))
    assert (kl >= 0).all()
    assert not np.allclose(kl, gaussian_kl(mq, lq, mp, lp))


# --- categorical -------------------------------------------------------------------------


def test_categorical_matches_scipy(rng):
    logits = rng.normal(size=(5, 4)) * 3.0
    other = rng.normal(size=(5, 4)) * 3.0
    actions = np.array([0, 3, 1, 2, 3])
    p, q = special.softmax(logits, -1), special.softmax(other, -1)
    np.testing.assert_allclose(categorical_log_prob(logits, actions),
                               np.log(p[np.arange(5), actions]), rtol=1e-12)
    np.testing.assert_allclose(categorical_entropy(logits), stats.entropy(p, axis=-1),
                               rtol=1e-12)
    np.testing.assert_allclose(categorical_kl(logits, other), stats.entropy(p, q, axis=-1),
                               rtol=1e-10)
    np.testing.assert_allclose(categorical_kl(logits, logits), np.zeros(5), atol=1e-15)
    # Shift invariance of logits (log_softmax), KL ≥ 0 on random inputs.
    np.testing.assert_allclose(categorical_kl(logits + 100.0, other - 50.0),
                               stats.entropy(p, q, axis=-1), rtol=1e-10)
    a, b = rng.normal(size=(300, 6)) * 2, rng.normal(size=(300, 6)) * 2
    assert (np.asarray(categorical_kl(a, b)) >= 0).all()


def test_categorical_masked_logits_are_finite_with_finite_gradients():
    logits = jnp.array([[0.3, -jnp.inf, 1.0], [2.0, 0.0, -1.0]])
    other = jnp.array([[1.0, -jnp.inf, 0.0], [0.0, 0.5, 0.0]])
    p = special.softmax(np.array([0.3, 1.0]))
    np.testing.assert_allclose(categorical_entropy(logits)[0], stats.entropy(p), rtol=1e-12)
    q = special.softmax(np.array([1.0, 0.0]))
    np.testing.assert_allclose(categorical_kl(logits, other)[0], stats.entropy(p, q),
                               rtol=1e-12)
    g_ent = jax.grad(lambda x: categorical_entropy(x).sum())(logits)
    g_kl = jax.grad(lambda x: categorical_kl(logits, x).sum())(other)
    assert np.isfinite(g_ent).all() and np.isfinite(g_kl).all()
    # q masking an action p allows is an infinite divergence.
    assert np.isinf(categorical_kl(other, jnp.array([[1.0, 0.0, -jnp.inf]] * 2))[0])


# --- losses ------------------------------------------------------------------------------


def test_policy_gradient_loss_by_hand():
    lp, adv = jnp.array([-1.0, -2.0]), jnp.array([1.0, -3.0])
    # −mean(−1·1 + (−2)(−3)) = −(5/2)
    np.testing.assert_allclose(policy_gradient_loss(lp, adv), -2.5, rtol=1e-15)
    g_lp, g_adv = jax.grad(policy_gradient_loss, argnums=(0, 1))(lp, adv)
    np.testing.assert_allclose(g_lp, [-0.5, 1.5], rtol=1e-15)
    np.testing.assert_array_equal(g_adv, [0.0, 0.0])  # advantages are constants


# Ratios inside and outside [0.8, 1.2] with both signs of advantage, ε = 0.2:
#   r    A    rA     clip(r)A   min     clipped term active?
#   1.1  2    2.2    2.2        2.2     no (inside)
#   1.5  1    1.5    1.2        1.2     yes
#   1.5 -1   -1.5   -1.2       -1.5     no
#   0.5 -2   -1.0   -1.6       -1.6     yes
#   0.5  3    1.5    2.4        1.5     no
#   0.9 -1   -0.9   -0.9       -0.9     no (inside)
# mean(min) = 0.9 / 6 = 0.15, loss = −0.15; |r − 1| > 0.2 for 4 of 6.
RATIOS = np.array([1.1, 1.5, 1.5, 0.5, 0.5, 0.9])
ADVS = np.array([2.0, 1.0, -1.0, -2.0, 3.0, -1.0])
CLIPPED = np.array([False, True, False, True, False, False])


def test_clipped_surrogate_by_hand(rng):
    old = rng.normal(size=6)
    lp = np.log(RATIOS) + old
    loss, metrics = jax.jit(clipped_surrogate_loss, static_argnums=3)(lp, old, ADVS, 0.2)
    np.testing.assert_allclose(loss, -0.15, rtol=1e-12)
    np.testing.assert_allclose(metrics["clip_fraction"], 4 / 6, rtol=1e-12)
    kl_terms = [0.1 - math.log(1.1), 0.5 - math.log(1.5), 0.5 - math.log(1.5),
                -0.5 - math.log(0.5), -0.5 - math.log(0.5), -0.1 - math.log(0.9)]
    np.testing.assert_allclose(metrics["approx_kl"], sum(kl_terms) / 6, rtol=1e-12)
    np.testing.assert_allclose(metrics["approx_kl"], 0.0975691, rtol=1e-6)

    grad = jax.grad(lambda x: clipped_surrogate_loss(x, old, ADVS, 0.2)[0])(lp)
    np.testing.assert_array_equal(np.asarray(grad)[CLIPPED], 0.0)
    # Elsewhere d(−r A / n)/d log π = −r A / n.
    np.testing.assert_allclose(np.asarray(grad)[~CLIPPED],
                               (-RATIOS * ADVS / 6)[~CLIPPED], rtol=1e-12)
    # No gradient reaches the old log-probabilities or the advantages.
    g_old, g_adv = jax.grad(lambda o, a: clipped_surrogate_loss(lp, o, a, 0.2)[0],
                            argnums=(0, 1))(old, ADVS)
    np.testing.assert_array_equal(g_old, 0.0)
    np.testing.assert_array_equal(g_adv, 0.0)
    with pytest.raises(ValueError, match="clip_eps"):
        clipped_surrogate_loss(lp, old, ADVS, 0.0)


def test_kl_penalty_loss_by_hand():
    r, adv = np.array([1.2, 0.5]), np.array([1.0, -2.0])
    kl = jnp.array([0.02, 0.04])
    lp = np.log(r)
    # −mean(1.2 − 1.0) + 3·mean(0.02, 0.04) = −0.1 + 0.09
    loss, m = kl_penalty_loss(lp, np.zeros(2), adv, kl, 3.0)
    np.testing.assert_allclose(loss, -0.01, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(m["kl"], 0.03, rtol=1e-12)
    np.testing.assert_allclose(m["surrogate"], 0.1, rtol=1e-12)
    g_kl = jax.grad(lambda k: kl_penalty_loss(lp, np.zeros(2), adv, k, 3.0)[0])(kl)
    np.testing.assert_allclose(g_kl, [1.5, 1.5], rtol=1e-12)


def test_adaptive_kl_beta_all_regimes_and_boundaries():
    # Dyadic numbers, so d_targ/1.5 and 1.5·d_targ are exact and the boundaries are sharp.
    target = 3.0 / 256.0
    lo, hi = 2.0 / 256.0, 4.5 / 256.0
    assert lo * 1.5 == target and hi == 1.5 * target
    update = jax.jit(adaptive_kl_beta)
    cases = [
        (0.001, 0.5), (0.1, 2.0), (0.01, 1.0),                   # below, above, inside
        (lo, 1.0), (hi, 1.0),                                     # equality: unchanged
        (np.nextafter(lo, 0.0), 0.5), (np.nextafter(hi, 1.0), 2.0),
        (np.nextafter(lo, 1.0), 1.0), (np.nextafter(hi, 0.0), 1.0),
    ]
    for kl, expected in cases:
        assert float(update(1.0, kl, target)) == expected, kl
        assert float(adaptive_kl_beta(1.0, kl, target)) == expected, kl
    # jit and eager agree at the boundary for a non-dyadic target too.
    for kl in (0.01 / 1.5, 1.5 * 0.01):
        assert float(update(1.0, kl, 0.01)) == float(adaptive_kl_beta(1.0, kl, 0.01))
    target = 0.01
    betas = adaptive_kl_beta(jnp.array([4.0, 4.0, 4.0], jnp.float32),
                             jnp.array([0.001, 0.01, 0.1]), target)
    assert betas.dtype == jnp.float32
    np.testing.assert_array_equal(betas, [2.0, 4.0, 8.0])
    assert float(adaptive_kl_beta(1, 0.001, target)) == 0.5  # an int β does not floor


def test_value_loss_plain_and_clipped_by_hand():
    v = jnp.array([1.0, 2.0, 0.0, 0.5])
    old = jnp.array([0.8, 1.0, 0.5, 0.5])
    ret = jnp.array([1.5, 3.0, -1.0, 0.0])
    # Squared errors (V − R)² = .25, 1, 1, .25  →  ½ · 2.5/4
    np.testing.assert_allclose(value_loss(v, ret), 0.3125, rtol=1e-15)
    # Clipped V: 1.0, 1.2, 0.3, 0.5  →  errors .25, 3.24, 1.69, .25; max with the
    # unclipped ones is .25, 3.24, 1.69, .25  →  ½ · 5.43/4
    np.testing.assert_allclose(value_loss(v, ret, old, 0.2), 0.67875, rtol=1e-12)
    g = jax.grad(lambda x: value_loss(x, ret, old, 0.2))(v)
    # Entries 2 and 3 take the clipped error, whose V-gradient is zero (V − V_old beyond ε).
    np.testing.assert_allclose(g, [-0.5 / 4, 0.0, 0.0, 0.5 / 4], rtol=1e-12)
    with pytest.raises(ValueError, match="old_values"):
        value_loss(v, ret, clip_eps=0.2)


def test_surrogate_objective_value_and_gradient_at_old(rng):
    old = rng.normal(size=8)
    adv = rng.normal(size=8)
    np.testing.assert_allclose(surrogate_objective(old, old, adv), adv.mean(), rtol=1e-12)
    g = jax.grad(surrogate_objective)(jnp.asarray(old), old, adv)
    # ∇L(θ_old) = Ê[∇log π Â]: the policy gradient, i.e. −∇ of policy_gradient_loss.
    np.testing.assert_allclose(g, -jax.grad(policy_gradient_loss)(jnp.asarray(old), adv),
                               rtol=1e-12)
    lp = old + np.log(2.0)
    np.testing.assert_allclose(surrogate_objective(lp, old, adv), 2.0 * adv.mean(), rtol=1e-12)
