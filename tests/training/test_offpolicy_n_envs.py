"""Several envs per off-policy seed (`LoopConfig.n_envs`): every transition stored in
sub-env order, truncation bootstrapped from the real last observation, exact resume of
vmapped seeds, and one-env checkpoints from before the field still resume."""

import csv
import dataclasses
import json
from pathlib import Path

import jax
import numpy as np
import pytest

from pglab.agents import agent_config
from pglab.data import ReplayBuffer
from pglab.envs import make_env
from pglab.training.checkpoint import latest_checkpoint, load_pytree
from pglab.training.offpolicy import Lane, programs, train
from pglab.training.spec import LoopConfig, RunSpec

TINY = dict(actor_hidden=(16, 16), critic_hidden=(16, 16), batch_size=32, exploration="ou")
# 4 envs × 60 vector steps; episodes of 50 steps end (truncated) inside the run, and the
# checkpoint at 120 falls mid-episode. First update: the vector step holding transition 60.
LOOP = LoopConfig(steps=240, n_envs=4, gradient_steps=2, learning_starts=60, eval_every=120,
                  eval_episodes=1, max_episode_steps=50, log_every=120, buffer_size=1000)


def spec(out, seeds, loop=LOOP):
    cfg = dataclasses.replace(agent_config("td3"), **TINY)
    return RunSpec(algo="td3", env_id="Pendulum-v1", seeds=tuple(seeds), out=out, agent=cfg,
                   loop=loop)


def rows(path, drop=("wall_time", "steps_per_second")):
    with open(path) as f:
        return [{k: v for k, v in r.items() if k not in drop} for r in csv.DictReader(f)]


def final(run_dir, s):
    progs = programs(s.algo, s.agent, 3, 1)
    # two seeds: the init the runs compiled
    template = progs.typed(jax.tree_util.tree_map(lambda x: x[0], progs.init_states([0, 1])))
    step, ckpt = latest_checkpoint(Path(run_dir) / "checkpoints")
    state, _ = load_pytree(template, ckpt / "agent.npz")
    host = json.loads((ckpt / "loop.json").read_text())
    return step, state, ReplayBuffer.load(ckpt / "replay.npz"), host


def leaves(state):
    return [np.asarray(jax.random.key_data(x) if jax.dtypes.issubdtype(
        x.dtype, jax.dtypes.prng_key) else x) for x in jax.tree_util.tree_leaves(state)]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Seeds 3 and 5 vmapped (OUT/seed=S), and the same stopped at 120 and resumed."""
    root = tmp_path_factory.mktemp("n_envs")
    full = spec(root / "full", [3, 5])
    train(full, quiet=True)
    part = spec(root / "part", [3, 5], dataclasses.replace(LOOP, steps=120))
    train(part, quiet=True)
    train(dataclasses.replace(part, loop=LOOP), quiet=True)
    return full, root


def test_every_transition_is_stored_in_sub_env_order(runs):
    full, root = runs
    run = root / "full" / "seed=5"
    step, _, buf, host = final(run, full)
    assert step == 240 and len(buf) == 240   # env steps: 4 transitions per vector step
    # Vector steps 15..59 train (15 holds transitions 60-63), 2 updates each.
    assert host["update_count"] == 2 * 45
    assert [r["step"] for r in rows(run / "eval.csv")] == ["0", "120", "240"]
    assert json.loads((run / "config.json").read_text())["loop"]["n_envs"] == 4
    # Row 4k + i is sub-env i's k-th step: its next_obs is the obs of row 4(k + 1) + i
    # while the episode goes on.
    obs, next_obs = buf.obs[:240], buf.next_obs[:240]
    cont = ~(buf.terminated | buf.truncated)[:236]
    np.testing.assert_array_equal(next_obs[:236][cont], obs[4:][cont])
    assert not np.array_equal(obs[0::4], obs[1::4])   # sub-envs seeded 5, 6, ...


def test_a_truncated_transition_keeps_the_real_last_observation(runs):
    """Sub-env 2 replayed alone (make_env(seed + 2), the stored actions) reproduces every
    stored transition, the truncated one's next_obs included, then the reset observation."""
    full, root = runs
    _, _, buf, _ = final(root / "full" / "seed=5", full)
    rows_2 = np.arange(2, 240, 4)
    assert buf.truncated[rows_2[49]] and not buf.truncated[rows_2[:49]].any()
    assert not buf.terminated.any()
    env = make_env("Pendulum-v1", 7, max_episode_steps=50)
    obs, _ = env.reset(seed=7)
    for k, r in enumerate(rows_2[:50]):
        np.testing.assert_array_equal(buf.obs[r], obs)
        action = (-2.0 + (buf.action[r].astype(np.float64) + 1.0) * 2.0).astype(np.float32)
        obs, reward, terminated, truncated, _ = env.step(action)
        np.testing.assert_array_equal(buf.next_obs[r], obs)
        assert buf.reward[r] == np.float32(reward) and truncated == (k == 49)
    assert not np.array_equal(buf.obs[rows_2[50]], obs)   # the next episode's first


