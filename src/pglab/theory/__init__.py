"""The exact theory lab: finite MDPs, exact evaluation, exact-gradient methods and their bounds.

The lab computes in float64 (its checks compare gaps down to 1e-12): every public function
runs in its own float64 scope (`pglab.theory.precision`) and returns float64 arrays, while
the rest of the process keeps JAX's default float32. Importing this package changes no JAX
setting. Composing lab functions with your own `jax.jit`/`vmap`/`grad` takes
`float64_scope()` around that code.
"""

from pglab.theory.precision import float64, float64_scope
from pglab.theory.mdp import FiniteMDP, bandit, chain, random_mdp, two_state
from pglab.theory.evaluation import (
    advantage, evaluate, optimal, policy_iteration, q_pi, soft_optimal, soft_q_pi,
    soft_v_pi, soft_value, soft_value_iteration, softmax_policy, v_pi, value,
    value_iteration, visitation,
)

__all__ = [
    "float64", "float64_scope",
    "FiniteMDP", "bandit", "chain", "random_mdp", "two_state",
    "advantage", "evaluate", "optimal", "policy_iteration", "q_pi", "soft_optimal",
    "soft_q_pi", "soft_v_pi", "soft_value", "soft_value_iteration", "softmax_policy",
    "v_pi", "value", "value_iteration", "visitation",
]
