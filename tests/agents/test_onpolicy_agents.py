"""On-policy agents: trust-region guarantees, the adaptive KL rule, switches, validation."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pglab.agents import ALGORITHMS, A2CConfig, PPOConfig, ReinforceConfig, TRPOConfig
from pglab.agents.onpolicy import ActionSpec, value_net
from pglab.agents.reinforce import episode_masks, episode_returns
from pglab.losses import adaptive_kl_beta
from pglab.optim import fisher_vector_product

T, E, O = 32, 2, 4
SMALL = dict(n_steps=T, n_envs=E, policy_hidden=(8,), value_hidden=(8,))


def rollout(seed, action: ActionSpec):
    rng = np.random.default_rng(seed)
    done = rng.random((T, E)) < 0.08
    term = done & (rng.random((T, E)) < 0.5)
    start = np.zeros((T, E), bool)
    start[0] = True
    start[1:] = done[:-1]
    act = (rng.integers(0, action.dim, (T, E)).astype(np.int32) if action.discrete
           else rng.normal(size=(T, E, action.dim)).astype(np.float32))
    return {"obs": jnp.asarray(rng.normal(size=(T, E, O)), jnp.float32),
            "action": jnp.asarray(act),
            "reward": jnp.asarray(rng.normal(size=(T, E)), jnp.float32),
            "next_obs": jnp.asarray(rng.normal(size=(T, E, O)), jnp.float32),
            "terminated": jnp.asarray(term), "truncated": jnp.asarray(done & ~term),
            "episode_start": jnp.asarray(start)}


def build(algo, action, **changes):
    cfg = dataclasses.replace(ALGORITHMS[algo].default_config(), **{**SMALL, **changes})
    agent = ALGORITHMS[algo].make(cfg, O, action)
    return agent, jax.jit(agent.update)


CONT, DISC = ActionSpec(False, 2), ActionSpec(True, 3)


@pytest.mark.parametrize("action", [CONT, DISC], ids=["gaussian", "categorical"])
def test_every_accepted_trpo_step_keeps_the_kl_bound_and_improves_the_surrogate(action):
    agent, update = build("trpo", action, value_minibatch_size=32, max_kl=0.01)
    state = agent.init(jax.random.key(0))
    accepted = 0
    for i in range(6):
        r = rollout(i, action)
        obs = r["obs"].reshape(T * E, O)
        old = agent.policy.dist(state["policy"], obs)
        new_state, m = update(state, r, jnp.float32(1.0))
        kl = float(agent.policy.kl(old, agent.policy.dist(new_state["policy"], obs)).mean())
        np.testing.assert_allclose(kl, float(m["kl"]), rtol=1e-4, atol=1e-9)
        if bool(m["line_search_accepted"]):
            accepted += 1
            assert kl <= 0.01 + 1e-7 and float(m["surrogate_improvement"]) > 0
            assert float(m["step_fraction"]) in [0.8 ** j for j in range(10)]
        else:
            np.testing.assert_array_equal(new_state["policy"], state["policy"])
        state = new_state
    assert accepted >= 3


def test_npg_step_puts_the_quadratic_kl_model_on_the_bound():
    agent, update = build("npg", CONT, value_minibatch_size=32, max_kl=0.02)
    state = agent.init(jax.random.key(1))
    r = rollout(0, CONT)
    obs = r["obs"].reshape(T * E, O)
    new_state, m = update(state, r, jnp.float32(1.0))
    old = jax.lax.stop_gradient(agent.policy.dist(state["policy"], obs))
    fvp = fisher_vector_product(
        lambda p: agent.policy.kl(old, agent.policy.dist(p, obs)).mean(), state["policy"],
        agent.config.cg_damping)
    step = new_state["policy"] - state["policy"]
    np.testing.assert_allclose(0.5 * float(jnp.vdot(step, fvp(step))), 0.02, rtol=1e-3)
    assert float(m["line_search_accepted"]) == 1.0


@pytest.mark.parametrize("action", [CONT, DISC], ids=["gaussian", "categorical"])
def test_ppo_kl_penalty_adapts_beta_by_the_rule(action):
    agent, update = build("ppo-kl", action, minibatch_size=32, epochs=3, kl_target=0.003)
    state = agent.init(jax.random.key(2))
    betas = []
    for i in range(4):
        beta = state["kl_beta"]
        state, m = update(state, rollout(i, action), jnp.float32(1.0))
        assert float(state["kl_beta"]) == float(adaptive_kl_beta(beta, m["kl"], 0.003))
        betas.append(float(state["kl_beta"]))
    assert len(set(betas)) > 1  # the rule did move β on these rollouts


def test_ppo_first_minibatch_gradient_is_the_policy_gradient():
    """PPO's own update, one epoch of one minibatch: at θ = θ_old the clipped surrogate's
    gradient is the vanilla policy gradient (r = 1), so the gradient the update took (its
    logged norm, and the direction of its first Adam step) is that of
    −mean(log π · Â) + c_v · value loss − c_e · entropy, computed here by hand."""
    from pglab.losses import gae, policy_gradient_loss

    agent, update = build("ppo", CONT, minibatch_size=T * E, epochs=1,
                          code_level_optimizations=False, entropy_coef=0.01)
    cfg, pol = agent.config, agent.policy
    state = agent.init(jax.random.key(3))
    r = rollout(7, CONT)
    new_state, m = update(state, r, jnp.float32(1.0))

    vnet = value_net(cfg, O)   # the same architecture and init as the agent's
    values = vnet.apply(state["value"], r["obs"])
    adv, ret = gae(r["reward"], values, vnet.apply(state["value"], r["next_obs"]),
                   r["terminated"], r["truncated"], cfg.gamma, cfg.gae_lambda)
    obs, act = r["obs"].reshape(T * E, O), r["action"].reshape(T * E, 2)
    adv, ret, values = adv.reshape(-1), ret.reshape(-1), values.reshape(-1)

    def loss(params):
        d = pol.dist(params["policy"], obs)
        pg = policy_gradient_loss(pol.log_prob(d, act), adv)
        vf = 0.5 * jnp.mean((vnet.apply(params["value"], obs) - ret) ** 2)
        return pg + cfg.value_coef * vf - cfg.entropy_coef * pol.entropy(d).mean()

    g = jax.grad(loss)({"policy": state["policy"], "value": state["value"]})
    norm = float(jnp.sqrt(sum(jnp.vdot(x, x) for x in jax.tree.leaves(g))))
    np.testing.assert_allclose(float(m["grad_norm"]), norm, rtol=1e-4)
    # Adam's first step is −lr · g / (|g| + ε) elementwise (bias-corrected moments).
    step = np.asarray(new_state["policy"] - state["policy"])
    gp = np.asarray(g["policy"])
    np.testing.assert_allclose(step, -cfg.lr * gp / (np.abs(gp) + cfg.adam_eps), rtol=1e-3,
                               atol=1e-8)


def test_code_level_switches_follow_the_master_flag_unless_set():
    on, off = PPOConfig(), PPOConfig(code_level_optimizations=False)
    names = ("orthogonal_init", "obs_normalization", "reward_scaling", "advantage_normalization",
             "lr_annealing", "gradient_clipping", "value_clipping")
    assert all(on.on(n) for n in names) and not any(off.on(n) for n in names)
    mixed = PPOConfig(code_level_optimizations=False, obs_normalization=True)
    assert mixed.on("obs_normalization") and not mixed.on("reward_scaling")
    # A2C keeps its own default: gradient clipping on, the PPO details off.
    assert A2CConfig().on("gradient_clipping") and not A2CConfig().on("obs_normalization")


def test_orthogonal_init_gives_orthogonal_hidden_kernels():
    agent, _ = build("ppo", CONT, policy_hidden=(16, 16))
    tree = agent.policy.net.tree(agent.init(jax.random.key(0))["policy"])
    k = np.asarray(tree["params"]["MLP_0"]["Dense_1"]["kernel"])  # 16 x 16, gain √2
    np.testing.assert_allclose(k.T @ k, 2.0 * np.eye(16), atol=1e-4)
    out = np.asarray(tree["params"]["MLP_0"]["Dense_2"]["kernel"])  # 16 x 2, gain 0.01
    np.testing.assert_allclose(out.T @ out, 1e-4 * np.eye(2), atol=1e-8)
    plain, _ = build("ppo", CONT, policy_hidden=(16, 16), orthogonal_init=False)
    k2 = np.asarray(plain.policy.net.tree(plain.init(jax.random.key(0))["policy"])[
        "params"]["MLP_0"]["Dense_1"]["kernel"])
    assert np.abs(k2.T @ k2 - 2.0 * np.eye(16)).max() > 0.1


@pytest.mark.parametrize("cls,changes,needle", [
    (PPOConfig, {"clip_eps": 0.0}, "clip_eps must lie in (0, 1)"),
    (PPOConfig, {"clip_eps": 1.0}, "clip_eps must lie in (0, 1)"),
    (PPOConfig, {"gae_lambda": 1.5}, "gae_lambda must lie in [0, 1]"),
    (PPOConfig, {"gamma": 1.0}, "gamma must lie in [0, 1)"),
    (PPOConfig, {"lr": -1e-3}, "lr must lie in (0, inf)"),
    (PPOConfig, {"minibatch_size": 100}, "minibatch_size (100) must divide"),
    (PPOConfig, {"objective": "trust"}, "objective must be one of"),
    (PPOConfig, {"obs_normalization": "yes"}, "obs_normalization must be true, false or null"),
    (TRPOConfig, {"max_kl": 0.0}, "max_kl must lie in (0, inf)"),
    (TRPOConfig, {"backtrack_decay": 1.0}, "backtrack_decay must lie in (0, 1)"),
    (ReinforceConfig, {"value_minibatch_size": 7}, "value_minibatch_size (7) must divide"),
])
def test_invalid_hyperparameters_name_the_field_and_range(cls, changes, needle):
    with pytest.raises(ValueError) as e:
        cls(**changes)
    assert needle in str(e.value)


def test_reinforce_episode_masks_and_returns_match_a_python_loop():
    rng = np.random.default_rng(0)
    done = rng.random((40, 3)) < 0.15
    start = np.zeros((40, 3), bool)
    start[1:] = done[:-1]
    start[0] = [True, False, True]   # column 1's first episode began before the rollout
    g = rng.normal(size=(40, 3)).astype(np.float32)  # the rollouts' dtype: copied exactly
    started, finished = map(np.asarray, episode_masks(jnp.asarray(start), jnp.asarray(done)))
    g0 = np.asarray(episode_returns(jnp.asarray(g), jnp.asarray(start)))
    for b in range(3):
        s_flag, first = False, None
        for t in range(40):
            if start[t, b]:
                s_flag, first = True, g[t, b]
            assert started[t, b] == s_flag
            if s_flag:
                assert g0[t, b] == first
            assert finished[t, b] == done[t:, b].any()
            if done[t, b]:
                s_flag = False
