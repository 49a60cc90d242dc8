"""pglab: policy-gradient reinforcement learning, from exact theory to deep continuous control."""

import os
import sys

__version__ = "0.1.0"


def _configure_xla() -> None:
    """Avoid XLA CPU's intermittent hang on vmapped programs.

    On jaxlib 0.10.2 a jitted, vmapped computation on the CPU occasionally never completes:
    the caller waits on the result while every Eigen worker thread sleeps (seen here in
    `make test`; reported upstream, e.g. jax-ml/jax#25861 and PyAutoFit#1530, where the
    multi-threaded Eigen pool is the culprit). pglab therefore runs Eigen single-threaded
    and dispatches synchronously, unless the user has set XLA_FLAGS or sets
    PGLAB_XLA_DEFAULTS=0. This must happen before JAX creates its CPU backend.
    """
    if os.environ.get("PGLAB_XLA_DEFAULTS", "1") == "0":
        return
    if "jax" not in sys.modules and "--xla_cpu_multi_thread_eigen" not in os.environ.get(
            "XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                                   + " --xla_cpu_multi_thread_eigen=false").strip()
    import jax

    jax.config.update("jax_cpu_enable_async_dispatch", False)


_configure_xla()


from pglab.api import (  # noqa: E402  (after the XLA configuration above)
    ConfigError, Policy, Run, default_config, evaluate, list_algorithms, list_presets,
    load_policy, train,
)

__all__ = ["ConfigError", "Policy", "Run", "default_config", "evaluate", "list_algorithms",
           "list_presets", "load_policy", "train", "__version__"]
