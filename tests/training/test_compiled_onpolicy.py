"""The compiled on-policy loop against the host loop on the same functional env.

One compiled program (two seeds vmapped) serves every test here: compiles are the cost.
With observation normalisation and reward scaling off (their moments are float32 in the
compiled loop, float64 in the host loop) and a float32 env, the compiled loop reproduces
the host loop: the same transitions, the same episodes and evaluations, and the update's
metrics to float32 rounding.
"""

import csv
import dataclasses
import json
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pglab

from pglab.agents import agent_config
from pglab.envs import make_env, policy_spec
from pglab.training import train
from pglab.training import onpolicy
from pglab.training.checkpoint import list_checkpoints
from pglab.training.compiled import chunk_schedule, compiled_programs, uses_compiled_loop
from pglab.training.spec import OnPolicyLoopConfig, RunSpec, run_dirs

ENV = "jax:phys2d/CartPole-v1"
# A2C: the loop is the same for every on-policy agent (it calls the agent's own update), and
# A2C's update is the cheapest to compile. PPO runs it in benchmarks/compiled_speed.py.
ALGO = "a2c"
# 15-step episodes: the rollouts hold both terminations and truncations.
LOOP = OnPolicyLoopConfig(steps=128, eval_every=64, eval_episodes=2, max_episode_steps=15)
AGENT = dataclasses.replace(agent_config(ALGO), policy_hidden=(8,), value_hidden=(8,),
                            n_steps=16, n_envs=2, obs_normalization=False,
                            reward_scaling=False)
SEEDS = (0, 1)


def spec(out, seeds=SEEDS, **loop):
    return RunSpec(algo=ALGO, env_id=ENV, seeds=tuple(seeds), out=out, agent=AGENT,
                   loop=dataclasses.replace(LOOP, **loop), cpu="none", seed_dirs=True)


def rows(path, drop=("wall_time", "steps_per_second")):
    with open(path) as f:
        return [{k: v for k, v in r.items() if k not in drop} for r in csv.DictReader(f)]


@pytest.fixture(scope="module")
def compiled_run(tmp_path_factory):
    """Both seeds trained together by `pglab.training.train` (which picks the compiled loop
    for a jax: id)."""
    s = spec(tmp_path_factory.mktemp("compiled"))
    assert uses_compiled_loop(s)
    train(s, quiet=True)
    return s


@pytest.fixture(scope="module")
def host_runs(tmp_path_factory):
    """Each seed trained alone by the host loop, on the functional env's host view."""
    out = tmp_path_factory.mktemp("host")
    specs = [spec(out, [s]) for s in SEEDS]
    for s in specs:
        onpolicy.train(s, quiet=True)
    return specs


def test_collects_the_host_loops_transitions(tmp_path):
    """The first rollout (the initial policy) of each seed, compiled and vmapped, equals
    the host loop's: observations, actions, rewards, true next observations, flags."""
    progs = compiled_programs(ALGO, AGENT, ENV, LOOP.max_episode_steps,
                              2, LOOP.eval_episodes)
    states, carries = progs.init_states(SEEDS)
    fractions = jnp.ones(progs.max_chunk, jnp.float32)
    *_, rollout = jax.device_get(progs.chunk(states, carries, fractions, jnp.int32(1)))
    pspec = policy_spec(make_env(ENV), ALGO.upper())
    for i, seed in enumerate(SEEDS):
        s = spec(tmp_path / str(seed), [seed])
        group = onpolicy.OnPolicyGroup([(s, seed, run_dirs(s)[0])], 0, pspec, None)
        group.collect()
        for k, v in group.bufs.items():
            np.testing.assert_array_equal(rollout[k][i], v[0], err_msg=k)
            assert rollout[k][i].dtype == v.dtype, k
        for lane in group.lanes:
            lane.close()
    assert rollout["terminated"].any() and rollout["truncated"].any()


