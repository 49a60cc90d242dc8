"""Finite MDPs: the validated container, its `.npz` file format and the standard constructors.

A `FiniteMDP` is a JAX pytree, so functions of an MDP can be jitted and vmapped over a batch
of MDPs of one shape. Validation runs once, when a user builds one from concrete arrays;
the pytree round trip inside jit/vmap bypasses it. Its arrays are float64 wherever it is
built (the constructor runs in the lab's float64 scope).
"""

from __future__ import annotations

import io
import os
import zipfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from pglab.io import atomic_write
from pglab.theory.precision import float64

PROB_TOL = 1e-8


def _fail(msg: str) -> None:
    raise ValueError(msg)


@jax.tree_util.register_pytree_node_class
class FiniteMDP:
    """A finite discounted MDP M = (S, A, P, r, γ, ρ) with optional per-state action masks.

    Args:
        P: transition kernel [S, A, S'], P[s, a, s'] = Pr(s' | s, a).
        r: rewards [S, A].
        gamma: discount in [0, 1).
        rho: start-state distribution [S]; V(ρ) = ρᵀV is the reported performance.
        mask: allowed actions [S, A] bool (default: all allowed). Every state needs at least one.
            Disallowed actions get zero probability under every policy; their rows of P and
            r are ignored (stored as zeros).

    Raises:
        ValueError: naming the field and what is wrong with it.
    """

    @float64
    def __init__(self, P, r, gamma, rho, mask=None):
        P = np.asarray(P, dtype=np.float64)
        r = np.asarray(r, dtype=np.float64)
        rho = np.asarray(rho, dtype=np.float64)
        if P.ndim != 3:
            _fail(f"P must have shape [S, A, S], got shape {P.shape}")
        S, A, S2 = P.shape
        if S != S2:
            _fail(f"P must have shape [S, A, S] with matching S, got shape {P.shape}")
        if S < 1 or A < 1:
            _fail(f"P needs at least one state and one action, got shape {P.shape}")
        if r.shape != (S, A):
            _fail(f"r must have shape [S, A] = {(S, A)} to match P, got {r.shape}")
        if rho.shape != (S,):
            _fail(f"rho must have shape [S] = {(S,)} to match P, got {rho.shape}")
        if mask is None:
            mask = np.ones((S, A), dtype=bool)
        mask = np.asarray(mask)
        if mask.shape != (S, A):
            _fail(f"mask must have shape [S, A] = {(S, A)} to match P, got {mask.shape}")
        if mask.dtype != bool:
            if not np.isin(mask, (0, 1)).all():
                _fail("mask must be boolean (or 0/1)")
            mask = mask.astype(bool)
        empty = np.flatnonzero(~mask.any(axis=1))
        if empty.size:
            _fail(f"mask[{empty[0]}] allows no action; every state needs at least one")
        try:
            gamma_f = float(gamma)
        except (TypeError, ValueError):
            _fail(f"gamma must be a number in [0, 1), got {gamma!r}")
        if not np.isfinite(gamma_f) or not 0.0 <= gamma_f < 1.0:
            _fail(f"gamma is {gamma_f}, must be in [0, 1)")
        for name, x, m in (("P", P, mask[..., None]), ("r", r, mask), ("rho", rho, True)):
            bad = np.argwhere(~np.isfinite(x) & m)
            if bad.size:
                idx = ", ".join(map(str, bad[0]))
                _fail(f"{name}[{idx}] is {x[tuple(bad[0])]}, entries must be finite")
        neg = np.argwhere((P < 0) & mask[..., None])
        if neg.size:
            idx = ", ".join(map(str, neg[0]))
            _fail(f"P[{idx}] is {P[tuple(neg[0])]:.6g}, probabilities must be >= 0")
        sums = P.sum(axis=2)
        bad = np.argwhere((np.abs(sums - 1.0) > PROB_TOL) & mask)
        if bad.size:
            s, a = bad[0]
            _fail(f"P[{s}, {a}] sums to {sums[s, a]:.10g}, must sum to 1")
        neg = np.flatnonzero(rho < 0)
        if neg.size:
            _fail(f"rho[{neg[0]}] is {rho[neg[0]]:.6g}, probabilities must be >= 0")
        if abs(rho.sum() - 1.0) > PROB_TOL:
            _fail(f"rho sums to {rho.sum():.10g}, must sum to 1")
        self.P = jnp.asarray(np.where(mask[..., None], P, 0.0))
        self.r = jnp.asarray(np.where(mask, r, 0.0))
        self.gamma = jnp.asarray(gamma_f)
        self.rho = jnp.asarray(rho)
        self.mask = jnp.asarray(mask)

    # --- pytree protocol: unflattening skips validation (values may be tracers) ---
    def tree_flatten(self):
        return (self.P, self.r, self.gamma, self.rho, self.mask), None

    @classmethod
    def tree_unflatten(cls, aux, children):
        obj = object.__new__(cls)
        obj.P, obj.r, obj.gamma, obj.rho, obj.mask = children
        return obj

    @property
    def num_states(self) -> int:
        return self.P.shape[-3]

    @property
    def num_actions(self) -> int:
        return self.P.shape[-2]

    def with_rho(self, rho) -> "FiniteMDP":
        """The same MDP with another start distribution (validated)."""
        return FiniteMDP(self.P, self.r, self.gamma, rho, self.mask)

    def __repr__(self) -> str:
        return (f"FiniteMDP(S={self.num_states}, A={self.num_actions}, gamma={float(self.gamma)}, "
                f"masked={int((~np.asarray(self.mask)).sum())})")

    # --- file format ---
    def save(self, path: str | os.PathLike) -> None:
        """Write `P, r, gamma, rho` (and `mask` if any action is masked) to an `.npz`, atomically."""
        path = Path(path)
        arrays = dict(P=np.asarray(self.P), r=np.asarray(self.r), gamma=np.asarray(self.gamma),
                      rho=np.asarray(self.rho))
        mask = np.asarray(self.mask)
        if not mask.all():
            arrays["mask"] = mask
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        atomic_write(path, buf.getvalue())

    @classmethod
    def load(cls, path: str | os.PathLike) -> "FiniteMDP":
        """Read an `.npz` written by `save` (or by hand with the same arrays); never unpickles."""
        path = Path(path)
        if not path.exists():
            _fail(f"MDP file {path} does not exist")
        if not zipfile.is_zipfile(path):  # .npy, pickle, text: np.load would not give an NpzFile
            _fail(f"MDP file {path} is not an .npz (zip) file")
        try:
            data = np.load(path, allow_pickle=False)
        except Exception as e:  # a damaged zip
            _fail(f"MDP file {path} could not be read as .npz: {e}")
        with data:
            missing = [k for k in ("P", "r", "gamma", "rho") if k not in data.files]
            if missing:
                _fail(f"MDP file {path} lacks array(s) {', '.join(missing)}; "
                      "it needs P [S,A,S], r [S,A], gamma [], rho [S] and optionally mask [S,A]")
            extra = sorted(set(data.files) - {"P", "r", "gamma", "rho", "mask"})
            if extra:
                _fail(f"MDP file {path} has unknown array(s) {', '.join(extra)}")
            try:  # NpzFile reads lazily: object arrays are refused only here
                arrays = {k: data[k] for k in data.files}
            except ValueError as e:
                _fail(f"MDP file {path} is not a plain .npz (object arrays are refused): {e}")
            except Exception as e:
                _fail(f"MDP file {path} could not be read as .npz: {e}")
        gamma = arrays["gamma"]
        if gamma.size != 1:
            _fail(f"gamma in {path} must be a scalar, got shape {gamma.shape}")
        return cls(arrays["P"], arrays["r"], gamma.reshape(()).item(), arrays["rho"],
                   arrays.get("mask"))


