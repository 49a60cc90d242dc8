"""Sweep specifications: a YAML file of configurations × environments × grids × seeds.

The format (every key but ``configs`` and ``envs`` has a default)::

    name: td3_ald                 # names the study in plans and reports
    envs: [Hopper-v5, Walker2d-v5]
    seeds: [0, 1, 2, 3, 4]        # every configuration runs on the same seeds
    steps: 2000000                # env steps per run
    evaluation: {every: 10000, episodes: 10}
    settings: {anneal_r: 0.25}    # agent/loop fields applied to every configuration
    wandb: {project: td3-ald}     # optional: a W&B run per run directory (group: optional,
                                  # default: each grid point's seeds form one group)
    configs:
      a:                          # a configuration: its name is a directory name
        algo: td3
        preset: a                 # optional
        hyperparams: zoo          # optional: start from each env's tuned settings
        settings: {tau: 0.001}    # optional fixed fields of this configuration
        grid:                     # optional: the cross product of these lists
          exploration_sigma: [0.01, 0.1, 0.2]

Parsed with `pglab.config.load_yaml` (``yaml.safe_load``, keeping each key's line); every
configuration and every grid point is validated into the typed agent and loop configs of
`pglab.training` before anything runs, and an error names the file, the line and the
offending key. A configuration's ``hyperparams`` (`pglab.hyperparams`) is applied per env,
before every ``settings`` layer; the sweep's ``steps`` and ``evaluation`` still win.
"""

from __future__ import annotations

import difflib
import itertools
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pglab.config import YamlLocations, load_yaml, read_text

__all__ = ["SpecError", "ConfigSpec", "SweepSpec", "load_sweep", "parse_sweep", "grid_points",
           "grid_name", "scaled", "is_theory_spec"]

TOP_KEYS = ("name", "envs", "seeds", "steps", "evaluation", "settings", "configs", "wandb")
CONFIG_KEYS = ("algo", "preset", "hyperparams", "settings", "grid", "summary")
EVAL_KEYS = ("every", "episodes")
NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]*")


class SpecError(ValueError):
    """A sweep spec that cannot be run; the message names the file, line and key."""


@dataclass(frozen=True)
class ConfigSpec:
    name: str
    algo: str
    preset: str | None
    settings: dict
    grid: dict[str, tuple]
    summary: str = ""
    hyperparams: str | None = None
    """Tuned settings applied per env before the settings layers (`pglab.hyperparams`)."""


@dataclass(frozen=True)
class SweepSpec:
    name: str
    envs: tuple[str, ...]
    seeds: tuple[int, ...]
    steps: int
    eval_every: int
    eval_episodes: int
    settings: dict
    configs: tuple[ConfigSpec, ...]
    source: str = "<string>"
    text: str = ""
    wandb: Any = None
    """`pglab.training.spec.WandbSettings` of every run, or None."""


def unknown_key_error(where: YamlLocations, path: tuple, key: str, allowed) -> SpecError:
    close = difflib.get_close_matches(key, allowed, n=2)
    hint = f"; did you mean {' or '.join(map(repr, close))}?" if close else \
        f"; allowed keys: {', '.join(allowed)}"
    return where.error(path + (key,), f"unknown key{hint}")


def check_mapping(where: YamlLocations, path: tuple, value: Any, allowed=None) -> dict:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise where.error(path, f"expected a mapping, got {type(value).__name__}")
    for k in value:
        if not isinstance(k, str):
            raise where.error(path, f"keys must be strings, got {k!r}")
        if allowed is not None and k not in allowed:
            raise unknown_key_error(where, path, k, allowed)
    return value


def check_positive_int(where: YamlLocations, path: tuple, value: Any) -> int:
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise where.error(path, f"must be a positive integer, got {value!r}")
    return value


def is_theory_spec(path: str | Path) -> bool:
    """Whether the YAML file at ``path`` says ``kind: theory`` at its top level.

    Never raises: an unreadable file is not a theory spec, and a file that is not valid YAML
    is one if a top-level ``kind: theory`` line is in it (so its parse error comes from this
    module's parser, with its line number, not from the deep-RL spec parser).
    """
    try:
        text = Path(path).read_text()
    except (OSError, UnicodeDecodeError):
        return False
    try:
        data, _ = load_yaml(text, str(path))
    except ValueError:
        return re.search(r"^kind:\s*['\"]?theory['\"]?\s*(#.*)?$", text, re.MULTILINE) is not None
    return isinstance(data, dict) and data.get("kind") == "theory"


def read_spec_text(path: str | Path, what: str = "sweep spec") -> str:
    """A spec file's text; an unreadable file is a `SpecError` naming it."""
    return read_text(path, what, SpecError)


def load_sweep(path: str | Path) -> SweepSpec:
    """Read and validate a sweep spec file."""
    return parse_sweep(read_spec_text(path), str(path))


def load_spec_yaml(text: str, source: str, top_keys) -> tuple[dict, YamlLocations]:
    """A spec's top-level mapping (keys checked against ``top_keys``) and the line of every
    key, for errors that name the line; bad YAML is a `SpecError`."""
    data, where = load_yaml(text, source, SpecError)
    return check_mapping(where, (), data, top_keys), where


