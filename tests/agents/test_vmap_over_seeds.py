"""Seeds are a batch axis: one update of every deep agent vmapped over seeds equals the
per-seed update on identical inputs, in float32 (the loops rely on this)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pglab.agents import ALGORITHMS
from pglab.agents.onpolicy import ActionSpec

OBS, ACT, B, T, E = 3, 2, 16, 16, 2
OFF = ("ddpg", "td3", "td3-ald", "sac")
ON = ("reinforce", "a2c", "npg", "trpo", "ppo", "ppo-kl")


def _leaves_close(a, b, rtol=1e-6):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        if jnp.issubdtype(x.dtype, jax.dtypes.prng_key):
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        x, y = np.asarray(x), np.asarray(y)
        if np.issubdtype(x.dtype, np.floating):
            assert x.dtype == np.float32
            scale = max(float(np.max(np.abs(y))), 1e-6)
            np.testing.assert_allclose(x, y, rtol=rtol, atol=rtol * scale)
        else:
            np.testing.assert_array_equal(x, y)


def _off_batch(seed):
    r = np.random.default_rng(seed)
    return {"obs": jnp.asarray(r.standard_normal((B, OBS)), jnp.float32),
            "action": jnp.asarray(r.uniform(-1, 1, (B, ACT)), jnp.float32),
            "reward": jnp.asarray(r.standard_normal(B), jnp.float32),
            "next_obs": jnp.asarray(r.standard_normal((B, OBS)), jnp.float32),
            "terminated": jnp.asarray(r.random(B) < 0.3)}


def _rollout(seed):
    r = np.random.default_rng(seed)
    done = r.random((T, E)) < 0.1
    start = np.zeros((T, E), bool)
    start[0], start[1:] = True, done[:-1]
    return {"obs": jnp.asarray(r.standard_normal((T, E, OBS)), jnp.float32),
            "action": jnp.asarray(r.standard_normal((T, E, ACT)), jnp.float32),
            "reward": jnp.asarray(r.standard_normal((T, E)), jnp.float32),
            "next_obs": jnp.asarray(r.standard_normal((T, E, OBS)), jnp.float32),
            "terminated": jnp.asarray(done & (r.random((T, E)) < 0.5)),
            "truncated": jnp.zeros((T, E), bool), "episode_start": jnp.asarray(start)}


@pytest.mark.parametrize("algo", OFF + ON)
def test_vmapped_update_equals_per_seed_updates(algo):
    entry = ALGORITHMS[algo]
    cfg = entry.default_config()
    if entry.family == "off-policy":
        cfg = dataclasses.replace(cfg, actor_hidden=(8, 8), critic_hidden=(8, 8),
                                  batch_size=B)
        agent = entry.make(cfg, OBS, ACT)
        inputs = [_off_batch(s) for s in (0, 1)]
        extra = (True,)      # an actor step: every part of the update runs

        def update(state, x):
            return agent.update(state, x, *extra)
    else:
        mb = {f: T * E // 2 for f in ("minibatch_size", "value_minibatch_size")
              if hasattr(cfg, f)}
        cfg = dataclasses.replace(cfg, n_steps=T, n_envs=E, policy_hidden=(8,),
                                  value_hidden=(8,), **mb)
        agent = entry.make(cfg, OBS, ActionSpec(False, ACT))
        inputs = [_rollout(s) for s in (0, 1)]

        def update(state, x):
            return agent.update(state, x, jnp.float32(1.0))
    states = [agent.init(jax.random.key(s)) for s in (3, 4)]
    single = [jax.jit(update)(s, x) for s, x in zip(states, inputs)]
    stack = lambda *xs: jax.tree_util.tree_map(lambda *v: jnp.stack(v), *xs)  # noqa: E731
    batched = jax.jit(jax.vmap(update))(stack(*states), stack(*inputs))
    for i, (s_state, s_metrics) in enumerate(single):
        b_state, b_metrics = jax.tree_util.tree_map(lambda v: v[i], batched)
        _leaves_close(b_state, s_state)
        # Metrics are reductions (losses, norms): batched and unbatched kernels sum in another
        # order, a few ulps of the summands.
        _leaves_close({k: b_metrics[k] for k in s_metrics}, s_metrics, rtol=1e-4)
