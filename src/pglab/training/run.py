"""`Run`: one trained seed's run directory, and views of its files."""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pglab.training.rundir import read_json

__all__ = ["Run"]


def _typed(value: str) -> Any:
    if value == "":
        return None
    try:
        f = float(value)
    except ValueError:
        return value
    return int(f) if f.is_integer() and "." not in value and "e" not in value.lower() else f


def read_rows(path: Path) -> list[dict[str, Any]]:
    """A pglab CSV as rows of numbers (int where integral, empty cells None); [] if absent."""
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return [{k: _typed(v) for k, v in row.items()} for row in csv.DictReader(f)
                if None not in row.values()]


@dataclass(frozen=True)
class Run:
    """One trained seed: a run directory (README, "Run directories") and views of its files."""

    dir: Path
    seed: int

    @property
    def config(self) -> dict:
        """The resolved config (config.json) as a dict."""
        return read_json(self.dir / "config.json")

    @property
    def evaluations(self) -> list[dict[str, Any]]:
        """eval.csv as a list of rows (numbers as int/float, empty cells as None)."""
        return read_rows(self.dir / "eval.csv")

    @property
    def train_log(self) -> list[dict[str, Any]]:
        """train.csv as a list of rows, like `evaluations`."""
        return read_rows(self.dir / "train.csv")

    @property
    def summary(self) -> dict | None:
        """done.json (None while the run is unfinished)."""
        p = self.dir / "done.json"
        return read_json(p) if p.exists() else None