def parse_sweep(text: str, source: str = "<string>") -> SweepSpec:
    """Parse and validate a sweep spec; raises `SpecError` naming the line and key."""
    data, where = load_spec_yaml(text, source, TOP_KEYS)
    if "configs" not in data:
        raise where.error(("configs",), "missing: the sweep needs at least one configuration")
    if "envs" not in data:
        raise where.error(("envs",), "missing: the sweep needs at least one env id")
    name = str(data.get("name", Path(source).stem if source != "<string>" else "sweep"))
    if not NAME_RE.fullmatch(name):
        raise where.error(("name",), f"must be a plain name (letters, digits, _ . + -), "
                                     f"got {name!r}")
    envs = data["envs"]
    if isinstance(envs, str):
        envs = [envs]
    if not isinstance(envs, list) or not envs or not all(isinstance(e, str) for e in envs):
        raise where.error(("envs",), f"must be a non-empty list of env ids, got {envs!r}")
    if len(set(envs)) != len(envs):
        raise where.error(("envs",), "lists an env twice")
    seeds = data.get("seeds", [0])
    if isinstance(seeds, int) and not isinstance(seeds, bool):
        seeds = [seeds]
    if not isinstance(seeds, list) or not seeds or any(
            isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in seeds):
        raise where.error(("seeds",), f"must be a non-empty list of non-negative integers, "
                                      f"got {seeds!r}")
    if len(set(seeds)) != len(seeds):
        raise where.error(("seeds",), "lists a seed twice")
    steps = check_positive_int(where, ("steps",), data.get("steps", 1_000_000))
    ev = check_mapping(where, ("evaluation",), data.get("evaluation"), EVAL_KEYS)
    eval_every = check_positive_int(where, ("evaluation", "every"), ev.get("every", 10_000))
    eval_episodes = check_positive_int(where, ("evaluation", "episodes"), ev.get("episodes", 10))
    settings = check_mapping(where, ("settings",), data.get("settings"))
    configs_raw = check_mapping(where, ("configs",), data["configs"])
    if not configs_raw:
        raise where.error(("configs",), "needs at least one configuration")
    configs = []
    for cname, raw in configs_raw.items():
        path = ("configs", cname)
        if not NAME_RE.fullmatch(cname):
            raise where.error(path, "configuration names must be plain names (letters, "
                                    "digits, _ . + -): they become directory names")
        raw = check_mapping(where, path, raw, CONFIG_KEYS)
        if "algo" not in raw:
            raise where.error(path + ("algo",), "missing: each configuration names its algo")
        grid_raw = check_mapping(where, path + ("grid",), raw.get("grid"))
        grid = {}
        for key, values in grid_raw.items():
            if not isinstance(values, list) or not values:
                raise where.error(path + ("grid", key), f"a grid is a non-empty list of "
                                                        f"values, got {values!r}")
            grid[key] = tuple(values)
        configs.append(ConfigSpec(cname, str(raw["algo"]), raw.get("preset"),
                                  check_mapping(where, path + ("settings",), raw.get("settings")),
                                  grid, str(raw.get("summary", "")), raw.get("hyperparams")))
    wandb = None
    if data.get("wandb") is not None:
        from pglab.settings import wandb_settings

        raw = check_mapping(where, ("wandb",), data["wandb"], ("project", "group"))
        try:
            wandb = wandb_settings(raw, source="wandb")
        except ValueError as e:
            raise where.error(("wandb",), str(e).removeprefix("wandb: ")) from None
    sweep = SweepSpec(name, tuple(envs), tuple(seeds), steps, eval_every, eval_episodes,
                      settings, tuple(configs), source, text, wandb)
    _validate(sweep, where)
    return sweep


def grid_points(config: ConfigSpec) -> list[dict]:
    """The cross product of the grid, in the spec's key and value order ([{}] if none)."""
    keys = list(config.grid)
    return [dict(zip(keys, values)) for values in itertools.product(*config.grid.values())]


def _format(v: Any) -> str:
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + "_".join(_format(x) for x in v) + "]"
    return str(v)


def grid_name(point: dict) -> str:
    """The directory name of a grid point: ``key=value,key=value`` or ``default``."""
    if not point:
        return "default"
    name = ",".join(f"{k}={_format(v)}" for k, v in point.items())
    if "/" in name or name.startswith("."):
        raise SpecError(f"grid point {point} does not make a directory name")
    return name


def resolve(sweep: SweepSpec, config: ConfigSpec, point: dict, *, env: str | None = None,
            steps: int | None = None, eval_every: int | None = None,
            eval_episodes: int | None = None) -> tuple[Any, Any]:
    """The (agent, loop) configs of one grid point of one configuration on ``env`` (needed
    only with the configuration's ``hyperparams``)."""
    from pglab.settings import resolve_configs

    loop_fixed = {"steps": steps or sweep.steps, "eval_every": eval_every or sweep.eval_every,
                  "eval_episodes": eval_episodes or sweep.eval_episodes}
    return resolve_configs(config.algo, config.preset, [
        ("settings", sweep.settings), (f"configs.{config.name}.settings", config.settings),
        (f"configs.{config.name}.grid", point), ("evaluation", loop_fixed)],
        hyperparams=config.hyperparams, env=env)


