"""PPO's composite loss through its own update, against a hand computation.

One epoch of two minibatches with a large learning rate, so that at the second minibatch
θ ≠ θ_old and both the ratio clipping and the value clipping are active. Everything the
update does after drawing its minibatch order is recomputed here from the formulas
(PPO paper eqs. 7 and 9, baselines' value clipping, per-minibatch advantage normalisation,
global-norm clipping, Adam), not by calling the library's loss functions.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from pglab.agents import ALGORITHMS
from pglab.agents.onpolicy import ActionSpec, value_net
from pglab.losses import gae

T, E, O = 32, 2, 4
N = T * E
CONT = ActionSpec(False, 2)


def rollout(seed):
    rng = np.random.default_rng(seed)
    done = rng.random((T, E)) < 0.08
    term = done & (rng.random((T, E)) < 0.5)
    return {"obs": jnp.asarray(rng.normal(size=(T, E, O)), jnp.float32),
            "action": jnp.asarray(rng.normal(size=(T, E, 2)), jnp.float32),
            "reward": jnp.asarray(rng.normal(size=(T, E)), jnp.float32),
            "next_obs": jnp.asarray(rng.normal(size=(T, E, O)), jnp.float32),
            "terminated": jnp.asarray(term), "truncated": jnp.asarray(done & ~term)}


def hand_loss(pol, vnet, cfg, params, mb, normalise=True):
    """L = −mean(min(r Â, clip(r) Â)) + c_v · ½ mean(max((V−R)², (V_old + clip(V−V_old) − R)²))
    − c_e · mean entropy, Â normalised over this minibatch; returns (L, its parts)."""
    d = pol.dist(params["policy"], mb["obs"])
    ratio = jnp.exp(pol.log_prob(d, mb["action"]) - mb["old_log_prob"])
    adv = (mb["adv"] - mb["adv"].mean()) / (mb["adv"].std() + 1e-8) if normalise else mb["adv"]
    eps = cfg.clip_eps
    pg = -jnp.mean(jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - eps, 1 + eps) * adv))
    v = vnet.apply(params["value"], mb["obs"])
    v_clipped = mb["old_value"] + jnp.clip(v - mb["old_value"], -eps, eps)
    vf = 0.5 * jnp.mean(jnp.maximum((v - mb["ret"]) ** 2, (v_clipped - mb["ret"]) ** 2))
    ent = pol.entropy(d).mean()
    return pg + cfg.value_coef * vf - cfg.entropy_coef * ent, (pg, vf, ent, ratio, v)


def test_ppo_update_is_the_composite_loss_minimised_by_clipped_adam():
    cfg = dataclasses.replace(
        ALGORITHMS["ppo"].default_config(), n_steps=T, n_envs=E, policy_hidden=(8,),
        value_hidden=(8,), epochs=1, minibatch_size=N // 2, lr=0.05, entropy_coef=0.01,
        obs_normalization=False, reward_scaling=False)
    assert cfg.on("advantage_normalization") and cfg.on("value_clipping")
    assert cfg.on("gradient_clipping")
    agent = ALGORITHMS["ppo"].make(cfg, O, CONT)
    pol, vnet = agent.policy, value_net(cfg, O)
    state = agent.init(jax.random.key(5))
    r = rollout(11)
    new_state, m = jax.jit(agent.update)(state, r, jnp.float32(1.0))

    # The old quantities, from θ_old.
    flat = lambda x: x.reshape((N,) + x.shape[2:])
    values = vnet.apply(state["value"], r["obs"])
    adv, ret = gae(r["reward"], values, vnet.apply(state["value"], r["next_obs"]),
                   r["terminated"], r["truncated"], cfg.gamma, cfg.gae_lambda)
    obs, act = flat(r["obs"]), flat(r["action"])
    batch = {"obs": obs, "action": act, "adv": flat(adv), "ret": flat(ret),
             "old_value": flat(values),
             "old_log_prob": pol.log_prob(pol.dist(state["policy"], obs), act)}
    # The minibatch order the update draws: one permutation per epoch from its key.
    _, k_epochs = jax.random.split(state["key"])
    perm = np.asarray(jax.random.permutation(jax.random.split(k_epochs, 1)[0], N))
    mbs = [{k: v[perm[i * N // 2:(i + 1) * N // 2]] for k, v in batch.items()}
           for i in range(2)]

    params = {"policy": state["policy"], "value": state["value"]}
    b1, b2, adam_eps, lr = 0.9, 0.999, cfg.adam_eps, cfg.lr
    mom = jax.tree.map(jnp.zeros_like, params)
    sec = jax.tree.map(jnp.zeros_like, params)
    parts, norms, before = [], [], []
    for t, mb in enumerate(mbs, start=1):
        before.append(params)
        (loss, part), g = jax.value_and_grad(
            lambda p: hand_loss(pol, vnet, cfg, p, mb), has_aux=True)(params)
        norm = jnp.sqrt(sum(jnp.vdot(x, x) for x in jax.tree.leaves(g)))
        g = jax.tree.map(lambda x: x * jnp.minimum(1.0, cfg.max_grad_norm / norm), g)
        mom = jax.tree.map(lambda a, x: b1 * a + (1 - b1) * x, mom, g)
        sec = jax.tree.map(lambda a, x: b2 * a + (1 - b2) * x * x, sec, g)
        params = jax.tree.map(
            lambda p, a, s: p - lr * (a / (1 - b1 ** t)) / (jnp.sqrt(s / (1 - b2 ** t))
                                                            + adam_eps), params, mom, sec)
        parts.append(part)
        norms.append(norm)

    # The second minibatch exercises every branch: some ratios and some values clipped.
    _, _, _, ratio, v = parts[1]
    clipped = np.abs(np.asarray(ratio) - 1) > cfg.clip_eps
    moved = np.abs(np.asarray(v - mbs[1]["old_value"])) > cfg.clip_eps
    assert 0 < clipped.mean() < 1 and 0 < moved.mean() < 1, (clipped.mean(), moved.mean())

    mean = lambda i: float(np.mean([p[i] for p in parts]))
    np.testing.assert_allclose(float(m["policy_loss"]), mean(0), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(float(m["value_loss"]), mean(1), rtol=1e-4)
    np.testing.assert_allclose(float(m["entropy"]), mean(2), rtol=1e-5)
    np.testing.assert_allclose(float(m["grad_norm"]), float(np.mean(norms)), rtol=1e-4)
    np.testing.assert_allclose(float(m["clip_fraction"]), (0 + clipped.mean()) / 2, atol=1e-6)
    for name in ("policy", "value"):
        np.testing.assert_allclose(np.asarray(new_state[name]), np.asarray(params[name]),
                                   rtol=2e-4, atol=2e-6)

    # The check discriminates: normalising Â over the whole batch instead gives another loss.
    whole = dict(mbs[1], adv=(mbs[1]["adv"] - batch["adv"].mean()) / batch["adv"].std())
    other = float(hand_loss(pol, vnet, cfg, before[1], whole, normalise=False)[1][0])
    assert abs(other - float(parts[1][0])) > 1e-3
