"""The TD3-ALD paper's continuous-bandit illustration (§4): DPG on a learned critic, and the
Langevin actor reaching the global maximum where action noise does not."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pglab.bandit_study import (
    BanditConfig,
    bandit_study,
    critic_value,
    dpg_gradient,
    plot_bandit,
    run_bandit,
)
from pglab.envs.bandit import bump_reward

# 16 seeds: enough that the hit-rate gap asserted below is far from chance. During
# development, over seeds 0–119 the Langevin actor reached the global maximum in 82 % of
# runs and action noise in none; every disjoint set of 12 of those seeds had a gap of at
# least 0.67 (Binomial(16, 0.82) falls below the asserted 0.4 with probability ~1e-4).
# The study costs ~4 s of compiling and ~5 s of running on one core.
STUDY_SEEDS = list(range(16))


@pytest.fixture(scope="module")
def study():
    return bandit_study(STUDY_SEEDS)


def test_validation_names_the_field():
    with pytest.raises(ValueError, match="sigma"):
        BanditConfig(sigma=0.0)
    with pytest.raises(ValueError, match="theta0"):
        BanditConfig(theta0=2.0)
    with pytest.raises(ValueError, match="rms_decay"):
        BanditConfig(rms_decay=1.0)
    with pytest.raises(ValueError, match="bumps"):
        BanditConfig(bumps=((0.0, -1.0, 0.1),))
    with pytest.raises(ValueError, match="strategy"):
        run_bandit("epsilon-greedy", 0)


def _critic_numpy(params, a):
    """The critic's forward pass re-done in float64 numpy, independent of flax."""
    layers = params["params"]
    x = np.asarray(a, np.float64)[:, None]
    names = sorted(layers, key=lambda n: int(n.split("_")[-1]))
    for i, name in enumerate(names):
        x = x @ np.asarray(layers[name]["kernel"], np.float64) \
            + np.asarray(layers[name]["bias"], np.float64)
        if i < len(names) - 1:
            x = np.tanh(x)
    return x[:, 0]


def test_dpg_gradient_matches_finite_differences_on_a_trained_critic(study):
    res = study["results"]["langevin"]
    params = jax.tree_util.tree_map(lambda x: x[0], res["critic"])
    theta = np.linspace(-0.9, 0.9, 19)
    h = 1e-5
    fd = (_critic_numpy(params, theta + h) - _critic_numpy(params, theta - h)) / (2 * h)
    g = np.asarray(dpg_gradient(params, jnp.asarray(theta, jnp.float32)))
    assert g.dtype == np.float32 and g.shape == theta.shape
    np.testing.assert_allclose(g, fd, rtol=1e-3, atol=1e-4)
    # The critic is trained: it fits r(a) where it has data (the final θ and around).
    a_fin = res["final_action"][0]
    near = np.linspace(a_fin - 0.02, a_fin + 0.02, 5)
    np.testing.assert_allclose(np.asarray(critic_value(params, jnp.asarray(near))),
                               bump_reward(near), atol=0.05)
    assert np.max(np.abs(g)) > 0.1  # not a flat, untrained network


def test_langevin_reaches_the_global_max_more_often_than_action_noise(study):
    langevin = study["results"]["langevin"]
    noise = study["results"]["action-noise"]
    n = len(STUDY_SEEDS)
    assert langevin["theta"].shape == noise["theta"].shape == (n, BanditConfig().steps + 1)
    assert langevin["theta"].dtype == np.float32
    np.testing.assert_array_equal(langevin["theta"][:, 0], 0.0)
    assert langevin["hit_rate"] == pytest.approx(np.mean(langevin["reached_global"]))
    # The paper's phenomenon, with a margin (measured: 0.82 against 0.00 over 120 seeds).
    assert langevin["hit_rate"] - noise["hit_rate"] >= 0.4
    # Action noise is not simply lost: its actor settles on the local maximum.
    a_loc = study["local_maxima"][0][0]
    assert np.mean(np.abs(noise["final_action"] - a_loc) < 0.05) >= 0.8
    # Langevin collects the unperturbed θ; action noise collects around it.
    np.testing.assert_array_equal(langevin["actions"], langevin["theta"][:, :-1])
    assert np.std(noise["actions"] - noise["theta"][:, :-1]) == pytest.approx(0.1, rel=0.05)


def test_run_bandit_matches_the_vmapped_study_for_its_seed(study):
    seed = STUDY_SEEDS[3]
    one = run_bandit("langevin", seed)
    assert set(one) >= {"strategy", "seed", "theta", "actions", "rewards", "final_action",
                        "final_reward", "reached_global", "critic", "a_star", "r_star",
                        "config"}
    steps = one["config"]["steps"]
    assert one["theta"].shape == (steps + 1,) and one["theta"].dtype == np.float32
    assert one["final_action"] == one["theta"][-1]
    assert one["reached_global"] == (abs(one["final_action"] - one["a_star"])
                                     < one["config"]["tol"])
    # Batched and single runs agree to float32 rounding, which the noisy dynamics amplify
    # over thousands of steps (seen: < 1e-6 for the first ~1000), so compare the start.
    batch = study["results"]["langevin"]["theta"][3]
    np.testing.assert_allclose(one["theta"][:1001], batch[:1001], atol=1e-4)


def test_plot_bandit_writes_a_png(study, tmp_path):
    path = plot_bandit(study, tmp_path / "figs" / "bandit.png")
    data = path.read_bytes()
    assert len(data) > 10_000 and data[:8] == b"\x89PNG\r\n\x1a\n"
