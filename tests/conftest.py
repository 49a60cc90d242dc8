"""Shared fixtures. Kept generic: small MDPs of one fixed shape, so jitted code compiles once."""

import os
import sys

# Pin each test process to one CPU before JAX starts its CPU client. jaxlib 0.10.2's CPU
# runtime occasionally never finishes a program when its thread pool has several workers
# (seen here twice: every worker asleep, the caller waiting; also reported upstream, e.g.
# PyAutoFit#1530, where a pool of one never hung). With `pytest -n 2` each worker gets its
# own core, so the suite still uses both.
def _xdist_controller() -> bool:
    """Whether this process is pytest-xdist's controller (``-n N``, N > 0): it imports this
    file too, and the workers it starts inherit its affinity."""
    if os.environ.get("PYTEST_XDIST_WORKER"):
        return False
    args = sys.argv[1:] + os.environ.get("PYTEST_ADDOPTS", "").split()
    for i, a in enumerate(args):
        if a in ("-n", "--numprocesses"):
            return i + 1 < len(args) and args[i + 1] != "0"
        if a.startswith("--numprocesses="):
            return a.split("=", 1)[1] != "0"
        if a.startswith("-n") and not a.startswith("--") and len(a) > 2:
            return a[2:] != "0"
    return False


# Pinning the controller would put every worker on its CPU: it stays unpinned (it runs no
# tests), and each worker (or a plain run) takes its own CPU.
if hasattr(os, "sched_setaffinity") and not _xdist_controller():
    _cpus = sorted(os.sched_getaffinity(0))
    _worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    _index = int(_worker[2:]) if _worker[2:].isdigit() else 0
    os.sched_setaffinity(0, {_cpus[_index % len(_cpus)]})


def _share_compiled_programs() -> None:
    """One persistent XLA compilation cache for the whole run, subprocesses included.

    Most of the suite's time is XLA compiling the same small programs again: each test
    builds its agent afresh (new closures miss JAX's in-memory cache), and each CLI,
    sweep-worker and crash-harness subprocess starts empty. The on-disk cache keys on the
    program and the compile options, so a hit is the same executable. The directory is
    made by the process that owns the run (pytest-xdist's controller, or a plain pytest)
    and passed down in the environment, so every worker and subprocess shares it; a fresh
    clone starts empty, as CI does. ``JAX_COMPILATION_CACHE_DIR`` set by the caller wins.
    """
    import atexit
    import shutil
    import tempfile

    if os.environ.get("PYTEST_XDIST_WORKER") or "JAX_COMPILATION_CACHE_DIR" in os.environ:
        return
    path = tempfile.mkdtemp(prefix="pglab-test-xla-cache-")
    atexit.register(shutil.rmtree, path, ignore_errors=True)
    os.environ["JAX_COMPILATION_CACHE_DIR"] = path
    # JAX's defaults skip programs that compile in under a second: most of the suite's.
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.1")
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")


_share_compiled_programs()

import pglab  # noqa: E402

# The suite runs what the `pglab` command runs: single-threaded Eigen, synchronous dispatch
# (the other half of the mitigation above; README, "Numerics and the CPU runtime").
pglab.configure_cpu()

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from pglab.theory.mdp import FiniteMDP, random_mdp  # noqa: E402


@pytest.fixture(scope="session")
def mdp() -> FiniteMDP:
    """A random 5-state, 3-action MDP with γ = 0.9 and ρ uniform (theory.md's check instance)."""
    return random_mdp(5, 3, gamma=0.9, seed=0)


@pytest.fixture(scope="session")
def masked_mdp(mdp) -> FiniteMDP:
    """`mdp` with some actions masked: state 0 lacks action 2, state 3 lacks action 0 and
    state 4 has only action 0. Same shape as `mdp`, so compiled programs are shared."""
    mask = np.ones((5, 3), dtype=bool)
    mask[0, 2] = mask[3, 0] = mask[4, 1] = mask[4, 2] = False
    return FiniteMDP(mdp.P, mdp.r, mdp.gamma, mdp.rho, mask)


@pytest.fixture
def rng() -> np.random.Generator:
    """A fresh, seeded numpy generator per test."""
    return np.random.default_rng(12345)


# Formula tests (losses, optimisers) check against scipy, numpy and hand computations at
# float64 precision (rtol down to 1e-12), so each runs in a float64 scope (`jax.enable_x64`,
# thread-local; the process default stays float32). The deep agents use the same functions
# in float32, and their tests run that way (tests/agents, tests/training); the dtype tests
# in those directories check that float32 inputs stay float32 even in float64 mode.
_FLOAT64_DIRS = ("losses", "optim")


@pytest.fixture(autouse=True)
def _float64_formula_tests(request):
    import jax

    if request.path.parent.name in _FLOAT64_DIRS:
        with jax.enable_x64(True):
            yield
    else:
        yield
