"""A linear-quadratic regulator as a gymnasium env: x' = Ax + Bu, reward −xᵀQx − uᵀRu.

The state x ∈ ℝⁿ is observed exactly; the action u ∈ ℝᵐ enters linearly; the reward of a
step is the negative quadratic cost of the state the step starts in and of the action taken,
r_t = −x_tᵀQx_t − u_tᵀRu_t (theory.md §7's convention, so the discounted return of the
policy u ~ N(kx, σ²) on the scalar instance is `pglab.theory.lqr.lqr_return`). The initial
state is x_0 ~ N(0, m₀ I), so E[x_0ᵀx_0] = n m₀ and, for n = 1, E[x_0²] = m₀ as in
`pglab.theory.lqr.ScalarLQR`. The defaults (A = B = Q = 1, R = 0.1, m₀ = 1) are that scalar
instance; `scalar_lqr_env_kwargs` maps any `ScalarLQR` onto the constructor.

Episodes end in two ways:

* **Truncation** at the time limit (``max_episode_steps``, 200 for ``pglab/LQR-v0``; the
  registered ``TimeLimit`` does it). The LQR has no terminal states: the horizon is a
  property of the experiment, not of the system, and agents bootstrap through it.
* **Termination** when the state leaves the box |x_i| ≤ ``x_bound`` (default 1e3), or stops
  being finite. An unstable gain (|A + BK| > 1) makes x grow geometrically, and without a
  bound a 200-step episode overflows float64 (then the reward is −inf or NaN). The bound is
  a safety stop, not part of the LQR: the episode's costs simply stop accumulating, so it is
  *not* a penalty (a diverging policy's return is then better than it would have been). Keep
  it far above the states a stabilising policy visits (a few √m₀); ``x_bound=None`` turns it
  off.

Spaces. The observation space is Box(−inf, inf, (n,)): the state is any real vector, and a
tighter box would be false for the state that triggers termination. The action space is a
finite, symmetric Box(−action_bound, action_bound, (m,)) (default ±10), so agents that squash
or clip into the action bounds (`pglab.envs.continuous_spec`) can drive the env, but
``step`` does **not** clip: any finite action is applied as given, because the linear
Gaussian policy of the theory has unbounded actions and clipping would change the dynamics
the closed forms describe. ``gymnasium.utils.env_checker.check_env`` passes with only its
advisory warnings (infinite observation bounds; an action range other than [−1, 1]).

Observations are float32 by default (``obs_dtype="float64"`` for exact comparisons); the
state itself is kept in float64, so rounding the observation never changes the dynamics.
``get_state``/``set_state`` follow the `pglab.envs.state` convention, so a mid-episode
snapshot (`pglab.envs.env_state`) continues bit for bit.

References:
    Anderson & Moore, "Optimal Control: Linear Quadratic Methods" (1990), ch. 2 (the
    discrete-time LQR); Peters & Schaal (2008), "Natural Actor-Critic", Neurocomputing 71,
    §4 (the LQR benchmark of policy-gradient methods). theory.md §7.
"""

from __future__ import annotations

import math
import numbers
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = ["ENV_ID", "LQREnv", "scalar_lqr_env_kwargs"]

ENV_ID = "pglab/LQR-v0"
MAX_EPISODE_STEPS = 200

# Relative tolerance of the symmetry and definiteness checks: matrices typed by hand or
# computed (e.g. CᵀC) are symmetric only up to rounding.
_SYM_TOL = 1e-10


def _dim(name: str, v: Any) -> int | None:
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, numbers.Integral) or int(v) < 1:
        raise ValueError(f"{name} must be None (inferred from the matrices) or an integer "
                         f">= 1, got {v!r}")
    return int(v)


def _array(name: str, v: Any) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number or a matrix of numbers (nested lists or "
                         f"an array), got {v!r}") from None
    if a.ndim not in (0, 2):
        raise ValueError(f"{name} must be a scalar or a 2-D matrix, got an array of shape "
                         f"{a.shape} (write a column vector as [[b1], [b2]])")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must have finite entries, got {a.tolist()}")
    return a


