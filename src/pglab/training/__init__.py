"""Host loops, evaluation, checkpoints and run directories of the deep agents."""

from __future__ import annotations

from typing import Any


def train(spec: Any, quiet: bool = False) -> list[dict]:
    """Train a `pglab.training.offpolicy.RunSpec` with the loop of its algorithm's family."""
    from pglab.agents import ALGORITHMS

    if ALGORITHMS[spec.algo].family == "on-policy":
        from pglab.training.onpolicy import train as run
    else:
        from pglab.training.offpolicy import train as run
    return run(spec, quiet=quiet)
