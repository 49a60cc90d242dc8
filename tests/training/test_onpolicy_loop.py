"""The on-policy loop: multi-seed = single-seed, exact resume, run directories, bad input."""

import csv
import dataclasses
import json
import os
import signal
import subprocess
import sys
import time

import gymnasium
import numpy as np
import pytest

from pglab.agents import agent_config
from pglab.cli import main
from pglab.training import train
from pglab.training.checkpoint import latest_checkpoint, list_checkpoints
from pglab.training.spec import OnPolicyLoopConfig, RunSpec, TrainingDiverged
from pglab.training.rundir import EVAL_COLUMNS, ONPOLICY_TRAIN_COLUMNS

TINY = dict(policy_hidden=(16,), value_hidden=(16,), n_steps=64, n_envs=2)
LOOP = OnPolicyLoopConfig(steps=512, eval_every=256, eval_episodes=2, max_episode_steps=50)


def spec(out, seeds, algo="ppo", env="Pendulum-v1", loop=LOOP, **agent):
    cfg = dataclasses.replace(agent_config(algo), **{**TINY, **agent})
    for name in ("minibatch_size", "value_minibatch_size"):
        if hasattr(cfg, name) and name not in agent:
            cfg = dataclasses.replace(cfg, **{name: 32})
    return RunSpec(algo=algo, env_id=env, seeds=tuple(seeds), out=out, agent=cfg, loop=loop)


