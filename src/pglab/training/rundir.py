"""Run directories: the unit of truth of a training run.

Layout (a contract read by `pglab report`, sweeps and users' scripts)::

    RUN/config.json        fully resolved config, package versions
    RUN/eval.csv           step,return_mean,return_std,episode_length_mean,wall_time
    RUN/train.csv          step, episodes, losses, temperatures, noise scale, steps/s, …
                           (on-policy agents: ONPOLICY_TRAIN_COLUMNS, one row per rollout)
    RUN/checkpoints/step_NNNNNNNNN/   the newest complete checkpoints
    RUN/done.json          written last, when the run has finished
    RUN/lock               held (flock) by the process training the run: pglab.training.lock

CSV files are append-only during a run; on resume the rows after the checkpoint being
resumed are dropped (rewritten atomically), so an interrupted run never duplicates rows.
A checkpoint is written only after the CSVs are fsynced, so it never outlives the rows
written before it.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import platform
from contextlib import contextmanager
from importlib import metadata
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

from pglab import faults
from pglab.io import atomic_write, fsync_dir, is_temporary
from pglab.training.checkpoint import prune_checkpoints, write_checkpoint
from pglab.training.lock import LOCK_NAME, RunLock, clear_stale_holder

__all__ = ["EVAL_COLUMNS", "TRAIN_COLUMNS", "ONPOLICY_TRAIN_COLUMNS", "CSVLog", "versions",
           "prepare_run_dir", "claim_run_dir", "save_checkpoint", "read_json", "write_done",
           "IDENTITY_EXCLUDED"]

EVAL_COLUMNS = ("step", "return_mean", "return_std", "episode_length_mean", "wall_time")
TRAIN_COLUMNS = ("step", "episodes", "episode_return_mean", "episode_length_mean",
                 "critic_loss", "actor_loss", "q_mean", "alpha", "entropy", "beta_t",
                 "langevin_noise_ratio", "action_noise_sigma", "param_noise_stddev", "param_noise_distance",
                 "steps_per_second", "wall_time")
# train.csv of the on-policy agents: one row per rollout and update.
ONPOLICY_TRAIN_COLUMNS = ("step", "iteration", "episodes", "episode_return_mean",
                          "episode_length_mean", "policy_loss", "value_loss", "entropy", "kl",
                          "approx_kl", "clip_fraction", "kl_beta", "explained_variance", "lr",
                          "grad_norm", "surrogate_improvement", "line_search_accepted",
                          "step_fraction", "steps_per_second", "wall_time")
# Keys of config.json that may differ between the run on disk and a rerun of it.
IDENTITY_EXCLUDED = ("versions", "created", "steps", "wandb", "video_every", "observation")


def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for pkg in ("pglab", "jax", "jaxlib", "flax", "optax", "numpy", "gymnasium", "mujoco"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def read_json(path: str | os.PathLike) -> Any:
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: cannot read JSON ({e})") from None


def _format(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "nan" if math.isnan(v) else repr(v)
    return str(v)


class CSVLog:
    """An append-only CSV file with a fixed header."""

    def __init__(self, path: str | os.PathLike, columns: Iterable[str]):
        self.path = Path(path)
        self.columns = tuple(columns)
        if not self.path.exists():
            atomic_write(self.path, ",".join(self.columns) + "\n")
        else:
            header = self.path.read_text().split("\n", 1)[0].split(",")
            if tuple(header) != self.columns:
                raise ValueError(f"{self.path}: header {header} is not {list(self.columns)}; "
                                 f"the file belongs to another version or tool")

    def append(self, row: dict[str, Any]) -> None:
        unknown = set(row) - set(self.columns)
        if unknown:
            raise ValueError(f"{self.path}: unknown columns {sorted(unknown)}")
        line = ",".join(_format(row.get(c)) for c in self.columns) + "\n"
        faults.point("csv.append", self.path)
        try:
            with open(self.path, "a") as f:
                f.write(line)
                f.flush()
        except OSError as e:
            # A torn last line is dropped on resume (truncate_after); say which file.
            if e.filename is None:
                raise OSError(e.errno, e.strerror or str(e), str(self.path)) from e
            raise

    def sync(self) -> None:
        """Make the rows appended so far durable."""
        try:
            fd = os.open(self.path, os.O_RDONLY)
        except OSError as e:
            raise OSError(e.errno, e.strerror or str(e), str(self.path)) from e
        try:
            os.fsync(fd)
        except OSError as e:
            raise OSError(e.errno, e.strerror or str(e), str(self.path)) from e
        finally:
            os.close(fd)

    def rows(self) -> list[dict[str, str]]:
        with open(self.path, newline="") as f:
            return [r for r in csv.DictReader(f) if None not in r.values() and None not in r]

    def truncate_after(self, step: int) -> None:
        """Keep the rows with step <= ``step`` (and drop a torn last line), atomically."""
        keep = [r for r in self.rows() if r["step"] and int(float(r["step"])) <= step]
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=self.columns, lineterminator="\n")
        w.writeheader()
        w.writerows(keep)
        atomic_write(self.path, buf.getvalue())


def _identity(cfg: dict) -> dict:
    return {k: v for k, v in cfg.items() if k not in IDENTITY_EXCLUDED}


def _diff(a: Any, b: Any, prefix: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += _diff(a.get(k, "<missing>"), b.get(k, "<missing>"), f"{prefix}{k}.")
        return out
    return [] if a == b else [f"{prefix[:-1]}: {a!r} on disk, {b!r} now"]


def _not_a_run(name: str) -> bool:
    """Entries a directory may hold and still count as empty: the lock and the temporary
    files of a claim killed before config.json landed."""
    return name not in (".DS_Store", LOCK_NAME) and not is_temporary(name)


def _refusal(run_dir: Path, config: dict) -> str | None:
    """Why ``run_dir`` cannot be claimed for ``config`` (None: it can); reads only."""
    cfg_path = run_dir / "config.json"
    if cfg_path.exists():
        on_disk = read_json(cfg_path)
        diffs = _diff(_identity(on_disk), _identity(json.loads(json.dumps(config))))
        if diffs:
            return (f"{run_dir} holds a run with a different config ("
                    + "; ".join(diffs[:6]) + (" …" if len(diffs) > 6 else "")
                    + "); choose another --out or rerun with the original options "
                      "(--resume reuses them)")
        return None
    if run_dir.exists() and any(_not_a_run(p.name) for p in run_dir.iterdir()):
        return (f"{run_dir} exists and is not a pglab run directory (no config.json); "
                f"choose an empty or new --out")
    return None


def _finished(run_dir: Path, config: dict) -> bool:
    done = run_dir / "done.json"
    if not done.exists():
        return False
    summary = read_json(done)
    # A run a callback stopped early stays finished, whatever the budget asked now.
    return bool(summary.get("stopped_early")) or int(summary.get("step", -1)) >= int(
        config["steps"])


def prepare_run_dir(run_dir: str | os.PathLike, config: dict) -> str:
    """Claim ``run_dir`` for ``config`` and say what to do: "new", "resume" or "done".

    A directory holding the same config (ignoring versions, creation time and the step
    budget) is resumed, or reported done when `done.json` exists and its step count reaches
    the requested steps. A directory holding another config, or files that are not a run,
    is refused with the differences, and nothing in it is touched. The caller holds the
    run's lock (`claim_run_dir`).
    """
    run_dir = Path(run_dir)
    cfg_path = run_dir / "config.json"
    refusal = _refusal(run_dir, config)
    if refusal:
        raise ValueError(refusal)
    if cfg_path.exists():
        on_disk = read_json(cfg_path)
        if _finished(run_dir, config):
            return "done"
        done = run_dir / "done.json"
        if done.exists():
            done.unlink()  # a longer budget: continue from the last checkpoint
            fsync_dir(run_dir)
            faults.point("claim.done-removed", done)
        if on_disk.get("steps") != config["steps"]:
            atomic_write(cfg_path, json.dumps({**on_disk, "steps": config["steps"]}, indent=2))
        return "resume"
    atomic_write(cfg_path, json.dumps(config, indent=2) + "\n")
    return "new"


@contextmanager
def claim_run_dir(run_dir: str | os.PathLike, config: dict) -> Iterator[str]:
    """`prepare_run_dir` under the run's lock, held until the block ends; yields the status.

    A finished run is reported "done" without taking the lock (nothing of it is touched but
    a dead trainer's name in its lock file, `clear_stale_holder`),
    a refused one is refused before anything is created, and a run another process trains
    raises `pglab.training.lock.RunLocked` naming its pid. Temporary files left by a
    killed writer are removed once the lock is held.
    """
    run_dir = Path(run_dir)
    refusal = _refusal(run_dir, config)
    if refusal:
        raise ValueError(refusal)
    if (run_dir / "config.json").exists() and _finished(run_dir, config):
        clear_stale_holder(run_dir)
        yield "done"
        return
    with RunLock(run_dir) as lock:
        faults.point("claim.locked", lock.path)
        for p in run_dir.iterdir():
            if is_temporary(p.name) and p.is_file():
                p.unlink()
        yield prepare_run_dir(run_dir, config)


def save_checkpoint(run_dir: str | os.PathLike, step: int,
                    files: dict[str, Callable[[Path], Any]], keep: int,
                    logs: Iterable[CSVLog] = ()) -> Path:
    """Checkpoint ``run_dir`` at ``step`` (`write_checkpoint`: name -> writer(path)) once
    the rows of ``logs`` are durable, then prune to the newest ``keep``."""
    for log in logs:
        log.sync()
    root = Path(run_dir) / "checkpoints"
    path = write_checkpoint(root, step, files)
    prune_checkpoints(root, keep)
    return path


def write_done(run_dir: str | os.PathLike, summary: dict) -> None:
    atomic_write(Path(run_dir) / "done.json", json.dumps(summary, indent=2) + "\n")
