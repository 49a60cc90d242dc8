"""What both training loops share: claiming and resuming run directories, and writing them.

A *lane* is one seed's host side in a loop: its envs, normaliser, episode statistics and
the eval.csv / train.csv of its run directory. Lanes resumed from the same checkpoint step
train together as one *group*: one vmapped program steps them all. Both loops

* claim their run directories and pick the step each resumes from (`train_pending`),
* load each lane's agent state and host state from that checkpoint (`load_checkpoints`),
  holding states in the programs' raw form (`key_codec`) stacked over lanes
  (`stack_lanes`, `index_lane`),
* and write what a run directory receives through one `RunGroup`: evaluation and log rows
  (CSV, then the trackers of `pglab.training.tracking`: TensorBoard, W&B, then the
  callbacks), evaluation videos, NaN checks, checkpoints, and done.json.

The loops themselves (`pglab.training.offpolicy`, `pglab.training.onpolicy`) keep only
what differs: how a lane collects experience and how the agent learns from it.
"""

from __future__ import annotations

import collections
import contextlib
import json
import time
from pathlib import Path
from typing import Any, Callable, Protocol, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from pglab.io import atomic_write
from pglab.training.callbacks import Stops, run_summary
from pglab.training.checkpoint import (CheckpointError, load_pytree, resume_steps,
                                       save_pytree, tidy_checkpoints)
from pglab.training.evaluation import evaluate
from pglab.training.lock import RunLocked
from pglab.training.rundir import CSVLog, claim_run_dir, read_json, save_checkpoint, write_done
from pglab.training.spec import RunProtocol, TrainingDiverged
from pglab.training.tracking import (EvalVideo, RunTracking, TensorBoardTracker, Tracker,
                                     check_tracking, require_tensorboard, video_name)

__all__ = ["Member", "train_pending", "load_checkpoints", "key_codec", "index_lane",
           "stack_lanes", "host_metrics", "checkpoint_files", "require_tensorboard",
           "RunGroup"]


class Lane(Protocol):
    """What `RunGroup` reads of a loop's lane."""

    seed: int
    run_dir: Path
    eval_log: CSVLog
    train_log: CSVLog
    episodes: int
    recent_returns: collections.deque
    recent_lengths: collections.deque


# ---------------------------------------------------------------------------------------
# claim and resume


Member = tuple[Any, int, Path]
"""(spec, seed, run directory) of one lane."""

_TRACKING: dict[Path, RunTracking] = {}
"""The `RunTracking` of each run directory `train_pending` holds claimed: a `RunGroup`
finds its lanes' here (the loops build groups from their members and know no tracking)."""


@contextlib.contextmanager
def _tracked(spec: Any, seed: int, run_dir: Path):
    """The claimed ``run_dir``'s tracking (`RunTracking.open`), registered for its `RunGroup`
    while the block runs, and closed when it ends (failed, if by an exception)."""
    tracking = RunTracking.open(spec, seed, run_dir)
    _TRACKING[run_dir] = tracking
    try:
        yield tracking
    except BaseException:
        tracking.close(failed=True)
        raise
    else:
        tracking.close()
    finally:
        _TRACKING.pop(run_dir, None)


def _record_tracking(run_dir: Path, spec: Any) -> None:
    """Bring a resumed run's config.json to this session's ``wandb`` and ``video_every``
    (not part of the run's identity: a claim leaves them as the run was started)."""
    path = run_dir / "config.json"
    on_disk = read_json(path)
    now = {**{k: v for k, v in on_disk.items() if k not in ("wandb", "video_every")},
           **spec.tracking_json()}
    if now != on_disk:
        atomic_write(path, json.dumps(now, indent=2) + "\n")


