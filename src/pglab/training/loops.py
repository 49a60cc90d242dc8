"""The loop of an algorithm's family, run in this process: the one place that maps a
family to its loop module (`pglab.training.train` and a seed group's process both use it)."""

from __future__ import annotations

from typing import Any, Sequence


def train_here(spec: Any, quiet: bool = False) -> list[dict]:
    """Train every seed of ``spec`` in this process, as one vmapped batch."""
    from pglab.agents import ALGORITHMS

    if ALGORITHMS[spec.algo].family == "on-policy":
        from pglab.training.onpolicy import train
    else:
        from pglab.training.offpolicy import train
    return train(spec, quiet=quiet)


def train_batch_here(specs: Sequence[Any], quiet: bool = False) -> list[list[dict]]:
    """Train specs that share compiled programs together, in this process
    (`offpolicy.train_batch`: one vmapped batch of every seed of every spec); on-policy specs
    train one after another."""
    from pglab.agents import ALGORITHMS

    if specs and ALGORITHMS[specs[0].algo].family == "off-policy":
        from pglab.training.offpolicy import train_batch
        return train_batch(specs, quiet=quiet)
    from pglab.training.onpolicy import train
    return [train(s, quiet=quiet) for s in specs]
