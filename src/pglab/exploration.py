"""Exploration noise for off-policy continuous control (theory.md §10).

Action-space noise (Gaussian, Ornstein–Uhlenbeck) is added to the actor's output while
collecting; parameter-space noise perturbs a copy of the actor's weights and adapts its scale
so that the induced change in actions matches a target. None of it is used in evaluation.

Samplers use their own seeded numpy ``Generator`` so a run's noise stream is reproducible and
independent of any other randomness; ``state_dict`` / ``load_state_dict`` return and accept only
numpy arrays, floats, ints and JSON strings, so checkpoints never need pickle.

References:
    Uhlenbeck, G. E. & Ornstein, L. S. (1930). On the theory of the Brownian motion.
    Physical Review 36, 823.
    Lillicrap, T. P. et al. (2015). Continuous control with deep reinforcement learning.
    arXiv:1509.02971.
    Plappert, M. et al. (2017). Parameter Space Noise for Exploration. arXiv:1706.01905.
"""

from __future__ import annotations

import json
import re
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["GaussianActionNoise", "OrnsteinUhlenbeckNoise", "perturb_params",
           "is_layer_norm_path", "adapted_stddev", "action_distance", "rng_state_to_json",
           "rng_from_json"]

# Bit generators whose state can be rebuilt by name; a closed list so a checkpoint cannot make
# us instantiate an arbitrary attribute of np.random.
_BIT_GENERATORS = {"PCG64", "PCG64DXSM", "Philox", "SFC64", "MT19937"}


def rng_state_to_json(rng: np.random.Generator) -> str:
    """The generator's ``bit_generator.state`` as a JSON string.

    PCG64's state holds 128-bit Python ints, which fit no numpy dtype but survive JSON
    exactly, so a string is the portable pickle-free form. Arrays (MT19937's key) become lists.
    """
    return json.dumps(rng.bit_generator.state,
                      default=lambda o: o.tolist() if isinstance(o, np.ndarray) else int(o))


def rng_from_json(s: str) -> np.random.Generator:
    """Rebuild a generator from :func:`rng_state_to_json` output (continues the same stream)."""
    state = json.loads(str(s))
    name = state.get("bit_generator") if isinstance(state, dict) else None
    if name not in _BIT_GENERATORS:
        raise ValueError(f"rng_state: unsupported bit generator {name!r}")
    if name == "MT19937":
        state["state"]["key"] = np.asarray(state["state"]["key"], dtype=np.uint32)
    bg = getattr(np.random, name)()
    bg.state = state
    return np.random.Generator(bg)


def _check_dim(dim: int) -> int:
    if int(dim) != dim or dim < 1:
        raise ValueError(f"dim must be a positive integer, got {dim!r}")
    return int(dim)


def _nonneg_vector(name: str, value: Any, dim: int) -> np.ndarray:
    """Scalar or per-dimension parameter broadcast to shape [dim], required finite and ≥ 0."""
    try:
        arr = np.broadcast_to(np.asarray(value, dtype=np.float64), (dim,)).copy()
    except ValueError:
        raise ValueError(f"{name} must be a scalar or have shape ({dim},), "
                         f"got shape {np.shape(value)}") from None
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
    return arr


class GaussianActionNoise:
    """Uncorrelated action noise ε ~ N(0, σ² I), as in TD3's exploration (theory.md §10).

    Args:
        dim: Action dimension.
        sigma: Standard deviation, scalar or one per action dimension (σ = 0 disables noise).
        seed: Seed of the private numpy generator.

    References:
        Fujimoto, S., van Hoof, H. & Meger, D. (2018). Addressing Function Approximation Error
        in Actor-Critic Methods. arXiv:1802.09477.
    """

    def __init__(self, dim: int, sigma: float | Sequence[float] = 0.1, seed: int = 0):
        self.dim = _check_dim(dim)
        self.sigma = _nonneg_vector("sigma", sigma, self.dim)
        self.rng = np.random.default_rng(seed)

    def sample(self) -> np.ndarray:
        """One noise vector, shape [dim], float64."""
        return self.sigma * self.rng.standard_normal(self.dim)

    def reset(self) -> None:
        """No-op: the noise has no memory across steps, so episodes need no reset."""

    def state_dict(self) -> dict[str, Any]:
        """Pickle-free state: ``sigma`` array and the generator state as a JSON string."""
        return {"sigma": self.sigma.copy(), "rng_state": rng_state_to_json(self.rng)}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        """Restore from :meth:`state_dict` output; the noise stream continues identically."""
        self.sigma = _nonneg_vector("sigma", d["sigma"], self.dim)
        self.rng = rng_from_json(d["rng_state"])


