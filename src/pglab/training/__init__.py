"""Host loops, evaluation, checkpoints and run directories of the deep agents."""

from __future__ import annotations

from typing import Any, Sequence

from pglab.runtime import warn_if_cpu_unconfigured


def train(spec: Any, quiet: bool = False) -> list[dict]:
    """Train a `pglab.training.offpolicy.RunSpec` with the loop of its algorithm's family."""
    from pglab.agents import ALGORITHMS

    warn_if_cpu_unconfigured()

    if ALGORITHMS[spec.algo].family == "on-policy":
        from pglab.training.onpolicy import train as run
    else:
        from pglab.training.offpolicy import train as run
    return run(spec, quiet=quiet)


def train_batch(specs: Sequence[Any], quiet: bool = False) -> list[list[dict]]:
    """Train specs that share compiled programs together (`offpolicy.train_batch`: one vmapped
    batch of every seed of every spec); on-policy specs train one after another."""
    from pglab.agents import ALGORITHMS

    warn_if_cpu_unconfigured()

    if specs and ALGORITHMS[specs[0].algo].family == "off-policy":
        from pglab.training.offpolicy import train_batch as run_batch
        return run_batch(specs, quiet=quiet)
    return [train(s, quiet=quiet) for s in specs]
