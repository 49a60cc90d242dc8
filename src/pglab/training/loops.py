"""The loop of an algorithm's family, run in this process: the one place that maps a
family to its loop module (`pglab.training.train` and a seed group's process both use it)."""

from __future__ import annotations

from typing import Any, Sequence


def loop_train(spec: Any):
    """The ``train`` function of the loop that trains ``spec``: the compiled loop
    (`pglab.training.compiled`) for an on-policy algorithm on a ``jax:`` env id, else the
    host loop of the algorithm's family (off-policy algorithms on ``jax:`` ids step their
    host view)."""
    from pglab.agents import ALGORITHMS

    if ALGORITHMS[spec.algo].family == "off-policy":
        from pglab.training import offpolicy
        return offpolicy.train
    from pglab.training import compiled, onpolicy
    return compiled.train if compiled.uses_compiled_loop(spec) else onpolicy.train


def train_here(spec: Any, quiet: bool = False) -> list[dict]:
    """Train every seed of ``spec`` in this process, as one vmapped batch (`loop_train`)."""
    return loop_train(spec)(spec, quiet=quiet)


def train_batch_here(specs: Sequence[Any], quiet: bool = False) -> list[list[dict]]:
    """Train specs that share compiled programs together, in this process
    (`offpolicy.train_batch`: one vmapped batch of every seed of every spec); on-policy specs
    train one after another."""
    from pglab.agents import ALGORITHMS

    if specs and ALGORITHMS[specs[0].algo].family == "off-policy":
        from pglab.training.offpolicy import train_batch
        return train_batch(specs, quiet=quiet)
    return [loop_train(s)(s, quiet=quiet) for s in specs]
