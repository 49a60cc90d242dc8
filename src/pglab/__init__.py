"""pglab: policy-gradient reinforcement learning, from exact theory to deep continuous control."""

__version__ = "0.1.0"

# Importing pglab changes no process state; the `pglab` command, and library users who
# want it, call configure_cpu() before JAX starts (README, "Numerics and the CPU runtime").
from pglab.runtime import configure_cpu

from pglab.api import (
    ConfigError, Policy, Run, default_config, evaluate, list_algorithms, list_presets,
    load_policy, train,
)

__all__ = ["ConfigError", "Policy", "Run", "configure_cpu", "default_config", "evaluate",
           "list_algorithms", "list_presets", "load_policy", "train", "__version__"]
