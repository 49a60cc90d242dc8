"""The theory tests compose lab functions with their own `jax.jit`, `jax.grad` and arrays, so
each test runs inside the lab's float64 scope (`pglab.theory.float64_scope`), as a user doing
the same would. Module- and session-scoped fixtures are set up before it: those that make
their own arrays take `@float64`. The lab's entry points scope themselves
(tests/theory/test_precision.py)."""

import pytest

from pglab.theory import float64_scope


@pytest.fixture(autouse=True)
def _lab_float64():
    with float64_scope():
        yield
