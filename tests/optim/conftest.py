"""These tests check formulas against scipy, numpy and hand computations at float64 precision
(rtol down to 1e-12), so each runs in a float64 scope (`jax.enable_x64`, thread-local; the
process default stays float32). The deep agents use the same functions in float32, and their
tests run that way (tests/agents, tests/training); the dtype tests here check that float32
inputs stay float32 even in float64 mode."""

import jax
import pytest


@pytest.fixture(autouse=True)
def _float64():
    with jax.enable_x64(True):
        yield
