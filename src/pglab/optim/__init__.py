"""Optimisers: SGLD and RMSProp-preconditioned SGLD as optax transformations (theory.md §10);
Fisher-vector products, conjugate gradient and the trust-region step and line search of
NPG/TRPO (theory.md §8)."""

from pglab.optim.sgld import (
    PreconditionedSGLDState, SGLDState, annealed_inverse_temperature, langevin_noise,
    preconditioned_sgld, preconditioned_sgld_terms, sgld,
)
from pglab.optim.trust_region import (
    LineSearchResult, backtracking_line_search, conjugate_gradient, fisher_vector_product,
    natural_step, tree_vdot,
)

__all__ = [
    "PreconditionedSGLDState", "SGLDState", "annealed_inverse_temperature", "langevin_noise",
    "preconditioned_sgld", "preconditioned_sgld_terms", "sgld",
    "LineSearchResult", "backtracking_line_search", "conjugate_gradient",
    "fisher_vector_product", "natural_step", "tree_vdot",
]
