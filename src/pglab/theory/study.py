"""Theory studies: exact methods × MDP sizes × discounts × step sizes, with their bounds.

A theory study is a YAML file with ``kind: theory`` at the top level (`pglab sweep` reads it
here; other sweep specs go to `pglab.runner.spec`). The format, every key but ``methods``
with a default::

    kind: theory
    name: theory_rates        # names the study (default: the file's stem)
    iterations: 10000         # T, the most updates per run; a run stops once gap ≤ eps
    eps: 1.0e-3               # ε: iterations-to-ε is the first t with V*(ρ) − V^{π_t}(ρ) ≤ ε
    mdp: {family: random, actions: 3}   # random (|A| = actions) or chain (|A| = 2)
    states: [5, 10, 20, 40]   # |S| of each MDP
    gammas: [0.8, 0.9, 0.99]  # discounts γ ∈ [0, 1)
    seeds: [0, 1, 2]          # MDP instances (random_mdp's seed; chain is deterministic)
    methods:                  # any of pglab.theory.methods.EXACT_METHODS
      npg: {step_size: [0.1, 1.0, 10.0]}
      pga: {step_size: [default, 0.1, 1.0]}
      entropy-npg: {step_size: [default, 1.0], tau: auto}
      log-barrier-pg: {step_size: [default, 10.0], lam: auto}
      cpi: {}                 # cpi, policy-iteration, value-iteration fix their own step

A step size is a number η > 0, ``default`` (the step the method's theorem prescribes for
the cell's MDP, `methods.default_step_size`) or ``K*default`` (K times it); the default
list is ``[default]``. ``tau`` (entropy-npg) and ``lam`` (log-barrier-pg) are numbers > 0
or ``auto``, the default: Cen et al.'s τ = (1−γ)ε/(4 log|A|), which makes an ε/2-optimal
regularised policy ε-optimal, and Agarwal's Cor 5.3 λ = ε(1−γ)/(2D_∞). With fixed values
the theorems are about another problem (a regularised optimum, not V*), so `auto` is what a
rates study wants.

A cell is one (method, |S|, γ, seed): its step sizes run in one compiled program
(`driver.run_sweep`), and every cell of one (method, |S|) shares that program (γ, the MDP
and η are traced), so a study compiles about |methods| × |states| programs. A study
directory (the contract `pglab.results.theory_report` reads)::

    OUT/plan.json         kind "theory", the spec text, scale, study_id, the cell list
    OUT/sweep.yaml        the spec as given
    OUT/results.csv       one row per run, rebuilt from the cells' summaries after each cell
    OUT/<method>/S=<n>/gamma=<γ>/seed=<s>/trace.csv     iteration, step_size, eta, gap on a
                                                         log-spaced grid (and each run's end)
    OUT/<method>/S=<n>/gamma=<γ>/seed=<s>/summary.csv   the cell's rows of results.csv;
                                                         written last: the cell's done marker

Every file is written atomically, so a killed study leaves whole files only and a rerun
skips the cells whose summary exists.

Columns of results.csv (`RESULT_COLUMNS`): method, states, actions, gamma, seed; step_size
(the label: ``0.1``, ``default``, ``0.5*default``, ``rule``) and eta (the η it gave; empty
for ``rule``); tau, lam (entropy-npg, log-barrier-pg only); iterations (updates made);
iterations_to_eps (the first t with gap ≤ ε, empty if not within T); initial_gap,
final_gap (at the last iterate), optimal_value V*(ρ); bound (the theorem's name),
bound_kind (``min``: the theorem bounds min over t' ≤ t of the gap, ``last``: the last
iterate), bound_iterations (its iterations-to-ε, ``inf`` where it is vacuous),
bound_applies (whether the theorem is about this run's η and λ), wall_s (the cell's wall
time, compilation included for the first cell of a program: its runs share one program).
"""

from __future__ import annotations

import csv
import difflib
import hashlib
import json
import math
import re
import sys
import time
from dataclasses import dataclass, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from pglab.io import write_csv
from pglab.runner.plan import create_sweep_dir, read_plan
from pglab.config import YamlLocations
from pglab.runner.spec import (NAME_RE, SpecError, check_mapping, check_positive_int,
                               is_theory_spec, load_spec_yaml, read_spec_text, thin_values,
                               unknown_key_error)
