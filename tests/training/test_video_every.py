"""`--video-every N`: the first episode of every N-th evaluation as an MP4 in RUN/videos/,
rendered by a classic-control env in rgb_array mode (pygame, no display)."""

import dataclasses
import importlib.util
import shutil

import imageio.v2 as imageio
import pytest

from pglab.agents import agent_config
from pglab.envs import make_env
from pglab.training import train
from pglab.training.run import read_rows
from pglab.training.spec import OnPolicyLoopConfig, RunSpec

# The tiny A2C of tests/training/test_wandb.py: one compile serves both files.
AGENT = dataclasses.replace(agent_config("a2c"), policy_hidden=(16,), value_hidden=(16,),
                            n_steps=8, n_envs=2)
LOOP = OnPolicyLoopConfig(steps=64, eval_every=16, eval_episodes=1, max_episode_steps=20,
                          checkpoint_every=32)


def spec(out, **kw):
    return RunSpec(algo="a2c", env_id="CartPole-v1", seeds=(0,), out=out, agent=AGENT,
                   loop=LOOP, cpu="none", **kw)


def test_every_nth_evaluation_is_filmed_and_a_resume_films_on(tmp_path, monkeypatch):
    # imageio's reader starts ffmpeg with a Python preexec_fn (JAX warns of the fork) unless
    # told not to.
    monkeypatch.setenv("IMAGEIO_FFMPEG_NO_PREVENT_SIGINT", "1")
    filmed = spec(tmp_path / "filmed", video_every=2)
    train(filmed, quiet=True)
    run = tmp_path / "filmed"
    videos = run / "videos"
    assert sorted(p.name for p in videos.iterdir()) == \
        ["step_000000000.mp4", "step_000000032.mp4", "step_000000064.mp4"]
    lengths = {r["step"]: r["episode_length_mean"] for r in read_rows(run / "eval.csv")}
    env = make_env("CartPole-v1", render_mode="rgb_array")
    env.reset(seed=0)
    height, width = env.render().shape[:2]
    env.close()
    for step in (0, 32, 64):
        reader = imageio.get_reader(str(videos / f"step_{step:09d}.mp4"))
        # The episode's reset and each of its steps: one frame each.
        assert reader.count_frames() == lengths[step] + 1
        assert reader.get_meta_data()["size"] == (width, height)
        assert reader.get_meta_data()["fps"] == 50   # CartPole's render_fps
        reader.close()
    # Filming renders, and changes nothing the run computes.
    plain = spec(tmp_path / "plain")
    train(plain, quiet=True)
    strip = lambda rows: [{k: v for k, v in r.items() if k not in ("wall_time",
                                                                 "steps_per_second")}
                          for r in rows]
    for name in ("eval.csv", "train.csv"):
        assert strip(read_rows(run / name)) == strip(read_rows(tmp_path / "plain" / name))
    assert not (tmp_path / "plain" / "videos").exists()

    # Killed after the evaluation at 64 (its video written) but before its checkpoint,
    # with a half-written video beside: the resumed run (a new eval env) films the 5th
    # evaluation again, by its number in eval.csv, and the stale temporary file goes.
    before = (videos / "step_000000064.mp4").read_bytes()
    (run / "done.json").unlink()
    shutil.rmtree(run / "checkpoints" / "step_000000064")
    (videos / "step_000000064.mp4").unlink()
    (videos / ".step_000000064.mp4.dead.tmp").write_bytes(b"half")
    train(filmed, quiet=True)
    assert sorted(p.name for p in videos.iterdir()) == \
        ["step_000000000.mp4", "step_000000032.mp4", "step_000000064.mp4"]
    assert (videos / "step_000000064.mp4").read_bytes() == before


def test_video_every_is_checked_before_anything_is_written(tmp_path, monkeypatch, capsys):
    from pglab.cli import main

    with pytest.raises(ValueError, match="video_every must be"):
        spec(tmp_path / "r", video_every=0)
    out = tmp_path / "never"
    assert main(["train", "--algo", "a2c", "--env", "CartPole-v1", "--out", str(out),
                 "--video-every", "0"]) == 2
    assert "--video-every must be a positive number" in capsys.readouterr().err
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "imageio_ffmpeg" else real(name, *a))
    with pytest.raises(ValueError, match=r"pip install 'pglab\[video\]'"):
        train(spec(out, video_every=1), quiet=True)
    assert not out.exists()
