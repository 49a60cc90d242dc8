"""Checkpoints of pytrees as `.npz` without pickle, and atomic checkpoint directories.

A state is stored as its flattened leaves (``leaf_00000`` …) plus a fingerprint of its tree
structure, shapes and dtypes; loading needs a *template* state of the same agent config, so
a file can only ever become the structure the code asks for. Typed PRNG keys are stored as
their key data and re-wrapped with the template's key implementation.

A checkpoint is a directory ``checkpoints/step_000012000/`` assembled under a temporary
name, sealed with a ``COMPLETE`` marker that lists every file with its size and SHA-256, and
renamed into place, so a reader (or a resume after SIGKILL) sees either the whole checkpoint
or none of it. Nothing that readers take as complete is ever deleted or rewritten in place: a
checkpoint to be pruned or replaced is first renamed to a hidden name, then deleted; hidden
leftovers of a killed process are removed by the next prune. A resume verifies a checkpoint
against its manifest before using it (`verify_checkpoint`, `resume_steps`) and falls back to
an older one when the newest is damaged.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import re
import secrets
import sys
import tempfile
import zipfile
from pathlib import Path
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from pglab import faults
from pglab.io import atomic_write, fsync_dir

__all__ = ["save_pytree", "load_pytree", "pytree_fingerprint", "CheckpointError",
           "write_checkpoint", "list_checkpoints", "latest_checkpoint", "prune_checkpoints",
           "verify_checkpoint", "resume_steps", "tidy_checkpoints", "MARKER"]

_FORMAT = "pglab-pytree-1"
_MANIFEST = "pglab-checkpoint-1"
_STEP_DIR = re.compile(r"step_(\d{9,})")
MARKER = "COMPLETE"
# Written by checkpoints before manifests: existence and readability are all one can check.
_LEGACY_MARKER = "ok"
_LEGACY_REQUIRED = ("agent.npz", "loop.json")


class CheckpointError(ValueError):
    """A checkpoint that is unreadable, truncated or written by a different config."""


def _is_key(x: Any) -> bool:
    return isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def pytree_fingerprint(tree: Any) -> str:
    """A short hash of the tree structure and every leaf's shape and dtype."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    desc = [str(treedef)] + [f"{np.shape(x)}:{'key' if _is_key(x) else np.asarray(x).dtype}"
                             for x in leaves]
    return hashlib.sha256("\n".join(desc).encode()).hexdigest()[:16]


def save_pytree(tree: Any, path: str | os.PathLike, meta: dict | None = None) -> Path:
    """Write ``tree`` to ``path`` (.npz) atomically; ``meta`` is stored as JSON."""
    leaves = jax.tree_util.tree_leaves(tree)
    arrays = {f"leaf_{i:05d}": np.asarray(jax.random.key_data(x) if _is_key(x) else x)
              for i, x in enumerate(leaves)}
    header = {"format": _FORMAT, "fingerprint": pytree_fingerprint(tree),
              "n_leaves": len(leaves), "meta": meta or {}}
    buf = io.BytesIO()
    np.savez(buf, header=np.array(json.dumps(header)), **arrays)
    return atomic_write(path, buf.getvalue())


def load_pytree(template: Any, path: str | os.PathLike) -> tuple[Any, dict]:
    """Read a tree written by `save_pytree` into the structure of ``template``.

    Returns ``(tree, meta)``. Raises `CheckpointError` naming the file when it is not a pglab
    checkpoint, is damaged, or holds a different structure (another algorithm, network size
    or env).
    """
    path = Path(path)
    leaves, treedef = jax.tree_util.tree_flatten(template)
    try:
        with np.load(path, allow_pickle=False) as z:
            header = json.loads(str(z["header"][()]))
            if header.get("format") != _FORMAT:
                raise CheckpointError(f"{path}: not a pglab checkpoint "
                                      f"(format {header.get('format')!r})")
            if header["fingerprint"] != pytree_fingerprint(template):
                raise CheckpointError(
                    f"{path}: the checkpoint holds a different state structure than this "
                    f"config builds (another algorithm, network size, env or pglab version); "
                    f"start a new run directory or use the config the run was made with")
            stored = [z[f"leaf_{i:05d}"] for i in range(len(leaves))]
    except CheckpointError:
        raise
    except (OSError, ValueError, KeyError, zipfile.BadZipFile) as e:
        raise CheckpointError(f"{path}: unreadable checkpoint ({type(e).__name__}: {e})") from e
    out = []
    for ref, arr in zip(leaves, stored):
        if _is_key(ref):
            out.append(jax.random.wrap_key_data(jnp.asarray(arr),
                                                impl=jax.random.key_impl(ref)))
        else:
            out.append(jnp.asarray(arr, dtype=np.asarray(ref).dtype))
    return jax.tree_util.tree_unflatten(treedef, out), header["meta"]