from pglab.theory.methods import EXACT_METHODS, SAMPLED_METHODS
from pglab.theory.precision import float64

__all__ = ["SpecError", "StepSize", "MethodSpec", "TheoryStudy", "Cell", "parse_theory_study",
           "load_theory_study", "is_theory_spec", "scaled_theory_study", "cells",
           "n_runs", "plan_lines", "estimate_seconds", "run_theory_study", "claim_dir",
           "entropy_npg_unregularised_iterations", "RESULT_COLUMNS",
           "TRACE_COLUMNS"]

TOP_KEYS = ("kind", "name", "iterations", "eps", "mdp", "states", "gammas", "seeds",
            "methods")
FAMILIES = {"random": ("family", "actions"), "chain": ("family",)}
# Methods whose update fixes its own step: a `step_size` list would only repeat one run.
FIXED_STEP = ("cpi", "policy-iteration", "value-iteration")
METHOD_KEYS = {m: ("step_size",) for m in EXACT_METHODS}
METHOD_KEYS.update({m: () for m in FIXED_STEP})
METHOD_KEYS["entropy-npg"] = ("step_size", "tau")
METHOD_KEYS["log-barrier-pg"] = ("step_size", "lam")
_MULTIPLE = re.compile(r"\s*([0-9.eE+-]+)\s*\*\s*default\s*")

RESULT_COLUMNS = ("method", "states", "actions", "gamma", "seed", "step_size", "eta", "tau",
                  "lam", "iterations", "iterations_to_eps", "initial_gap", "final_gap",
                  "optimal_value", "bound", "bound_kind", "bound_iterations",
                  "bound_applies", "wall_s")
TRACE_COLUMNS = ("iteration", "step_size", "eta", "gap")
TRACE_POINTS = 150  # log-spaced iterations kept per run: enough for a smooth log-log curve


# ---------------------------------------------------------------------------------------
# the spec


@dataclass(frozen=True)
class StepSize:
    """η = value (kind "fixed") or η = value × the method's default step (kind "default")."""

    kind: str
    value: float

    @property
    def label(self) -> str:
        """How results name the step: ``0.1``, ``default``, ``0.5*default``, ``rule``."""
        if self.kind == "rule":
            return "rule"
        if self.kind == "fixed":
            return f"{self.value:.12g}"
        return "default" if self.value == 1 else f"{self.value:.12g}*default"


RULE = StepSize("rule", 1.0)  # cpi & co: the label "rule", η unused


@dataclass(frozen=True)
class MethodSpec:
    name: str
    step_sizes: tuple[StepSize, ...]
    tau: float | None = None
    """entropy-npg's τ; None = auto (Cen's recipe for the cell)."""
    lam: float | None = None
    """log-barrier-pg's λ; None = auto (Agarwal's Cor 5.3 for the cell)."""

    @property
    def labels(self) -> tuple[str, ...]:
        return tuple(s.label for s in self.step_sizes)


