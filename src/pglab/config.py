"""Validation and overriding of frozen dataclass configs, and the YAML files they come from.

Configs validate themselves once, in `__post_init__`, with the helpers below so every message
has the same shape: the field, the allowed range and the value received. `apply_overrides`
is the one place where YAML files and ``--set key=value`` strings become typed fields.
`load_yaml` is the one YAML loader (``--config`` files, sweep specs, theory studies): it
keeps the line of every key, so an error can name the file, the line and the field.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import numbers
import types
import typing
from pathlib import Path
from typing import Any, Iterable, Mapping

import yaml

__all__ = ["check_real", "check_int", "check_choice", "check_sizes", "apply_overrides",
           "parse_assignments", "config_to_dict", "YamlLocations", "read_text", "load_yaml"]


def check_real(name: str, value: Any, lo: float | None = None, hi: float | None = None, *,
               lo_open: bool = False, hi_open: bool = False) -> None:
    """Require a finite real number within [lo, hi] (either end open on request)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) \
            or not math.isfinite(float(value)):
        raise ValueError(f"{name} must be a finite real number, got {value!r}")
    ok_lo = lo is None or (value > lo if lo_open else value >= lo)
    ok_hi = hi is None or (value < hi if hi_open else value <= hi)
    if not (ok_lo and ok_hi):
        left = "-inf" if lo is None else f"{lo:g}"
        right = "inf" if hi is None else f"{hi:g}"
        interval = f"{'(' if lo_open or lo is None else '['}{left}, {right}" \
                   f"{')' if hi_open or hi is None else ']'}"
        raise ValueError(f"{name} must lie in {interval}, got {value!r}")


def check_int(name: str, value: Any, lo: int | None = None, hi: int | None = None) -> None:
    """Require an integer in [lo, hi]."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ValueError(f"{name} must be an integer in [{lo if lo is not None else '-inf'}, "
                         f"{hi if hi is not None else 'inf'}], got {value!r}")


def check_choice(name: str, value: Any, options: Iterable[str]) -> None:
    options = tuple(options)
    if value not in options:
        raise ValueError(f"{name} must be one of {', '.join(map(repr, options))}, got {value!r}")


def check_sizes(name: str, value: Any) -> None:
    """Hidden layer sizes: a non-empty tuple of positive ints."""
    if not isinstance(value, tuple) or not value or any(
            isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < 1 for v in value):
        raise ValueError(f"{name} must be a non-empty list of positive integers, got {value!r}")


def config_to_dict(cfg: Any) -> dict[str, Any]:
    """JSON-ready dict of a config dataclass (tuples become lists)."""
    def plain(v):
        if dataclasses.is_dataclass(v):
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, (tuple, list)):
            return [plain(x) for x in v]
        return v
    return plain(cfg)


def _coerce(name: str, value: Any, annotation: Any) -> Any:
    """Convert a YAML-decoded value to the field's annotated type, or raise naming the field."""
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(annotation)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(name, value, arg)
            except ValueError as e:
                errors.append(str(e))
        raise ValueError(errors[0] if errors else f"{name}: cannot take {value!r}")
    if origin is tuple:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            value = [value]
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{name} must be a list, got {value!r}")
        (arg, *rest) = typing.get_args(annotation) or (Any,)
        return tuple(_coerce(name, v, arg) for v in value)
    if annotation is bool:
        if isinstance(value, bool):
            return value
        raise ValueError(f"{name} must be true or false, got {value!r}")
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise ValueError(f"{name} must be an integer, got {value!r}")
        return int(value)
    if annotation is float:
        if isinstance(value, str):
            # YAML 1.1 reads "1e-4" (no dot) as a string; accept what float() accepts.
            try:
                value = float(value)
            except ValueError:
                raise ValueError(f"{name} must be a number, got {value!r}") from None
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise ValueError(f"{name} must be a number, got {value!r}")
        return float(value)
    if annotation is str:
        if not isinstance(value, str):
            raise ValueError(f"{name} must be a string, got {value!r}")
        return value
    return value