class OrnsteinUhlenbeckNoise:
    """Temporally correlated action noise: Euler–Maruyama discretised OU process.

    x_{t+1} = x_t + θ(μ − x_t)dt + σ√dt · N(0, I). The discrete process is AR(1) with
    coefficient 1 − θdt, so its stationary variance is σ²dt / (1 − (1 − θdt)²)
    (≈ σ²/(2θ) for small θdt). DDPG used it so that consecutive actions push in a consistent
    direction, which helps in physical systems with inertia.

    Args:
        dim: Action dimension.
        theta: Mean-reversion rate θ ≥ 0.
        sigma: Diffusion scale σ ≥ 0, scalar or per dimension.
        dt: Time step dt > 0.
        mu: Long-run mean μ, scalar or per dimension.
        seed: Seed of the private numpy generator.

    References:
        Uhlenbeck, G. E. & Ornstein, L. S. (1930). On the theory of the Brownian motion.
        Physical Review 36, 823.
        Lillicrap, T. P. et al. (2015). Continuous control with deep reinforcement learning.
        arXiv:1509.02971.
    """

    def __init__(self, dim: int, theta: float = 0.15, sigma: float | Sequence[float] = 0.2,
                 dt: float = 1e-2, mu: float | Sequence[float] = 0.0, seed: int = 0):
        self.dim = _check_dim(dim)
        if not np.isfinite(theta) or theta < 0:
            raise ValueError(f"theta must be finite and >= 0, got {theta!r}")
        if not np.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt must be finite and > 0, got {dt!r}")
        self.theta = float(theta)
        self.dt = float(dt)
        self.sigma = _nonneg_vector("sigma", sigma, self.dim)
        try:
            self.mu = np.broadcast_to(np.asarray(mu, dtype=np.float64), (self.dim,)).copy()
        except ValueError:
            raise ValueError(f"mu must be a scalar or have shape ({self.dim},), "
                             f"got shape {np.shape(mu)}") from None
        if not np.all(np.isfinite(self.mu)):
            raise ValueError(f"mu must be finite, got {mu!r}")
        self.rng = np.random.default_rng(seed)
        self.x = self.mu.copy()

    def sample(self) -> np.ndarray:
        """Advance one step and return the new state x_{t+1} (a copy, shape [dim])."""
        noise = self.rng.standard_normal(self.dim)
        self.x = self.x + self.theta * (self.mu - self.x) * self.dt \
            + self.sigma * np.sqrt(self.dt) * noise
        return self.x.copy()

    def reset(self) -> None:
        """Set x to μ; call at episode start so correlation does not leak across episodes."""
        self.x = self.mu.copy()

    def stationary_variance(self) -> np.ndarray:
        """Per-dimension stationary variance of the *discretised* process, σ²dt/(1−(1−θdt)²).

        Infinite where θdt = 0 or θdt ≥ 2 (AR(1) coefficient |1 − θdt| ≥ 1: no stationary law).
        """
        phi = 1.0 - self.theta * self.dt
        denom = 1.0 - phi * phi
        safe = denom if denom > 0 else 1.0  # avoid a divide-by-zero warning before masking
        return np.where(denom > 0, self.sigma ** 2 * self.dt / safe, np.inf)

    def state_dict(self) -> dict[str, Any]:
        """Pickle-free state: arrays, floats and the generator state as a JSON string."""
        return {"x": self.x.copy(), "mu": self.mu.copy(), "sigma": self.sigma.copy(),
                "theta": self.theta, "dt": self.dt, "dim": self.dim,
                "rng_state": rng_state_to_json(self.rng)}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        """Restore from :meth:`state_dict` output; subsequent samples continue identically."""
        dim = int(d["dim"])
        if dim != self.dim:
            raise ValueError(f"dim mismatch: checkpoint has {dim}, noise has {self.dim}")
        x = np.asarray(d["x"], dtype=np.float64)
        if x.shape != (self.dim,):
            raise ValueError(f"x must have shape ({self.dim},), got {x.shape}")
        restored = OrnsteinUhlenbeckNoise(dim, float(d["theta"]), d["sigma"], float(d["dt"]),
                                          d["mu"])  # re-validates every field
        self.theta, self.dt = restored.theta, restored.dt
        self.sigma, self.mu = restored.sigma, restored.mu
        self.x = x.copy()
        self.rng = rng_from_json(d["rng_state"])


