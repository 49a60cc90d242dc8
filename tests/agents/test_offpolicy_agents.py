"""DDPG/TD3/TD3-ALD/SAC updates against independent computations (theory.md §10)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from pglab.agents import PRESETS, SACConfig, TD3Config, agent_config, make_sac, make_td3
from pglab.losses import clipped_double_q_target, smoothed_target_action, soft_q_target
from pglab.networks import DeterministicActor, EnsembleCritic, tanh_gaussian_sample
from pglab.optim import PreconditionedSGLDState, preconditioned_sgld

OBS, ACT, B = 3, 2, 16
SMALL = dict(actor_hidden=(8, 8), critic_hidden=(8, 8), batch_size=B)


def batch(seed=0):
    r = np.random.default_rng(seed)
    return {"obs": jnp.asarray(r.standard_normal((B, OBS)), jnp.float32),
            "action": jnp.asarray(r.uniform(-1, 1, (B, ACT)), jnp.float32),
            "reward": jnp.asarray(r.standard_normal(B), jnp.float32),
            "next_obs": jnp.asarray(r.standard_normal((B, OBS)), jnp.float32),
            "terminated": jnp.asarray(r.random(B) < 0.3)}


def test_clipped_double_q_target_by_hand():
    y = clipped_double_q_target(jnp.array([1.0, 2.0]), jnp.array([False, True]),
                                jnp.array([[3.0, 5.0], [4.0, 1.0]]), 0.9)
    np.testing.assert_allclose(y, [1.0 + 0.9 * 3.0, 2.0], rtol=1e-6)


def test_soft_q_target_by_hand():
    y = soft_q_target(jnp.array([1.0, 0.5]), jnp.array([False, False]),
                      jnp.array([[2.0, 1.0], [3.0, 0.0]]), jnp.array([-1.0, 2.0]), 0.5, 0.9)
    np.testing.assert_allclose(y, [1.0 + 0.9 * (2.0 + 0.5), 0.5 + 0.9 * (0.0 - 1.0)], rtol=1e-6)


def test_target_smoothing_noise_is_clipped():
    mu = jnp.full((20_000, 1), 0.3)
    wide = smoothed_target_action(jax.random.key(0), mu, noise=10.0, noise_clip=0.5)
    # ε ~ N(0, 100) is clipped to ±0.5: everything lies in [-0.2, 0.8] and P(|ε| > 0.5) ≈ 0.96
    # of the mass sits on the two ends.
    w = np.asarray(wide)
    assert w.min() >= -0.2 - 1e-6 and w.max() <= 0.8 + 1e-6
    ends = np.mean(np.isclose(w, -0.2, atol=1e-6) | np.isclose(w, 0.8, atol=1e-6))
    assert abs(ends - 0.96) < 0.01
    high = smoothed_target_action(jax.random.key(2), jnp.full((1000, 1), 0.9), 10.0, 0.5)
    assert float(high.max()) == 1.0  # the action box clips after the noise
    narrow = smoothed_target_action(jax.random.key(1), jnp.zeros((20_000, 1)), 0.2, 100.0)
    assert abs(float(jnp.std(narrow)) - 0.2) < 0.005


def _td3(**kw):
    cfg = TD3Config(**{**SMALL, **kw})
    agent = make_td3(cfg, OBS, ACT)
    return cfg, agent, agent.init(jax.random.key(0))


def test_td3_critic_loss_equals_independent_computation():
    cfg, agent, state = _td3(policy_noise=0.0)
    b = batch()
    _, metrics = agent.update(state, b, False)
    # Independent networks, fed the nested view of the agent's flat parameter vectors.
    actor = DeterministicActor(cfg.actor_hidden, ACT, cfg.activation)
    critic = EnsembleCritic(cfg.critic_hidden, cfg.activation, 2)
    as_tree = agent.networks["actor"].tree
    ctree = agent.networks["critic"].tree
    a2 = actor.apply(as_tree(state.target_actor), b["next_obs"])
    q2 = np.asarray(critic.apply(ctree(state.target_critic), b["next_obs"], a2))
    y = np.asarray(b["reward"]) + cfg.gamma * (1 - np.asarray(b["terminated"])) * q2.min(0)
    q = np.asarray(critic.apply(ctree(state.critic), b["obs"], b["action"]))
    expected = ((q[0] - y) ** 2).mean() + ((q[1] - y) ** 2).mean()
    np.testing.assert_allclose(metrics["critic_loss"], expected, rtol=1e-5)


@pytest.mark.parametrize("algo", ["td3", "ddpg"])
def test_critic_loss_through_the_agent_with_its_target(algo):
    """TD3: twin critics, target action smoothed with the update's own key (the split of
    state.key), min over both targets. DDPG: one critic and the plain target μ'(s')."""
    cfg = dataclasses.replace(agent_config(algo), **SMALL)
    agent = make_td3(cfg, OBS, ACT)
    state = agent.init(jax.random.key(4))
    b = batch(3)
    _, metrics = agent.update(state, b, False)
    n = 2 if algo == "td3" else 1
    actor = DeterministicActor(cfg.actor_hidden, ACT, cfg.activation)
    critic = EnsembleCritic(cfg.critic_hidden, cfg.activation, n)
    as_tree, ctree = agent.networks["actor"].tree, agent.networks["critic"].tree
    a2 = actor.apply(as_tree(state.target_actor), b["next_obs"])
    if algo == "td3":
        a2 = smoothed_target_action(jax.random.split(state.key)[1], a2, 0.2, 0.5)
    q2 = np.asarray(critic.apply(ctree(state.target_critic), b["next_obs"], a2))
    assert q2.shape == (n, B)
    y = np.asarray(b["reward"]) + cfg.gamma * (1 - np.asarray(b["terminated"])) * q2.min(0)
    q = np.asarray(critic.apply(ctree(state.critic), b["obs"], b["action"]))
    np.testing.assert_allclose(metrics["critic_loss"], ((q - y) ** 2).mean(axis=1).sum(),
                               rtol=1e-5)
    if algo == "td3":
        # The smoothing is really there: without it the loss differs.
        plain = np.asarray(critic.apply(ctree(state.target_critic), b["next_obs"],
                                        actor.apply(as_tree(state.target_actor),
                                                    b["next_obs"]))).min(0)
        y0 = np.asarray(b["reward"]) + cfg.gamma * (1 - np.asarray(b["terminated"])) * plain
        assert abs(((q - y0) ** 2).mean(axis=1).sum() - float(metrics["critic_loss"])) > 1e-4


def test_td3_delayed_actor_and_targets():
    cfg, agent, state = _td3()
    critic_only, m = agent.update(state, batch(), False)
    same = jax.tree_util.tree_map(np.array_equal, critic_only.actor, state.actor)
    assert all(jax.tree_util.tree_leaves(same)) and "actor_loss" not in m
    assert all(jax.tree_util.tree_leaves(jax.tree_util.tree_map(
        np.array_equal, critic_only.target_critic, state.target_critic)))
    assert not all(jax.tree_util.tree_leaves(jax.tree_util.tree_map(
        np.array_equal, critic_only.critic, state.critic)))
    full, m = agent.update(critic_only, batch(1), True)
    assert "actor_loss" in m
    # Targets move by Polyak averaging towards the freshly updated networks.
    for tgt, new, old in zip(jax.tree_util.tree_leaves(full.target_critic),
                             jax.tree_util.tree_leaves(full.critic),
                             jax.tree_util.tree_leaves(critic_only.target_critic)):
        np.testing.assert_allclose(tgt, cfg.tau * new + (1 - cfg.tau) * old, rtol=1e-6,
                                   atol=1e-7)


def test_td3_ald_actor_step_is_preconditioned_sgld_on_minus_dpg():
    """TD3-ALD = TD3 whose actor optimiser is preconditioned SGLD (eq. 12)."""
    cfg, agent, state = _td3(actor_optimizer="langevin", beta=1e-3, exploration="none")
    b = batch(2)
    new, metrics = agent.update(state, b, True)
    actor = DeterministicActor(cfg.actor_hidden, ACT, cfg.activation)
    critic = EnsembleCritic(cfg.critic_hidden, cfg.activation, 2)
    as_tree, ctree = agent.networks["actor"].tree, agent.networks["critic"].tree

    def minus_j(p):
        return -jnp.mean(critic.apply(ctree(new.critic), b["obs"], actor.apply(as_tree(p),
                                                                               b["obs"]))[0])

    grads = jax.grad(minus_j)(state.actor)  # the agent keeps the actor as one flat vector
    tx = preconditioned_sgld(cfg.actor_lr, cfg.beta, anneal_r=cfg.anneal_r,
                             rms_decay=cfg.rms_decay, eps=cfg.rms_eps)
    assert isinstance(state.actor_opt, PreconditionedSGLDState)
    updates, after = tx.update(grads, state.actor_opt)
    expected = optax.apply_updates(state.actor, updates)
    for got, want in zip(jax.tree_util.tree_leaves(new.actor), jax.tree_util.tree_leaves(expected)):
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(metrics["beta_t"], cfg.beta, rtol=1e-6)  # t = 1
    # The logged noise/drift ratio, by hand from eqs. (5)–(7) at t = 1 (β_1 = β).
    g_tilde = np.asarray(grads, np.float64) / cfg.beta
    c = np.sqrt(np.asarray(after.nu, np.float64) + cfg.rms_eps)
    drift = -cfg.actor_lr * g_tilde / c
    noise = np.asarray(updates, np.float64) - drift
    np.testing.assert_allclose(metrics["langevin_noise_ratio"],
                               np.linalg.norm(noise) / np.linalg.norm(drift), rtol=1e-3)


def test_ddpg_is_one_critic_no_smoothing_no_delay():
    cfg = agent_config("ddpg")
    assert (cfg.n_critics, cfg.policy_noise, cfg.policy_delay) == (1, 0.0, 1)
    agent = make_td3(dataclasses.replace(cfg, **SMALL), OBS, ACT)
    state = agent.init(jax.random.key(3))
    _, m = agent.update(state, batch(), True)
    assert np.isfinite(m["critic_loss"]) and agent.policy_delay == 1


def test_presets_match_the_paper():
    for name, preset in PRESETS.items():
        cfg = agent_config(preset.algo, name)
        assert cfg.actor_hidden == cfg.critic_hidden == (64, 64) and cfg.activation == "tanh"
        assert cfg.tau == 0.001 and cfg.critic_lr == 1e-3
        assert cfg.actor_optimizer == ("rmsprop" if name in "ab" else "langevin")
        assert cfg.exploration == {"a": "gaussian", "b": "param", "c": "none",
                                   "d": "gaussian", "e": "param"}[name]
        # Identical non-exploration settings: the same actor network in all five.
        assert cfg.layer_norm is True
        if cfg.exploration == "param":  # σ₀ = δ at every grid point (Baselines' convention)
            for delta in (0.001, 0.5):
                c = dataclasses.replace(cfg, param_noise_target=delta)
                agent = make_td3(dataclasses.replace(c, **SMALL), OBS, ACT)
                state = agent.init(jax.random.key(0))
                np.testing.assert_allclose(state.param_noise.stddev, delta, rtol=1e-6)
    with pytest.raises(ValueError, match="exploration_sigma may be null"):
        dataclasses.replace(agent_config("td3", "a"), exploration_sigma=None)
    with pytest.raises(ValueError, match="td3-ald configuration"):
        agent_config("td3", "c")


def test_param_noise_adapts_the_right_way_and_reperturbs_per_episode():
    _, agent, state = _td3(exploration="param", exploration_sigma=0.2, param_noise_target=1e3)
    obs = batch()["obs"]
    up, m = agent.adapt_exploration(state, obs)
    np.testing.assert_allclose(up.param_noise.stddev, 0.2 * 1.01, rtol=1e-6)
    _, agent2, state2 = _td3(exploration="param", exploration_sigma=0.2, param_noise_target=1e-6)
    down, _ = agent2.adapt_exploration(state2, obs)
    np.testing.assert_allclose(down.param_noise.stddev, 0.2 / 1.01, rtol=1e-6)
    kept = agent.on_episode_start(state, jnp.asarray(False))
    fresh = agent.on_episode_start(state, jnp.asarray(True))
    flat = jax.tree_util.tree_flatten_with_path
    tree = agent.networks["actor"].tree
    for (path, a), (_, b0), (_, c) in zip(flat(tree(kept.param_noise.perturbed))[0],
                                          flat(tree(state.param_noise.perturbed))[0],
                                          flat(tree(fresh.param_noise.perturbed))[0]):
        np.testing.assert_array_equal(a, b0)
        if "LayerNorm" in jax.tree_util.keystr(path):
            np.testing.assert_array_equal(c, b0)  # layer norm is never perturbed
        else:
            assert not np.array_equal(c, b0)
    assert agent.uses_param_noise


def test_tanh_gaussian_log_prob_is_the_change_of_variables():
    mean = jnp.array([[0.3, -1.0]])
    log_std = jnp.array([[-0.5, 0.2]])
    a, logp = tanh_gaussian_sample(jax.random.key(4), mean, log_std)
    u = np.arctanh(np.asarray(a, np.float64))
    s = np.exp(np.asarray(log_std, np.float64))
    normal = -0.5 * ((u - np.asarray(mean)) / s) ** 2 - np.log(s) - 0.5 * np.log(2 * np.pi)
    expected = (normal - np.log(1 - np.tanh(u) ** 2)).sum()
    np.testing.assert_allclose(logp[0], expected, rtol=1e-4)


def test_sac_update_and_temperature_direction():
    cfg = SACConfig(**SMALL)
    agent = make_sac(cfg, OBS, ACT)
    state = agent.init(jax.random.key(5))
    new, m = agent.update(state, batch(), True)
    # With α learned towards H̄ = −dim(A): a too-random initial policy (entropy above the
    # target) makes the α step decrease log α.
    assert float(m["entropy"]) > -ACT
    assert float(new.log_alpha) < float(state.log_alpha)
    s2, a = agent.explore(state, batch()["obs"][0])
    assert a.shape == (ACT,) and np.all(np.abs(a) <= 1) and a.dtype == jnp.float32
    assert not np.array_equal(jax.random.key_data(s2.key), jax.random.key_data(state.key))


def test_sac_losses_and_temperature_step_by_hand():
    """SAC's critic, actor and temperature terms (Haarnoja et al. 2018b, eqs. 5, 7, 18) in
    numpy from the networks' outputs and the update's own keys (state.key split in three)."""
    from pglab.networks import TanhGaussianActor

    cfg = SACConfig(**SMALL)
    agent = make_sac(cfg, OBS, ACT)
    state = agent.init(jax.random.key(6))
    b = batch(4)
    new, m = agent.update(state, b, True)
    _, k_target, k_actor = jax.random.split(state.key, 3)
    actor = TanhGaussianActor(cfg.actor_hidden, ACT, cfg.activation)
    critic = EnsembleCritic(cfg.critic_hidden, cfg.activation, 2)
    atree, ctree = agent.networks["actor"].tree, agent.networks["critic"].tree
    alpha = float(np.exp(state.log_alpha))

    def sample(key, params, obs):
        mean, log_std = (np.asarray(x, np.float64) for x in actor.apply(atree(params), obs))
        eps = np.asarray(jax.random.normal(key, mean.shape, jnp.float32), np.float64)
        u, std = mean + np.exp(log_std) * eps, np.exp(log_std)
        log_n = -0.5 * ((u - mean) / std) ** 2 - np.log(std) - 0.5 * np.log(2 * np.pi)
        return np.tanh(u), np.sum(log_n - np.log(1 - np.tanh(u) ** 2), axis=-1)

    a2, logp2 = sample(k_target, state.actor, b["next_obs"])
    q2 = np.asarray(critic.apply(ctree(state.target_critic), b["next_obs"],
                                 jnp.asarray(a2, jnp.float32)), np.float64)
    y = np.asarray(b["reward"]) + cfg.gamma * (1 - np.asarray(b["terminated"])) * (
        q2.min(0) - alpha * logp2)
    q = np.asarray(critic.apply(ctree(state.critic), b["obs"], b["action"]), np.float64)
    np.testing.assert_allclose(m["critic_loss"], 0.5 * ((q - y) ** 2).mean(axis=1).sum(),
                               rtol=1e-4)
    # The actor step uses the freshly updated critic.
    a, logp = sample(k_actor, state.actor, b["obs"])
    qa = np.asarray(critic.apply(ctree(new.critic), b["obs"], jnp.asarray(a, jnp.float32)))
    np.testing.assert_allclose(m["actor_loss"], np.mean(alpha * logp - qa.min(0)), rtol=1e-4)
    np.testing.assert_allclose(m["entropy"], -logp.mean(), rtol=1e-4)
    # Temperature: gradient −mean(log π + H̄) with H̄ = −dim(A); Adam's first step is
    # −lr · g / (|g| + ε), up to float32's bias correction: 1 − β₂ is 1.3e-5 off in float32,
    # its square root 6e-6.
    g = -np.mean(logp - ACT)
    np.testing.assert_allclose(float(new.log_alpha),
                               float(state.log_alpha) - cfg.alpha_lr * g / (abs(g) + 1e-8),
                               rtol=1e-5)


@pytest.mark.parametrize("field,value,needle", [
    ("actor_lr", -1e-3, "actor_lr must lie in"), ("tau", 1.5, "tau must lie in"),
    ("gamma", 1.0, "gamma must lie in"), ("actor_optimizer", "sgd", "actor_optimizer"),
    ("actor_hidden", (), "actor_hidden"), ("beta", 0.0, "beta must lie in")])
def test_bad_hyperparameters_name_the_field(field, value, needle):
    with pytest.raises(ValueError, match=needle):
        TD3Config(**{field: value})


@pytest.mark.parametrize("name,changes", [
    ("ddpg", {}), ("td3", {}), ("td3-ald", {}), ("td3-ald", {"exploration": "param"}),
    ("sac", {})], ids=["ddpg", "td3", "td3-ald", "td3-ald-param", "sac"])
def test_critic_only_updates_is_what_the_agent_does(name, changes):
    """`Algorithm.critic_only_updates(cfg)` (read from the config, before JAX starts, to decide
    whether a second CPU pays) must say whether a run of the built agent makes updates after
    which the collection action is unchanged: observed here over one policy-delay cycle of
    updates (``update_actor`` on every `policy_delay`-th), by the actions `explore` returns."""
    from pglab.agents import ALGORITHMS
    entry = ALGORITHMS[name]
    cfg = dataclasses.replace(agent_config(name), **SMALL, **changes)
    agent = entry.make(cfg, OBS, ACT)
    state = agent.init(jax.random.key(0))
    obs = jnp.asarray(np.random.default_rng(1).standard_normal(OBS), jnp.float32)
    explore = jax.jit(agent.explore)
    kept = []
    for k in range(1, max(agent.policy_delay, 2) + 1):
        before = np.asarray(explore(state, obs)[1])
        state, _ = agent.update(state, batch(k), k % agent.policy_delay == 0)
        kept.append(np.array_equal(before, np.asarray(explore(state, obs)[1])))
    assert entry.critic_only_updates(cfg) == any(kept), kept
    assert entry.critic_only_updates(cfg) == (name in ("td3", "td3-ald"))