@dataclass(frozen=True)
class TheoryStudy:
    name: str
    iterations: int
    eps: float
    family: str
    actions: int
    states: tuple[int, ...]
    gammas: tuple[float, ...]
    seeds: tuple[int, ...]
    methods: tuple[MethodSpec, ...]
    source: str = "<string>"
    text: str = ""
    scale: float = 1.0
    """The --scale the study was shrunk by (`scaled_theory_study`); recorded in plan.json."""

    def canonical(self) -> dict:
        """Everything that determines the results, as JSON: two studies with the same
        canonical form compute the same cells (comments and key order do not count)."""
        return {"iterations": self.iterations, "eps": self.eps,
                "mdp": {"family": self.family, "actions": self.actions},
                "states": list(self.states), "gammas": list(self.gammas),
                "seeds": list(self.seeds),
                "methods": {m.name: {"step_size": list(m.labels), "tau": m.tau,
                                     "lam": m.lam} for m in self.methods}}

    @property
    def study_id(self) -> str:
        blob = json.dumps({"name": self.name, **self.canonical()}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


def load_theory_study(path: str | Path) -> TheoryStudy:
    """Read and validate a theory study file."""
    return parse_theory_study(read_spec_text(path, "theory study"), str(path))


def _number(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _as_list(value: Any) -> list:
    return value if isinstance(value, list) else [value]


def _unique(where: YamlLocations, path: tuple, values: list) -> None:
    if len(set(values)) != len(values):
        dup = next(v for v in values if values.count(v) > 1)
        raise where.error(path, f"lists {dup!r} twice")


def _sizes(where: YamlLocations, data: dict, family: str) -> tuple[int, ...]:
    raw = data.get("states", [10])
    values = [check_positive_int(where, ("states", i), v) for i, v in enumerate(_as_list(raw))]
    if not values:
        raise where.error(("states",), "needs at least one size")
    low = 2 if family == "chain" else 1
    for i, v in enumerate(values):
        if v < low:
            raise where.error(("states", i), f"a {family} MDP needs at least {low} states, "
                                             f"got {v}")
    _unique(where, ("states",), values)
    return tuple(values)


def _gammas(where: YamlLocations, data: dict) -> tuple[float, ...]:
    out = []
    for i, v in enumerate(_as_list(data.get("gammas", [0.9]))):
        g = _number(v)
        if g is None or not 0.0 <= g < 1.0:
            raise where.error(("gammas", i), f"a discount must be a number in [0, 1), got "
                                             f"{v!r}")
        out.append(g)
    if not out:
        raise where.error(("gammas",), "needs at least one discount")
    _unique(where, ("gammas",), out)
    return tuple(out)


def _seeds(where: YamlLocations, data: dict) -> tuple[int, ...]:
    out = []
    for i, v in enumerate(_as_list(data.get("seeds", [0]))):
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise where.error(("seeds", i), f"a seed must be a non-negative integer, got "
                                            f"{v!r}")
        out.append(v)
    if not out:
        raise where.error(("seeds",), "needs at least one seed")
    _unique(where, ("seeds",), out)
    return tuple(out)


def _step_size(where: YamlLocations, path: tuple, value: Any) -> StepSize:
    x = _number(value)
    if x is not None:
        if x <= 0:
            raise where.error(path, f"a step size must be > 0, got {value!r}")
        return StepSize("fixed", x)
    if isinstance(value, str):
        if value.strip() == "default":
            return StepSize("default", 1.0)
        m = _MULTIPLE.fullmatch(value)
        if m:
            try:
                k = float(m.group(1))
            except ValueError:
                k = float("nan")
            if math.isfinite(k) and k > 0:
                return StepSize("default", k)
    raise where.error(path, f"a step size is a number > 0, 'default' or 'K*default' with "
                            f"K > 0, got {value!r}")


def _regulariser(where: YamlLocations, path: tuple, value: Any) -> float | None:
    if value == "auto":
        return None
    x = _number(value)
    if x is None or x <= 0:
        raise where.error(path, f"must be a number > 0 or 'auto', got {value!r}")
    return x


def _method(where: YamlLocations, name: str, raw: Any, study: dict) -> MethodSpec:
    path = ("methods", name)
    if name not in EXACT_METHODS:
        if name in SAMPLED_METHODS:
            raise where.error(path, f"{name} samples its gradients; a theory study runs the "
                                    f"exact methods: {', '.join(EXACT_METHODS)}")
        close = difflib.get_close_matches(name, EXACT_METHODS, n=2)
        hint = f"did you mean {' or '.join(map(repr, close))}? " if close else ""
        raise where.error(path, f"unknown method; {hint}(known: {', '.join(EXACT_METHODS)})")
    raw = check_mapping(where, path, raw)
    allowed = METHOD_KEYS[name]
    for key in raw:
        if key == "step_size" and name in FIXED_STEP:
            raise where.error(path + (key,), f"{name} fixes its own step (cpi: α from "
                                             f"Kakade–Langford Cor 4.2); remove step_size")
        if key not in allowed:
            raise unknown_key_error(where, path, key, allowed or ("(none)",))
    if name in FIXED_STEP:
        steps = (RULE,)
    else:
        values = _as_list(raw.get("step_size", ["default"]))
        if not values:
            raise where.error(path + ("step_size",), "needs at least one step size")
        steps = tuple(_step_size(where, path + ("step_size", i), v)
                      for i, v in enumerate(values))
        labels = [s.label for s in steps]
        if len(set(labels)) != len(labels):
            dup = next(v for v in labels if labels.count(v) > 1)
            raise where.error(path + ("step_size",), f"lists the step size {dup} twice")
    tau = _regulariser(where, path + ("tau",), raw.get("tau", "auto"))
    lam = _regulariser(where, path + ("lam",), raw.get("lam", "auto"))
    spec = MethodSpec(name, steps, tau if name == "entropy-npg" else None,
                      lam if name == "log-barrier-pg" else None)
    if name == "entropy-npg":
        _check_entropy_steps(where, path, spec, study)
    return spec


def _check_entropy_steps(where: YamlLocations, path: tuple, spec: MethodSpec, study: dict) -> None:
    """Cen et al.'s update needs 0 < η ≤ (1−γ)/τ; check it for every γ before anything runs.

    With τ auto, (1−γ)/τ = 4 log|A|/ε for every γ; the default step is half the limit."""
    for i, s in enumerate(spec.step_sizes):
        if s.kind == "default":
            if s.value > 2 * (1 + 1e-12):
                raise where.error(path + ("step_size", i), f"{s.label} exceeds entropy-npg's "
                                  f"limit η ≤ (1−γ)/τ = 2*default")
            continue
        for g in study["gammas"]:
            tau = spec.tau if spec.tau is not None else \
                (1 - g) * study["eps"] / (4 * math.log(max(study["actions"], 2)))
            limit = (1 - g) / tau
            if s.value > limit * (1 + 1e-12):
                raise where.error(path + ("step_size", i), f"η = {s.value:g} exceeds "
                                  f"entropy-npg's limit η ≤ (1−γ)/τ = {limit:.6g} at γ = {g:g}")


def parse_theory_study(text: str, source: str = "<string>") -> TheoryStudy:
    """Parse and validate a theory study; raises `SpecError` naming the file, line and key."""
    data, where = load_spec_yaml(text, source, TOP_KEYS)
    if data.get("kind") != "theory":
        raise where.error(("kind",), f"a theory study says 'kind: theory', got "
                                     f"{data.get('kind')!r}")
    name = str(data.get("name", Path(source).stem if source != "<string>" else "theory"))
    if not NAME_RE.fullmatch(name):
        raise where.error(("name",), f"must be a plain name (letters, digits, _ . + -), "
                                     f"got {name!r}")
    iterations = check_positive_int(where, ("iterations",), data.get("iterations", 1000))
    eps = _number(data.get("eps", 1e-3))
    if eps is None or eps <= 0:
        raise where.error(("eps",), f"must be a number > 0, got {data.get('eps')!r}")
    mdp = check_mapping(where, ("mdp",), data.get("mdp"))
    family = mdp.get("family", "random")
    if family not in FAMILIES:
        raise where.error(("mdp", "family"), f"a theory study varies |S| and γ, so the family "
                                             f"must be one of {', '.join(FAMILIES)} (the other "
                                             f"MDPs of build_mdp have a fixed size), got "
                                             f"{family!r}")
    check_mapping(where, ("mdp",), mdp, FAMILIES[family])
    actions = 2 if family == "chain" else check_positive_int(where, ("mdp", "actions"),
                                                        mdp.get("actions", 3))
    states = _sizes(where, data, family)
    gammas = _gammas(where, data)
    seeds = _seeds(where, data)
    methods_raw = check_mapping(where, ("methods",), data.get("methods"))
    if not methods_raw:
        raise where.error(("methods",), f"needs at least one method (known: "
                                        f"{', '.join(EXACT_METHODS)})")
    ctx = {"gammas": gammas, "eps": eps, "actions": actions}
    methods = tuple(_method(where, m, raw, ctx) for m, raw in methods_raw.items())
    return TheoryStudy(name, iterations, eps, family, actions, states, gammas, seeds, methods,
                       source, text)


def scaled_theory_study(study: TheoryStudy, scale: float) -> TheoryStudy:
    """The study shrunk by ``scale`` ∈ (0, 1] (1 leaves it unchanged), as `runner.spec.scaled`:

    * iterations × scale, rounded up (at least 10);
    * the first max(2, ⌈scale · n⌉) seeds;
    * |S|, γ and each method's step sizes keep max(2, ⌈scale · n⌉) values (all, if fewer) at
      evenly spaced positions of the sorted list, its ends included, so the smallest and
      largest sizes and discounts, and a step-size range, survive;
    * every method, ε and the MDP family are kept.
    """
    if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not \
            (0 < scale <= 1) or not math.isfinite(scale):
        raise ValueError(f"--scale must lie in (0, 1], got {scale!r}")
    if scale == 1:
        return study

    def keep(values: tuple) -> tuple:
        return thin_values(tuple(values), max(2, math.ceil(scale * len(values))))

    def keep_steps(m: MethodSpec) -> MethodSpec:
        # In spec order: "default" has no η until a cell's MDP gives it one.
        return replace(m, step_sizes=keep(m.step_sizes))

    n_seeds = min(len(study.seeds), max(2, math.ceil(scale * len(study.seeds))))
    return replace(study, iterations=max(10, math.ceil(study.iterations * scale)),
                   states=keep(tuple(sorted(study.states))),
                   gammas=keep(tuple(sorted(study.gammas))), seeds=study.seeds[:n_seeds],
                   methods=tuple(keep_steps(m) for m in study.methods),
                   scale=study.scale * scale)


# ---------------------------------------------------------------------------------------
# cells and the plan


@dataclass(frozen=True)
class Cell:
    """One (method, |S|, γ, seed): every step size of the method runs in one program."""

    method: str
    states: int
    gamma: float
    seed: int

    @property
    def id(self) -> str:
        # repr, not :g, so 0.9999999 and 1 never share a directory.
        return f"{self.method}/S={self.states}/gamma={self.gamma!r}/seed={self.seed}"


def cells(study: TheoryStudy) -> list[Cell]:
    """Every cell, grouped so cells sharing a compiled program (method, |S|) run together."""
    return [Cell(m.name, s, g, seed) for m in study.methods for s in study.states
            for g in study.gammas for seed in study.seeds]


def n_runs(study: TheoryStudy) -> int:
    per = len(study.states) * len(study.gammas) * len(study.seeds)
    return per * sum(len(m.step_sizes) for m in study.methods)


# Measured on this project's 2-core machine (random MDPs, |A| = 3, `run_sweep` with
# lax.map): one exact iteration of one run costs about 3 + 0.35|S| + 5e-5|S|³ µs (the LU
# solve takes over near |S| = 100); entropy-npg solves twice. Compiling one (method, |S|)
# program, the bounds and the MDP's optimum takes about 2.5 s.
COMPILE_SECONDS = 2.5


def _iteration_us(method: str, states: int) -> float:
    base = 3.0 + 0.35 * states + 5e-5 * states**3
    return base * (1.5 if method == "entropy-npg" else 1.0)


def estimate_seconds(study: TheoryStudy) -> float:
    """An upper estimate of the wall time on this machine: every run going all T iterations
    (runs that reach ε stop early) plus a compile per (method, |S|) program; softmax-pg
    cells run one more trajectory for Mei's running constant c."""
    per_cell = len(study.gammas) * len(study.seeds)
    total = 0.0
    for m in study.methods:
        runs = len(m.step_sizes) + (1 if m.name == "softmax-pg" else 0)
        for s in study.states:
            total += per_cell * runs * study.iterations * _iteration_us(m.name, s) * 1e-6
            total += COMPILE_SECONDS * (2 if m.name == "softmax-pg" else 1)
    return total


def _when(seconds: float) -> str:
    if seconds >= 3600:
        return f"{seconds / 3600:.1f} h"
    if seconds >= 60:
        return f"{seconds / 60:.0f} min"
    return f"{max(1, round(seconds))} s"


def plan_lines(study: TheoryStudy) -> list[str]:
    """The plan as printed before a study runs: sizes, methods, runs and an estimate."""
    fam = f"{study.family} MDPs, |A| = {study.actions}"
    gammas = ", ".join(f"{g:g}" for g in study.gammas)
    lines = [f"theory study {study.name!r} (scale {study.scale:g}): exact methods on {fam}",
             (f"  |S| ∈ {list(study.states)} × γ ∈ [{gammas}] × seeds {list(study.seeds)}; "
              f"at most {study.iterations:,} updates per run, stopping at gap ≤ ε = "
              f"{study.eps:g}")]
    for m in study.methods:
        extra = ""
        if m.name == "entropy-npg":
            extra = f", τ = {'auto' if m.tau is None else f'{m.tau:g}'}"
        if m.name == "log-barrier-pg":
            extra = f", λ = {'auto' if m.lam is None else f'{m.lam:g}'}"
        steps = "its own step rule" if m.step_sizes == (RULE,) else \
            "η ∈ {" + ", ".join(m.labels) + "}"
        lines.append(f"  {m.name}: {steps}{extra}")
    n_cells = len(cells(study))
    programs = len(study.methods) * len(study.states)
    lines.append(f"  {n_cells} cells ({programs} compiled programs), {n_runs(study)} runs; "
                 f"estimated at most {_when(estimate_seconds(study))} on this machine")
    return lines


def plan_json(study: TheoryStudy) -> dict:
    return {"name": study.name, "kind": "theory", "scale": study.scale,
            "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "study_id": study.study_id,
            "spec_hash": hashlib.sha256(study.text.encode()).hexdigest()[:16],
            "source": study.source, "spec": study.text, "study": study.canonical(),
            "cells": [{"id": c.id, "method": c.method, "states": c.states, "gamma": c.gamma,
                       "seed": c.seed, "dir": c.id} for c in cells(study)]}


def claim_dir(study: TheoryStudy, out: Path) -> None:
    """Write plan.json and sweep.yaml into ``out``, or check that the ones there are this
    study's (another study, or another scale of it, is refused: its cells would mix)."""
    old = read_plan(out)
    if old is not None:
        if old.get("kind") != "theory":
            raise SpecError(f"{out} holds a {old.get('kind', 'non-theory')!r} sweep "
                            f"({old.get('name')!r}), not a theory study; choose another --out")
        if old.get("study_id") != study.study_id:
            raise SpecError(
                f"{out} holds another theory study ({old.get('name')!r}, scale "
                f"{old.get('scale')}, from {old.get('source')}) than {study.source} at scale "
                f"{study.scale:g}; its finished cells are kept — choose another --out, or "
                f"rerun with the spec and --scale it was made with")
        return
    create_sweep_dir(out, study.text, plan_json(study))


# ---------------------------------------------------------------------------------------
# running one cell


def _cell_params(method: MethodSpec, mdp, eps: float) -> dict:
    """The resolved parameters of one cell: τ, λ (auto values filled in), the η of each step
    size, and the theorem's own λ and η to tell which runs a bound covers."""
    from pglab.theory import bounds
    from pglab.theory.methods import default_step_size

    g, A = float(mdp.gamma), mdp.num_actions
    # Only log-barrier-pg has a λ; skip the jitted D_∞ solve (and its compile) elsewhere.
    lam_theory = float(bounds.log_barrier_parameters(mdp, eps)[0]) \
        if method.name == "log-barrier-pg" else 0.01
    tau = method.tau if method.tau is not None else (1 - g) * eps / (4 * math.log(max(A, 2)))
    lam = method.lam if method.lam is not None else lam_theory
    base = default_step_size(method.name, mdp, tau, lam)
    etas = [s.value if s.kind == "fixed" else s.value * base for s in method.step_sizes]
    return {"tau": tau, "lam": lam, "etas": etas, "lam_theory": lam_theory,
            "eta_theory": default_step_size(method.name, mdp, tau, lam_theory)}


@float64
def entropy_npg_unregularised_iterations(mdp, tau: float, eta: float, eps: float) -> float:
    """Updates after which Cen et al.'s Thm 1 guarantees V*(ρ) − V^{π_k}(ρ) ≤ ε (from θ⁰ = 0).

    [R] The unregularised gap is at most the soft one plus the entropy bonus:
    V* − V^π ≤ (V*_τ − V^π_τ) + τH(ρ, π) ≤ 3C₁(1−ητ)^{k−1} + τ log|A|/(1−γ), using V* ≤ V*_τ,
    V^π_τ = V^π + τH(ρ, π) with H ≤ log|A|/(1−γ), and Cen's soft-value corollary for iterate
    k ≥ 1 (`bounds.entropy_npg_bounds`). So k = 1 + ⌈log((ε − b)/(3C₁)) / log(1 − ητ)⌉ with
    b = τ log|A|/(1−γ), and inf when b ≥ ε (the regularised optimum itself may then be
    ε-suboptimal). With τ auto, b = ε/4. A rates study measures the unregularised gap;
    `experiments.bound_curve` bounds the soft one instead.
    """
    from pglab.theory import bounds

    g, A = float(mdp.gamma), mdp.num_actions
    b = tau * math.log(A) / (1 - g)
    if b >= eps:
        return math.inf
    c1 = float(bounds.entropy_npg_c1(mdp, tau, eta))
    if 3 * c1 <= eps - b or eta * tau >= 1:
        return 1.0
    # log1p: ητ is often ~1e-7 here (τ auto is tiny), where log(1 − ητ) loses digits.
    return 1.0 + math.ceil(math.log((eps - b) / (3 * c1)) / math.log1p(-eta * tau))


# Methods whose theorem depends on the run's η (any η > 0 is covered); the others' theorems
# are about the one step they prescribe, so their bound is computed once per cell.
ETA_BOUNDS = ("npg", "entropy-npg")


def _bound(method: str, mdp, eta: float, p: dict, eps: float, iters: int) -> dict:
    """The theorem for a run at step η: {name, kind, iterations, applies}. ``applies`` says
    whether the run's η (and λ) are ones the theorem covers, i.e. whether "measured ≤
    bound" is a claim the theorem makes about this run; `iterations` is the theorem's
    iterations-to-ε at its own parameters (at η for `ETA_BOUNDS`)."""
    from pglab.theory.experiments import bound_curve

    if method == "entropy-npg":
        return {"name": "Cen Thm 1 + entropy bonus", "kind": "last",
                "iterations": entropy_npg_unregularised_iterations(mdp, p["tau"], eta, eps)}
    rec: dict = {"step_size": eta, "tau": p["tau"]}
    t = np.array([1.0])
    if method == "softmax-pg":
        # Mei's c is the running min of π_t(a*|s) along the theorem's own step, over T.
        rec["step_size"], t = p["eta_theory"], np.array([1.0, float(iters)])
    if method == "policy-iteration":
        rec["gaps_sup0"] = _pi_initial_sup_gap(mdp)
    b = bound_curve(method, mdp, t, rec, eps)
    return {"name": b["name"], "kind": b["kind"], "iterations": float(b["iterations_for_eps"])}


def _applies(method: str, eta: float, p: dict) -> bool:
    same = math.isclose(eta, p["eta_theory"], rel_tol=1e-9)
    if method in ("pga", "softmax-pg"):
        return same
    if method == "log-barrier-pg":
        return same and math.isclose(p["lam"], p["lam_theory"], rel_tol=1e-9)
    return True  # npg: any η; entropy-npg: η ≤ (1−γ)/τ (checked); cpi, PI, VI: their rule


def _pi_initial_sup_gap(mdp) -> float:
    from pglab.theory.evaluation import greedy_policy, optimal, v_pi

    pi0 = greedy_policy(np.zeros(mdp.r.shape), mdp)
    return float(np.max(np.abs(np.asarray(optimal(mdp)[0]) - np.asarray(v_pi(pi0, mdp)))))


def log_grid(iters: int, points: int = TRACE_POINTS) -> np.ndarray:
    """0 and ~`points` log-spaced iterations up to `iters` (integers, increasing)."""
    grid = np.round(np.geomspace(1, max(iters, 1), points)).astype(int)
    return np.unique(np.concatenate([[0], grid[grid <= iters]]))


@float64
def run_cell(study: TheoryStudy, cell: Cell) -> tuple[list[dict], list[dict]]:
    """Run one cell: (results rows, trace rows), one of each per step size."""
    from pglab.theory.driver import iterations_to_eps, run_sweep
    from pglab.theory.experiments import build_mdp

    method = next(m for m in study.methods if m.name == cell.method)
    mdp = build_mdp(study.family, cell.states, study.actions, cell.gamma, cell.seed)
    p = _cell_params(method, mdp, study.eps)
    start = time.perf_counter()
    tr = run_sweep(cell.method, mdp, study.iterations, p["etas"], tau=p["tau"], lam=p["lam"],
                   eps=study.eps)
    gaps = np.asarray(tr.gaps)  # [steps, T + 1], NaN after a run's stop; blocks until done
    wall = time.perf_counter() - start
    done = np.asarray(tr.iterations)
    grid = log_grid(study.iterations)
    rows, trace, memo = [], [], {}
    for i, (step, eta) in enumerate(zip(method.step_sizes, p["etas"], strict=True)):
        n = int(done[i])
        key = eta if cell.method in ETA_BOUNDS else None
        if key not in memo:
            memo[key] = _bound(cell.method, mdp, eta, p, study.eps, study.iterations)
        b = memo[key]
        rule = step.kind == "rule"
        rows.append({
            "method": cell.method, "states": cell.states, "actions": mdp.num_actions,
            "gamma": cell.gamma, "seed": cell.seed, "step_size": step.label,
            "eta": None if rule else eta,
            "tau": p["tau"] if cell.method == "entropy-npg" else None,
            "lam": p["lam"] if cell.method == "log-barrier-pg" else None,
            "iterations": n, "iterations_to_eps": iterations_to_eps(gaps[i], study.eps),
            "initial_gap": float(gaps[i, 0]), "final_gap": float(gaps[i, n]),
            "optimal_value": float(tr.optimal_value[i]),
            "bound": b["name"], "bound_kind": b["kind"], "bound_iterations": b["iterations"],
            "bound_applies": _applies(cell.method, eta, p), "wall_s": round(wall, 4)})
        for t in np.unique(np.concatenate([grid[grid <= n], [n]])):
            trace.append({"iteration": int(t), "step_size": step.label,
                          "eta": None if rule else eta, "gap": float(gaps[i, t])})
    return rows, trace


# ---------------------------------------------------------------------------------------
# the study


def _read_rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _in_plan_order(todo: list[Cell], results: dict[str, list[dict]]) -> list[dict]:
    return [r for c in todo for r in results.get(c.id, [])]


def _resolve_scale(study: TheoryStudy, scale: float) -> TheoryStudy:
    """`run_theory_study`'s `scale` argument against the study's own: the CLI passes a study
    already shrunk by `scaled_theory_study` (and may pass the same scale again); a full
    study with scale < 1 is shrunk here."""
    if scale == 1 or math.isclose(scale, study.scale):
        return study
    if study.scale == 1:
        return scaled_theory_study(study, scale)
    raise ValueError(f"the study was scaled by {study.scale:g}, but scale={scale:g} was "
                     f"passed; pass the unscaled study or the same scale")


@float64
def run_theory_study(study: TheoryStudy, out_dir: str | Path, scale: float = 1.0,
                     quiet: bool = False) -> Path:
    """Run every unfinished cell of ``study`` into ``out_dir``; returns ``out_dir``.

    ``scale`` is the --scale the CLI was given: pass the study already shrunk by
    `scaled_theory_study` (the scale it records wins; the same value again is fine) or the
    full study, which is then shrunk here. plan.json records the scale either way.

    Prints the plan (`plan_lines`) and a progress bar on stderr unless ``quiet``. Claims the
    directory first (`claim_dir`: a directory of another study is refused with `SpecError`),
    skips cells whose summary.csv exists, and rewrites results.csv after each cell, so a
    killed study resumes where it stopped and results.csv never holds a row twice.
    """
    from pglab.progress import progress_bar

    study = _resolve_scale(study, scale)
    out = Path(out_dir)
    if not quiet:
        for line in plan_lines(study) + [f"  → {out}"]:
            print(line, file=sys.stderr)
    claim_dir(study, out)
    todo = cells(study)
    results: dict[str, list[dict]] = {}
    for c in todo:
        summary = out / c.id / "summary.csv"
        if summary.exists():
            results[c.id] = _read_rows(summary)
    skipped = len(results)
    start = time.perf_counter()
    with progress_bar(f"{study.name}: cells", quiet) as update:
        update(skipped, len(todo))
        for c in todo:
            if c.id in results:
                continue
            rows, trace = run_cell(study, c)
            # Trace first, summary last: a cell is done exactly when its summary exists.
            write_csv(trace, out / c.id / "trace.csv")
            write_csv([{k: r[k] for k in RESULT_COLUMNS} for r in rows],
                      out / c.id / "summary.csv")
            results[c.id] = _read_rows(out / c.id / "summary.csv")
            write_csv(_in_plan_order(todo, results), out / "results.csv")
            update(len(results), len(todo))
    # Once more at the end: a study killed between a summary and results.csv resumes here.
    write_csv(_in_plan_order(todo, results), out / "results.csv")
    if not quiet:
        ran = len(todo) - skipped
        print(f"theory study complete: {ran} cells run, {skipped} already done, in "
              f"{time.perf_counter() - start:.1f} s; pglab report {out}", file=sys.stderr)
    return out
