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
