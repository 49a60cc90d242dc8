"""`--wandb`: one W&B run per run directory, in W&B's offline mode (no network), read back
with W&B's own reader of its transaction log (`wandb leet inspect --json`)."""

import dataclasses
import importlib.util
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from pglab.agents import agent_config
from pglab.runner import SpecError, expand, parse_sweep
from pglab.settings import resume_run_spec
from pglab.training import train
from pglab.training.run import read_rows
from pglab.training.spec import OnPolicyLoopConfig, RunSpec, WandbSettings

# The tiny A2C of tests/training/test_video_every.py: one compile serves both files.
AGENT = dataclasses.replace(agent_config("a2c"), policy_hidden=(16,), value_hidden=(16,),
                            n_steps=8, n_envs=2)
LOOP = OnPolicyLoopConfig(steps=64, eval_every=16, eval_episodes=1, max_episode_steps=20,
                          checkpoint_every=32)


class Killed(Exception):
    """Stands for the process dying at a step: the rows up to it are on disk and in W&B,
    the last checkpoint is older."""


def killed_at(step):
    def callback(event):
        if event["kind"] == "eval" and event["step"] == step:
            raise Killed(step)
    return callback


@pytest.fixture
def offline_wandb(tmp_path, monkeypatch):
    """W&B in offline mode, every file of it under tmp_path/wandb-home."""
    home = tmp_path / "wandb-home"
    for name in ("WANDB_DIR", "WANDB_CONFIG_DIR", "WANDB_CACHE_DIR", "WANDB_DATA_DIR"):
        monkeypatch.setenv(name, str(home / name.lower()))
        (home / name.lower()).mkdir(parents=True)
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    return home / "wandb_dir" / "wandb"


def records(log: Path) -> list[dict]:
    """The records of a .wandb transaction log, as W&B's own inspector prints them."""
    wandb_cli = Path(sys.executable).with_name("wandb")
    out = subprocess.run([str(wandb_cli), "leet", "inspect", "--json", str(log)],
                         capture_output=True, text=True, check=True, timeout=120).stdout
    return [json.loads(line) for line in out.splitlines() if line.strip()]


def test_offline_run_holds_the_rows_and_a_resumed_run_continues_without_duplicates(
        tmp_path, offline_wandb):
    out = tmp_path / "run"
    spec = RunSpec(algo="a2c", env_id="CartPole-v1", seeds=(0,), out=out, agent=AGENT,
                   loop=LOOP, cpu="none", wandb=WandbSettings("pglab-test", "tiny"),
                   video_every=2, callbacks=(killed_at(48),))
    with pytest.raises(Killed):
        train(spec, quiet=True)
    record = json.loads((out / "wandb.json").read_text())
    assert record["project"] == "pglab-test" and len(record["id"]) == 8
    # `--resume` picks W&B and the videos up from config.json.
    resumed = resume_run_spec(out, cpu="none")
    assert resumed.wandb == spec.wandb and resumed.video_every == 2
    train(dataclasses.replace(spec, callbacks=()), quiet=True)
    assert json.loads((out / "wandb.json").read_text()) == record

    logs = sorted(offline_wandb.glob(f"offline-run-*-{record['id']}/run-{record['id']}.wandb"))
    assert len(logs) == 2   # the killed session's and the resumed one's
    sessions = [records(log) for log in logs]
    for recs in sessions:
        run = next(r["run"] for r in recs if r["type"] == "run")
        assert run["run_id"] == record["id"] and run["project"] == "pglab-test"
        assert run["run_group"] == "tiny" and run["display_name"] == str(out)
        assert run["tags"] == ["algo=a2c", "env=CartPole-v1", "seed=0"]
        config = run["config"]["update"]
        assert config["algo"] == "a2c" and config["agent"]["n_steps"] == 8
        assert config["wandb"] == {"project": "pglab-test", "group": "tiny"}
    exits = [next(r["exit"] for r in recs if r["type"] == "exit") for recs in sessions]
    assert exits[0].get("exit_code") == 1 and exits[1].get("exit_code", 0) == 0
    metrics = [r["metric"] for r in sessions[0] if r["type"] == "metric"]
    assert {m.get("glob_name"): m.get("step_metric") for m in metrics if "glob_name" in m} \
        == {"train/*": "env_step", "eval/*": "env_step"}

    history = [r["history"]["item"] for recs in sessions for r in recs if r["type"] == "history"]
    train_rows = [h for h in history if any(k.startswith("train/") for k in h)]
    eval_rows = [h for h in history if "eval/return_mean" in h]
    videos = [h for h in history if "eval/video.path" in h]
    csv_train, csv_eval = read_rows(out / "train.csv"), read_rows(out / "eval.csv")
    # Each step once, in order: the rows the resumed session recomputed (48) were not resent.
    assert [h["env_step"] for h in train_rows] == [r["step"] for r in csv_train] == \
        [16, 32, 48, 64]
    assert [h["env_step"] for h in eval_rows] == [r["step"] for r in csv_eval] == \
        [0, 16, 32, 48, 64]
    for h, row in zip(train_rows, csv_train):
        assert set(h) - {"_runtime", "_step", "_timestamp", "env_step"} == \
            {f"train/{k}" for k, v in row.items() if k != "step" and v is not None}
        for k in ("policy_loss", "value_loss", "episodes", "iteration"):
            assert h[f"train/{k}"] == pytest.approx(row[k], rel=1e-12)
    for h, row in zip(eval_rows, csv_eval):
        # The killed session's row at 48 stands in W&B: the same numbers but its time.
        for k in ("return_mean", "return_std", "episode_length_mean") + \
                (("wall_time",) if row["step"] != 48 else ()):
            assert h[f"eval/{k}"] == pytest.approx(row[k], rel=1e-12)
    # Evaluations 0, 2 and 4 were filmed; their MP4s went to W&B as media.
    assert [h["env_step"] for h in videos] == [0, 32, 64]
    assert all(h["eval/video._type"] == "video-file" for h in videos)
    assert sorted(p.name for p in (out / "videos").iterdir()) == \
        ["step_000000000.mp4", "step_000000032.mp4", "step_000000064.mp4"]
    media = sorted(offline_wandb.glob("offline-run-*/files/media/videos/eval/*.mp4"))
    assert len(media) == 3