def adapted_stddev(stddev: Any, distance: Any, desired: Any, coefficient: Any) -> jax.Array:
    """Plappert et al.'s scale rule for parameter-space noise: σ ← σ/α if d > δ else σ·α.

    The weight-space σ has no fixed meaning in action space, so every K steps the agent
    measures the action distance d (`action_distance`) between its perturbed and
    unperturbed actor on a batch of states and adapts σ towards the target δ; α > 1.
    Traceable: the agents call it inside their jitted parameter-noise step.

    References:
        Plappert, M. et al. (2017). Parameter Space Noise for Exploration. arXiv:1706.01905.
    """
    return jnp.where(distance > desired, stddev / coefficient, stddev * coefficient)


def action_distance(actions_a: jax.Array, actions_b: jax.Array) -> jax.Array:
    """d = sqrt(mean over the batch of ‖a − b‖² / dim), the RMS per-coordinate gap.

    Args:
        actions_a: actions [B, dim] (or [dim] for one state).
        actions_b: actions of the same shape.
    """
    return jnp.sqrt(jnp.mean(jnp.sum((actions_a - actions_b) ** 2, axis=-1)
                             / actions_a.shape[-1]))


_LN_NAME = re.compile(r"ln(\d+|_\w*)?")


def _key_name(k: Any) -> str:
    for attr in ("key", "name", "idx"):
        if hasattr(k, attr):
            return str(getattr(k, attr))
    return str(k)


def is_layer_norm_path(path: Sequence[str]) -> bool:
    """Default ``skip`` predicate: True if any path component names a layer norm.

    Matches components containing "layernorm" or "layer_norm" (case-insensitive; flax names
    its modules ``LayerNorm_0``) and components ``ln``, ``ln1``, ``ln_1``, ``ln_f`` ….
    """
    for name in path:
        low = name.lower()
        if "layernorm" in low or "layer_norm" in low or _LN_NAME.fullmatch(low):
            return True
    return False


def perturb_params(params: Any, key_or_rng: Any, stddev: float,
                   skip: Callable[[tuple[str, ...]], bool] | None = is_layer_norm_path) -> Any:
    """Return a copy of ``params`` with N(0, stddev²) added to every floating leaf.

    Layer-norm parameters are left untouched (Plappert et al.: layer norm keeps the perturbed
    network's activations on the same scale, and perturbing its own gain/bias would defeat
    that). Non-floating leaves (step counters, masks) are never perturbed. Each leaf gets an
    independent key, so noise is uncorrelated across leaves.

    Args:
        params: A pytree (e.g. nested dict of arrays, as flax returns).
        key_or_rng: A ``jax.random`` key, a numpy ``Generator`` (one draw seeds a jax key),
            or an int seed.
        stddev: Noise standard deviation σ ≥ 0.
        skip: Predicate on the leaf's path (tuple of key names); True leaves are returned
            as-is. Defaults to :func:`is_layer_norm_path`; ``None`` perturbs everything.

    Returns:
        The perturbed pytree, same structure and dtypes (perturbed leaves are jax arrays).

    References:
        Plappert, M. et al. (2017). Parameter Space Noise for Exploration. arXiv:1706.01905.
    """
    # A traced σ (parameter noise adapted inside a jitted step) cannot be checked here.
    if not isinstance(stddev, jax.Array) and (not np.isfinite(stddev) or stddev < 0):
        raise ValueError(f"stddev must be finite and >= 0, got {stddev!r}")
    if isinstance(key_or_rng, np.random.Generator):
        key = jax.random.PRNGKey(int(key_or_rng.integers(0, 2 ** 32)))
    elif isinstance(key_or_rng, (int, np.integer)):
        key = jax.random.PRNGKey(int(key_or_rng))
    else:
        key = key_or_rng
    n = len(jax.tree_util.tree_leaves(params))
    keys = iter(jax.random.split(key, max(n, 1)))

    def f(path, leaf):
        k = next(keys)  # consume in leaf order so a leaf's noise does not depend on `skip`
        names = tuple(_key_name(p) for p in path)
        if skip is not None and skip(names):
            return leaf
        x = jnp.asarray(leaf)
        if not jnp.issubdtype(x.dtype, jnp.floating):
            return leaf
        noise = jax.random.normal(k, x.shape, dtype=x.dtype)
        return (x + jnp.asarray(stddev, x.dtype) * noise).astype(x.dtype)

    return jax.tree_util.tree_map_with_path(f, params)
