"""Monte Carlo estimators: sampling, unbiasedness of REINFORCE, consistency of sample-NPG.

One jitted helper draws a batch and returns the rollouts, the REINFORCE estimates (with and
without a baseline) and the sample-NPG direction; all of them call `rollouts` with the same
key, so they see the same episodes and the helper compiles once for every test here.
"""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pglab.theory import driver, float64, methods, sampled
from pglab.theory import evaluation as E
from pglab.theory import gradients as G

N, HORIZON = 500, 150  # γ^H = 0.9^150 ≈ 1e-7: truncation bias is far below the noise
BATCHES = 20
DAMPING = 1e-9


@partial(jax.jit, static_argnames=("episodes",))
def _draw(key, theta, mdp, mu, baseline, episodes=N):
    pi = E.softmax_policy(theta, mdp)
    traj = sampled.rollouts(key, pi, mdp, mu, episodes, HORIZON)
    g_plain = sampled.reinforce_gradient(key, theta, mdp, mu, episodes, HORIZON)[0]
    g_base = sampled.reinforce_gradient(key, theta, mdp, mu, episodes, HORIZON, baseline)[0]
    npg = sampled.sample_npg_direction(key, theta, mdp, mu, episodes, HORIZON, DAMPING)
    return traj, g_plain, g_base, npg


def _np_fisher(traj, pi, gamma):
    """F̂ = (1−γ)/N Σ_n Σ_t γ^t ψψᵀ per state [S, A, A], ψ = e_a − π(·|s), in numpy."""
    states, actions, _ = (np.asarray(x) for x in traj)
    S, A = pi.shape
    psi = np.eye(A)[actions] - pi[states]  # [N, H, A]
    w = gamma ** np.arange(states.shape[1])
    F = np.zeros((S, A, A))
    for s in range(S):
        sel = states == s
        F[s] = np.einsum("k,ka,kb->ab", np.broadcast_to(w, states.shape)[sel], psi[sel], psi[sel])
    return (1 - gamma) * F / states.shape[0]


@pytest.fixture(scope="module")
@float64  # set up before the per-test scope of conftest.py: its own arrays need one
def setup(mdp):
    rng = np.random.default_rng(7)
    theta = jnp.asarray(0.7 * rng.normal(size=(5, 3)))
    mu = jnp.asarray(rng.dirichlet(np.ones(5)))  # differs from ρ
    pi = E.softmax_policy(theta, mdp)
    v = E.v_pi(pi, mdp)
    keys = jax.random.split(jax.random.key(2024), BATCHES)
    draws = [_draw(k, theta, mdp, mu, v) for k in keys]
    stack = lambda i: np.stack([np.asarray(d[i]) for d in draws])  # noqa: E731
    fisher = np.stack([_np_fisher(d[0], np.asarray(pi), float(mdp.gamma)) for d in draws])
    return dict(theta=theta, mu=mu, baseline=v, traj=draws[0][0], plain=stack(1),
                base=stack(2), npg=stack(3), fisher=fisher)


def _z(samples, target):
    """|mean − target| / standard error, entrywise, over the batch axis."""
    mean = samples.mean(0)
    se = samples.std(0, ddof=1) / np.sqrt(len(samples))
    return np.abs(mean - target) / se, se


def _chi2(samples, target):
    """Σ z² over the 15 entries: ≈ χ²₁₅ (mean 15, 99.99% quantile ≈ 44) when target is right."""
    return float(np.sum(_z(samples, target)[0] ** 2))


# --- rewards to go ---------------------------------------------------------------------------

def _loop_rewards_to_go(r, gamma):
    out = np.zeros_like(r)
    for idx in np.ndindex(r.shape[:-1]):
        acc = 0.0
        for t in reversed(range(r.shape[-1])):
            acc = r[idx + (t,)] + gamma * acc
            out[idx + (t,)] = acc
    return out