def train_pending(entries: Sequence[tuple[Any, list[Path]]],
                  train_group: Callable[[list[Member], int], list[dict]]
                  ) -> list[list[dict]]:
    """Claim every run directory of every (spec, dirs) entry (`claim_run_dir`: its lock is
    held until training ends), skip the finished ones, and train the rest with
    ``train_group(members, start)`` from the verified checkpoint `resume_steps` picks: lanes
    resumed from the same step train together (one vmapped group), different steps as
    separate groups. A run that another process is training is left to it: the others
    train, then `RunLocked` names it. Each claimed run's tracking (`RunTracking`: its W&B
    run, its videos) is open while its claim is held; a missing extra fails before anything
    is written (`check_tracking`). Returns each entry's summaries, one per seed, in seed
    order."""
    for spec, _ in entries:
        check_tracking(spec)
    summaries: dict[tuple[int, int], dict] = {}
    groups: dict[int, list[Member]] = collections.defaultdict(list)
    owner: dict[Path, int] = {}
    pending: list[Member] = []
    locked: list[str] = []
    with contextlib.ExitStack() as held:
        for e, (spec, dirs) in enumerate(entries):
            for seed, d in zip(spec.seeds, dirs):
                try:
                    status = held.enter_context(claim_run_dir(d, spec.config_json(seed)))
                except RunLocked as err:
                    locked.append(str(err))
                    continue
                if status == "done":
                    summaries[e, seed] = read_json(d / "done.json")
                    continue
                if status == "resume":
                    _record_tracking(d, spec)
                held.enter_context(_tracked(spec, seed, d))
                pending.append((spec, seed, d))
                owner[d] = e
        starts = resume_steps([d / "checkpoints" for _, _, d in pending])
        for member, start in zip(pending, starts):
            run_spec, _, d = member
            tidy_checkpoints(d / "checkpoints", start, run_spec.loop.keep_checkpoints)
            groups[start].append(member)
        for start in sorted(groups):
            members = groups[start]
            for (_, seed, d), summary in zip(members, train_group(members, start)):
                summaries[owner[d], seed] = summary
    if locked:
        raise RunLocked("; ".join(locked))
    return [[summaries[e, s] for s in spec.seeds] for e, (spec, _) in enumerate(entries)]


def load_checkpoints(progs: Any, states: Any, lanes: Sequence[Lane], start: int,
                     restore: Callable[[Any, Path, dict], None]) -> tuple[Any, list[dict]]:
    """Each lane's agent state and loop.json from its checkpoint at ``start``; ``restore(lane,
    checkpoint dir, loop.json)`` gives the lane its host side (raising `CheckpointError` for
    a damaged part). Returns the stacked raw states (``states``: fresh ones, the template)
    and the loop.json of each lane."""
    template = progs.typed(index_lane(states, 0))
    loaded, hosts = [], []
    for lane in lanes:
        ckpt = lane.run_dir / "checkpoints" / f"step_{start:09d}"
        state, _ = load_pytree(template, ckpt / "agent.npz")
        try:
            host = json.loads((ckpt / "loop.json").read_text())
        except (OSError, ValueError) as e:
            raise CheckpointError(f"{ckpt}: damaged checkpoint ({e})") from e
        restore(lane, ckpt, host)
        loaded.append(progs.raw(state))
        hosts.append(host)
    return stack_lanes(loaded), hosts


def checkpoint_files(state: Any, step: int, host: dict,
                     more: dict[str, Callable[[Path], Any]] | None = None
                     ) -> dict[str, Callable[[Path], Any]]:
    """The writers of one lane's checkpoint: agent.npz (the typed ``state``), ``more`` (name
    -> writer(path)), then loop.json (``host``)."""
    files: dict[str, Callable[[Path], Any]] = {
        "agent.npz": lambda p: save_pytree(state, p, {"step": step}), **(more or {})}
    files["loop.json"] = lambda p: atomic_write(p, json.dumps(host))
    return files


# ---------------------------------------------------------------------------------------
# states of compiled programs, stacked over lanes


