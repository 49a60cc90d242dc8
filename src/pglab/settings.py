"""A run's settings resolved into validated configs: what `pglab train`'s ``--config``,
``--set`` and options, `pglab.train`'s arguments and a sweep's layers of settings mean.

Precedence, lowest first: the algorithm's defaults, its ``preset``, the tuned settings of
the env (``--hyperparams zoo``, `pglab.hyperparams`), the settings file (``--config``) or
the Python API's ``config`` dict, ``--set key=value``, then the options ``--steps``,
``--eval-every`` and ``--eval-episodes``. A layer of settings holds flat keys
(each goes to whichever of the agent and loop configs has that field), ``agent.``/``loop.``
prefixed keys or ``agent:``/``loop:`` sub-mappings; a file or dict may also hold the run's
own keys (`TOP_KEYS`), which the options override. An error in a settings file names the
file, the line and the key.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np

from pglab.config import YamlLocations, apply_overrides, load_yaml, parse_assignments, read_text
from pglab.runtime import parse_cpu

__all__ = ["TOP_KEYS", "split_settings", "default_configs", "apply_settings",
           "resolve_configs", "apply_hyperparams", "read_settings_file", "build_run_spec",
           "resume_run_spec", "wandb_settings"]

TOP_KEYS = ("algo", "env", "preset", "hyperparams", "steps", "seed", "seeds")


def split_settings(settings: Mapping[str, Any], agent_cfg: Any, loop_cfg: Any
                   ) -> tuple[dict, dict]:
    """``settings`` as (agent fields, loop fields); an unknown key goes with the agent's,
    whose error names the closest field of either config."""
    agent_fields = {f.name for f in dataclasses.fields(agent_cfg)}
    loop_fields = {f.name for f in dataclasses.fields(loop_cfg)}
    agent, loop = {}, {}
    for key, value in settings.items():
        if key in ("agent", "loop") and isinstance(value, dict):
            (agent if key == "agent" else loop).update(value)
            continue
        section, _, name = key.rpartition(".")
        if section == "agent" or (not section and name in agent_fields):
            agent[name] = value
        elif section == "loop" or (not section and name in loop_fields):
            loop[name] = value
        else:
            # Unknown: let apply_overrides name the closest field of either config.
            agent[key] = value
    return agent, loop


def default_configs(algo: str, preset: str | None) -> tuple[Any, Any]:
    """The (agent, loop) defaults of ``algo`` with ``preset`` applied."""
    from pglab.agents import agent_config
    from pglab.training.spec import default_loop_config

    return agent_config(algo, preset), default_loop_config(algo)


def apply_settings(agent: Any, loop: Any, settings: Mapping[str, Any], source: str
                   ) -> tuple[Any, Any]:
    """(agent, loop) with one layer of settings applied; ``source`` names it in errors."""
    a, l = split_settings(settings, agent, loop)
    try:
        agent = apply_overrides(agent, a, source=source)
    except ValueError as e:
        if "unknown key" in str(e) and a:
            loop_names = {f.name for f in dataclasses.fields(loop)}
            raise ValueError(f"{e} (loop settings: {', '.join(sorted(loop_names))})") \
                from None
        raise
    return agent, apply_overrides(loop, l, source=source)


def resolve_configs(algo: str, preset: str | None, layers: list[tuple[str, dict]], *,
                    hyperparams: str | None = None, env: str | None = None
                    ) -> tuple[Any, Any]:
    """The validated (agent, loop) configs of ``algo``/``preset`` with each layer of settings
    applied in turn; a layer is (source name for messages, {key: value}) with flat keys,
    ``agent.``/``loop.`` prefixes or ``agent:``/``loop:`` sub-mappings. ``hyperparams``
    (e.g. "zoo") applies the tuned settings of ``env`` first (`apply_hyperparams`)."""
    agent, loop = default_configs(algo, preset)
    if hyperparams is not None:
        agent, loop = apply_hyperparams(agent, loop, hyperparams, algo, env)
    for source, settings in layers:
        agent, loop = apply_settings(agent, loop, settings, source)
    return agent, loop


def read_settings_file(path: str | Path) -> tuple[dict, YamlLocations]:
    """A YAML file of settings (``--config``) and the line of each of its keys."""
    data, where = load_yaml(read_text(path, "settings file"), str(path))
    if data is None:
        return {}, where
    if not isinstance(data, dict):
        raise where.error((), f"expected a mapping of settings, got {type(data).__name__}")
    return data, where


def _one_by_one(settings: Mapping[str, Any]) -> Iterator[tuple[tuple, dict]]:
    """Each setting on its own, with its key path in the file."""
    for key, value in settings.items():
        if key in ("agent", "loop") and isinstance(value, dict):
            for name, v in value.items():
                yield (key, name), {key: {name: v}}
        else:
            yield (key,), {key: value}


def _apply_file(agent: Any, loop: Any, settings: Mapping[str, Any], where: YamlLocations,
                prefix: tuple = ()) -> tuple[Any, Any]:
    """`apply_settings` of a settings file; an error names the file, and the line and key of
    the first setting that fails on its own (``prefix``: the settings' key path in it)."""
    label = where.source

    def unlabelled(e: ValueError) -> str:
        msg = str(e)
        return msg[len(label) + 2:] if msg.startswith(f"{label}: ") else msg

    try:
        return apply_settings(agent, loop, settings, label)
    except ValueError as e:
        error = e
    for path, alone in _one_by_one(settings):
        try:
            apply_settings(agent, loop, alone, label)
        except ValueError as e:
            raise where.error(prefix + path, unlabelled(e)) from None
    # Only a combination of settings fails (a check across fields): no one line to name.
    raise ValueError(f"{label}: {unlabelled(error)}") from None


def apply_hyperparams(agent: Any, loop: Any, source: str, algo: str, env: str | None
                      ) -> tuple[Any, Any]:
    """(agent, loop) with the tuned settings of ``algo`` on ``env`` from ``source``
    (`pglab.hyperparams`) applied; an env without them is a ValueError listing those with
    them, and a setting that fails names its file, line and key."""
    from pglab.hyperparams import tuned_settings

    if env is None:
        raise ValueError(f"--hyperparams {source} needs the env, to pick its settings")
    tuned = tuned_settings(source, algo, env)
    return _apply_file(agent, loop, tuned.settings, tuned.where, tuned.path)


def _one_of(names: Sequence[str]) -> str:
    names = list(names)
    return ", ".join(names[:-1]) + f" or {names[-1]}" if len(names) > 1 else names[0]


def wandb_settings(wandb: Any, group: str | None = None, source: str = "--wandb") -> Any:
    """The `pglab.training.spec.WandbSettings` of ``wandb``: None, a project name (with
    ``group``, ``--wandb-group``), a mapping {"project", "group"} (`pglab.train`'s
    ``wandb=``, a sweep's ``wandb:``, config.json) or a WandbSettings; ``source`` names it
    in errors."""
    from pglab.training.spec import WandbSettings

    if wandb is None:
        if group is not None:
            raise ValueError("--wandb-group needs --wandb PROJECT")
        return None
    if isinstance(wandb, WandbSettings):
        settings = wandb
    elif isinstance(wandb, str):
        settings = WandbSettings(wandb)
    elif isinstance(wandb, Mapping):
        unknown = sorted(set(wandb) - {"project", "group"})
        if unknown or "project" not in wandb:
            raise ValueError(f"{source}: expected a mapping with project and optionally "
                             f"group, got keys {sorted(wandb)}")
        try:
            settings = WandbSettings(wandb["project"], wandb.get("group"))
        except ValueError as e:
            raise ValueError(f"{source}: {e}") from None
    else:
        raise ValueError(f"{source}: expected a W&B project name or a mapping with project "
                         f"and group, got {wandb!r}")
    return settings if group is None else dataclasses.replace(settings, group=group)


def build_run_spec(algo: str | None, env: str | None, *, out: str | Path | None,
                   steps: int | None = None, seed: int | None = None,
                   seeds: Sequence[int] = (), preset: str | None = None,
                   config_file: str | Path | None = None,
                   config: Mapping[str, Any] | None = None, assignments: Sequence[str] = (),
                   eval_every: int | None = None, eval_episodes: int | None = None,
                   tensorboard: bool = False, cpu: str = "auto",
                   hyperparams: str | None = None, wandb: Any = None,
                   wandb_group: str | None = None, video_every: int | None = None) -> Any:
    """The validated `RunSpec` of `pglab train`'s options (``config_file`` is ``--config``,
    ``assignments`` the ``--set`` strings, ``hyperparams`` ``--hyperparams``, ``wandb`` and
    ``wandb_group`` ``--wandb``/``--wandb-group`` (`wandb_settings`), ``video_every``
    ``--video-every``) and of `pglab.train`'s (``config``, its dict)."""
    from pglab.agents import ALGORITHMS
    from pglab.training.spec import RunSpec

    file_settings, where = read_settings_file(config_file) if config_file else ({}, None)
    layers = {"file": dict(file_settings), "dict": dict(config or {})}
    top: dict[str, Any] = {}
    for layer in layers.values():
        top.update({k: layer.pop(k) for k in TOP_KEYS if k in layer})
    algo = algo or top.get("algo")
    env = env or top.get("env")
    preset = preset or top.get("preset")
    hyperparams = hyperparams or top.get("hyperparams")
    if algo is None:
        raise ValueError(f"--algo is required ({_one_of(ALGORITHMS)})")
    if env is None:
        raise ValueError("--env is required, e.g. --env HalfCheetah-v5")
    if out is None:
        raise ValueError("--out is required: the run directory to write")
    if seed is not None and seeds:
        raise ValueError("give either --seed S or --seeds S1 S2 ..., not both")
    seeds = tuple(seeds) if seeds else (
        (seed,) if seed is not None else tuple(np.atleast_1d(top.get("seeds", top.get(
            "seed", 0))).tolist()))
    agent, loop = default_configs(algo, preset)
    if hyperparams is not None:
        agent, loop = apply_hyperparams(agent, loop, hyperparams, algo, env)
    if where is not None:
        agent, loop = _apply_file(agent, loop, layers["file"], where)
    agent, loop = apply_settings(agent, loop, layers["dict"], "config")
    agent, loop = apply_settings(agent, loop, parse_assignments(assignments), "--set")
    loop_changes = {k: v for k, v in (("steps", steps or top.get("steps")),
                                      ("eval_every", eval_every),
                                      ("eval_episodes", eval_episodes)) if v is not None}
    loop = apply_overrides(loop, loop_changes, source="option")
    return RunSpec(algo=algo, env_id=env, seeds=seeds, out=Path(out), agent=agent, loop=loop,
                   preset=preset, tensorboard=tensorboard, cpu=parse_cpu(cpu),
                   hyperparams=hyperparams, wandb=wandb_settings(wandb, wandb_group),
                   video_every=_video_every(video_every))


def _video_every(n: Any) -> int | None:
    if n is not None and (isinstance(n, bool) or not isinstance(n, int) or n < 1):
        raise ValueError(f"--video-every must be a positive number of evaluations, got {n!r}")
    return n


def resume_run_spec(out: str | Path | None, *, steps: int | None = None,
                    tensorboard: bool = False, cpu: str = "auto", wandb: Any = None,
                    wandb_group: str | None = None, video_every: int | None = None) -> Any:
    """The `RunSpec` the run(s) in ``out`` were started with (``config.json``, or each
    ``seed=*/config.json``); ``steps`` may grow them. ``wandb``, ``wandb_group`` and
    ``video_every`` (as in `build_run_spec`) replace what config.json records, None
    keeps it (a resumed run goes on logging to its W&B run)."""
    from pglab.agents import agent_config
    from pglab.training.spec import RunSpec, default_loop_config
    from pglab.training.rundir import read_json

    if out is None:
        raise ValueError("--resume needs --out, the run directory to continue")
    out = Path(out)
    if (out / "config.json").exists():
        configs, seed_dirs = [read_json(out / "config.json")], False
    else:
        configs = [read_json(p) for p in sorted(out.glob("seed=*/config.json"))]
        seed_dirs = True
    if not configs:
        raise ValueError(f"--resume: {out} holds no run (no config.json, no seed=*/config.json)")
    first = configs[0]
    base = agent_config(first["algo"], first.get("preset"))
    agent = apply_overrides(base, first["agent"], source=f"{out}/config.json")
    loop = apply_overrides(default_loop_config(first["algo"]),
                           {**first["loop"], "steps": steps or first["steps"]},
                           source=f"{out}/config.json")
    seeds = tuple(sorted(int(c["seed"]) for c in configs))
    recorded = wandb_settings(first.get("wandb"), source=f"{out}/config.json: wandb")
    if wandb is not None or wandb_group is not None:
        recorded = wandb_settings(wandb or (recorded and recorded.project), wandb_group)
    return RunSpec(algo=first["algo"], env_id=first["env_id"], seeds=seeds, out=out,
                   agent=agent, loop=loop, preset=first.get("preset"), seed_dirs=seed_dirs,
                   tensorboard=tensorboard, cpu=parse_cpu(cpu),
                   hyperparams=first.get("hyperparams"), wandb=recorded,
                   video_every=_video_every(video_every if video_every is not None
                                            else first.get("video_every")))


def idle_warmup(loop: Any) -> str | None:
    """Why a run with this loop config never updates its networks, or None where it does.

    The off-policy loop updates from step ``learning_starts`` on (`pglab.training.offpolicy`),
    so with ``learning_starts >= steps`` a run trains nothing: every evaluation scores the
    initial policy, and a sweep's curves come out flat and alike. ``random_steps`` alone does
    not stop the updates (they then learn from random actions only). An on-policy loop has
    no ``learning_starts``: it updates after every rollout, and its budget is rounded up to
    whole rollouts.

    Args:
        loop: a loop config, or a mapping with ``steps`` and ``learning_starts`` (a run's
            config.json holds them as ``steps`` and ``loop.learning_starts``).
    """
    get = loop.get if isinstance(loop, Mapping) else (lambda key: getattr(loop, key, None))
    steps, starts = get("steps"), get("learning_starts")
    if steps is None or starts is None or starts < steps:
        return None
    return (f"learning_starts {starts:,} ≥ steps {steps:,}: the random warm-up covers the "
            f"whole budget and no update ever happens (lower learning_starts or raise steps)")
