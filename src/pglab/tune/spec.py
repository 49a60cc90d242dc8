"""Tune specifications: one sweep configuration, a search space over its fields, an objective.

A tune spec is a sweep spec (`pglab.runner.spec`) with exactly one configuration and no
grid, plus the search space and the objective::

    name: ppo_cartpole
    envs: [CartPole-v1]
    seeds: [0, 1]                 # every trial trains these seeds as one vmapped batch
    steps: 50000                  # env steps per seed and env
    evaluation: {every: 5000, episodes: 5}
    settings: {n_envs: 8}         # fixed fields, as in a sweep
    configs:
      ppo:                        # the one configuration: algo, preset, hyperparams, settings
        algo: ppo
        hyperparams: zoo          # optional: start from each env's tuned settings
    search:                       # one entry per agent or loop field
      lr: {type: float, low: 1.0e-5, high: 1.0e-2, log: true}
      epochs: {type: int, low: 1, high: 10}          # optional step: 2, log: true
      n_steps: {type: categorical, choices: [64, 128, 256]}
    objective:
      last_k: 3                   # a run's score: the mean of its last k evaluations
      reference: {CartPole-v1: [random, 500]}   # several envs only: see below
    pruning: {startup_trials: 5, warmup_steps: 5000}   # --pruner median (default warm-up:
                                                       # one evaluation interval)

Everything the sweep spec has is checked by the sweep's own parser (same messages: file,
line and key). Each search entry is checked like a sweep grid: its ends (``low`` and
``high``) or each of its ``choices`` are applied to the typed agent and loop configs on
their own (`pglab.runner.spec.resolve`, on every env when ``hyperparams`` is set), so a
field that does not exist or a range the config refuses is one message naming
``search.KEY.low`` (or ``.high``, ``.choices``) and its line.

The objective, maximised: a seed's score is the mean ``return_mean`` of its last ``last_k``
evaluations; a trial's score on an env is the mean over its seeds. With one env that is the
trial's value. With several, each env's score is first mapped to ``(score - low) / (high -
low)`` by a fixed reference range, the way Atari scores are normalised by a random and a
human score (Mnih et al. 2015): ``low`` is ``random`` (the mean return of uniformly random
actions over ``max(10, episodes)`` episodes, computed once per study and stored in it) or
a number; ``high`` defaults to the env's gymnasium ``reward_threshold``, so an env
without one needs ``reference: {ENV: [low, high]}``. The value is the mean over envs. A
fixed range keeps every stored trial value comparable: a range taken from the trials
themselves (min–max, ranks) would change the meaning of values Optuna has already used.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pglab.runner.spec import (SpecError, SweepSpec, check_mapping, check_positive_int,
                               load_spec_yaml, parse_sweep, read_spec_text, resolve)

__all__ = ["SpecError", "Param", "Objective", "TuneSpec", "load_tune", "parse_tune",
           "PARAM_TYPES", "RANDOM"]

TUNE_KEYS = ("search", "objective", "pruning")
TOP_KEYS = ("name", "envs", "seeds", "steps", "evaluation", "settings", "configs") + TUNE_KEYS
PARAM_TYPES = ("float", "int", "categorical")
PARAM_KEYS = {"float": ("type", "low", "high", "log", "step"),
              "int": ("type", "low", "high", "log", "step"),
              "categorical": ("type", "choices")}
OBJECTIVE_KEYS = ("last_k", "reference")
PRUNING_KEYS = ("startup_trials", "warmup_steps")
RANDOM = "random"
"""A reference ``low`` meaning: the score of uniformly random actions on that env."""


@dataclass(frozen=True)
class Param:
    """One search dimension: Optuna's float, int or categorical distribution of a field."""

    name: str
    type: str
    low: float | int | None = None
    high: float | int | None = None
    log: bool = False
    step: float | int | None = None
    choices: tuple = ()

    def grid_values(self) -> list | None:
        """Every value of a finite dimension (categorical, int, float with a step), in
        order; None for a continuous one."""
        if self.type == "categorical":
            return list(self.choices)
        if self.type == "int":
            return list(range(int(self.low), int(self.high) + 1, int(self.step or 1)))
        if self.step is None:
            return None
        n = int(math.floor((self.high - self.low) / self.step + 1e-9))
        return [self.low + i * self.step for i in range(n + 1)]

    def to_json(self) -> dict:
        if self.type == "categorical":
            return {"type": self.type, "choices": list(self.choices)}
        return {"type": self.type, "low": self.low, "high": self.high, "log": self.log,
                "step": self.step}


@dataclass(frozen=True)
class Objective:
    last_k: int = 5
    reference: dict[str, tuple[Any, Any]] | None = None
    """env → (low, high) of the normalisation (several envs only); low may be `RANDOM`."""


