"""The off-policy loop: multi-seed = single-seed, exact resume, run directories, bad input."""

import csv
import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import gymnasium
import jax
import numpy as np
import pytest

from pglab.agents import agent_config
from pglab.cli import main
from pglab.training.checkpoint import latest_checkpoint, load_pytree
from pglab.training.offpolicy import programs, train
from pglab.training.spec import LoopConfig, RunSpec, TrainingDiverged
from pglab.training.rundir import EVAL_COLUMNS

TINY = dict(actor_hidden=(16, 16), critic_hidden=(16, 16), batch_size=32)
LOOP = LoopConfig(steps=400, learning_starts=100, eval_every=200, eval_episodes=1,
                  max_episode_steps=60, log_every=100)


def spec(out, seeds, algo="td3", loop=LOOP, **agent):
    cfg = agent_config(algo)
    import dataclasses
    cfg = dataclasses.replace(cfg, **{**TINY, **agent})
    return RunSpec(algo=algo, env_id="Pendulum-v1", seeds=tuple(seeds), out=out, agent=cfg,
                   loop=loop)


def read_csv(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def final_params(run_dir, s):
    progs = programs(s.algo, s.agent, 3, 1)
    template = progs.typed(jax.tree_util.tree_map(lambda x: x[0],
                                                  progs.init_states([0])))
    step, ckpt = latest_checkpoint(Path(run_dir) / "checkpoints")
    state, _ = load_pytree(template, ckpt / "agent.npz")
    return step, state


SHORT = LoopConfig(steps=250, learning_starts=100, eval_every=125, eval_episodes=1,
                   max_episode_steps=60, log_every=125)


@pytest.mark.parametrize("algo,extra,loop", [("td3", {}, LOOP),
                                             ("td3-ald", {"exploration": "param"}, SHORT),
                                             ("sac", {}, SHORT)])
def test_multi_seed_equals_single_seed(tmp_path, algo, extra, loop):
    """Seed 5 trained beside seed 3 in one vmapped update = seed 5 trained alone.

    Over longer runs the two drift apart like any chaotic system started from rounding
    differences (Langevin/RMSProp steps are nearly sign steps, which amplifies them most),
    so the Langevin and SAC cases are compared over 150 updates.
    """
    joint = spec(tmp_path / "joint", [3, 5], algo, loop=loop, **extra)
    train(joint, quiet=True)
    alone = spec(tmp_path / "alone", [5], algo, loop=loop, **extra)
    train(alone, quiet=True)
    a = read_csv(tmp_path / "joint" / "seed=5" / "eval.csv")
    b = read_csv(tmp_path / "alone" / "eval.csv")
    steps = [str(s) for s in range(0, loop.steps + 1, loop.eval_every)]
    assert [r["step"] for r in a] == [r["step"] for r in b] == steps
    # Batched and unbatched kernels round differently (~1e-7 per update, growing to ~1e-5
    # after 300 updates when fed identical batches); through the env feedback loop that
    # becomes a ~0.3% difference in returns after 300 updates, so the tolerance widens.
    ra = [float(r["return_mean"]) for r in a]
    rb = [float(r["return_mean"]) for r in b]
    assert ra[0] == rb[0]  # same initial network, same evaluation episodes
    np.testing.assert_allclose(ra, rb, rtol=1e-2)
    _, pa = final_params(tmp_path / "joint" / "seed=5", joint)
    _, pb = final_params(tmp_path / "alone", alone)
    for x, y in zip(jax.tree_util.tree_leaves(pa.actor), jax.tree_util.tree_leaves(pb.actor)):
        np.testing.assert_allclose(x, y, rtol=1e-2, atol=1e-3)
    # the two seeds of the joint run really differ
    c = read_csv(tmp_path / "joint" / "seed=3" / "eval.csv")
    assert c[-1]["return_mean"] != a[-1]["return_mean"]


def test_resume_continues_exactly(tmp_path):
    """Stop at 200 (mid-episode: episodes are 60 steps) and continue to 400 = no stop."""
    full = spec(tmp_path / "full", [0], exploration="ou")
    train(full, quiet=True)
    import dataclasses
    half = dataclasses.replace(full, out=tmp_path / "part",
                               loop=dataclasses.replace(LOOP, steps=200))
    train(half, quiet=True)
    assert (tmp_path / "part" / "done.json").exists()
    resumed = dataclasses.replace(half, loop=LOOP)
    train(resumed, quiet=True)
    _, p_full = final_params(tmp_path / "full", full)
    _, p_part = final_params(tmp_path / "part", resumed)
    for x, y in zip(jax.tree_util.tree_leaves(p_full), jax.tree_util.tree_leaves(p_part)):
        x, y = (jax.random.key_data(x), jax.random.key_data(y)) if jax.dtypes.issubdtype(
            x.dtype, jax.dtypes.prng_key) else (x, y)
        np.testing.assert_array_equal(x, y)
    strip = lambda rows: [{k: v for k, v in r.items() if k != "wall_time"} for r in rows]
    assert strip(read_csv(tmp_path / "full" / "eval.csv")) == \
        strip(read_csv(tmp_path / "part" / "eval.csv"))
    train_rows = [{k: v for k, v in r.items() if k not in ("wall_time", "steps_per_second")}
                  for r in read_csv(tmp_path / "part" / "train.csv")]
    assert [r["step"] for r in train_rows] == ["100", "200", "300", "400"]


def test_finished_run_is_not_rerun_and_foreign_config_is_refused(tmp_path):
    s = spec(tmp_path / "run", [0], loop=LoopConfig(steps=150, learning_starts=100,
                                                    eval_every=150, eval_episodes=1,
                                                    max_episode_steps=60))
    train(s, quiet=True)
    before = (tmp_path / "run" / "eval.csv").read_text()
    mtime = (tmp_path / "run" / "done.json").stat().st_mtime_ns
    train(s, quiet=True)
    assert (tmp_path / "run" / "eval.csv").read_text() == before
    assert (tmp_path / "run" / "done.json").stat().st_mtime_ns == mtime
    import dataclasses
    other = dataclasses.replace(s, agent=dataclasses.replace(s.agent, tau=0.01))
    with pytest.raises(ValueError, match="different config.*tau"):
        train(other, quiet=True)


def _cli(capsys, *args):
    code = main(list(args))
    return code, capsys.readouterr().err


@pytest.mark.parametrize("args,needle", [
    (["--env", "CartPole-v1"], "continuous (Box) action space"),
    (["--env", "HalfCheeta-v5"], "did you mean 'HalfCheetah-v5'"),
    (["--env", "Pendulum-v1", "--set", "actor_lr=-1"], "actor_lr must lie in"),
    (["--env", "Pendulum-v1", "--set", "tau=0"], "tau must lie in (0, 1]"),
    (["--env", "Pendulum-v1", "--set", "gamma=1.5"], "gamma must lie in [0, 1)"),
    (["--env", "Pendulum-v1", "--set", "nosuch=1"], "unknown key 'nosuch'"),
    (["--env", "Pendulum-v1", "--preset", "c"], "td3-ald configuration"),
])
def test_bad_input_is_one_message_and_no_directory(capsys, tmp_path, args, needle):
    out = tmp_path / "never"
    code, err = _cli(capsys, "train", "--algo", "td3", "--out", str(out), "--quiet", *args)
    assert code == 2 and needle in " ".join(err.split()) and "Traceback" not in err
    assert not out.exists()


def test_foreign_or_damaged_checkpoint_is_a_clear_error(capsys, tmp_path):
    args = ["train", "--algo", "td3", "--env", "Pendulum-v1", "--steps", "150", "--quiet",
            "--set", "learning_starts=100", "actor_hidden=[16,16]", "critic_hidden=[16,16]",
            "eval_every=100", "eval_episodes=1", "max_episode_steps=60"]
    assert main([*args, "--out", str(tmp_path / "a")]) == 0
    (tmp_path / "a" / "done.json").unlink()
    step, ckpt = latest_checkpoint(tmp_path / "a" / "checkpoints")
    # A damaged newest checkpoint: the resume says so and falls back to the older one.
    (ckpt / "agent.npz").write_bytes(b"not a checkpoint")
    code, err = _cli(capsys, *args, "--out", str(tmp_path / "a"))
    err = " ".join(err.split())
    assert code == 0 and f"{ckpt / 'agent.npz'}: damaged" in err and "step 100" in err
    # a checkpoint of another network size, written in the right format (by a pglab from
    # before checkpoint manifests, which is where such checkpoints come from)
    (tmp_path / "a" / "done.json").unlink()
    from pglab.training.checkpoint import save_pytree
    other = spec(tmp_path / "unused", [0], actor_hidden=(8,))
    progs = programs(other.algo, other.agent, 3, 1)
    save_pytree(progs.typed(jax.tree_util.tree_map(lambda x: x[0],
                                                   progs.init_states([0]))),
                ckpt / "agent.npz")
    (ckpt / "COMPLETE").write_text("ok\n")
    code, err = _cli(capsys, *args, "--out", str(tmp_path / "a"))
    assert code == 2 and "different state structure" in " ".join(err.split())


class NaNRewardEnv(gymnasium.Env):
    """Pendulum-shaped env whose reward turns NaN after 150 steps."""

    observation_space = gymnasium.spaces.Box(-1, 1, (3,), np.float32)
    action_space = gymnasium.spaces.Box(-1, 1, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = getattr(self, "t", 0)
        return np.zeros(3, np.float32), {}

    def step(self, action):
        self.t += 1
        return np.zeros(3, np.float32), float("nan") if self.t > 150 else 0.0, False, \
            self.t % 50 == 0, {}


gymnasium.register("pglab-test/NaNReward-v0", entry_point=NaNRewardEnv)


def test_nan_losses_stop_the_run_with_a_message(tmp_path):
    import dataclasses
    s = dataclasses.replace(spec(tmp_path / "nan", [0]), env_id="pglab-test/NaNReward-v0")
    # NaN rewards enter the buffer after step 150; the first check is the log row at 200.
    with pytest.raises(TrainingDiverged, match="loss became nan at step 200 for seed 0"):
        train(s, quiet=True)
    assert not (tmp_path / "nan" / "done.json").exists()
    assert latest_checkpoint(tmp_path / "nan" / "checkpoints") is None  # NaN never saved


@pytest.mark.slow
def test_sigkill_then_rerun_equals_an_uninterrupted_run(tmp_path):
    args = ["train", "--algo", "td3", "--env", "Pendulum-v1", "--steps", "1500", "--quiet",
            "--set", "learning_starts=200", "actor_hidden=[16,16]", "critic_hidden=[16,16]",
            "eval_every=250", "eval_episodes=1", "max_episode_steps=70", "log_every=250"]
    cmd = [sys.executable, "-m", "pglab.cli"]
    subprocess.run([*cmd, *args, "--out", str(tmp_path / "ref")], check=True)
    proc = subprocess.Popen([*cmd, *args, "--out", str(tmp_path / "run")])
    deadline = time.time() + 120
    while time.time() < deadline:
        found = latest_checkpoint(tmp_path / "run" / "checkpoints")
        if found and found[0] >= 500:
            break
        time.sleep(0.05)
    # Killed mid-run, with a checkpoint to resume from (not after the deadline, not done).
    assert found and found[0] >= 500 and proc.poll() is None, (found, proc.returncode)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (tmp_path / "run" / "done.json").exists()
    subprocess.run([*cmd, *args, "--out", str(tmp_path / "run")], check=True)
    strip = lambda rows: [{k: v for k, v in r.items()
                           if k not in ("wall_time", "steps_per_second")} for r in rows]
    for name in ("eval.csv", "train.csv"):
        assert strip(read_csv(tmp_path / "ref" / name)) == strip(read_csv(tmp_path / "run" / name))
    assert json.loads((tmp_path / "run" / "done.json").read_text())["step"] == 1500
    assert list(read_csv(tmp_path / "run" / "eval.csv")[0]) == list(EVAL_COLUMNS)


def test_grid_points_share_programs_and_train_as_one_batch(tmp_path):
    """Configs differing only in traced fields (β, σ₀, δ) share compiled programs, and two
    such grid points trained as one vmapped batch each equal the point trained alone."""
    from pglab.training.offpolicy import train_batch

    kw = dict(exploration="param")
    a = spec(tmp_path / "joint" / "a", [5], "td3-ald", loop=SHORT, beta=1e-3,
             exploration_sigma=0.1, param_noise_target=0.1, **kw)
    b = spec(tmp_path / "joint" / "b", [5], "td3-ald", loop=SHORT, beta=1e-5,
             exploration_sigma=0.3, param_noise_target=0.3, **kw)
    assert programs(a.algo, a.agent, 3, 1) is programs(b.algo, b.agent, 3, 1)
    sa, sb = train_batch([a, b], quiet=True)
    assert sa[0]["seed"] == sb[0]["seed"] == 5
    alone = dataclasses.replace(b, out=tmp_path / "alone")
    train(alone, quiet=True)
    rj = [float(r["return_mean"]) for r in read_csv(b.out / "eval.csv")]
    ra = [float(r["return_mean"]) for r in read_csv(alone.out / "eval.csv")]
    assert rj[0] == ra[0]
    np.testing.assert_allclose(rj, ra, rtol=1e-2)
    _, pj = final_params(b.out, b)
    _, pa = final_params(alone.out, alone)
    np.testing.assert_allclose(pj.hyper.beta, 1e-5, rtol=1e-6)
    np.testing.assert_allclose(pj.hyper.param_noise_target, 0.3, rtol=1e-6)
    for x, y in zip(jax.tree_util.tree_leaves(pj.actor), jax.tree_util.tree_leaves(pa.actor)):
        np.testing.assert_allclose(x, y, rtol=1e-2, atol=1e-3)
    # each lane's parameter noise followed its own δ: the adapted σ differs between a and b
    sig = [read_csv(s.out / "train.csv")[-1]["param_noise_stddev"] for s in (a, b)]
    assert sig[0] != sig[1]
    # specs that would need other programs are refused as a batch
    with pytest.raises(ValueError, match="differ only in traced"):
        train_batch([a, spec(tmp_path / "c", [5], "td3-ald", loop=SHORT, tau=0.01, **kw)])


def test_a_lane_s_action_noise_uses_its_own_sigma(tmp_path):
    from pglab.training.offpolicy import Lane

    s = spec(tmp_path / "r", [0], exploration="gaussian", exploration_sigma=0.37)
    agent = programs(s.algo, s.agent, 3, 1).agent
    assert agent.config.exploration_sigma != 0.37  # the shared config is reset
    (tmp_path / "r").mkdir()
    lane = Lane(s, 0, tmp_path / "r", agent)
    np.testing.assert_allclose(lane.noise.sigma, 0.37)


def test_updates_on_their_own_thread_give_the_same_numbers(tmp_path, monkeypatch):
    """`--cpu N,M` (critic-only updates on a thread of their own, beside the envs) = one CPU.

    TD3's critic-only steps act before they update, on both paths; parameter noise (whose
    re-perturbations and σ adaptations change the policy) takes the fused step on those
    steps. One machine, one set of kernels: the numbers must be identical.
    """
    algo, extra = "td3-ald", {"exploration": "param"}
    cpus = sorted(os.sched_getaffinity(0) | set(range(os.cpu_count() or 1)))
    pair = (cpus[0], cpus[-1])   # one CPU only: a thread of its own on the same core
    one = spec(tmp_path / "one", [0, 1], algo, loop=SHORT, **extra)
    two = dataclasses.replace(one, out=tmp_path / "two", cpu=pair)
    progs = programs(algo, one.agent, 3, 1)
    split = []
    critic_step = progs.critic_step
    monkeypatch.setattr(progs, "critic_step", lambda *a: split.append(1) or critic_step(*a))
    train(dataclasses.replace(one, cpu=cpus[0]), quiet=True)
    inline = len(split)
    assert inline > 50   # half of the 150 updates, less parameter noise's events
    train(two, quiet=True)
    assert len(split) == 2 * inline
    drop = ("wall_time", "steps_per_second")
    for seed in (0, 1):
        for log in ("eval.csv", "train.csv"):
            rows = [[{k: v for k, v in r.items() if k not in drop}
                     for r in read_csv(tmp_path / d / f"seed={seed}" / log)]
                    for d in ("one", "two")]
            assert rows[0] == rows[1], (seed, log)
        _, a = final_params(tmp_path / "one" / f"seed={seed}", one)
        _, b = final_params(tmp_path / "two" / f"seed={seed}", two)
        for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
            if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
                x, y = jax.random.key_data(x), jax.random.key_data(y)
            np.testing.assert_array_equal(x, y)


def test_no_random_warm_up_collects_with_the_policy_from_the_first_step(tmp_path):
    """random_steps=0 (Baselines' DDPG: no warm-up): every action before the first update is
    the policy's own (here noiseless, so exactly μ_θ(s)); random_steps=None keeps TD3's
    uniform warm-up for learning_starts steps."""
    from pglab.data import ReplayBuffer

    loop = LoopConfig(steps=100, learning_starts=100, random_steps=0, eval_every=100,
                      eval_episodes=1, max_episode_steps=60, log_every=100)
    s = spec(tmp_path / "policy", [0], loop=loop, exploration="none")
    train(s, quiet=True)
    step, state = final_params(tmp_path / "policy", s)
    buf = ReplayBuffer.load(latest_checkpoint(tmp_path / "policy" / "checkpoints")[1]
                            / "replay.npz")
    assert step == 100 and len(buf) == 100
    progs = programs(s.algo, s.agent, 3, 1)
    mu = np.asarray(progs.act(progs.raw(jax.tree_util.tree_map(lambda x: x[None], state)),
                              buf.obs[None, :100]))[0]
    np.testing.assert_allclose(buf.action[:100], mu, rtol=1e-5, atol=1e-6)

    s = spec(tmp_path / "random", [0], loop=dataclasses.replace(loop, random_steps=None),
             exploration="none")
    train(s, quiet=True)
    buf = ReplayBuffer.load(latest_checkpoint(tmp_path / "random" / "checkpoints")[1]
                            / "replay.npz")
    assert np.abs(buf.action[:100] - mu).max() > 0.1   # uniform actions, not the policy's