# --------------------------------------------------------------------------------------
# Constructors
# --------------------------------------------------------------------------------------

def random_mdp(num_states: int, num_actions: int, gamma: float = 0.9, seed: int = 0,
               concentration: float = 1.0, rho: np.ndarray | None = None) -> FiniteMDP:
    """A random MDP: P(·|s,a) ~ Dirichlet(concentration·1), r ~ Unif[0,1], ρ uniform by default."""
    if num_states < 1 or num_actions < 1:
        _fail(f"states and actions must be >= 1, got {num_states}, {num_actions}")
    if concentration <= 0:
        _fail(f"concentration is {concentration}, must be > 0")
    rng = np.random.default_rng(seed)
    P = rng.dirichlet(np.full(num_states, concentration), size=(num_states, num_actions))
    r = rng.uniform(0.0, 1.0, size=(num_states, num_actions))
    if rho is None:
        rho = np.full(num_states, 1.0 / num_states)
    return FiniteMDP(P, r, gamma, rho)


def bandit(rewards, gamma: float = 0.0) -> FiniteMDP:
    """A one-state MDP (a multi-armed bandit) whose arm a pays `rewards[a]` every step."""
    rewards = np.asarray(rewards, dtype=np.float64)
    if rewards.ndim != 1 or rewards.size < 1:
        _fail(f"rewards must be a non-empty vector, got shape {rewards.shape}")
    A = rewards.size
    return FiniteMDP(np.ones((1, A, 1)), rewards[None, :], gamma, np.ones(1))