def test_learning_curves_equal_the_host_loops(compiled_run, host_runs):
    """Two seeds vmapped in one compiled program give each seed's single-seed host run:
    the same episodes and evaluations exactly, the update's metrics to the rounding of
    XLA's fusion of the update into the larger program (a few float32 ulps)."""
    exact = ("step", "iteration", "episodes", "episode_return_mean", "episode_length_mean",
             "lr", "kl_beta")
    for seed, host in zip(SEEDS, host_runs):
        got = rows(compiled_run.out / f"seed={seed}" / "train.csv")
        want = rows(run_dirs(host)[0] / "train.csv")
        assert [{k: r[k] for k in exact} for r in got] == \
            [{k: r[k] for k in exact} for r in want]
        for k in set(want[0]) - set(exact):
            np.testing.assert_allclose([float(r[k] or "nan") for r in got],
                                       [float(r[k] or "nan") for r in want],
                                       rtol=1e-4, atol=1e-6, err_msg=k)
        assert rows(compiled_run.out / f"seed={seed}" / "eval.csv") == \
            rows(run_dirs(host)[0] / "eval.csv")
        done = json.loads((compiled_run.out / f"seed={seed}" / "done.json").read_text())
        assert done["step"] == LOOP.steps and done["evaluations"] == 3
    a, b = (rows(compiled_run.out / f"seed={s}" / "train.csv") for s in SEEDS)
    assert a[-1]["value_loss"] != b[-1]["value_loss"]   # the seeds differ
    # A compiled run's directory serves load_policy as a host run's does (same files).
    policy = pglab.load_policy(compiled_run.out / "seed=1")
    host_policy = pglab.load_policy(run_dirs(host_runs[1])[0])
    obs = np.random.default_rng(0).normal(size=(16, 4)).astype(np.float32)
    np.testing.assert_array_equal(policy(obs), host_policy(obs))


def test_resume_mid_run_is_bit_identical(compiled_run, tmp_path):
    """A run that lost its last checkpoint and done.json (killed after the one at 64)
    continues from the env carry and agent state to the same files."""
    cut = tmp_path / "cut"
    shutil.copytree(compiled_run.out, cut)
    for seed in SEEDS:
        d = cut / f"seed={seed}"
        (d / "done.json").unlink()
        ckpts = dict(list_checkpoints(d / "checkpoints"))
        assert sorted(ckpts) == [64, 128]
        shutil.rmtree(ckpts[128])
        host = json.loads((ckpts[64] / "loop.json").read_text())
        assert host["loop"] == "compiled" and set(host["obs_norm"]) == {"mean", "var",
                                                                          "count"}
    train(dataclasses.replace(compiled_run, out=cut), quiet=True)
    for seed in SEEDS:
        for name in ("train.csv", "eval.csv"):
            assert rows(cut / f"seed={seed}" / name) == \
                rows(compiled_run.out / f"seed={seed}" / name)
        for f in ("agent.npz", "env.npz"):
            a = np.load(cut / f"seed={seed}" / "checkpoints" / "step_000000128" / f)
            b = np.load(compiled_run.out / f"seed={seed}" / "checkpoints" / "step_000000128" / f)
            for k in b.files:
                if k != "header":
                    np.testing.assert_array_equal(a[k], b[k], err_msg=f"{f} {k}")


def test_chunks_end_where_the_host_loop_evaluates_or_checkpoints():
    # 32-step rollouts, evaluations every 64, checkpoints every 96: rollouts 1, 2, 3, the last
    loop = dataclasses.replace(LOOP, checkpoint_every=96)
    assert chunk_schedule(6, 32, loop) == [1, 2, 3, 5]
    assert chunk_schedule(1, 32, loop) == [0]


def test_a_callback_stops_one_seed_after_any_rollout(compiled_run, tmp_path):
    """With callbacks the chunks are one rollout long (the same program), so a seed
    stopped by a train.csv row finishes at that row's step, checkpointed, as in the host
    loop, while the other seed trains on unchanged."""
    def stop_seed_0(event):
        return event["kind"] == "log" and event["run"].seed == 0 and event["step"] == 32

    s = dataclasses.replace(compiled_run, out=tmp_path / "cb", callbacks=(stop_seed_0,))
    train(s, quiet=True)
    d0, d1 = (tmp_path / "cb" / f"seed={seed}" for seed in SEEDS)
    assert [r["step"] for r in rows(d0 / "train.csv")] == ["32"]
    assert json.loads((d0 / "done.json").read_text())["stopped_early"] is True
    assert [st for st, _ in list_checkpoints(d0 / "checkpoints")] == [32]
    assert rows(d1 / "train.csv") == rows(compiled_run.out / "seed=1" / "train.csv")


def test_only_on_policy_algorithms_on_jax_ids_take_the_compiled_loop():
    from pglab.training import compiled, offpolicy
    from pglab.training.loops import loop_train

    def pick(algo, env):
        return loop_train(RunSpec(algo=algo, env_id=env, seeds=(0,), out="unused"))

    assert pick("ppo", ENV) is compiled.train and pick("trpo", ENV) is compiled.train
    assert pick("ppo", "CartPole-v1") is onpolicy.train
    assert pick("td3", "jax:phys2d/Pendulum-v0") is offpolicy.train
