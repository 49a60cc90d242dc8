"""Hyperparameter search with Optuna (`pglab tune`): a tune spec (`pglab.tune.spec`) is one
sweep configuration with a search space; each trial trains its seeds as one vmapped batch
per env into normal run directories under ``OUT/trial=K/`` (`pglab.tune.study`), and
`pglab report` reads the study (`pglab.tune.report`). Needs ``pip install 'pglab[tune]'``."""

from pglab.tune.spec import SpecError, TuneSpec, load_tune, parse_tune

__all__ = ["SpecError", "TuneSpec", "load_tune", "parse_tune"]
