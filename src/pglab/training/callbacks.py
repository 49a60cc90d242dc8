"""Callbacks of a training run: plain callables told of each evaluation and log row.

A callback is ``f(event) -> bool | None`` with ``event = {"kind": "eval" | "log", "step",
"row", "run"}`` (``row`` the eval.csv or train.csv row just written, ``run`` the
`pglab.training.run.Run` of that seed). Returning True stops that seed's run cleanly: the
loop writes its checkpoint at that step and a ``done.json`` with ``stopped_early: true``
(a rerun then leaves it alone), and the seed writes nothing after. Lanes trained together
keep stepping in lockstep until every lane has stopped or the budget is spent; a stopped
lane's numbers are simply not written. Enough for early stopping and for logging to any
tracker, with no class hierarchy.
"""

from __future__ import annotations

import math
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Sequence

from pglab.training.run import Run

Callback = Callable[[dict], "bool | None"]

__all__ = ["Callback", "Stops", "run_summary"]


class Stops:
    """Per-lane callbacks and the lanes they have stopped (``stopped[i]`` is the step)."""

    def __init__(self, callbacks: Sequence[Sequence[Callback]],
                 runs: Sequence[tuple[Path, int]]):
        self.callbacks = [tuple(c) for c in callbacks]
        self.runs = [Run(Path(d), int(s)) for d, s in runs]
        self.stopped: list[int | None] = [None] * len(self.runs)
        self._new: list[int] = []

    def active(self, i: int) -> bool:
        return self.stopped[i] is None

    def live(self, i: int, step: int) -> bool:
        """Whether lane ``i`` still writes at ``step`` (a lane stopping at ``step`` does)."""
        return self.stopped[i] is None or self.stopped[i] == step

    def emit(self, i: int, kind: str, step: int, row: dict[str, Any]) -> None:
        """Tell lane ``i``'s callbacks of ``row``; a True answer stops the lane at ``step``."""
        if not self.active(i):
            return
        event = {"kind": kind, "step": int(step), "row": dict(row), "run": self.runs[i]}
        # Every callback sees the event, even after one has asked to stop.
        if any([bool(cb(event)) for cb in self.callbacks[i]]):
            self.stopped[i] = int(step)
            self._new.append(i)

    def newly_stopped(self) -> list[int]:
        new, self._new = self._new, []
        return new

    def all_stopped(self) -> bool:
        return all(s is not None for s in self.stopped)


def run_summary(lane: Any, step: int, wall_time: float, stopped_early: bool = False,
                **extra: Any) -> dict[str, Any]:
    """The done.json of a lane (anything with ``seed`` and ``eval_log``) finishing at
    ``step``: its last evaluation, counts and times; ``extra`` adds loop-specific counts."""
    rows = lane.eval_log.rows()
    final = rows[-1] if rows else {}
    return {"seed": lane.seed, "step": int(step), **extra,
            "final_return_mean": float(final.get("return_mean", math.nan)),
            "evaluations": len(rows), "wall_time": wall_time,
            "stopped_early": bool(stopped_early),
            "finished": datetime.now(timezone.utc).isoformat(timespec="seconds")}