def apply_overrides(cfg: Any, overrides: Mapping[str, Any], *, source: str = "override") -> Any:
    """Return ``cfg`` with fields replaced from ``overrides`` (already-decoded values).

    Unknown keys raise with the closest field names; values are coerced to the field types
    and the new config re-runs its validation.
    """
    fields = {f.name: f for f in dataclasses.fields(cfg)}
    hints = typing.get_type_hints(type(cfg))
    changes = {}
    for key, value in overrides.items():
        if key not in fields:
            close = difflib.get_close_matches(key, fields, n=3)
            hint = f"; did you mean {' or '.join(map(repr, close))}?" if close else \
                f"; known keys: {', '.join(sorted(fields))}"
            raise ValueError(f"{source}: unknown key {key!r} for {type(cfg).__name__}{hint}")
        changes[key] = _coerce(f"{source}: {key}", value, hints.get(key, Any))
    return dataclasses.replace(cfg, **changes)


def parse_assignments(items: Iterable[str]) -> dict[str, Any]:
    """Parse ``key=value`` strings; values are YAML scalars or lists (``[64, 64]``)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ValueError(f"--set expects key=value, got {item!r}")
        try:
            out[key] = yaml.safe_load(raw) if raw.strip() else ""
        except yaml.YAMLError as e:
            raise ValueError(f"--set {key}: cannot parse value {raw!r}: {e}") from None
    return out


# ---------------------------------------------------------------------------------------
# YAML files: yaml.compose keeps the marks that safe_load throws away


def _lines(node: Any, path: tuple = (), out: dict | None = None) -> dict[tuple, int]:
    out = {} if out is None else out
    out.setdefault(path, node.start_mark.line + 1)
    if isinstance(node, yaml.MappingNode):
        for k, v in node.value:
            key = k.value
            out[path + (key,)] = k.start_mark.line + 1
            _lines(v, path + (key,), out)
    elif isinstance(node, yaml.SequenceNode):
        for i, v in enumerate(node.value):
            _lines(v, path + (i,), out)
    return out


class YamlLocations:
    """Where each entry of a YAML document is: its source and the line of every key path
    (a tuple of mapping keys and list indices), for errors that name them."""

    def __init__(self, source: str, lines: dict[tuple, int],
                 error: type[ValueError] = ValueError):
        self.source, self.lines, self.error_type = source, lines, error

    def line(self, path: tuple) -> int | None:
        """The line of ``path``, or of its nearest enclosing entry that has one."""
        for n in range(len(path), -1, -1):
            line = self.lines.get(tuple(path[:n]))
            if line is not None:
                return line
        return None

    def error(self, path: tuple, msg: str) -> ValueError:
        """``SOURCE:LINE: key.path: msg`` as the document's error type."""
        line = self.line(path)
        key = ".".join(str(p) for p in path) or "(top level)"
        where = f"{self.source}:{line}" if line else self.source
        return self.error_type(f"{where}: {key}: {msg}")


def read_text(path: str | Path, what: str, error: type[ValueError] = ValueError) -> str:
    """A file's text; an unreadable file raises ``error`` naming it and ``what`` it is."""
    try:
        return Path(path).read_text()
    except OSError as e:
        raise error(f"{path}: cannot read the {what} ({e.strerror})") from None


def load_yaml(text: str, source: str, error: type[ValueError] = ValueError
              ) -> tuple[Any, YamlLocations]:
    """``yaml.safe_load`` of ``text`` and the line of every key in it.

    Invalid YAML raises ``error`` with ``SOURCE:LINE:COLUMN: invalid YAML: problem``; later
    errors about the content come from the returned `YamlLocations`.
    """
    try:
        node = yaml.compose(text)
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"{source}:{mark.line + 1}:{mark.column + 1}" if mark else source
        raise error(f"{where}: invalid YAML: {getattr(e, 'problem', e)}") from None
    return data, YamlLocations(source, _lines(node) if node is not None else {}, error)
