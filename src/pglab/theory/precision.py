"""float64 for the exact lab, in the lab's own scope.

The lab compares gaps down to 1e-12 and counts iterations up to 1e53, which float32 cannot
resolve, so it computes in float64. It does so inside JAX's x64 context
(`jax.enable_x64(True)`, thread-local) around each public entry point, never by flipping
`jax_enable_x64` for the process: a process that imports `pglab.theory` next to the deep
agents keeps those in float32.

Called from outside the scope, an entry point returns its arrays as numpy float64: JAX
arithmetic on a float64 JAX array outside the scope would silently compute in float32, numpy
and Python arithmetic keep float64. Inside the scope (lab functions calling each other, under
`jax.jit`) results stay JAX arrays. `FiniteMDP` and other objects are returned as they are.

Code that composes lab functions with its own `jax.jit`, `jax.vmap` or `jax.grad` needs the
scope around that code too (`float64_scope()`, or `float64` on its function): a transformation
applied outside it rounds float64 arguments to float32 at its boundary, before the lab's own
scope is entered.
"""

from __future__ import annotations

import functools
from typing import Any, Callable, TypeVar

import jax
import numpy as np

__all__ = ["float64", "float64_scope"]

F = TypeVar("F", bound=Callable)


def float64_scope():
    """A context in which JAX computes in float64 (arrays, jitted calls, transformations);
    the previous mode comes back on exit. Thread-local: other threads keep theirs."""
    return jax.enable_x64(True)


def float64(fn: F) -> F:
    """``fn`` run inside `float64_scope()`, its arrays returned as numpy when the caller is
    outside the scope. Put it outermost (above `jax.jit`): a jit entered outside the scope
    would round the arguments first."""

    @functools.wraps(fn)
    def in_float64(*args, **kwargs):
        if jax.config.jax_enable_x64:
            return fn(*args, **kwargs)
        with jax.enable_x64(True):
            return _to_numpy(fn(*args, **kwargs))

    return in_float64  # type: ignore[return-value]


def _to_numpy(x: Any) -> Any:
    """Concrete JAX arrays in ``x`` (through tuples, named tuples, lists and dicts) as numpy
    arrays; tracers, PRNG keys and other objects unchanged."""
    if isinstance(x, jax.Array):
        if isinstance(x, jax.core.Tracer) or jax.numpy.issubdtype(x.dtype, jax.dtypes.prng_key):
            return x
        return np.asarray(x)
    if isinstance(x, tuple):
        items = [_to_numpy(v) for v in x]
        return type(x)(*items) if hasattr(x, "_fields") else tuple(items)
    if isinstance(x, list):
        return [_to_numpy(v) for v in x]
    if isinstance(x, dict):
        return {k: _to_numpy(v) for k, v in x.items()}
    return x
