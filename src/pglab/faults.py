"""Named fault points: where the writers of a run directory can be made to stop, on purpose.

Every state transition on disk that a crash could interrupt calls `point(name, path)` just
before or after the step that matters. Normally nothing is configured and a point costs one
truth test. A rule makes the Nth matching hit (counted in this process) act:

* ``kill``: SIGKILL this process (what a crash, the OOM killer or ``kill -9`` does);
* ``pause``: record the hit and block forever, so a test can kill the process (or its
  parent) at exactly that instant, with everything else in the state it had;
* ``enospc`` / ``eacces``: raise the OSError a full disk or a permission problem raises,
  naming the file of the point;
* ``note``: record the hit (as ``pause`` does) and go on: a clock for random kills.

Rules come from the environment variable ``PGLAB_FAULTS`` (read at the first point, so
spawned workers inherit them), ``;``-separated, each ``NAME[@N][=ACTION][:GLOB]``: N counts
hits from 1 (default 1), ACTION defaults to ``kill``, GLOB (`fnmatch`, ``*`` also matches
``/``) filters on the point's path. ``pause`` appends ``PID NAME PATH`` to the file named by
``PGLAB_FAULTS_PAUSED``. `install` sets rules in-process instead (the crash harness,
`pglab.crashtest`, pauses one training thread per rule).

The points (path in parentheses):

* ``claim.locked`` (RUN/lock): the run's lock is held, nothing of the run is written yet;
* ``claim.done-removed`` (RUN/done.json): a longer budget removed done.json;
* ``atomic-write`` (the target): the temporary file is complete and fsynced, not yet renamed
  over the target (config.json, done.json, CSV truncation, every checkpoint file,
  plan.json, …);
* ``csv.append`` (the CSV): before a row is appended;
* ``checkpoint.file`` (TMP/name): one file of a checkpoint is written in its temporary
  directory;
* ``checkpoint.complete`` (CKPT): the marker is written, the directory not yet renamed;
* ``checkpoint.aside`` (CKPT): an older checkpoint of the same step is moved out of the way,
  the new one is not yet in place;
* ``checkpoint.renamed`` (CKPT): the new checkpoint is in place, nothing pruned yet;
* ``prune.aside`` (CKPT): an old checkpoint is hidden (renamed), not yet deleted;
* ``prune.deleting`` (a file): between two file deletions of a hidden directory.
"""

from __future__ import annotations

import errno
import fnmatch
import os
import re
import signal
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

__all__ = ["Rule", "point", "install", "parse_rules", "ACTIONS", "POINTS"]

ACTIONS = ("kill", "pause", "enospc", "eacces", "note")
POINTS = ("claim.locked", "claim.done-removed", "atomic-write", "csv.append", "checkpoint.file",
          "checkpoint.complete", "checkpoint.aside", "checkpoint.renamed", "prune.aside",
          "prune.deleting")
ENV, PAUSED_ENV = "PGLAB_FAULTS", "PGLAB_FAULTS_PAUSED"
_RULE = re.compile(r"(?P<name>[\w.-]+)(?:@(?P<n>\d+))?(?:=(?P<action>\w+))?(?::(?P<glob>.*))?")


@dataclass
class Rule:
    """Act at the ``n``-th hit of point ``name`` whose path matches ``glob``."""

    name: str
    n: int = 1
    action: str = "kill"
    glob: str | None = None
    hits: int = field(default=0, compare=False)

    def __post_init__(self):
        if self.name not in POINTS:
            raise ValueError(f"unknown fault point {self.name!r}; points: {', '.join(POINTS)}")
        if self.action not in ACTIONS:
            raise ValueError(f"unknown fault action {self.action!r}; actions: "
                             f"{', '.join(ACTIONS)}")
        if self.n < 1:
            raise ValueError(f"fault rule {self.name}: N counts hits from 1, got {self.n}")

    def spec(self) -> str:
        return f"{self.name}@{self.n}={self.action}" + (f":{self.glob}" if self.glob else "")


def parse_rules(text: str) -> list[Rule]:
    """Rules from the ``PGLAB_FAULTS`` syntax (see the module docstring)."""
    rules = []
    for part in filter(None, (p.strip() for p in text.split(";"))):
        m = _RULE.fullmatch(part)
        if not m:
            raise ValueError(f"{ENV}: cannot read the rule {part!r}; write "
                             f"NAME[@N][=ACTION][:GLOB]")
        rules.append(Rule(m["name"], int(m["n"] or 1), m["action"] or "kill", m["glob"]))
    return rules


_rules: list[Rule] | None = None   # None: not read from the environment yet
_on_pause: Callable[[Rule, str], None] | None = None
_lock = threading.Lock()


def install(rules: list[Rule], on_pause: Callable[[Rule, str], None] | None = None) -> None:
    """Use ``rules`` in this process from now on (replacing any from the environment);
    ``on_pause(rule, path)`` is called at a ``pause`` (before the thread blocks) or
    ``note``."""
    global _rules, _on_pause
    with _lock:
        _rules, _on_pause = list(rules), on_pause


def point(name: str, path: os.PathLike | str) -> None:
    """A named instant; acts where a rule says so (see the module docstring)."""
    global _rules
    if _rules is None:
        with _lock:
            if _rules is None:
                _rules = parse_rules(os.environ.get(ENV, ""))
    if not _rules:
        return
    path = os.fspath(path)
    with _lock:
        due = None
        for rule in _rules:
            if rule.name == name and (rule.glob is None or fnmatch.fnmatchcase(path, rule.glob)):
                rule.hits += 1
                if rule.hits == rule.n and due is None:
                    due = rule
    if due is not None:
        _act(due, path)


def _act(rule: Rule, path: str) -> None:
    if rule.action == "kill":
        os.kill(os.getpid(), signal.SIGKILL)
    elif rule.action == "enospc":
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), path)
    elif rule.action == "eacces":
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), path)
    else:
        if _on_pause is not None:
            _on_pause(rule, path)
        report = os.environ.get(PAUSED_ENV)
        if report:
            fd = os.open(report, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
            try:
                os.write(fd, f"{os.getpid()} {rule.name} {path}\n".encode())
            finally:
                os.close(fd)
        while rule.action == "pause":   # until someone kills this process
            time.sleep(3600)