def write_checkpoint(root: str | os.PathLike, step: int, files: dict[str, Any]) -> Path:
    """Create ``root/step_<step>/`` atomically from ``files``: name -> writer(path) callable.

    The directory is assembled under a temporary name in ``root``, sealed with its manifest
    and renamed into place. An existing checkpoint of the same step (a resume that fell back
    past it) is first renamed out of the way, so no instant shows a marked directory with
    files missing.
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    final = root / f"step_{step:09d}"
    tmp = Path(tempfile.mkdtemp(dir=root, prefix=f".{final.name}."))
    aside = None
    try:
        for name, writer in files.items():
            writer(tmp / name)
            faults.point("checkpoint.file", tmp / name)
        manifest = {"format": _MANIFEST, "step": step,
                    "files": {name: _digest(tmp / name) for name in files}}
        atomic_write(tmp / MARKER, json.dumps(manifest, indent=1) + "\n")
        faults.point("checkpoint.complete", final)
        if final.exists():
            aside = _hide(final)
            faults.point("checkpoint.aside", final)
        os.replace(tmp, final)
    except BaseException:
        if aside is not None and not final.exists():
            try:
                os.replace(aside, final)   # a failed write leaves what was there before
                aside = None
            except OSError:
                pass
        _remove(tmp, ignore_errors=True)
        raise
    fsync_dir(root)
    faults.point("checkpoint.renamed", final)
    if aside is not None:
        _remove(aside)
    return final


def list_checkpoints(root: str | os.PathLike) -> list[tuple[int, Path]]:
    """Complete (marked) checkpoints under ``root`` as (step, path), oldest first; whether
    their files are intact is `verify_checkpoint`'s question."""
    root = Path(root)
    if not root.is_dir():
        return []
    out = []
    for p in root.iterdir():
        m = _STEP_DIR.fullmatch(p.name)
        if m and p.is_dir() and (p / MARKER).exists():
            out.append((int(m.group(1)), p))
    return sorted(out)


def latest_checkpoint(root: str | os.PathLike) -> tuple[int, Path] | None:
    found = list_checkpoints(root)
    return found[-1] if found else None


def prune_checkpoints(root: str | os.PathLike, keep: int = 2) -> None:
    """Delete all but the newest ``keep`` complete checkpoints and any hidden leftovers
    (temporaries and half-deleted directories of a killed process)."""
    root = Path(root)
    found = list_checkpoints(root)
    for _, p in found[:-keep] if keep > 0 else found:
        hidden = _hide(p)
        faults.point("prune.aside", p)
        _remove(hidden)
    for p in sorted(root.glob(".step_*")):
        _remove(p)


def tidy_checkpoints(root: str | os.PathLike, start: int, keep: int) -> None:
    """After a resume picked the checkpoint at ``start``: remove hidden leftovers of a killed
    process and, where ``start`` is among the newest ``keep``, prune to those. A run killed
    between its last checkpoint and that checkpoint's prune has nothing left to train, so
    nothing else would bring it back to what an uninterrupted run keeps."""
    root = Path(root)
    if start in [s for s, _ in list_checkpoints(root)][-keep:]:
        prune_checkpoints(root, keep)
    else:   # the newest ones did not verify (or there were none): keep them for a look
        for p in sorted(root.glob(".step_*")):
            _remove(p)


