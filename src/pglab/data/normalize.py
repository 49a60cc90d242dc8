"""Running observation normalisation and reward scaling, for both training loops.

These are the "observation normalisation" and "reward scaling" of Engstrom et al. (2020),
with the rules of OpenAI baselines' ``VecNormalize``: observations become
clip((o − μ)/√(σ² + ε), ±c) with running moments over every observation seen, and rewards
are divided by the running standard deviation of the discounted return
R ← γR + r (reset at episode ends), then clipped. The moments are gymnasium's
``RunningMeanStd``; the classes here exist because the loops need three things the
gymnasium wrappers do not give: the *final* observation of an episode normalised with the
same statistics as the others (GAE bootstraps from it), plain-array state for checkpoints
(no pickle), and normalising evaluation observations without updating.

The on-policy loop keeps float64 moments and clips at ``obs_clip``; the off-policy loop's
``normalize_obs`` keeps float32 moments, unclipped: the numbers of gymnasium's
``NormalizeObservation``, which it used before (`ObsNormalizer.wrapper_compatible`).
"""

from __future__ import annotations

import numpy as np
from gymnasium.wrappers.utils import RunningMeanStd

__all__ = ["ObsNormalizer", "RewardScaler", "norm_to_json", "norm_from_json"]

_EPS = 1e-8


def _rms_state(rms: RunningMeanStd) -> dict:
    return {"mean": np.asarray(rms.mean).tolist(), "var": np.asarray(rms.var).tolist(),
            "count": float(rms.count)}


def _update(rms: RunningMeanStd, x: np.ndarray) -> None:
    """``rms.update(x)``; one row's moments are the row and 0, so a 1-env loop skips the
    np.mean/np.var calls (≈ 20 µs per env step here) with the same result."""
    if x.shape[0] == 1:
        rms.update_from_moments(x[0], np.zeros_like(x[0]), 1)
    else:
        rms.update(x)


def _load_rms(rms: RunningMeanStd, d: dict) -> None:
    rms.mean = np.asarray(d["mean"], np.float64)
    rms.var = np.asarray(d["var"], np.float64)
    rms.count = float(d["count"])


class ObsNormalizer:
    """clip((o − μ)/√(σ² + 1e-8), ±clip) with running μ, σ² (off: the identity).

    The arithmetic runs in the wider of the observations' dtype and the moments' (``dtype``
    at first; float64 observations widen float32 moments, as numpy's promotion does).
    ``clip=None`` leaves the normalised observations unclipped.
    """

    def __init__(self, obs_dim: int, clip: float | None = 10.0, enabled: bool = True,
                 dtype: type = np.float64):
        self.enabled = enabled
        self.clip = None if clip is None else float(clip)
        self.rms = RunningMeanStd(shape=(obs_dim,), dtype=dtype)

    @classmethod
    def wrapper_compatible(cls, obs_dim: int) -> "ObsNormalizer":
        """The numbers of gymnasium's ``NormalizeObservation`` (its moments start float32,
        the dtype of its observation space; no clipping), used by the off-policy loop."""
        return cls(obs_dim, clip=None, dtype=np.float32)

    def _wide(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs)
        return x.astype(np.result_type(x.dtype, self.rms.mean.dtype), copy=False)

    def update(self, obs: np.ndarray) -> None:
        """Add a batch [B, o] of raw observations to the moments."""
        if self.enabled:
            _update(self.rms, self._wide(obs))

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        if not self.enabled:
            return np.asarray(obs, np.float32)
        z = (self._wide(obs) - self.rms.mean) / np.sqrt(self.rms.var + _EPS)
        if self.clip is not None:
            z = np.clip(z, -self.clip, self.clip)
        return z.astype(np.float32)

    def state_dict(self) -> dict:
        """μ, σ² and the count as JSON lists (the on-policy checkpoint's ``obs_norm``)."""
        return _rms_state(self.rms)

    def load_state_dict(self, d: dict) -> None:
        _load_rms(self.rms, d)

    def moments(self) -> dict[str, np.ndarray]:
        """Copies of μ, σ² and the count as arrays of their own dtypes (`norm_to_json`)."""
        return {"mean": np.array(self.rms.mean, copy=True),
                "var": np.array(self.rms.var, copy=True),
                "count": np.array(self.rms.count, dtype=np.float64)}

    def set_moments(self, moments: dict[str, np.ndarray]) -> None:
        """Restore `moments`, keeping their dtypes."""
        self.rms.mean = np.array(moments["mean"], copy=True)
        self.rms.var = np.array(moments["var"], copy=True)
        self.rms.count = float(moments["count"])


def norm_to_json(moments: dict | None) -> dict | None:
    """`ObsNormalizer.moments` as JSON that keeps each array's dtype (None stays None)."""
    if moments is None:
        return None
    return {k: {"dtype": str(np.asarray(v).dtype), "value": np.asarray(v).tolist()}
            for k, v in moments.items()}


def norm_from_json(d: dict) -> dict:
    """The inverse of `norm_to_json`."""
    return {k: np.asarray(v["value"], dtype=v["dtype"]) for k, v in d.items()}


class RewardScaler:
    """r / √(Var[R] + 1e-8), clipped to ±clip, R the running discounted return per env."""

    def __init__(self, n_envs: int, gamma: float, clip: float = 10.0, enabled: bool = True):
        self.enabled, self.gamma, self.clip = enabled, float(gamma), float(clip)
        self.rms = RunningMeanStd(shape=(), dtype=np.float64)
        self.ret = np.zeros(n_envs, np.float64)

    def __call__(self, reward: np.ndarray, done: np.ndarray) -> np.ndarray:
        """Scale one step's rewards [E]; ``done`` [E] resets the return accumulators after."""
        if not self.enabled:
            return np.asarray(reward, np.float32)
        self.ret = self.ret * self.gamma + np.asarray(reward, np.float64)
        _update(self.rms, self.ret)
        scaled = np.clip(reward / np.sqrt(self.rms.var + _EPS), -self.clip, self.clip)
        self.ret[np.asarray(done, bool)] = 0.0
        return scaled.astype(np.float32)

    def state_dict(self) -> dict:
        return {**_rms_state(self.rms), "ret": self.ret.tolist()}

    def load_state_dict(self, d: dict) -> None:
        _load_rms(self.rms, d)
        self.ret = np.asarray(d["ret"], np.float64)
