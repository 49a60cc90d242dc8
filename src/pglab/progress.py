"""Rich progress bars on stderr, shared by every long-running command (`--quiet` disables)."""

from __future__ import annotations

from contextlib import contextmanager
from typing import Callable, Iterator

from rich.console import Console
from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                           TimeElapsedColumn, TimeRemainingColumn)


@contextmanager
def progress_bar(description: str, quiet: bool = False) -> Iterator[Callable[[int, int], None]]:
    """Yield `update(done, total)`; draws a bar on stderr unless `quiet`."""
    if quiet:
        yield lambda done, total: None
        return
    progress = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                        TimeElapsedColumn(), TimeRemainingColumn(),
                        console=Console(stderr=True), transient=True)
    with progress:
        task = progress.add_task(description, total=None)

        def update(done: int, total: int) -> None:
            progress.update(task, completed=done, total=total)

        yield update


@contextmanager
def status(description: str, quiet: bool = False) -> Iterator[Callable[[str], None]]:
    """Yield `say(text)` that updates a spinner line on stderr (for steps without a count)."""
    if quiet:
        yield lambda text: None
        return
    console = Console(stderr=True)
    with console.status(description) as st:
        yield lambda text: st.update(f"{description}: {text}")


@contextmanager
def training_progress(description: str, total: int, start: int = 0, quiet: bool = False
                      ) -> Iterator[Callable[..., None]]:
    """Yield `update(done, **fields)` for a training run: steps, steps/s and free fields
    (e.g. ``eval="1234.5"``) shown after the bar."""
    if quiet:
        yield lambda done, **fields: None
        return
    progress = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                        TextColumn("{task.fields[rate]}"), TextColumn("{task.fields[info]}"),
                        TimeElapsedColumn(), TimeRemainingColumn(),
                        console=Console(stderr=True), transient=True)
    import time
    with progress:
        task = progress.add_task(description, total=total, completed=start, rate="", info="")
        last = [start, time.perf_counter()]
        drawn = [0.0]

        def update(done: int, **fields: str) -> None:
            now = time.perf_counter()
            # Loops call this every env step; rich's update costs ~10 µs, so only a few
            # calls per second reach it (the bar refreshes at 10 Hz anyway).
            if now - drawn[0] < 0.1 and done < total:
                return
            drawn[0] = now
            rate = None
            if now - last[1] >= 1.0:
                rate = f"{(done - last[0]) / (now - last[1]):,.0f} steps/s"
                last[:] = [done, now]
            extra = {"info": " ".join(f"{k} {v}" for k, v in fields.items())} if fields else {}
            if rate is not None:
                extra["rate"] = rate
            progress.update(task, completed=done, **extra)

        yield update
