"""What a run records besides its CSVs and checkpoints: TensorBoard scalars, a Weights &
Biases run, and videos of evaluation episodes.

A *tracker* receives every row a run directory's eval.csv or train.csv receives, right after
the CSV does (``row(kind, step, row)``, kind "eval" or "log"), the evaluation videos
(``video(step, path)``) and ``close(failed)`` at the end. `pglab.training.group.RunGroup`
holds each lane's trackers and is their only caller.

* `TensorBoardTracker`: RUN/tensorboard/ (``--tensorboard``).
* `WandbTracker`: one W&B run per run directory (``--wandb PROJECT``); its id lives in
  RUN/wandb.json, so a resumed run resumes the same W&B run and sends only the rows W&B
  does not have yet.
* `EvalVideo`: the evaluation env's wrapper that streams the first episode of every N-th
  evaluation to RUN/videos/step_NNNNNNNNN.mp4 (``--video-every N``), then to the trackers.

`RunTracking` bundles what one claimed run directory records (its W&B run, its video
schedule); `pglab.training.group.train_pending` opens it when it claims the run and closes
it when the claim ends, so a run that fails still closes its W&B run (marked failed).
"""

from __future__ import annotations

import importlib.util
import json
import os
import secrets
import string
import subprocess
from pathlib import Path
from typing import Any, Protocol, Sequence

import gymnasium
import numpy as np

from pglab.io import atomic_write, fsync_dir, is_temporary

__all__ = ["Tracker", "TensorBoardTracker", "WandbTracker", "RunTracking", "EvalVideo",
           "VideoFile", "check_tracking", "require_tensorboard", "WANDB_ID_NAME",
           "VIDEOS_NAME", "video_name"]

WANDB_ID_NAME = "wandb.json"
"""The run directory's W&B run: {"id", "project"} (written atomically once W&B accepted it)."""
VIDEOS_NAME = "videos"
"""The run directory's folder of evaluation videos."""


def video_name(step: int) -> str:
    """The file name of the video of the evaluation at ``step``."""
    return f"step_{step:09d}.mp4"


class Tracker(Protocol):
    """Where a run's rows go besides its CSVs."""

    def row(self, kind: str, step: int, row: dict[str, Any]) -> None:
        """An eval.csv ("eval") or train.csv ("log") row, just written."""

    def video(self, step: int, path: Path) -> None:
        """The video of the evaluation at ``step``, just written."""

    def close(self, failed: bool = False) -> None:
        """The run's end (``failed``: by an exception); a second call does nothing."""


# ---------------------------------------------------------------------------------------
# the extras, checked before anything is written


def require_tensorboard() -> Any:
    """tensorboardX's SummaryWriter, or the error that names the extra to install."""
    try:
        from tensorboardX import SummaryWriter
    except ImportError:
        raise ValueError("--tensorboard needs the TensorBoard extra: pip install "
                         "'pglab[tensorboard]' (tensorboardX); CSV logs are always written"
                         ) from None
    return SummaryWriter


def check_tracking(spec: Any) -> None:
    """Raise the one-paragraph ValueError of a `RunSpec` whose tracking cannot run here: a
    missing extra (named), or ``video_every`` with an env that renders no RGB frame (one is
    rendered to find out). Cheap where neither W&B nor videos are asked for."""
    if spec.tensorboard:
        require_tensorboard()
    if spec.wandb is not None and importlib.util.find_spec("wandb") is None:
        raise ValueError("--wandb needs the Weights & Biases extra: pip install "
                         "'pglab[wandb]' (wandb); CSV logs are always written")
    if spec.video_every is None:
        return
    if importlib.util.find_spec("imageio_ffmpeg") is None:
        raise ValueError("--video-every needs the video extra: pip install 'pglab[video]' "
                         "(imageio with ffmpeg); CSV logs are always written")
    from pglab.envs import make_env

    env = make_env(spec.env_id, max_episode_steps=spec.loop.max_episode_steps,
                   render_mode="rgb_array")
    try:
        env.reset(seed=0)
        frame = env.render()
    except Exception as e:  # noqa: BLE001 - a renderer failure is reported in one line
        raise ValueError(f"--video-every: rendering {spec.env_id} failed ({e}); classic-"
                         f"control envs need pygame (pip install 'pglab[video]'), MuJoCo "
                         f"envs an OpenGL backend (set MUJOCO_GL=egl or MUJOCO_GL=osmesa)"
                         ) from None
    finally:
        env.close()
    if not isinstance(frame, np.ndarray) or frame.ndim != 3:
        raise ValueError(f"--video-every: {spec.env_id} renders no RGB frame in rgb_array "
                         f"mode (got {type(frame).__name__})")