def key_codec(init) -> tuple[Any, Any]:
    """(raw, typed): swap every typed PRNG key of ``init``'s state for its key data and back."""
    shapes = jax.eval_shape(init, jax.random.key(0))
    leaves, treedef = jax.tree_util.tree_flatten(shapes)
    is_key = [jnp.issubdtype(x.dtype, jax.dtypes.prng_key) for x in leaves]
    impls = [jax.random.key_impl(jax.random.key(0)) if k else None for k in is_key]

    def raw(tree):
        return jax.tree_util.tree_unflatten(treedef, [
            jax.random.key_data(x) if k else x
            for x, k in zip(treedef.flatten_up_to(tree), is_key)])

    def typed(tree):
        return jax.tree_util.tree_unflatten(treedef, [
            jax.random.wrap_key_data(x, impl=impl) if k else x
            for x, k, impl in zip(treedef.flatten_up_to(tree), is_key, impls)])

    return raw, typed


def index_lane(tree: Any, i: int) -> Any:
    return jax.tree_util.tree_map(lambda x: x[i], tree)


def stack_lanes(trees: Sequence[Any]) -> Any:
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *trees)


def host_metrics(metrics: dict) -> dict[str, np.ndarray]:
    """A program's metrics ([lanes] each) as numpy arrays."""
    return {k: np.asarray(v) for k, v in jax.device_get(metrics).items()}


# ---------------------------------------------------------------------------------------
# what a group writes


SPACES_NAME = "spaces.json"
"""What a loaded policy needs of the env, written when a run starts (`pglab.load_policy`
reads it instead of making the env)."""


def spaces_record(obs_dim: int, act_dim: int, discrete: bool, act_low: Any, act_high: Any,
                  action_dtype: Any, one_hot: tuple[int, int] | None = None,
                  flatten: dict | None = None) -> dict:
    """The contents of ``spaces.json``: flat observation size, action size and kind, the
    action box (None for Discrete), the env's action dtype, the (n, start) of a Discrete
    observation space fed one-hot (None otherwise), and, only for a Dict or Tuple
    observation space the env flattens, its structure (``flatten``:
    `pglab.envs.make.observation_structure`)."""
    box = lambda b: None if b is None else np.asarray(b, np.float64).tolist()
    return {"obs_dim": int(obs_dim), "act_dim": int(act_dim), "discrete": bool(discrete),
            "act_low": box(act_low), "act_high": box(act_high),
            "action_dtype": str(np.dtype(action_dtype)),
            "one_hot": None if one_hot is None else [int(one_hot[0]), int(one_hot[1])],
            **({} if flatten is None else {"flatten": flatten})}


def write_spaces(run_dir: Path, record: dict) -> None:
    """Write ``spaces.json`` unless it already holds ``record`` (a resume rewrites nothing).

    A Dict or Tuple observation the env flattens is also recorded in config.json, as
    ``observation: {flatten: <structure>}``: what a reader of the run's settings expects
    to find there. The env, not the run spec, decides it, so it is written once the env
    exists and is no part of the run's identity (`pglab.training.rundir.IDENTITY_EXCLUDED`).
    """
    path = Path(run_dir) / SPACES_NAME
    text = json.dumps(record, sort_keys=True)
    try:
        unchanged = path.read_text() == text
    except OSError:
        unchanged = False
    if not unchanged:
        atomic_write(path, text)
    if "flatten" in record:
        config = Path(run_dir) / "config.json"
        on_disk = read_json(config)
        if on_disk.get("observation") != {"flatten": record["flatten"]}:
            atomic_write(config, json.dumps({**on_disk, "observation":
                                             {"flatten": record["flatten"]}}, indent=2) + "\n")