def _shaped(name: str, a: np.ndarray, rows: int, cols: int) -> np.ndarray:
    if a.ndim == 0:
        if rows != cols:
            raise ValueError(f"{name} is the scalar {float(a)}, but must be a {rows}×{cols} "
                             f"matrix: a scalar stands for {name}·I only when it is square")
        return float(a) * np.eye(rows)
    if a.shape != (rows, cols):
        raise ValueError(f"{name} must have shape ({rows}, {cols}), got {a.shape}")
    return a


def _symmetric_eigs(name: str, a: np.ndarray) -> tuple[np.ndarray, float]:
    """Eigenvalues of a (checked) symmetric matrix, and the scale the tolerances refer to."""
    scale = max(1.0, float(np.abs(a).max()))
    if np.abs(a - a.T).max() > _SYM_TOL * scale:
        raise ValueError(f"{name} must be symmetric, got {a.tolist()}")
    return np.linalg.eigvalsh(0.5 * (a + a.T)), scale


def _positive(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, numbers.Real) or not (
            math.isfinite(float(v)) and float(v) > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
    return float(v)


class LQREnv(gym.Env):
    """The discrete-time LQR x_{t+1} = A x_t + B u_t with reward −x_tᵀQx_t − u_tᵀRu_t.

    Dimensions are inferred from the matrices (n from A, Q or B; m from B or R) unless
    ``state_dim``/``action_dim`` are given; a scalar A, Q (or R) then stands for A·I, Q·I
    (R·I), and a scalar B for B·I when n = m. The env does not discount: γ belongs to the
    agent.

    Args:
        A: state transition, n×n (any finite matrix; unstable A is allowed).
        B: control matrix, n×m.
        Q: state cost, n×n, symmetric positive semi-definite.
        R: control cost, m×m, symmetric positive definite.
        m0: variance of each coordinate of x_0 ~ N(0, m0·I), > 0.
        x_bound: terminate when some |x_i| exceeds it (or x is not finite), > 0; None never
            terminates. See the module docstring: a safety stop for diverging gains.
        action_bound: the declared action space is [−action_bound, action_bound]^m, > 0.
            Advisory only: ``step`` applies any finite action unclipped.
        state_dim: n, if the matrices leave it open (all scalars).
        action_dim: m, likewise.
        obs_dtype: ``"float32"`` (default) or ``"float64"``, the observations' dtype.
        render_mode: only None (nothing to render).

    Raises:
        ValueError: naming the argument and the allowed range or shape.

    References:
        Anderson & Moore (1990), ch. 2; Peters & Schaal (2008), §4; theory.md §7.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self, A: Any = 1.0, B: Any = 1.0, Q: Any = 1.0, R: Any = 0.1,
                 m0: float = 1.0, x_bound: float | None = 1e3, action_bound: float = 10.0,
                 state_dim: int | None = None, action_dim: int | None = None,
                 obs_dtype: str = "float32", render_mode: str | None = None):
        if render_mode is not None:
            raise ValueError(f"render_mode must be None (LQREnv renders nothing), got "
                             f"{render_mode!r}")
        self.render_mode = render_mode
        arrays = {name: _array(name, v) for name, v in (("A", A), ("B", B), ("Q", Q),
                                                        ("R", R))}
        n, m = _dim("state_dim", state_dim), _dim("action_dim", action_dim)
        if n is None:
            n = next((arrays[k].shape[0] for k in ("A", "Q", "B") if arrays[k].ndim == 2), 1)
        if m is None:
            m = (arrays["B"].shape[1] if arrays["B"].ndim == 2
                 else arrays["R"].shape[0] if arrays["R"].ndim == 2 else 1)
        self.A = _shaped("A", arrays["A"], n, n)
        self.B = _shaped("B", arrays["B"], n, m)
        self.Q = _shaped("Q", arrays["Q"], n, n)
        self.R = _shaped("R", arrays["R"], m, m)
        eig_q, scale_q = _symmetric_eigs("Q", self.Q)
        if eig_q.min() < -_SYM_TOL * scale_q:
            raise ValueError(f"Q must be positive semi-definite, but its smallest eigenvalue "
                             f"is {eig_q.min():.6g}")
        eig_r, scale_r = _symmetric_eigs("R", self.R)
        if eig_r.min() <= _SYM_TOL * scale_r:
            raise ValueError(f"R must be positive definite (it keeps the optimal gain finite), "
                             f"but its smallest eigenvalue is {eig_r.min():.6g}")
        self.m0 = _positive("m0", m0)
        self.x_bound = None if x_bound is None else _positive("x_bound", x_bound)
        self.action_bound = _positive("action_bound", action_bound)
        if obs_dtype not in ("float32", "float64"):
            raise ValueError(f"obs_dtype must be 'float32' or 'float64', got {obs_dtype!r}")
        self.obs_dtype = np.dtype(obs_dtype)
        self.state_dim, self.action_dim = n, m
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(n,), dtype=self.obs_dtype)
        self.action_space = spaces.Box(-self.action_bound, self.action_bound, shape=(m,),
                                       dtype=np.float32)
        self._x: np.ndarray | None = None

    # --- the pglab.envs.state convention: the per-episode state is x alone ---
    def get_state(self) -> dict:
        """The current state x (float64, None before the first reset)."""
        return {"x": None if self._x is None else self._x.copy()}

    def set_state(self, state: dict) -> None:
        x = state["x"]
        if x is not None:
            x = np.array(x, dtype=np.float64, copy=True)
            if x.shape != (self.state_dim,):
                raise ValueError(f"state['x'] must have shape ({self.state_dim},), got "
                                 f"{x.shape}")
        self._x = x

    def _obs(self) -> np.ndarray:
        # A fresh array (callers may keep it). A state beyond float32's range becomes ±inf
        # in the observation only; such a state has already terminated the episode.
        with np.errstate(over="ignore"):
            return self._x.astype(self.obs_dtype)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Draw x_0 ~ N(0, m0·I); ``options={"x0": x}`` starts from a given state instead."""
        super().reset(seed=seed)
        # Always draw, so the generator advances the same way whether or not x0 is given.
        x = math.sqrt(self.m0) * self.np_random.standard_normal(self.state_dim)
        if options and options.get("x0") is not None:
            x = np.array(options["x0"], dtype=np.float64).reshape(-1)
            if x.shape != (self.state_dim,) or not np.all(np.isfinite(x)):
                raise ValueError(f"options['x0'] must be {self.state_dim} finite numbers, "
                                 f"got {options['x0']!r}")
        self._x = x
        return self._obs(), {}

    def step(self, action):
        if self._x is None:
            raise RuntimeError("LQREnv.step called before reset")
        u = np.asarray(action, dtype=np.float64)
        if u.size != self.action_dim or u.ndim > 1:
            raise ValueError(f"action must be a vector of {self.action_dim} number(s), got "
                             f"shape {u.shape}")
        u = u.reshape(self.action_dim)
        if not np.all(np.isfinite(u)):
            raise ValueError(f"action must be finite, got {u.tolist()}")
        x = self._x
        # Overflow is the divergence x_bound exists to catch: the non-finite state it
        # produces terminates below, so numpy's warning would only repeat that (with
        # x_bound=None the caller has opted out of the check, and gets inf or NaN).
        with np.errstate(over="ignore", invalid="ignore"):
            reward = -float(x @ self.Q @ x) - float(u @ self.R @ u)
            self._x = self.A @ x + self.B @ u
        # `not <=` rather than `>`: a NaN state must terminate too.
        terminated = self.x_bound is not None and not bool(
            np.all(np.abs(self._x) <= self.x_bound))
        return self._obs(), reward, terminated, False, {}


def scalar_lqr_env_kwargs(lqr: Any) -> dict:
    """Constructor arguments of `LQREnv` for a `pglab.theory.lqr.ScalarLQR`.

    A, B, Q, R become 1×1 matrices and m₀ the variance of x₀, so E[x₀²] = m₀ as in the
    theory; γ is not the env's (pass it to the agent). Plain floats in nested lists, so the
    result is JSON-serialisable and can go through ``gymnasium.make(ENV_ID, **kwargs)``.

    Args:
        lqr: a `ScalarLQR` (or anything with float attributes A, B, Q, R, m0).

    Returns:
        ``{"A": [[A]], "B": [[B]], "Q": [[Q]], "R": [[R]], "m0": m0}``.
    """
    out: dict[str, Any] = {name: [[float(getattr(lqr, name))]] for name in "ABQR"}
    out["m0"] = float(lqr.m0)
    return out


if ENV_ID not in gym.registry:  # re-imports (e.g. importlib.reload) must not re-register
    gym.register(id=ENV_ID, entry_point="pglab.envs.lqr:LQREnv",
                 max_episode_steps=MAX_EPISODE_STEPS)
