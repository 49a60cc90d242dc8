"""Progress of a set of runs, read from their run directories, so every backend (and the
per-core seed groups of `pglab.training.seed_groups`) reports the same way."""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path
from typing import Sequence

from pglab.runner.plan import Task

__all__ = ["SweepStatus", "StatusDisplay"]


def _last_step(run_dir: Path) -> int:
    if (run_dir / "done.json").exists():
        return -1
    path = run_dir / "train.csv"
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - 4096))
            lines = f.read().decode(errors="replace").strip().splitlines()
        return int(float(lines[-1].split(",", 1)[0])) if len(lines) > 1 else 0
    except (OSError, ValueError, IndexError):
        return 0


class SweepStatus:
    """Runs done / running / failed / left, env steps so far, rate and ETA."""

    def __init__(self, tasks: Sequence[Task]):
        self.tasks = list(tasks)
        self.running: set[int] = set()
        self.failed: dict[int, str] = {}
        self.t0 = time.perf_counter()
        self.steps0 = self.steps_done()
        self.lock = threading.Lock()

    def steps_done(self) -> int:
        total = 0
        for t in self.tasks:
            for d in t.run_dirs:
                s = _last_step(d)
                total += t.steps if s < 0 else min(s, t.steps)
        return total

    def counts(self) -> dict[str, int]:
        runs = [(i, d) for i, t in enumerate(self.tasks) for d in t.run_dirs]
        done = sum((d / "done.json").exists() for _, d in runs)
        running = sum(1 for i, d in runs if i in self.running and not (d / "done.json").exists())
        # A failed batch may have finished some of its grid points (see _run_local).
        failed = sum(1 for i, d in runs if i in self.failed and not (d / "done.json").exists())
        return {"done": done, "running": running, "failed": failed,
                "left": len(runs) - done - running - failed}

    def line(self) -> str:
        c = self.counts()
        total = sum(t.steps * len(t.run_dirs) for t in self.tasks)
        done = self.steps_done()
        dt = time.perf_counter() - self.t0
        rate = (done - self.steps0) / dt if dt > 0 else 0.0
        eta = (total - done) / rate if rate > 0 else float("nan")
        eta_s = "–" if eta != eta else time.strftime("%H:%M:%S", time.gmtime(eta))
        return (f"runs: {c['done']} done, {c['running']} running, {c['failed']} failed, "
                f"{c['left']} left · {done:,}/{total:,} env steps · {rate:,.0f} steps/s · "
                f"ETA {eta_s}")


class StatusDisplay:
    """A rich status line refreshed from the run directories every `period` seconds."""

    def __init__(self, status: SweepStatus, quiet: bool, period: float = 2.0):
        self.status, self.quiet, self.period = status, quiet, period
        self._stop = threading.Event()

    def __enter__(self):
        if self.quiet:
            return self
        from rich.console import Console
        self.console = Console(stderr=True)
        self.live = self.console.status(self.status.line())
        self.live.__enter__()
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()
        return self

    def _loop(self):
        while not self._stop.wait(self.period):
            self.live.update(self.status.line())

    def __exit__(self, *exc):
        self._stop.set()
        if not self.quiet:
            self.thread.join()
            self.live.__exit__(*exc)
            self.console.print(self.status.line(), highlight=False)