def test_a_missing_extra_is_one_message_before_anything_is_written(tmp_path, monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "wandb" else real(name, *a))
    spec = RunSpec(algo="a2c", env_id="CartPole-v1", seeds=(0,), out=tmp_path / "run",
                   agent=AGENT, loop=LOOP, cpu="none", wandb=WandbSettings("p"))
    with pytest.raises(ValueError, match=r"pip install 'pglab\[wandb\]'"):
        train(spec, quiet=True)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("args,needle", [
    (["--wandb", ""], "wandb project must be a non-empty name"),
    (["--wandb", "a/b"], "is not a W&B project name"),
    (["--wandb-group", "g"], "--wandb-group needs --wandb PROJECT"),
])
def test_bad_wandb_options_are_one_message_and_no_directory(capsys, tmp_path, args, needle):
    from pglab.cli import main

    out = tmp_path / "run"
    assert main(["train", "--algo", "a2c", "--env", "CartPole-v1", "--out", str(out),
                 *args]) == 2
    assert needle in capsys.readouterr().err and not out.exists()


def test_pglab_train_checks_its_wandb_and_video_arguments(tmp_path):
    import pglab

    for kw, needle in [({"wandb": {"project": "p", "grp": "g"}}, "expected a mapping"),
                       ({"wandb": 3}, "expected a W&B project name"),
                       ({"video_every": 0}, "--video-every must be a positive number")]:
        with pytest.raises(pglab.ConfigError, match=needle):
            pglab.train("a2c", "CartPole-v1", out=tmp_path / "run", steps=64, **kw)
    assert not (tmp_path / "run").exists()


SWEEP = textwrap.dedent("""\
    name: tiny
    envs: [CartPole-v1]
    seeds: [0, 1]
    steps: 64
    wandb: {project: pglab-sweeps}
    configs:
      a:
        algo: a2c
        grid: {lr: [0.001, 0.01]}
    """)


def test_a_sweep_spec_names_its_wandb_project_and_each_grid_point_is_a_group(tmp_path):
    plan = expand(parse_sweep(SWEEP, "s.yaml"), tmp_path / "out")
    specs = [g.spec for g in plan.groups]
    assert all(s.wandb == WandbSettings("pglab-sweeps") for s in specs)
    assert [s.wandb_group for s in specs] == [str(s.out) for s in specs]
    assert len({s.wandb_group for s in specs}) == 2
    assert parse_sweep(SWEEP.replace("{project: pglab-sweeps}",
                                     "{project: p, group: all}")).wandb.group == "all"
    with pytest.raises(SpecError, match=r"s.yaml:5: wandb: wandb project must be a non-empty"):
        parse_sweep(SWEEP.replace("pglab-sweeps", "''"), "s.yaml")
    with pytest.raises(SpecError, match=r"s.yaml:5: wandb.grp: unknown key"):
        parse_sweep(SWEEP.replace("project: pglab-sweeps", "project: p, grp: g"), "s.yaml")