class RunGroup:
    """The run directories of one group of lanes, and what the loop writes to them.

    Rows go only to lanes still live at their step (`pglab.training.callbacks.Stops`: a
    callback's True stops its lane), each row to the CSV, then to the lane's trackers
    (`pglab.training.tracking`: TensorBoard when ``tensorboard``, and what `train_pending`
    opened for the run, W&B), then to its callbacks; the trackers come first, so that W&B
    holds every row the CSV does even when a callback raises. A run with ``video_every``
    has its eval env wrapped in `EvalVideo`: the first episode of every N-th evaluation
    goes to RUN/videos/, then to the trackers. ``wall_time`` counts on from a resumed checkpoint's.
    """

    def __init__(self, lanes: Sequence[Lane], callbacks: Sequence[Sequence[Callable]],
                 protocol: RunProtocol, tensorboard: bool, divergence_advice: str,
                 spaces: dict):
        self.lanes = list(lanes)
        for lane in self.lanes:
            write_spaces(lane.run_dir, spaces)
        self.protocol = protocol
        self.stops = Stops(callbacks, [(lane.run_dir, lane.seed) for lane in self.lanes])
        self.advice = divergence_advice
        self.tracking = [_TRACKING.get(lane.run_dir, RunTracking()) for lane in self.lanes]
        self.trackers: list[list[Tracker]] = [
            ([TensorBoardTracker(lane.run_dir)] if tensorboard else []) + t.trackers
            for lane, t in zip(self.lanes, self.tracking)]
        for lane, t in zip(self.lanes, self.tracking):
            if t.video_every is not None:
                if getattr(lane, "eval_env", None) is None:
                    raise ValueError(f"--video-every: {lane.run_dir} is trained by a loop "
                                     f"that evaluates without a host env to film")
                lane.eval_env = EvalVideo(lane.eval_env)
        self.last_eval = "–"
        self.start_clock(0, 0.0)

    def start_clock(self, step: int, elapsed: float) -> None:
        """Count wall time on from ``elapsed`` (a resumed run's), and rates from ``step``."""
        self._elapsed, self._t0 = elapsed, time.perf_counter()
        self._rate_mark = (step, self._t0)

    def wall(self) -> float:
        return self._elapsed + time.perf_counter() - self._t0

    def truncate(self, start: int) -> None:
        """Drop the rows written after the checkpoint at ``start`` (all of them when 0: a run
        killed before its first checkpoint starts over)."""
        for lane in self.lanes:
            lane.eval_log.truncate_after(start if start > 0 else -1)
            lane.train_log.truncate_after(start if start > 0 else -1)

    def check_finite(self, metrics: dict[str, np.ndarray], step: int) -> None:
        """Raise `TrainingDiverged` naming the first NaN or infinite metric of any lane."""
        for name, values in metrics.items():
            values = np.asarray(values)
            for i, lane in enumerate(self.lanes):
                if not np.isfinite(values[i]):
                    raise TrainingDiverged(
                        f"{name} became {values[i]} at step {step} for seed {lane.seed} "
                        f"({lane.run_dir}); the run stopped and its last checkpoint is kept. "
                        f"{self.advice}, or resume with other settings in a new --out")

    def evaluate(self, step: int, act: Callable, states: Any) -> None:
        """Evaluate every lane (`pglab.training.evaluation`) and write its eval.csv row, and
        the video of the lanes that film this evaluation."""
        filmed = [i for i, (lane, t) in enumerate(zip(self.lanes, self.tracking))
                  if self.stops.live(i, step) and t.records_video(len(lane.eval_log.rows()))]
        for i in filmed:
            self.lanes[i].eval_env.record(self.tracking[i].videos / video_name(step))
        results = evaluate(act, states, self.lanes, self.protocol.eval_episodes,
                           self.protocol.eval_seed_offset)
        self.write_evaluations(step, results,
                               {i: self.lanes[i].eval_env.take() for i in filmed})

    def write_evaluations(self, step: int, results: Sequence[tuple[float, float, float]],
                          videos: dict[int, Path | None] | None = None) -> None:
        """Write each live lane's eval.csv row of ``results`` (per lane: return mean, return
        std, episode length mean), to its trackers, with lane i's video ``videos[i]`` if
        any, then to its callbacks; for a loop that evaluates by other means than
        `pglab.training.evaluation` too (the compiled loop)."""
        for i, (lane, (mean, std, length)) in enumerate(zip(self.lanes, results)):
            if not self.stops.live(i, step):
                continue
            row = {"step": step, "return_mean": mean, "return_std": std,
                   "episode_length_mean": length, "wall_time": self.wall()}
            lane.eval_log.append(row)
            video = (videos or {}).get(i)
            for tracker in self.trackers[i]:
                tracker.row("eval", step, row)
                if video is not None:
                    tracker.video(step, video)
            self.stops.emit(i, "eval", step, row)
        self.last_eval = f"{np.mean([r[0] for r in results]):.1f}"

    def log(self, step: int, metrics: dict[str, np.ndarray],
            extra: Callable[[int], dict] | None = None, **leading: Any) -> None:
        """Check ``metrics`` ([lanes] each) and write each lane's train.csv row: ``leading``
        after the step, the episode statistics and the rate, then ``extra(i)``, then the
        metrics its columns name."""
        self.check_finite(metrics, step)
        now = time.perf_counter()
        rate = (step - self._rate_mark[0]) / max(now - self._rate_mark[1], 1e-9)
        self._rate_mark = (step, now)
        wall = self.wall()
        for i, lane in enumerate(self.lanes):
            if not self.stops.live(i, step):
                continue
            row = {"step": step, **leading, "episodes": lane.episodes,
                   "episode_return_mean": float(np.mean(lane.recent_returns))
                   if lane.recent_returns else None,
                   "episode_length_mean": float(np.mean(lane.recent_lengths))
                   if lane.recent_lengths else None,
                   "steps_per_second": rate, "wall_time": wall}
            if extra is not None:
                row.update(extra(i))
            columns = lane.train_log.columns
            row.update({k: float(v[i]) for k, v in metrics.items() if k in columns})
            lane.train_log.append(row)
            for tracker in self.trackers[i]:
                tracker.row("log", step, row)
            self.stops.emit(i, "log", step, row)

    def checkpoint(self, step: int, files: Callable[[int], dict[str, Callable[[Path], Any]]],
                   only: Sequence[int] | None = None) -> None:
        """Checkpoint each live lane (of ``only``, if given) with ``files(i)``, once its rows
        are durable (`pglab.training.rundir.save_checkpoint`)."""
        for i, lane in enumerate(self.lanes):
            if not self.stops.live(i, step) or (only is not None and i not in only):
                continue
            save_checkpoint(lane.run_dir, step, files(i), self.protocol.keep_checkpoints,
                            (lane.eval_log, lane.train_log))

    def newly_stopped(self) -> list[int]:
        """The lanes a callback has stopped since the last call."""
        return self.stops.newly_stopped()

    def all_stopped(self) -> bool:
        return self.stops.all_stopped()

    def finish_early(self, lanes: Sequence[int], step: int, **extra: Any) -> None:
        """Write the done.json of ``lanes``, stopped at ``step`` by a callback."""
        for i in lanes:
            write_done(self.lanes[i].run_dir, run_summary(
                self.lanes[i], step, self.wall(), stopped_early=True, **extra))

    def finish(self, step: int, **extra: Any) -> list[dict]:
        """Write the done.json of every lane still running at the end (``step``), close the
        trackers, and return every lane's summary."""
        summaries = []
        for i, lane in enumerate(self.lanes):
            if self.stops.stopped[i] is not None:
                summary = read_json(lane.run_dir / "done.json")
            else:
                summary = run_summary(lane, step, self.wall(), **extra)
                write_done(lane.run_dir, summary)
            for tracker in self.trackers[i]:
                tracker.close()
            summaries.append(summary)
        return summaries