# ---------------------------------------------------------------------------------------
# TensorBoard


class TensorBoardTracker:
    """TensorBoard scalars in RUN/tensorboard/: eval/return_mean and
    eval/episode_length_mean per evaluation, train/COLUMN per train.csv row."""

    def __init__(self, run_dir: Path):
        self.writer = require_tensorboard()(str(Path(run_dir) / "tensorboard"))

    def row(self, kind: str, step: int, row: dict[str, Any]) -> None:
        if kind == "eval":
            self.writer.add_scalar("eval/return_mean", row["return_mean"], step)
            self.writer.add_scalar("eval/episode_length_mean", row["episode_length_mean"],
                                   step)
            self.writer.flush()
            return
        for k, v in row.items():
            if k != "step" and v is not None:
                self.writer.add_scalar(f"train/{k}", v, step)

    def video(self, step: int, path: Path) -> None:
        pass   # TensorBoard's videos are GIF summaries: the MP4s stay in RUN/videos/

    def close(self, failed: bool = False) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None


# ---------------------------------------------------------------------------------------
# Weights & Biases


def last_step(path: Path) -> int:
    """The step of the last row of a pglab CSV (-1 if it has none)."""
    from pglab.training.run import read_rows

    steps = [int(r["step"]) for r in read_rows(path) if r.get("step") is not None]
    return max(steps, default=-1)


class WandbTracker:
    """One W&B run per run directory: config = config.json, tags algo/preset/env/seed,
    every eval.csv row as ``eval/COLUMN`` and train.csv row as ``train/COLUMN`` against the
    env step (``env_step``, W&B's x-axis for both by ``define_metric``), and the
    evaluation videos as ``eval/video``.

    Resuming: RUN/wandb.json keeps the W&B run's id, and W&B resumes that run
    (``resume="allow"``: it also continues a run whose first part was logged offline and
    never synced). W&B received each row right after its CSV did, so the last step of
    each CSV, read before the resumed loop drops the rows past its checkpoint, is the last
    step W&B holds of that kind: rows up to it are not sent again, and the env-step
    sequence W&B holds has no duplicates (the rows the loop recomputes up to there are the
    same numbers with an exact resume). A resume that names another project starts a new
    W&B run there, sent every row from the resumed checkpoint on. W&B's mode, directory and
    credentials are its own settings (``WANDB_MODE=offline``, ``WANDB_DIR``,
    ``wandb login``).
    """

    def __init__(self, project: str, group: str | None, run_dir: Path, seed: int):
        import wandb

        run_dir = Path(run_dir)
        config = json.loads((run_dir / "config.json").read_text())
        id_path = run_dir / WANDB_ID_NAME
        record = json.loads(id_path.read_text()) if id_path.exists() else None
        self.through = {"eval": -1, "log": -1}
        if record is not None and record.get("project") == project:
            self.through = {"eval": last_step(run_dir / "eval.csv"),
                            "log": last_step(run_dir / "train.csv")}
        else:
            # W&B's own form of id: 8 lowercase letters and digits.
            alphabet = string.ascii_lowercase + string.digits
            record = {"id": "".join(secrets.choice(alphabet) for _ in range(8)),
                      "project": project}
        tags = [f"algo={config['algo']}", f"env={config['env_id']}", f"seed={seed}"]
        if config.get("preset") is not None:
            tags.append(f"preset={config['preset']}")
        # Several seeds train in one process: each gets its own run (reinit="create_new");
        # console capture is off, since every run would get every seed's output.
        self.run = wandb.init(project=project, group=group, name=str(run_dir),
                              id=record["id"], resume="allow", config=config, tags=tags,
                              reinit="create_new", settings=wandb.Settings(console="off"))
        self.run.define_metric("env_step")
        self.run.define_metric("train/*", step_metric="env_step")
        self.run.define_metric("eval/*", step_metric="env_step")
        if not id_path.exists() or json.loads(id_path.read_text()) != record:
            atomic_write(id_path, json.dumps(record, indent=2) + "\n")
        self._video = wandb.Video

    def row(self, kind: str, step: int, row: dict[str, Any]) -> None:
        if self.run is None or step <= self.through[kind]:
            return
        prefix = "eval" if kind == "eval" else "train"
        self.run.log({"env_step": step, **{f"{prefix}/{k}": v for k, v in row.items()
                                           if k != "step" and v is not None}})

    def video(self, step: int, path: Path) -> None:
        if self.run is None or step <= self.through["eval"]:
            return
        self.run.log({"env_step": step, "eval/video": self._video(str(path), format="mp4")})

    def close(self, failed: bool = False) -> None:
        if self.run is not None:
            self.run.finish(exit_code=1 if failed else 0)
            self.run = None