def test_resume_of_vmapped_seeds_with_several_envs_is_bit_identical(runs):
    full, root = runs
    for seed in (3, 5):
        a_dir, b_dir = root / "full" / f"seed={seed}", root / "part" / f"seed={seed}"
        _, a, buf_a, host_a = final(a_dir, full)
        _, b, buf_b, host_b = final(b_dir, full)
        for x, y in zip(leaves(a), leaves(b)):
            np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(buf_a.next_obs[:240], buf_b.next_obs[:240])
        assert host_a["noise"] == host_b["noise"] and len(host_a["env_states"]) == 4
        for log in ("eval.csv", "train.csv"):
            assert rows(a_dir / log) == rows(b_dir / log)
    # the two seeds really differ
    assert rows(root / "full" / "seed=3" / "eval.csv") != rows(root / "full" / "seed=5" /
                                                               "eval.csv")


def test_a_one_env_checkpoint_from_before_n_envs_resumes(tmp_path):
    """One-env runs keep their config.json (no n_envs) and read the old unbatched host
    state (obs [obs_dim], the single env's env_state and noise): the restored lane steps on
    exactly as the saved one."""
    s = spec(tmp_path, [0], dataclasses.replace(LOOP, n_envs=1))
    assert "n_envs" not in s.config_json(0)["loop"]
    agent = programs(s.algo, s.agent, 3, 1).agent
    lane = Lane(s, 0, tmp_path, agent)
    for _ in range(30):
        lane.step(lane.random_actions().astype(np.float32))
    new = lane.host_state()
    old = {**{k: v for k, v in new.items() if k != "env_states"}, "obs": new["obs"][0],
           "env_state": new["env_states"][0], "noise": new["noise"][0]}
    lanes = [Lane(s, 0, tmp_path, agent) for _ in range(2)]
    for again, d in zip(lanes, (new, old)):
        again.load_host_state(json.loads(json.dumps(d)), 30)
    for _ in range(30):   # past the end of the episode at 50
        action = lane.random_actions().astype(np.float32)
        done = [x.step(action) for x in [lane, *lanes]]
        assert done[0] == done[1] == done[2]
        np.testing.assert_array_equal(lane.obs, lanes[0].obs)
        np.testing.assert_array_equal(lane.obs, lanes[1].obs)
        assert lane.noise.sample().tolist() == lanes[0].noise.sample().tolist() == \
            lanes[1].noise.sample().tolist()
    assert lane.episodes == lanes[0].episodes == lanes[1].episodes == 1
    for x in [lane, *lanes]:
        x.close()


@pytest.mark.parametrize("field", ["n_envs", "gradient_steps"])
def test_n_envs_and_gradient_steps_must_be_positive(field):
    with pytest.raises(ValueError, match=field):
        LoopConfig(**{field: 0})
