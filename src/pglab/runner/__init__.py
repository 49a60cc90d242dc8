"""Sweeps: specs (YAML) → plans (run specs in deterministic directories) → backends."""

from pglab.runner.backends import BACKENDS, run_plan
from pglab.runner.plan import Plan, estimate_seconds, expand, write_plan
from pglab.runner.spec import SpecError, SweepSpec, load_sweep, parse_sweep, scaled
from pglab.runner.status import SweepStatus

__all__ = ["BACKENDS", "Plan", "SpecError", "SweepSpec", "SweepStatus", "estimate_seconds",
           "expand", "load_sweep", "parse_sweep", "run_plan", "scaled", "write_plan"]
