"""Pure loss and target functions (shapes in the docstrings)."""

from pglab.losses.td import clipped_double_q_target, smoothed_target_action, soft_q_target

__all__ = ["clipped_double_q_target", "smoothed_target_action", "soft_q_target"]
