"""Reading run directories and drawing what they hold (never writes into them)."""

from pglab.results.curves import load_eval, learning_curve, plot_learning_curves

__all__ = ["load_eval", "learning_curve", "plot_learning_curves"]