@dataclass(frozen=True)
class TuneSpec:
    sweep: SweepSpec
    """The spec's sweep part: envs, seeds, steps, evaluation, settings, one configuration."""
    search: tuple[Param, ...]
    objective: Objective
    startup_trials: int = 5
    """--pruner median: trials that complete before any is pruned (n_startup_trials)."""
    warmup_steps: int | None = None
    """--pruner median: steps of a trial never pruned (n_warmup_steps); None: one
    evaluation interval, so the untrained policy's score never prunes."""

    @property
    def name(self) -> str:
        return self.sweep.name

    @property
    def config(self):
        return self.sweep.configs[0]

    @property
    def envs(self) -> tuple[str, ...]:
        return self.sweep.envs

    def identity(self) -> dict:
        """What determines the study's trials: a different identity at the same place is
        another study. Comments and layout of the file are not part of it."""
        c, sw = self.config, self.sweep
        return {"algo": c.algo, "preset": c.preset, "hyperparams": c.hyperparams,
                "settings": c.settings, "shared_settings": sw.settings, "envs": list(sw.envs),
                "seeds": list(sw.seeds), "steps": sw.steps, "eval_every": sw.eval_every,
                "eval_episodes": sw.eval_episodes,
                "search": {p.name: p.to_json() for p in self.search},
                "last_k": self.objective.last_k,
                "reference": {k: list(v) for k, v in (self.objective.reference or {}).items()}}

    def identity_json(self) -> str:
        return json.dumps(self.identity(), sort_keys=True, default=str)

    def resolve(self, params: dict, env: str) -> tuple[Any, Any]:
        """The (agent, loop) configs of one trial's ``params`` on ``env``."""
        return resolve(self.sweep, self.config, params, env=env)


def load_tune(path: str | Path) -> TuneSpec:
    """Read and validate a tune spec file."""
    return parse_tune(read_spec_text(path, "tune spec"), str(path))


def _sweep_text(text: str, where, data: dict) -> str:
    """``text`` with the tune-only top-level blocks blanked line for line, so the sweep
    parser checks the rest and its messages keep the file's line numbers."""
    starts = sorted((where.lines[(k,)], k) for k in data if (k,) in where.lines)
    if len({line for line, _ in starts}) != len(starts):
        raise where.error((), "write the tune spec in block style (one top-level key per "
                              "line), as in the example of `pglab.tune.spec`")
    lines = text.splitlines(keepends=True)
    for i, (line, key) in enumerate(starts):
        if key in TUNE_KEYS:
            end = starts[i + 1][0] - 1 if i + 1 < len(starts) else len(lines)
            for n in range(line - 1, end):
                lines[n] = "\n"
    return "".join(lines)


def _number(where, path: tuple, value: Any, integer: bool) -> float | int:
    if isinstance(value, str):
        try:   # YAML 1.1 reads 1e-4 (no dot) as a string
            value = float(value)
        except ValueError:
            pass
    if isinstance(value, float) and integer and value.is_integer():
        value = int(value)
    ok = isinstance(value, int) if integer else isinstance(value, (int, float))
    if isinstance(value, bool) or not ok or not math.isfinite(value):
        raise where.error(path, f"must be {'an integer' if integer else 'a number'}, "
                                f"got {value!r}")
    return value


def _param(where, name: str, raw: Any) -> Param:
    path = ("search", name)
    if not isinstance(raw, dict):
        raise where.error(path, f"a search entry is a mapping like {{type: float, low: 1e-4, "
                                f"high: 1e-2, log: true}}, got {raw!r}")
    kind = raw.get("type")
    if kind not in PARAM_TYPES:
        raise where.error(path + ("type",), f"must be one of {', '.join(PARAM_TYPES)}, got "
                                            f"{kind!r}")
    check_mapping(where, path, raw, PARAM_KEYS[kind])
    if kind == "categorical":
        choices = raw.get("choices")
        if not isinstance(choices, list) or not choices:
            raise where.error(path + ("choices",), f"a non-empty list of values, got "
                                                   f"{choices!r}")
        for c in choices:
            if not (c is None or isinstance(c, (bool, int, float, str))):
                raise where.error(path + ("choices",), f"Optuna's choices are numbers, "
                                                       f"strings, booleans or null; got {c!r}")
        if len({json.dumps(c) for c in choices}) != len(choices):
            raise where.error(path + ("choices",), "lists a value twice")
        return Param(name, kind, choices=tuple(choices))
    integer = kind == "int"
    for key in ("low", "high"):
        if key not in raw:
            raise where.error(path + (key,), f"missing: a {kind} entry needs low and high")
    low = _number(where, path + ("low",), raw["low"], integer)
    high = _number(where, path + ("high",), raw["high"], integer)
    if not low < high:
        raise where.error(path + ("high",), f"must be greater than low ({low!r}), got "
                                            f"{high!r}")
    log = raw.get("log", False)
    if not isinstance(log, bool):
        raise where.error(path + ("log",), f"must be true or false, got {log!r}")
    if log and low <= 0:
        raise where.error(path + ("low",), f"a log-uniform range needs low > 0, got {low!r}")
    step = raw.get("step")
    if step is not None:
        step = _number(where, path + ("step",), step, integer)
        if step <= 0:
            raise where.error(path + ("step",), f"must be positive, got {step!r}")
        if log:
            raise where.error(path + ("step",), "Optuna takes either log or step, not both")
    return Param(name, kind, low, high, log, step)


