"""Checkpoints of pytrees as `.npz` without pickle, and atomic checkpoint directories.

A state is stored as its flattened leaves (``leaf_00000`` …) plus a fingerprint of its tree
structure, shapes and dtypes; loading needs a *template* state of the same agent config, so
a file can only ever become the structure the code asks for. Typed PRNG keys are stored as
their key data and re-wrapped with the template's key implementation.

A checkpoint is a directory ``checkpoints/step_000012000/`` written under a temporary name
and renamed into place, so a reader (or a resume after SIGKILL) sees either the whole
checkpoint or none of it.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import re
import shutil
import tempfile
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from pglab.io import atomic_write

__all__ = ["save_pytree", "load_pytree", "pytree_fingerprint", "CheckpointError",
           "write_checkpoint", "list_checkpoints", "latest_checkpoint", "prune_checkpoints"]

_FORMAT = "pglab-pytree-1"
_STEP_DIR = re.compile(r"step_(\d{9,})")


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
    except (OSError, ValueError, KeyError, json.JSONDecodeError) as e:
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

    The directory is assembled under a temporary name in ``root`` and renamed at the end; an
    existing checkpoint of the same step is replaced.
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    final = root / f"step_{step:09d}"
    tmp = Path(tempfile.mkdtemp(dir=root, prefix=f".{final.name}."))
    try:
        for name, writer in files.items():
            writer(tmp / name)
        (tmp / "COMPLETE").write_text("ok\n")
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


def list_checkpoints(root: str | os.PathLike) -> list[tuple[int, Path]]:
    """Complete checkpoints under ``root`` as (step, path), oldest first."""
    root = Path(root)
    if not root.is_dir():
        return []
    out = []
    for p in root.iterdir():
        m = _STEP_DIR.fullmatch(p.name)
        if m and p.is_dir() and (p / "COMPLETE").exists():
            out.append((int(m.group(1)), p))
    return sorted(out)


def latest_checkpoint(root: str | os.PathLike) -> tuple[int, Path] | None:
    found = list_checkpoints(root)
    return found[-1] if found else None


def prune_checkpoints(root: str | os.PathLike, keep: int = 2) -> None:
    """Delete all but the newest ``keep`` complete checkpoints and any stale temporaries."""
    root = Path(root)
    for _, p in list_checkpoints(root)[:-keep] if keep > 0 else list_checkpoints(root):
        shutil.rmtree(p, ignore_errors=True)
    for p in root.glob(".step_*"):
        shutil.rmtree(p, ignore_errors=True)