def two_state(gamma: float = 0.99, stay_rewards=(1.0, 2.0)) -> FiniteMDP:
    """Kakade's (2001) stay/switch problem, pglab's instance (theory.md §7).

    States s1, s2 (indices 0, 1); action 0 = stay (reward stay_rewards[s]), action 1 = switch
    (reward 0, moves to the other state). ρ = δ_{s1}. With γ = 0.99, V*(s1) = 198.
    """
    P = np.zeros((2, 2, 2))
    P[0, 0, 0] = P[1, 0, 1] = 1.0  # stay
    P[0, 1, 1] = P[1, 1, 0] = 1.0  # switch
    r = np.array([[stay_rewards[0], 0.0], [stay_rewards[1], 0.0]])
    return FiniteMDP(P, r, gamma, np.array([1.0, 0.0]))


def two_state_initial_logits(p_stay_s1: float = 0.95, p_switch_s2: float = 0.95) -> np.ndarray:
    """Softmax logits of theory.md §7's initial policy (π(stay|s1)=0.95, π(switch|s2)=0.95)."""
    pi = np.array([[p_stay_s1, 1 - p_stay_s1], [1 - p_switch_s2, p_switch_s2]])
    return np.log(pi)


def chain(num_states: int, gamma: float = 0.9, slip: float = 0.0, small_reward: float = 0.1,
          big_reward: float = 1.0) -> FiniteMDP:
    """A chain (a "river swim"-like corridor) where the greedy move is a trap.

    States 0..N−1, start at 0. Action 0 ("left") moves one step left and pays `small_reward`
    in state 0; action 1 ("right") moves one step right (with probability `slip` it stays)
    and pays `big_reward` only in the last state. A policy that does not plan ahead settles
    on the small reward: the optimal policy walks right, which pays off only after N−1 steps.
    """
    if num_states < 2:
        _fail(f"chain needs states >= 2, got {num_states}")
    if not 0.0 <= slip < 1.0:
        _fail(f"slip is {slip}, must be in [0, 1)")
    N = num_states
    P = np.zeros((N, 2, N))
    r = np.zeros((N, 2))
    for s in range(N):
        P[s, 0, max(s - 1, 0)] = 1.0
        nxt = min(s + 1, N - 1)
        P[s, 1, nxt] += 1.0 - slip
        P[s, 1, s] += slip
    r[0, 0] = small_reward
    r[N - 1, 1] = big_reward
    rho = np.zeros(N)
    rho[0] = 1.0
    return FiniteMDP(P, r, gamma, rho)