def _validate(sweep: SweepSpec, where: YamlLocations) -> None:
    from pglab.agents import ALGORITHMS, PRESETS

    for c in sweep.configs:
        path = ("configs", c.name)
        if c.algo not in ALGORITHMS:
            close = difflib.get_close_matches(c.algo, ALGORITHMS, n=2)
            hint = f"; did you mean {' or '.join(map(repr, close))}?" if close else ""
            raise where.error(path + ("algo",), f"unknown algorithm {c.algo!r}{hint} "
                                                f"(known: {', '.join(ALGORITHMS)})")
        if c.preset is not None and c.preset not in PRESETS:
            raise where.error(path + ("preset",), f"unknown preset {c.preset!r} (known: "
                                                  f"{', '.join(PRESETS)})")
        # Without hyperparams the configs are the same on every env: one env checks them.
        envs = sweep.envs if c.hyperparams is not None else sweep.envs[:1]
        from pglab.settings import resolve_configs
        if c.hyperparams is not None:
            for env in envs:
                try:
                    resolve_configs(c.algo, c.preset, [], hyperparams=c.hyperparams, env=env)
                except ValueError as e:
                    raise where.error(path + ("hyperparams",),
                                      str(e).removeprefix("--")) from None
        layers = [(("settings",), sweep.settings), (path + ("settings",), c.settings)]
        for key in c.grid:
            layers.append((path + ("grid", key), {key: c.grid[key][0]}))
        # Each layer on its own first (over the tuned settings, if any), so an error points
        # at the key that caused it.
        for env in envs:
            on = f" (on {env}, with hyperparams {c.hyperparams})" if c.hyperparams else ""
            for p, settings in layers:
                for key, value in settings.items():
                    try:
                        resolve_configs(c.algo, c.preset, [("spec", {key: value})],
                                        hyperparams=c.hyperparams, env=env)
                    except ValueError as e:
                        loc = p if p[-1] == key else p + (key,)
                        raise where.error(loc, _strip_source(str(e)) + on) from None
            for point in grid_points(c):
                try:
                    grid_name(point)
                    resolve(sweep, c, point, env=env)
                except ValueError as e:
                    bad = next((k for k in point if k in str(e)), None)
                    loc = path + ("grid", bad) if bad else path
                    raise where.error(loc, f"grid point {point}: {_strip_source(str(e))}"
                                           f"{on}") from None


def _strip_source(msg: str) -> str:
    # resolve_configs prefixes messages with its source label; the spec error has its own.
    return re.sub(r"^spec: ", "", msg)


# ---------------------------------------------------------------------------------------
# --scale


def thin_values(values: tuple, keep: int) -> tuple:
    if keep >= len(values):
        return values
    if keep == 1:
        return (values[len(values) // 2],)
    idx = sorted({round(i * (len(values) - 1) / (keep - 1)) for i in range(keep)})
    return tuple(values[i] for i in idx)


def scaled(sweep: SweepSpec, scale: float) -> SweepSpec:
    """The sweep shrunk by ``scale`` ∈ (0, 1] (1 leaves it unchanged). The rule:

    * steps × scale, rounded up;
    * evaluation every min(every, ⌈steps'/10⌉) steps (at least 10 evaluations per run),
      with max(2, ⌈√scale · episodes⌉) episodes (evaluation stays a bounded share of a run);
    * the first max(2, ⌈scale · n⌉) seeds (at most n);
    * each grid list keeps max(2, ⌈scale · len⌉) values (all, if it has fewer) at evenly
      spaced positions, its ends included, so every grid still has a sensitivity curve;
    * every configuration and every env is kept;
    * an off-policy loop's random warm-up becomes min(ls, max(⌈scale·ls⌉, ⌈steps'/10⌉))
      (applied by `pglab.runner.plan.expand`).
    """
    if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not \
            (0 < scale <= 1) or not math.isfinite(scale):
        raise ValueError(f"--scale must lie in (0, 1], got {scale!r}")
    if scale == 1:
        return sweep
    steps = math.ceil(sweep.steps * scale)
    every = min(sweep.eval_every, math.ceil(steps / 10))
    episodes = min(sweep.eval_episodes, max(2, math.ceil(math.sqrt(scale) * sweep.eval_episodes)))
    n_seeds = min(len(sweep.seeds), max(2, math.ceil(scale * len(sweep.seeds))))
    configs = tuple(ConfigSpec(c.name, c.algo, c.preset, c.settings,
                               {k: thin_values(v, max(2, math.ceil(scale * len(v))))
                                for k, v in c.grid.items()}, c.summary, c.hyperparams)
                    for c in sweep.configs)
    return SweepSpec(sweep.name, sweep.envs, sweep.seeds[:n_seeds], steps, every, episodes,
                     sweep.settings, configs, sweep.source, sweep.text, sweep.wandb)
