"""pglab: policy-gradient reinforcement learning, from exact theory to deep continuous control."""

__version__ = "0.1.0"

# Importing pglab changes no process state; the `pglab` command, and library users who
# want it, call configure_cpu() before JAX starts (README, "Numerics and the CPU runtime").
from pglab.runtime import configure_cpu

_API = ("ConfigError", "Policy", "Run", "default_config", "evaluate", "list_algorithms",
        "list_presets", "load_policy", "train")


def __getattr__(name: str):
    # The API loads on first use (PEP 562): `pglab.policy.NumpyPolicy` runs an exported
    # policy with numpy alone, and `import pglab` must not import JAX for it.
    if name in _API:
        from pglab import api

        return getattr(api, name)
    raise AttributeError(f"module 'pglab' has no attribute {name!r}")


__all__ = ["ConfigError", "Policy", "Run", "configure_cpu", "default_config", "evaluate",
           "list_algorithms", "list_presets", "load_policy", "train", "__version__"]