@pytest.mark.parametrize("shape", [(7,), (4, 7), (2, 3, 7)])
def test_rewards_to_go_matches_a_python_loop(rng, shape):
    r = rng.normal(size=shape)
    g = np.asarray(sampled.rewards_to_go(jnp.asarray(r), 0.8))
    np.testing.assert_allclose(g, _loop_rewards_to_go(r, 0.8), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(sampled.rewards_to_go(jnp.asarray(r), 0.0), r, atol=0)


# --- rollouts --------------------------------------------------------------------------------

def test_rollouts_follow_start_policy_and_kernel(mdp, setup):
    states, actions, rewards = (np.asarray(x) for x in setup["traj"])
    assert states.shape == actions.shape == rewards.shape == (N, HORIZON)
    np.testing.assert_array_equal(rewards, np.asarray(mdp.r)[states, actions])

    def close(counts, p):
        n = counts.sum()
        freq = counts / n
        assert np.all(np.abs(freq - p) <= 5 * np.sqrt(p * (1 - p) / n) + 1e-12), (freq, p)

    close(np.bincount(states[:, 0], minlength=5), np.asarray(setup["mu"]))
    pi = np.asarray(E.softmax_policy(setup["theta"], mdp))
    P = np.asarray(mdp.P)
    nxt = states[:, 1:]
    for s in range(5):
        at_s = states == s
        close(np.bincount(actions[at_s], minlength=3), pi[s])
        for a in range(3):
            sel = at_s[:, :-1] & (actions[:, :-1] == a)
            close(np.bincount(nxt[sel], minlength=5), P[s, a])


def test_rollouts_never_take_masked_actions(masked_mdp, setup):
    mask = np.asarray(masked_mdp.mask)
    theta = np.asarray(setup["theta"]).copy()
    theta[~mask] = 30.0  # masked actions would dominate if the mask were ignored
    (states, actions, _), *_ = _draw(jax.random.key(5), jnp.asarray(theta), masked_mdp,
                                     masked_mdp.rho, setup["baseline"])
    states, actions = np.asarray(states), np.asarray(actions)
    assert mask[states, actions].all()
    assert len(np.unique(states)) == 5


# --- REINFORCE is unbiased -------------------------------------------------------------------

def test_reinforce_is_unbiased(mdp, setup):
    exact = np.asarray(G.softmax_gradient(setup["theta"], mdp, setup["mu"]))
    assert np.abs(exact).max() > 0.1
    assert _chi2(setup["plain"], exact) < 45
    # the test has power: the normalised-visitation convention (a factor 1−γ) is rejected
    assert _chi2(setup["plain"], (1 - 0.9) * exact) > 100


def test_reinforce_with_a_baseline_is_unbiased_and_less_noisy(mdp, setup):
    exact = np.asarray(G.softmax_gradient(setup["theta"], mdp, setup["mu"]))
    assert _chi2(setup["base"], exact) < 45
    assert _z(setup["base"], exact)[1].max() < _z(setup["plain"], exact)[1].max() / 3
    # now sharp enough to tell μ from ρ and to see a 10% scale error
    wrong_mu = np.asarray(G.softmax_gradient(setup["theta"], mdp, mdp.rho))
    assert _chi2(setup["base"], wrong_mu) > 100
    assert _chi2(setup["base"], 0.9 * exact) > 100
    # the baseline only changes the noise: Σ_t γ^t ψ b(s_t) has mean zero
    assert _chi2(setup["base"] - setup["plain"], np.zeros((5, 3))) < 45


# --- sample NPG is consistent ---------------------------------------------------------------

def _recentred(x):
    return x - x.mean(-1, keepdims=True)


def test_sample_npg_solves_the_sampled_fisher_system(mdp, setup):
    """direction = (F̂ + δI)⁻¹ ĝ per state, with ĝ the REINFORCE estimate of the same episodes."""
    for F, g, x in zip(setup["fisher"][:3], setup["plain"][:3], setup["npg"][:3]):
        ref = np.linalg.solve(F + DAMPING * np.eye(3), g[..., None])[..., 0]
        np.testing.assert_allclose(_recentred(x), _recentred(ref), rtol=0, atol=1e-8)


def test_sampled_fisher_is_unbiased(mdp, setup):
    F = np.asarray(G.fisher_softmax(setup["theta"], mdp, setup["mu"])).reshape(5, 3, 5, 3)
    blocks = np.stack([F[s, :, s, :] for s in range(5)])
    z, _ = _z(setup["fisher"], blocks)
    assert z.max() < 5.0
    # and not the Fisher under ρ
    F_rho = np.asarray(G.fisher_softmax(setup["theta"], mdp, mdp.rho)).reshape(5, 3, 5, 3)
    assert _z(setup["fisher"], np.stack([F_rho[s, :, s, :] for s in range(5)]))[0].max() > 5.0


def test_sample_npg_direction_converges_to_advantages(mdp, setup):
    """F̂⁻¹ĝ → F⁻¹∇V(μ) = A/(1−γ) + per-state constant; the error shrinks like 1/√N."""
    g = float(mdp.gamma)
    pi = E.softmax_policy(setup["theta"], mdp)
    adv = _recentred(np.asarray(E.advantage(pi, mdp)) / (1 - g))
    errs = [np.abs(_recentred(d) - adv).max() for d in setup["npg"]]
    *_, big = _draw(jax.random.key(99), setup["theta"], mdp, setup["mu"], setup["baseline"],
                    episodes=BATCHES * N)
    err_big = np.abs(_recentred(np.asarray(big)) - adv).max()
    assert np.abs(adv).max() > 1.0
    assert err_big < np.median(errs) / 2.5  # 20× the episodes: ~1/√20 of the error
    assert err_big < 0.3 * np.abs(adv).max()
    # the vanilla gradient is a different direction altogether
    vanilla = np.asarray(G.softmax_gradient(setup["theta"], mdp, setup["mu"]))
    assert np.abs(_recentred(vanilla) - adv).max() > 2 * err_big


# --- learning --------------------------------------------------------------------------------

@pytest.mark.parametrize("name", methods.SAMPLED_METHODS)
def test_sampled_methods_improve(mdp, name):
    tr = driver.run(name, mdp, 300, step_size=methods.default_step_size(name, mdp), tau=0.1)
    gaps = np.asarray(tr.gaps)
    assert gaps[0] > 1.5
    assert gaps[-20:].mean() < 0.5 * gaps[0]
