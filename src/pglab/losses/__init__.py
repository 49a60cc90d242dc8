"""Pure loss and target functions (shapes in the docstrings)."""

from pglab.losses.policy import (
    adaptive_kl_beta, categorical_entropy, categorical_kl, categorical_log_prob,
    clipped_surrogate_loss, gaussian_entropy, gaussian_kl, gaussian_log_prob, kl_penalty_loss,
    policy_gradient_loss, surrogate_objective, value_loss,
)
from pglab.losses.returns import discounted_returns, gae
from pglab.losses.td import clipped_double_q_target, smoothed_target_action, soft_q_target

__all__ = [
    "clipped_double_q_target", "smoothed_target_action", "soft_q_target",
    "discounted_returns", "gae",
    "adaptive_kl_beta", "categorical_entropy", "categorical_kl", "categorical_log_prob",
    "clipped_surrogate_loss", "gaussian_entropy", "gaussian_kl", "gaussian_log_prob",
    "kl_penalty_loss", "policy_gradient_loss", "surrogate_objective", "value_loss",
]
