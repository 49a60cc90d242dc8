"""Uniform replay ring buffer for off-policy learners (DDPG / TD3 / SAC, theory.md §10).

Plain numpy, preallocated, so adding is O(1) and sampling is a single fancy index. Both
``terminated`` and ``truncated`` are stored: the critic target masks bootstrapping with
(1 − terminated) only, since a time-limit truncation is not a terminal state.

Saved as ``.npz`` readable with ``allow_pickle=False`` (ARCHITECTURE.md: no pickle), written
atomically through :func:`pglab.io.atomic_write`, and the sampling generator's state is saved
too so a resumed run draws exactly the batches the uninterrupted run would have.

References:
    Lin, L.-J. (1992). Self-improving reactive agents based on reinforcement learning,
    planning and teaching. Machine Learning 8, 293–321.
    Mnih, V. et al. (2015). Human-level control through deep reinforcement learning.
    Nature 518, 529–533.
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from pglab.exploration import rng_from_json, rng_state_to_json
from pglab.io import atomic_write

__all__ = ["ReplayBuffer"]

_FORMAT_VERSION = 1
_FIELDS = ("obs", "action", "reward", "next_obs", "terminated", "truncated")


class ReplayBuffer:
    """Fixed-capacity FIFO ring of transitions (s, a, r, s', terminated, truncated).

    Args:
        obs_dim: Observation dimension (observations are flat vectors).
        act_dim: Action dimension.
        capacity: Maximum number of transitions; the oldest are overwritten beyond it.
        seed: Seed of the buffer's own numpy generator used by :meth:`sample`.
        dtype: Floating dtype of obs, action, reward and next_obs.

    References:
        Lin, L.-J. (1992). Self-improving reactive agents based on reinforcement learning,
        planning and teaching. Machine Learning 8, 293–321.
    """

    def __init__(self, obs_dim: int, act_dim: int, capacity: int = 1_000_000, seed: int = 0,
                 dtype: Any = np.float32):
        for name, v in (("obs_dim", obs_dim), ("act_dim", act_dim), ("capacity", capacity)):
            if isinstance(v, bool) or int(v) != v or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        self.dtype = np.dtype(dtype)
        if not np.issubdtype(self.dtype, np.floating):
            raise ValueError(f"dtype must be a floating dtype, got {self.dtype}")
        self.obs_dim, self.act_dim, self.capacity = int(obs_dim), int(act_dim), int(capacity)
        # np.zeros is lazily committed by the OS, so a large unused capacity costs little.
        # The float fields are column views of one row-major array laid out as
        # `sample_packed` returns it (obs | action | reward | next_obs | terminated), so a
        # minibatch is one row gather; terminated is also kept as bool for `sample`.
        o, a = self.obs_dim, self.act_dim
        self._rows = np.zeros((self.capacity, self.packed_width()), self.dtype)
        self.obs = self._rows[:, :o]
        self.action = self._rows[:, o:o + a]
        self.reward = self._rows[:, o + a]
        self.next_obs = self._rows[:, o + a + 1:2 * o + a + 1]
        self.terminated = np.zeros((self.capacity,), bool)
        self.truncated = np.zeros((self.capacity,), bool)
        self.ptr = 0   # next slot to write
        self.size = 0  # number of valid transitions, ≤ capacity
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return self.size

    def _check(self, name: str, value: Any, shape: tuple[int, ...], dtype: Any) -> np.ndarray:
        arr = np.asarray(value)
        if arr.shape != shape:
            raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
        if dtype is bool:
            if arr.dtype != bool and not np.all((arr == 0) | (arr == 1)):
                raise ValueError(f"{name} must be boolean (or 0/1), got {value!r}")
            return arr.astype(bool)
        if arr.dtype.kind not in "biufc":  # numeric or bool (dtype.kind: cheap per step)
            raise ValueError(f"{name} must be numeric, got dtype {arr.dtype}")
        return arr.astype(dtype)

    def add(self, obs: Any, action: Any, reward: Any, next_obs: Any, terminated: Any,
            truncated: Any) -> None:
        """Store one transition: obs, next_obs [obs_dim], action [act_dim], scalars otherwise.

        The loop calls this once per env step, so it validates each field once and writes
        row ``ptr`` directly (same result as a batch of one)."""
        vals = (self._check("obs", obs, (self.obs_dim,), self.dtype),
                self._check("action", action, (self.act_dim,), self.dtype),
                self._check("reward", reward, (), self.dtype),
                self._check("next_obs", next_obs, (self.obs_dim,), self.dtype),
                self._check("terminated", terminated, (), bool),
                self._check("truncated", truncated, (), bool))
        i = self.ptr
        self._write(i, vals)
        self.ptr = (i + 1) % self.capacity
        self.size = min(self.capacity, self.size + 1)

    def add_batch(self, obs: Any, action: Any, reward: Any, next_obs: Any, terminated: Any,
                  truncated: Any) -> None:
        """Store N transitions (one per env, in order); same result as N calls to :meth:`add`.

        Shapes: obs, next_obs [N, obs_dim]; action [N, act_dim]; reward, terminated,
        truncated [N].
        """
        obs_a = np.asarray(obs)
        if obs_a.ndim != 2:
            raise ValueError(f"obs must have shape (N, {self.obs_dim}), got {obs_a.shape}")
        n = obs_a.shape[0]
        vals = [self._check("obs", obs_a, (n, self.obs_dim), self.dtype),
                self._check("action", action, (n, self.act_dim), self.dtype),
                self._check("reward", reward, (n,), self.dtype),
                self._check("next_obs", next_obs, (n, self.obs_dim), self.dtype),
                self._check("terminated", terminated, (n,), bool),
                self._check("truncated", truncated, (n,), bool)]
        if n == 0:
            return
        # Only the last `capacity` rows survive N sequential adds; dropping the rest up front
        # keeps the scatter indices unique (numpy leaves duplicate-index writes unspecified).
        skip = max(0, n - self.capacity)
        start = (self.ptr + skip) % self.capacity
        idx = (start + np.arange(n - skip)) % self.capacity
        self._write(idx, [v[skip:] for v in vals])
        self.ptr = (self.ptr + n) % self.capacity
        self.size = min(self.capacity, self.size + n)

    def _write(self, idx: Any, vals: Sequence[np.ndarray]) -> None:
        """Store validated field values (in `_FIELDS` order) at rows ``idx``."""
        for field, v in zip(_FIELDS, vals):
            getattr(self, field)[idx] = v
        self._rows[idx, -1] = vals[4]  # terminated, as the packed column

    def sample(self, batch_size: int) -> dict[str, np.ndarray]:
        """Uniform sample with replacement from the filled part, using the buffer's generator.

        Returns:
            Dict with keys obs, action, reward, next_obs, terminated, truncated; arrays of
            leading dimension ``batch_size`` (copies, safe to mutate).
        """
        if isinstance(batch_size, bool) or int(batch_size) != batch_size or batch_size < 1:
            raise ValueError(f"batch_size must be a positive integer, got {batch_size!r}")
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        idx = self.rng.integers(0, self.size, size=int(batch_size))
        return {field: getattr(self, field)[idx] for field in _FIELDS}

    def packed_width(self) -> int:
        """Columns of `sample_packed`: obs, action, reward, next_obs, terminated."""
        return 2 * self.obs_dim + self.act_dim + 2

    def sample_packed(self, batch_size: int, out: np.ndarray | None = None) -> np.ndarray:
        """The same draw as :meth:`sample`, as one float array [batch_size, packed_width()].

        Columns: obs | action | reward | next_obs | terminated (0/1). One array means one
        host-to-device copy per update instead of five, which is a visible share of a
        small network's update on a CPU. ``out`` may be a preallocated array to fill.
        """
        if isinstance(batch_size, bool) or int(batch_size) != batch_size or batch_size < 1:
            raise ValueError(f"batch_size must be a positive integer, got {batch_size!r}")
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        idx = self.rng.integers(0, self.size, size=int(batch_size))
        if out is None:
            out = np.empty((int(batch_size), self.packed_width()), self.dtype)
        np.take(self._rows, idx, axis=0, out=out)
        return out

    def save(self, path: str | os.PathLike) -> Path:
        """Write the buffer atomically to exactly ``path`` as ``.npz`` (no pickled objects).

        Only the filled rows are stored: while not full they are rows [0, size), and the rest
        are never read, so this is lossless. The whole file is built in memory first
        (atomic_write takes bytes), which doubles peak memory for a full 1M buffer briefly.
        """
        buf = io.BytesIO()
        n = self.size
        np.savez(buf, **{field: getattr(self, field)[:n] for field in _FIELDS},
                 ptr=np.int64(self.ptr), size=np.int64(self.size),
                 capacity=np.int64(self.capacity), obs_dim=np.int64(self.obs_dim),
                 act_dim=np.int64(self.act_dim), format_version=np.int64(_FORMAT_VERSION),
                 rng_state=np.array(rng_state_to_json(self.rng)))  # 0-d unicode, not object
        return atomic_write(path, buf.getvalue())

    @classmethod
    def load(cls, path: str | os.PathLike) -> "ReplayBuffer":
        """Restore a buffer written by :meth:`save`; sampling continues exactly where it was."""
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in (*_FIELDS, "ptr", "size", "capacity", "obs_dim", "act_dim",
                                   "format_version", "rng_state") if k not in z.files]
            if missing:
                raise ValueError(f"{path}: not a replay buffer file, missing {missing}")
            version = int(z["format_version"])
            if version != _FORMAT_VERSION:
                raise ValueError(f"{path}: unsupported format_version {version}")
            capacity, size, ptr = int(z["capacity"]), int(z["size"]), int(z["ptr"])
            obs_dim, act_dim = int(z["obs_dim"]), int(z["act_dim"])
            if not (0 <= size <= capacity and 0 <= ptr < capacity
                    and (size == capacity or ptr == size)):
                raise ValueError(f"{path}: inconsistent size={size}, ptr={ptr}, "
                                 f"capacity={capacity}")
            data = {field: z[field] for field in _FIELDS}
            rb = cls(obs_dim, act_dim, capacity, dtype=data["obs"].dtype)
            expected = {"obs": (size, obs_dim), "action": (size, act_dim), "reward": (size,),
                        "next_obs": (size, obs_dim), "terminated": (size,), "truncated": (size,)}
            for field in _FIELDS:
                if data[field].shape != expected[field]:
                    raise ValueError(f"{path}: {field} has shape {data[field].shape}, "
                                     f"expected {expected[field]}")
            rb._write(slice(0, size), [data[field] for field in _FIELDS])
            rb.ptr, rb.size = ptr, size
            rb.rng = rng_from_json(z["rng_state"][()])
        return rb