def read_csv(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def strip(rows, drop=("wall_time", "steps_per_second")):
    return [{k: v for k, v in r.items() if k not in drop} for r in rows]


@pytest.mark.parametrize("algo,env", [("ppo", "Pendulum-v1"), ("trpo", "CartPole-v1")])
def test_multi_seed_equals_single_seed(tmp_path, algo, env):
    joint = spec(tmp_path / "joint", [3, 5], algo, env)
    train(joint, quiet=True)
    alone = spec(tmp_path / "alone", [5], algo, env)
    train(alone, quiet=True)
    a = read_csv(tmp_path / "joint" / "seed=5" / "eval.csv")
    b = read_csv(tmp_path / "alone" / "eval.csv")
    assert [r["step"] for r in a] == [r["step"] for r in b] == ["0", "256", "512"]
    ra = [float(r["return_mean"]) for r in a]
    rb = [float(r["return_mean"]) for r in b]
    assert ra[0] == rb[0]
    np.testing.assert_allclose(ra, rb, rtol=1e-3)
    ta, tb = read_csv(tmp_path / "joint" / "seed=5" / "train.csv"), \
        read_csv(tmp_path / "alone" / "train.csv")
    assert [r["episodes"] for r in ta] == [r["episodes"] for r in tb]
    for key in ("episode_return_mean", "value_loss"):
        np.testing.assert_allclose([float(r[key]) for r in ta], [float(r[key]) for r in tb],
                                   rtol=1e-3)
    c = read_csv(tmp_path / "joint" / "seed=3" / "train.csv")
    assert c[-1]["value_loss"] != ta[-1]["value_loss"]


@pytest.mark.parametrize("algo", ["ppo", "reinforce"])
def test_resume_from_a_mid_run_checkpoint_continues_exactly(tmp_path, algo):
    """A run that lost its last checkpoint (killed after the one at 256) and is rerun gives
    the same files as a run that never stopped: mid-episode env snapshots, normalisers,
    keys and the learning-rate schedule all survive."""
    loop = dataclasses.replace(LOOP, vectorization="sync", checkpoint_every=128)
    full = spec(tmp_path / "full", [0], algo, loop=loop)
    train(full, quiet=True)
    cut = dataclasses.replace(full, out=tmp_path / "cut")
    train(cut, quiet=True)
    (tmp_path / "cut" / "done.json").unlink()
    steps = [s for s, _ in list_checkpoints(tmp_path / "cut" / "checkpoints")]
    assert steps == [384, 512]
    import shutil
    shutil.rmtree(tmp_path / "cut" / "checkpoints" / "step_000000512")
    # The rows written after 384 are still on disk, as after a kill; the rerun drops them.
    train(cut, quiet=True)
    for name in ("eval.csv", "train.csv"):
        assert strip(read_csv(tmp_path / "full" / name)) == \
            strip(read_csv(tmp_path / "cut" / name))
    a = np.load(tmp_path / "full" / "checkpoints" / "step_000000512" / "agent.npz")
    b = np.load(tmp_path / "cut" / "checkpoints" / "step_000000512" / "agent.npz")
    for k in a.files:
        if k != "header":
            np.testing.assert_array_equal(a[k], b[k])


def test_a_run_killed_before_its_first_checkpoint_starts_over_without_duplicate_rows(tmp_path):
    loop = dataclasses.replace(LOOP, steps=256, eval_every=128)
    s = spec(tmp_path / "run", [0], "ppo", "CartPole-v1", loop=loop)
    train(s, quiet=True)
    before = {n: strip(read_csv(tmp_path / "run" / n)) for n in ("eval.csv", "train.csv")}
    import shutil
    (tmp_path / "run" / "done.json").unlink()
    shutil.rmtree(tmp_path / "run" / "checkpoints")  # killed before any checkpoint landed
    train(s, quiet=True)
    assert {n: strip(read_csv(tmp_path / "run" / n)) for n in before} == before


def test_run_directory_layout_and_rerun_is_a_no_op(tmp_path):
    s = spec(tmp_path / "run", [0], "a2c", "CartPole-v1", n_steps=8,
             loop=dataclasses.replace(LOOP, steps=160, eval_every=80))
    train(s, quiet=True)
    run = tmp_path / "run"
    assert list(read_csv(run / "eval.csv")[0]) == list(EVAL_COLUMNS)
    assert list(read_csv(run / "train.csv")[0]) == list(ONPOLICY_TRAIN_COLUMNS)
    assert [r["step"] for r in read_csv(run / "eval.csv")] == ["0", "80", "160"]
    assert len(read_csv(run / "train.csv")) == 10  # one row per rollout of 16 steps
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["algo"] == "a2c" and cfg["agent"]["n_steps"] == 8 and "versions" in cfg
    assert json.loads((run / "done.json").read_text())["step"] == 160
    before = (run / "eval.csv").read_text()
    train(s, quiet=True)
    assert (run / "eval.csv").read_text() == before
    other = dataclasses.replace(s, agent=dataclasses.replace(s.agent, lr=1e-2))
    with pytest.raises(ValueError, match="different config.*lr"):
        train(other, quiet=True)


def test_async_vectorization_trains_and_resumes_with_fresh_episodes(tmp_path):
    """Async sub-envs cannot be snapshotted: a resume restarts their episodes, seeded
    deterministically. Rows before the checkpoint survive as they were, the episode count
    goes on from the checkpoint, and two copies resumed the same way agree exactly."""
    import shutil

    loop = dataclasses.replace(LOOP, vectorization="async", steps=256, eval_every=128)
    runs = []
    for name in ("one", "two"):
        s = spec(tmp_path / name, [0], "ppo", "CartPole-v1", loop=loop)
        train(s, quiet=True)
        before = read_csv(tmp_path / name / "train.csv")
        (tmp_path / name / "done.json").unlink()
        shutil.rmtree(tmp_path / name / "checkpoints" / "step_000000256")
        train(s, quiet=True)
        rows = read_csv(tmp_path / name / "train.csv")
        assert [r["step"] for r in rows] == ["128", "256"]
        assert rows[0] == before[0]
        assert int(rows[1]["episodes"]) > int(rows[0]["episodes"])
        runs.append((strip(rows), strip(read_csv(tmp_path / name / "eval.csv"))))
    assert runs[0] == runs[1]


def _cli(capsys, *args):
    code = main(list(args))
    return code, capsys.readouterr().err


class DictObsEnv(gymnasium.Env):
    # Nested: a one-level Dict of boxes is flattened (tests/envs/test_structured_obs.py).
    observation_space = gymnasium.spaces.Dict(
        {"x": gymnasium.spaces.Dict({"y": gymnasium.spaces.Box(-1, 1, (2,))})})
    action_space = gymnasium.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        return {"x": np.zeros(2, np.float32)}, {}

    def step(self, action):
        return {"x": np.zeros(2, np.float32)}, 0.0, True, False, {}


gymnasium.register("pglab-test/DictObs-v0", entry_point=DictObsEnv)


@pytest.mark.parametrize("args,needle", [
    (["--algo", "ppo", "--env", "pglab-test/DictObs-v0"], "needs a flat vector observation"),
    (["--algo", "trpo", "--env", "CartPole-v1", "--set", "max_kl=0"], "max_kl must lie in"),
    (["--algo", "ppo", "--env", "CartPole-v1", "--set", "clip_eps=1.5"], "clip_eps must lie in"),
    (["--algo", "ppo", "--env", "CartPole-v1", "--set", "gae_lambda=-0.1"],
     "gae_lambda must lie in [0, 1]"),
    (["--algo", "a2c", "--env", "CartPole-v1", "--set", "vectorization=threads"],
     "vectorization must be one of"),
    (["--algo", "ppo", "--env", "CartPol-v1"], "did you mean 'CartPole-v1'"),
])
def test_bad_input_is_one_message_and_no_directory(capsys, tmp_path, args, needle):
    out = tmp_path / "never"
    code, err = _cli(capsys, "train", "--out", str(out), "--quiet", *args)
    assert code == 2 and needle in " ".join(err.split()) and "Traceback" not in err
    assert not out.exists()


class NaNObsEnv(gymnasium.Env):
    """CartPole-shaped env whose observations turn NaN after 100 steps."""

    observation_space = gymnasium.spaces.Box(-1, 1, (4,), np.float32)
    action_space = gymnasium.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = getattr(self, "t", 0)
        return np.zeros(4, np.float32), {}

    def step(self, action):
        self.t += 1
        obs = np.full(4, np.nan if self.t > 100 else 0.0, np.float32)
        return obs, 1.0, False, self.t % 20 == 0, {}


gymnasium.register("pglab-test/NaNObs-v0", entry_point=NaNObsEnv)


def test_nan_stops_the_run_with_a_message_and_saves_nothing_diverged(tmp_path):
    s = spec(tmp_path / "nan", [0], "ppo", "pglab-test/NaNObs-v0",
             loop=dataclasses.replace(LOOP, eval_every=10_000))
    # Each of the 2 envs turns NaN after its 100th step: inside the second rollout (64 steps
    # per env), which ends at step 256.
    with pytest.raises(TrainingDiverged, match="became nan at step 256 for seed 0"):
        train(s, quiet=True)
    assert not (tmp_path / "nan" / "done.json").exists()
    assert latest_checkpoint(tmp_path / "nan" / "checkpoints") is None


def test_eval_command_reports_the_checkpoint_return(capsys, tmp_path):
    s = spec(tmp_path / "run", [0], "ppo", "CartPole-v1",
             loop=dataclasses.replace(LOOP, steps=128, eval_every=128))
    train(s, quiet=True)
    capsys.readouterr()
    assert main(["eval", str(tmp_path / "run"), "--episodes", "2", "--seed", "100",
                 "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    last = read_csv(tmp_path / "run" / "eval.csv")[-1]
    assert result["checkpoint_step"] == 128
    # Same seed, same deterministic policy and frozen normaliser: the loop's evaluation.
    assert result["return_mean"] == pytest.approx(float(last["return_mean"]))


@pytest.mark.slow
def test_sigkill_then_rerun_equals_an_uninterrupted_run(tmp_path):
    args = ["train", "--algo", "ppo", "--env", "Pendulum-v1", "--steps", "2048", "--quiet",
            "--set", "n_steps=128", "n_envs=2", "minibatch_size=64", "policy_hidden=[16]",
            "value_hidden=[16]", "eval_every=512", "eval_episodes=1", "max_episode_steps=100"]
    cmd = [sys.executable, "-m", "pglab.cli"]
    subprocess.run([*cmd, *args, "--out", str(tmp_path / "ref")], check=True)
    proc = subprocess.Popen([*cmd, *args, "--out", str(tmp_path / "run")])
    deadline = time.time() + 120
    while time.time() < deadline:
        found = latest_checkpoint(tmp_path / "run" / "checkpoints")
        if found and found[0] >= 512:
            break
        time.sleep(0.05)
    # Killed mid-run, with a checkpoint to resume from (not after the deadline, not done).
    assert found and found[0] >= 512 and proc.poll() is None, (found, proc.returncode)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (tmp_path / "run" / "done.json").exists()
    subprocess.run([*cmd, *args, "--out", str(tmp_path / "run")], check=True)
    for name in ("eval.csv", "train.csv"):
        assert strip(read_csv(tmp_path / "ref" / name)) == strip(read_csv(tmp_path / "run" / name))