# ---------------------------------------------------------------------------------------
# videos


class VideoFile:
    """An MP4 (H.264, yuv420p) written frame by frame by the ffmpeg binary imageio-ffmpeg
    ships, so an episode is never held in memory; it appears at ``path`` only once complete
    (until then it is a temporary file `pglab.io.is_temporary` recognises)."""

    def __init__(self, path: str | os.PathLike, fps: float):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = self.path.parent / f".{self.path.name}.{secrets.token_hex(4)}.tmp"
        self.fps = float(fps)
        self._ffmpeg: subprocess.Popen | None = None
        self._shape: tuple[int, ...] = ()

    def append(self, frame: np.ndarray) -> None:
        frame = np.asarray(frame, np.uint8)[..., :3]
        # yuv420p needs even sides: pad an odd one by a repeated edge row or column.
        frame = np.pad(frame, ((0, frame.shape[0] % 2), (0, frame.shape[1] % 2), (0, 0)),
                       mode="edge")
        if self._ffmpeg is None:
            from imageio_ffmpeg import get_ffmpeg_exe

            h, w = frame.shape[:2]
            # imageio-ffmpeg's own writer starts ffmpeg with preexec_fn=os.setpgrp: Python
            # code between fork and exec, which can deadlock a process running JAX's
            # threads (JAX warns of it). A new session keeps Ctrl-C from ffmpeg the same
            # way, set up without running Python in the child.
            self._ffmpeg = subprocess.Popen(
                [get_ffmpeg_exe(), "-y", "-loglevel", "error", "-f", "rawvideo",
                 "-pix_fmt", "rgb24", "-s", f"{w}x{h}", "-r", repr(self.fps), "-i", "-",
                 "-an", "-c:v", "libx264", "-pix_fmt", "yuv420p", "-f", "mp4",
                 str(self.tmp)],
                stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                start_new_session=True)
            self._shape = frame.shape
        if frame.shape != self._shape:
            self.discard()
            raise ValueError(f"{self.path}: frame of shape {frame.shape} after frames of "
                             f"shape {self._shape}")
        self._ffmpeg.stdin.write(np.ascontiguousarray(frame).tobytes())

    def close(self) -> Path | None:
        """Finish the file and move it into place; its path, or None if it got no frame."""
        if self._ffmpeg is None:
            return None
        ffmpeg, self._ffmpeg = self._ffmpeg, None
        ffmpeg.stdin.close()
        errors = ffmpeg.stderr.read().decode(errors="replace").strip()
        ffmpeg.stderr.close()
        if ffmpeg.wait() != 0:
            self.tmp.unlink(missing_ok=True)
            raise OSError(f"ffmpeg could not write {self.path}: {errors}")
        fd = os.open(self.tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(self.tmp, self.path)
        fsync_dir(self.path.parent)
        return self.path

    def discard(self) -> None:
        if self._ffmpeg is not None:
            ffmpeg, self._ffmpeg = self._ffmpeg, None
            ffmpeg.kill()
            ffmpeg.communicate()
        self.tmp.unlink(missing_ok=True)


def write_video(path: str | os.PathLike, frames: Sequence[np.ndarray], fps: float) -> Path:
    """Frames (RGB arrays) as an MP4 at ``path``, atomically."""
    video = VideoFile(path, fps)
    for frame in frames:
        video.append(frame)
    out = video.close()
    if out is None:
        raise ValueError(f"{path}: no frames to write")
    return out


class EvalVideo(gymnasium.Wrapper):
    """An evaluation env (``render_mode="rgb_array"``) that streams the episode after each
    `record` call to an MP4: from its reset to its end, one frame per reset and step.

    Rendering happens only while recording, and never touches the env's state or random
    streams, so evaluation returns are those of an unrecorded env.
    """

    def __init__(self, env: gymnasium.Env):
        super().__init__(env)
        self.fps = float(env.metadata.get("render_fps") or 30)
        self._next: Path | None = None
        self._file: VideoFile | None = None
        self._written: Path | None = None

    def record(self, path: str | os.PathLike) -> None:
        """Record the episode the next reset starts to ``path``."""
        self._next, self._written = Path(path), None

    def take(self) -> Path | None:
        """The video written since `record` (a recorded episode still running ends its
        video here), or None."""
        if self._file is not None:
            self._written, self._file = self._file.close(), None
        written, self._written, self._next = self._written, None, None
        return written

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        if self._file is not None:   # the recorded episode was cut short
            self._written, self._file = self._file.close(), None
        if self._next is not None:
            self._file, self._next = VideoFile(self._next, self.fps), None
            self._file.append(self.env.render())
        return obs, info

    def step(self, action: Any):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self._file is not None:
            self._file.append(self.env.render())
            if terminated or truncated:
                self._written, self._file = self._file.close(), None
        return obs, reward, terminated, truncated, info

    def close(self) -> None:
        if self._file is not None:
            self._file.discard()
            self._file = None
        super().close()


# ---------------------------------------------------------------------------------------
# one run directory


class RunTracking:
    """What one claimed run directory records besides its CSVs: its W&B run (the trackers
    `train_pending` owns) and its video schedule (``video_every``; None: no videos)."""

    def __init__(self, trackers: Sequence[Tracker] = (), video_every: int | None = None,
                 videos: Path | None = None):
        self.trackers = list(trackers)
        self.video_every = video_every
        self.videos = videos

    @classmethod
    def open(cls, spec: Any, seed: int, run_dir: Path) -> "RunTracking":
        """Start the tracking ``spec`` asks of ``run_dir`` (claimed: its lock is held)."""
        trackers: list[Tracker] = []
        if spec.wandb is not None:
            trackers.append(WandbTracker(spec.wandb.project, spec.wandb_group, run_dir, seed))
        videos = None
        if spec.video_every is not None:
            videos = Path(run_dir) / VIDEOS_NAME
            if videos.is_dir():   # the half-written video of a killed run
                for p in videos.iterdir():
                    if is_temporary(p.name) and p.is_file():
                        p.unlink()
        return cls(trackers, spec.video_every, videos)

    def records_video(self, evaluations: int) -> bool:
        """Whether the evaluation after ``evaluations`` earlier ones is filmed."""
        return self.video_every is not None and evaluations % self.video_every == 0

    def close(self, failed: bool = False) -> None:
        for tracker in self.trackers:
            tracker.close(failed)
