"""The public Python API: README's example verbatim, CLI = API run directories, policies
that act as evaluation does, errors as ConfigError."""

import json
import re
from pathlib import Path

import numpy as np
import pytest

import pglab
from pglab.cli import main

README = Path(__file__).resolve().parents[1] / "README.md"


def _readme_example() -> str:
    text = README.read_text()
    section = text[text.index("## Python API"):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_readme_example_runs_verbatim(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    exec(compile(_readme_example(), "README.md", "exec"), {})
    out = capsys.readouterr().out
    assert "runs/pendulum/seed=0 0 0.005" in out
    runs = [pglab.Run(tmp_path / "runs/pendulum" / f"seed={s}", s) for s in (0, 1)]
    for run in runs:
        assert [r["step"] for r in run.evaluations] == [0, 500, 1000, 1500]
        assert run.summary["step"] == 1500 and run.config["seed"] == run.seed


def _strip(rows):
    return [{k: v for k, v in r.items() if k not in ("wall_time", "steps_per_second")}
            for r in rows]


def test_cli_and_api_write_the_same_run_directories(tmp_path):
    opts = dict(steps=300, seeds=[0, 1], eval_every=150, eval_episodes=1)
    settings = {"learning_starts": 100, "actor_hidden": [16, 16], "critic_hidden": [16, 16],
                "batch_size": 32, "max_episode_steps": 60, "normalize_obs": True}
    assert main(["train", "--algo", "td3", "--env", "Pendulum-v1", "--steps", "300",
                 "--seeds", "0", "1", "--eval-every", "150", "--eval-episodes", "1",
                 "--out", str(tmp_path / "cli"), "--quiet", "--set",
                 *[f"{k}={json.dumps(v)}" for k, v in settings.items()]]) == 0
    runs = pglab.train("td3", "Pendulum-v1", out=tmp_path / "api", config=settings,
                       quiet=True, **opts)
    assert [r.dir for r in runs] == [tmp_path / "api" / f"seed={s}" for s in (0, 1)]
    for run in runs:
        cli = pglab.Run(tmp_path / "cli" / run.dir.name, run.seed)
        a, b = dict(run.config), dict(cli.config)
        a.pop("created"), b.pop("created")
        assert a == b
        assert _strip(run.evaluations) == _strip(cli.evaluations)
        assert _strip(run.train_log) == _strip(cli.train_log)
        za = np.load(run.dir / "checkpoints" / "step_000000300" / "agent.npz")
        zb = np.load(cli.dir / "checkpoints" / "step_000000300" / "agent.npz")
        for k in za.files:
            if k != "header":
                np.testing.assert_array_equal(za[k], zb[k])
    # A second call finds the runs finished and trains nothing.
    before = (runs[0].dir / "eval.csv").read_text()
    pglab.train("td3", "Pendulum-v1", out=tmp_path / "api", config=settings, quiet=True,
                **opts)
    assert (runs[0].dir / "eval.csv").read_text() == before

    # The loaded policy (observation normalisation included) is the evaluation policy:
    # same seed, same episode return as the loop's last evaluation.
    policy = pglab.load_policy(runs[1].dir)
    assert policy.step == 300 and "td3" in repr(policy)
    env_stats = pglab.evaluate(policy, "Pendulum-v1", episodes=1, seed=1 + 100)
    last = runs[1].evaluations[-1]
    assert env_stats["returns"][0] == pytest.approx(last["return_mean"], rel=1e-5)
    obs = np.random.default_rng(0).normal(size=(5, 3))
    batch = policy(obs)
    assert batch.shape == (5, 1) and np.all(np.abs(batch) <= 2.0)
    np.testing.assert_allclose(np.stack([policy(o) for o in obs]), batch, rtol=1e-6)
    action, state = policy.predict(obs[0])
    assert state is None and np.allclose(action, batch[0])
    with pytest.raises(ValueError, match="deterministic"):
        policy.predict(obs[0], deterministic=False)
    first = pglab.load_policy(runs[1].dir, step=150)
    assert first.step == 150
    with pytest.raises(ValueError, match="no checkpoint at step 7"):
        pglab.load_policy(runs[1].dir, step=7)
    with pytest.raises(ValueError, match="several seeds"):
        pglab.load_policy(tmp_path / "api")

    # Loading makes no env: the run's spaces.json holds what the policy needs.
    import gymnasium

    def no_env(*args, **kwargs):
        raise AssertionError("load_policy made an env")

    with pytest.MonkeyPatch.context() as m:
        m.setattr(gymnasium, "make", no_env)
        np.testing.assert_array_equal(pglab.load_policy(runs[1].dir)(obs), batch)
    # A run from before spaces.json existed: the env is made once to read the same facts.
    spaces = json.loads((runs[1].dir / "spaces.json").read_text())
    assert spaces["obs_dim"] == 3 and spaces["act_low"] == [-2.0] and not spaces["discrete"]
    (runs[1].dir / "spaces.json").unlink()
    np.testing.assert_array_equal(pglab.load_policy(runs[1].dir)(obs), batch)


def test_on_policy_discrete_policy_matches_the_loop_evaluation(tmp_path):
    runs = pglab.train("ppo", "CartPole-v1", out=tmp_path / "ppo", steps=128, eval_every=128,
                       eval_episodes=1, quiet=True,
                       config={"n_steps": 64, "n_envs": 2, "minibatch_size": 64,
                               "policy_hidden": [16], "value_hidden": [16]})
    policy = pglab.load_policy(runs[0].dir)
    stats = pglab.evaluate(policy, "CartPole-v1", episodes=1, seed=0 + 100)
    assert stats["mean"] == pytest.approx(runs[0].evaluations[-1]["return_mean"])
    a = policy(np.zeros(4))
    assert policy.discrete and a.dtype.kind == "i" and int(a) in (0, 1)
    spaces = json.loads((runs[0].dir / "spaces.json").read_text())
    assert spaces["discrete"] and spaces["act_dim"] == 2 and spaces["act_low"] is None


def test_discovery_and_config_errors(tmp_path):
    assert {"td3", "td3-ald", "sac", "ppo", "trpo"} <= set(pglab.list_algorithms())
    assert set(pglab.list_presets()) == set("abcde")
    d = pglab.default_config("td3-ald", "c")
    assert d["agent"]["actor_optimizer"] == "langevin" and d["loop"]["steps"] == 1_000_000
    with pytest.raises(pglab.ConfigError, match="tau must lie in"):
        pglab.train("td3", "Pendulum-v1", out=tmp_path / "x", config={"tau": 2.0})
    with pytest.raises(pglab.ConfigError, match="unknown algorithm"):
        pglab.default_config("nope")
    assert not (tmp_path / "x").exists()
    assert issubclass(pglab.ConfigError, ValueError)


def test_callbacks_see_every_row_and_stop_one_seed_cleanly(tmp_path):
    settings = {"learning_starts": 100, "actor_hidden": [16, 16], "critic_hidden": [16, 16],
                "batch_size": 32, "max_episode_steps": 60, "log_every": 50}
    opts = dict(steps=300, seeds=[0, 1], eval_every=100, eval_episodes=1, quiet=True,
                config=settings)
    events = []

    def record(event):
        events.append(event)

    def stop_seed_1(event):
        return event["run"].seed == 1 and event["kind"] == "eval" and event["step"] >= 100

    runs = pglab.train("td3", "Pendulum-v1", out=tmp_path / "cb",
                       callbacks=[record, stop_seed_1], **opts)
    ref = pglab.train("td3", "Pendulum-v1", out=tmp_path / "ref", **opts)
    # Every row written is an event, with the row as written; nothing after the stop.
    for run in runs:
        mine = [e for e in events if e["run"].seed == run.seed]
        assert [e["row"]["step"] for e in mine if e["kind"] == "eval"] == \
            [r["step"] for r in run.evaluations]
        assert [e["row"]["step"] for e in mine if e["kind"] == "log"] == \
            [r["step"] for r in run.train_log]
    assert [r["step"] for r in runs[1].evaluations] == [0, 100]
    assert runs[1].train_log[-1]["step"] == 100
    s1 = runs[1].summary
    assert s1["stopped_early"] is True and s1["step"] == 100
    assert [p.name for p in sorted((runs[1].dir / "checkpoints").glob("step_*"))] == \
        ["step_000000100"]
    # The other seed trains on, exactly as without callbacks.
    assert runs[0].summary["stopped_early"] is False and runs[0].summary["step"] == 300
    assert _strip(runs[0].evaluations) == _strip(ref[0].evaluations)
    assert _strip(runs[1].evaluations) == _strip(ref[1].evaluations[:2])
    # A rerun leaves the stopped run alone.
    before = (runs[1].dir / "eval.csv").read_text()
    pglab.train("td3", "Pendulum-v1", out=tmp_path / "cb", **opts)
    assert (runs[1].dir / "eval.csv").read_text() == before
    assert pglab.load_policy(runs[1].dir).step == 100


def test_a_callback_stopping_every_seed_ends_the_on_policy_loop(tmp_path):
    runs = pglab.train("ppo", "CartPole-v1", out=tmp_path / "ppo", steps=512, eval_every=128,
                       eval_episodes=1, quiet=True, seeds=[0],
                       config={"n_steps": 64, "n_envs": 2, "minibatch_size": 64,
                               "policy_hidden": [16], "value_hidden": [16]},
                       callbacks=[lambda e: e["kind"] == "log" and e["step"] >= 256])
    s = runs[0].summary
    assert s["stopped_early"] and s["step"] == 256 and s["iterations"] == 2
    assert [r["step"] for r in runs[0].evaluations] == [0, 128, 256]
    assert [r["step"] for r in runs[0].train_log] == [128, 256]