def _check_param(tune: TuneSpec, where, p: Param) -> None:
    """Each end (or choice) of ``p`` applied to the typed configs on its own, as a sweep
    checks each grid value; an error names the entry and its line."""
    c = tune.config
    prefix = f"configs.{c.name}.grid: "
    values = [("choices", v) for v in p.choices] if p.type == "categorical" else \
        [("low", p.low), ("high", p.high)]
    envs = tune.envs if c.hyperparams is not None else tune.envs[:1]
    for env in envs:
        on = f" (on {env}, with hyperparams {c.hyperparams})" if c.hyperparams else ""
        for key, value in values:
            try:
                tune.resolve({p.name: value}, env)
            except ValueError as e:
                raise where.error(("search", p.name, key),
                                  str(e).removeprefix(prefix) + on) from None


def _objective(where, raw: Any, envs: tuple[str, ...]) -> Objective:
    raw = check_mapping(where, ("objective",), raw, OBJECTIVE_KEYS)
    last_k = check_positive_int(where, ("objective", "last_k"), raw.get("last_k", 5))
    given = check_mapping(where, ("objective", "reference"), raw.get("reference"))
    for env in given:
        if env not in envs:
            raise where.error(("objective", "reference", env),
                              f"not one of the spec's envs ({', '.join(envs)})")
    if len(envs) == 1:
        if given:
            raise where.error(("objective", "reference"), "with one env the objective is its "
                                                          "raw score; a reference range "
                                                          "normalises several envs")
        return Objective(last_k, None)
    reference = {}
    for env in envs:
        path = ("objective", "reference", env)
        pair = given.get(env, [RANDOM, None])
        if not isinstance(pair, list) or len(pair) != 2:
            raise where.error(path, f"a [low, high] pair (low may be {RANDOM!r}), got {pair!r}")
        low, high = pair
        if low != RANDOM:
            low = _number(where, path, low, False)
        if high is None:
            high = reward_threshold(env)
            if high is None:
                raise where.error(path, f"gymnasium gives {env} no reward_threshold: give "
                                        f"its reference range, e.g. reference: {{{env}: "
                                        f"[{RANDOM}, HIGH]}} (several envs are averaged "
                                        f"after normalising each)")
        high = _number(where, path, high, False)
        if low != RANDOM and not low < high:
            raise where.error(path, f"low must be below high, got [{low}, {high}]")
        reference[env] = (low, high)
    return Objective(last_k, reference)


def reward_threshold(env: str) -> float | None:
    """The env's gymnasium ``reward_threshold`` (None where it has none or is not
    registered with gymnasium)."""
    import gymnasium

    import pglab.envs  # noqa: F401 - registers pglab's own envs

    try:
        value = gymnasium.spec(env).reward_threshold
    except Exception:  # noqa: BLE001 - any id gymnasium cannot look up has no threshold
        return None
    return None if value is None else float(value)


def parse_tune(text: str, source: str = "<string>") -> TuneSpec:
    """Parse and validate a tune spec; raises `SpecError` naming the line and key."""
    data, where = load_spec_yaml(text, source, TOP_KEYS)
    if "search" not in data:
        raise where.error(("search",), "missing: the fields to search, e.g. search: {lr: "
                                       "{type: float, low: 1.0e-5, high: 1.0e-2, log: true}}")
    sweep = parse_sweep(_sweep_text(text, where, data), source)
    sweep = SweepSpec(sweep.name, sweep.envs, sweep.seeds, sweep.steps, sweep.eval_every,
                      sweep.eval_episodes, sweep.settings, sweep.configs, sweep.source, text)
    if len(sweep.configs) != 1:
        raise where.error(("configs",), f"a tune spec names exactly one configuration, got "
                                        f"{len(sweep.configs)} ({', '.join(c.name for c in sweep.configs)})")
    c = sweep.configs[0]
    if c.grid:
        raise where.error(("configs", c.name, "grid"), "a tune spec searches with search:, "
                                                       "not a grid")
    raw = check_mapping(where, ("search",), data["search"])
    if not raw:
        raise where.error(("search",), "needs at least one field to search")
    fixed = set(sweep.settings) | set(c.settings)
    for name in raw:
        if name in fixed:
            raise where.error(("search", name), "also fixed in settings: search it or fix "
                                                "it, not both")
    search = tuple(_param(where, name, value) for name, value in raw.items())
    objective = _objective(where, data.get("objective"), sweep.envs)
    pruning = check_mapping(where, ("pruning",), data.get("pruning"), PRUNING_KEYS)
    startup = pruning.get("startup_trials", 5)
    warmup = pruning.get("warmup_steps")
    for key, value in (("startup_trials", startup), ("warmup_steps", warmup)):
        if value is None and key == "warmup_steps":
            continue
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise where.error(("pruning", key), f"must be a non-negative integer, got "
                                                f"{value!r}")
    tune = TuneSpec(sweep, search, objective, startup, warmup)
    for p in search:
        _check_param(tune, where, p)
    return tune
