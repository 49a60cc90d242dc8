"""Host loops, evaluation, checkpoints and run directories of the deep agents."""

from __future__ import annotations

from typing import Any, Sequence

from pglab.runtime import warn_if_cpu_unconfigured


def train(spec: Any, quiet: bool = False, *, cpus: Sequence[int] | None = None
          ) -> list[dict]:
    """Train a `pglab.training.spec.RunSpec` with the loop of its algorithm's family.

    With ``spec.cpu == "auto"``, several seeds, no callbacks and at least two CPUs in
    ``cpus`` (default: the CPUs this process may use), the seeds train as per-core groups,
    one process each (`pglab.training.seed_groups`); otherwise in this process, as one
    vmapped batch. Either way: the same run directories, one summary per seed in seed order.
    """
    from pglab.agents import ALGORITHMS
    from pglab.training.loops import train_here
    from pglab.training.seed_groups import seed_groups, train_seed_groups

    warn_if_cpu_unconfigured()

    ALGORITHMS[spec.algo]   # an unknown algorithm fails here, in this process
    groups = seed_groups(spec, cpus)
    if groups:
        return train_seed_groups(spec, groups, quiet=quiet)
    return train_here(spec, quiet=quiet)


def train_batch(specs: Sequence[Any], quiet: bool = False) -> list[list[dict]]:
    """Train specs that share compiled programs together, in this process
    (`offpolicy.train_batch`: one vmapped batch of every seed of every spec); on-policy specs
    train one after another."""
    from pglab.training.loops import train_batch_here

    warn_if_cpu_unconfigured()
    return train_batch_here(specs, quiet=quiet)
