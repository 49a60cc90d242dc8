"""Tuned settings per env, shipped with pglab: what ``--hyperparams zoo`` applies.

One YAML file per algorithm (``ppo.yml``, ``td3.yml``, ``sac.yml``, package data beside
this module), each naming its sources and their dates at the top. A file holds::

    source: URL of the tuned file it transcribes
    date: the source's release date
    common: {NAME: {settings}}   # optional: YAML anchors the entries merge (<<: *name)
    envs:
      CartPole-v1: {settings}    # flat agent/loop keys, in pglab's field names

The values are the published ones written in pglab's field names, with a comment where a
source's field has no pglab equivalent. They form one layer of settings
(`pglab.settings`): applied after the algorithm's defaults and preset, before
``--config``, ``--set`` and the options, so any of them can still be overridden.

References:
    Raffin, "RL Baselines3 Zoo", https://github.com/DLR-RM/rl-baselines3-zoo (rl-zoo3 2.9.2).
    Fujimoto, van Hoof, Meger, "Addressing Function Approximation Error in Actor-Critic
    Methods", ICML 2018, arXiv:1802.09477, §6.1 and Appendix C.
"""

from __future__ import annotations

import difflib
from functools import lru_cache
from importlib import resources
from typing import NamedTuple

from pglab.config import YamlLocations, load_yaml

__all__ = ["SOURCES", "FILES", "Tuned", "tuned_algorithms", "tuned_envs", "tuned_settings",
           "read_tuned_file", "check_source"]

SOURCES = ("zoo",)
"""The names ``--hyperparams`` accepts."""
FILES = {"ppo": "ppo.yml", "sac": "sac.yml", "td3": "td3.yml"}
"""The file of each algorithm that has tuned settings."""
FILE_KEYS = ("source", "date", "common", "envs")


def tuned_algorithms() -> list[str]:
    """The algorithms with tuned settings."""
    return sorted(FILES)


@lru_cache(maxsize=None)
def read_tuned_file(algo: str) -> tuple[dict, YamlLocations]:
    """``algo``'s file of tuned settings (parsed, its shape checked) and the line of each key."""
    name = FILES[algo]
    text = resources.files(__name__).joinpath(name).read_text()
    data, where = load_yaml(text, f"pglab/hyperparams/{name}")
    if not isinstance(data, dict):
        raise where.error((), "expected a mapping with source, date and envs")
    for key in data:
        if key not in FILE_KEYS:
            raise where.error((key,), f"unknown key; allowed keys: {', '.join(FILE_KEYS)}")
    for key in ("source", "date", "envs"):
        if key not in data:
            raise where.error((key,), "missing")
    envs = data["envs"]
    if not isinstance(envs, dict) or not envs:
        raise where.error(("envs",), "expected a mapping of env id to settings")
    for env, settings in envs.items():
        if not isinstance(settings, dict):
            raise where.error(("envs", env), "expected a mapping of settings")
    return data, where


def tuned_envs(algo: str) -> list[str]:
    """The env ids ``algo`` has tuned settings for (none if it has no file)."""
    return sorted(read_tuned_file(algo)[0]["envs"]) if algo in FILES else []


def check_source(source: str) -> None:
    """Require a known ``--hyperparams`` name."""
    if source not in SOURCES:
        raise ValueError(f"--hyperparams: unknown source {source!r}; choose "
                         f"{' or '.join(SOURCES)}")


class Tuned(NamedTuple):
    """One env's tuned settings and where they are."""

    settings: dict
    """Flat agent/loop keys in pglab's field names."""
    where: YamlLocations
    """The line of every key of the file."""
    path: tuple
    """The key path of the env's entry in the file: ("envs", env)."""


def tuned_settings(source: str, algo: str, env: str) -> Tuned:
    """The tuned settings of ``algo`` on ``env`` from ``source``, and where they are in
    their file, for `pglab.settings` to apply as a layer.

    Raises:
        ValueError: an unknown source, an algorithm without tuned settings, or an env
            without them; the message lists what has them.
    """
    check_source(source)
    if algo not in FILES:
        raise ValueError(f"--hyperparams {source}: no tuned settings for {algo}; they exist "
                         f"for {', '.join(tuned_algorithms())}")
    data, where = read_tuned_file(algo)
    envs = data["envs"]
    if env not in envs:
        close = difflib.get_close_matches(env, envs, n=2)
        hint = f" (did you mean {' or '.join(map(repr, close))}?)" if close else ""
        raise ValueError(f"--hyperparams {source}: no tuned {algo} settings for {env!r}"
                         f"{hint}; envs with tuned {algo} settings: "
                         f"{', '.join(sorted(envs))}")
    return Tuned(dict(envs[env]), where, ("envs", env))