def verify_checkpoint(path: str | os.PathLike) -> None:
    """Raise `CheckpointError` unless every file the manifest of checkpoint ``path`` lists
    is there with its recorded size and SHA-256 (older checkpoints without a manifest:
    unless agent.npz and loop.json exist and every file in it reads back)."""
    path = Path(path)
    try:
        text = (path / MARKER).read_text()
    except OSError as e:
        raise CheckpointError(f"{path}: unreadable checkpoint marker ({e})") from e
    if text.strip() == _LEGACY_MARKER:
        for name in _LEGACY_REQUIRED:
            if not (path / name).is_file():
                raise CheckpointError(f"{path / name}: missing from the checkpoint")
        for p in sorted(path.iterdir()):
            if p.name != MARKER:
                _read_back(p)
        return
    try:
        manifest = json.loads(text)
        files = manifest["files"] if manifest.get("format") == _MANIFEST else None
    except (json.JSONDecodeError, AttributeError, KeyError, TypeError):
        files = None
    if not isinstance(files, dict):
        raise CheckpointError(f"{path / MARKER}: not a pglab checkpoint manifest")
    for name, want in files.items():
        p = path / name
        if not p.is_file():
            raise CheckpointError(f"{p}: missing from the checkpoint")
        try:
            got = _digest(p)
        except OSError as e:
            raise CheckpointError(f"{p}: unreadable ({e})") from e
        if got != want:
            raise CheckpointError(f"{p}: damaged ({got['size']} bytes, SHA-256 "
                                  f"{got['sha256'][:12]}…; the manifest has {want.get('size')} "
                                  f"bytes, {str(want.get('sha256'))[:12]}…)")


def resume_steps(roots: Sequence[str | os.PathLike]) -> list[int]:
    """The step each of several runs trained as one batch resumes from (0: from scratch).

    Each run takes its newest checkpoint that verifies, skipping damaged ones with a
    one-line warning on stderr. A batch killed while it was writing its lanes' checkpoints
    has lanes one checkpoint apart; they all go back to the oldest lane's step (0 included)
    and continue as the one batch they were, which keeps the batched rounding identical to
    an uninterrupted run. Lanes further apart than that resume each from its own newest.
    """
    verdict: dict[Path, bool] = {}

    def ok(path: Path) -> bool:
        if path not in verdict:
            try:
                verify_checkpoint(path)
                verdict[path] = True
            except CheckpointError as e:
                verdict[path] = False
                _warn(e, [s for s, p in list_checkpoints(path.parent)
                          if p.name < path.name])
        return verdict[path]

    found = [dict(list_checkpoints(r)) for r in roots]
    newest = [next((s for s in sorted(f, reverse=True) if ok(f[s])), 0) for f in found]
    common = min(newest, default=0)

    def joins(f: dict[int, Path], mine: int) -> bool:
        at_common = common == 0 or (common in f and ok(f[common]))
        return at_common and sum(common < s <= mine for s in f) <= 1

    if all(joins(f, n) for f, n in zip(found, newest)):
        return [common] * len(found)
    return newest


def _warn(error: CheckpointError, older: list[int]) -> None:
    # Which older one is taken depends on whether it verifies in turn; say what is next.
    then = f"trying the one at step {older[-1]}" if older else "starting the run from step 0"
    sys.stderr.write(f"pglab: warning: {error}; {then}\n")
    sys.stderr.flush()


def _digest(path: Path) -> dict:
    h = hashlib.sha256()
    size = 0
    with open(path, "rb") as f:
        while chunk := f.read(1 << 20):
            h.update(chunk)
            size += len(chunk)
    return {"size": size, "sha256": h.hexdigest()}


def _read_back(path: Path) -> None:
    try:
        if path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                for k in z.files:
                    z[k]
        elif path.suffix == ".json":
            json.loads(path.read_text())
        else:
            path.read_bytes()
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as e:
        raise CheckpointError(f"{path}: unreadable ({type(e).__name__}: {e})") from e


def _hide(path: Path) -> Path:
    """Rename ``path`` to a hidden name readers ignore and prune removes; durably, so a
    power loss cannot bring a half-deleted directory back under its real name."""
    hidden = path.with_name(f".{path.name}.{secrets.token_hex(4)}.deleting")
    os.replace(path, hidden)
    fsync_dir(path.parent)
    return hidden


def _remove(path: Path, ignore_errors: bool = False) -> None:
    """Delete a hidden directory file by file (a fault point between files)."""
    try:
        for dirpath, dirnames, filenames in os.walk(path, topdown=False):
            for name in filenames:
                os.unlink(os.path.join(dirpath, name))
                faults.point("prune.deleting", os.path.join(dirpath, name))
            os.rmdir(dirpath)
    except FileNotFoundError:
        pass
    except OSError:
        if not ignore_errors:
            raise
