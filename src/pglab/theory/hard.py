"""Li, Wei, Chi, (Gu,) Chen's hard instance: softmax PG takes exponential time, NPG does not.

The MDP of Li et al. (§3, with the Step-7 modification used for Theorem 1) has |S| states,
most of them in large classes of identical states (the buffers S₁, S₂, the 2H booster sets
and pglab's filler states). pglab builds it *lumped*: each class is one state of a small
`FiniteMDP` (4H + 2 states) whose start distribution carries the class's share of |S|, so
|S| may be 1e12 or 1e50. Softmax PG on the unlumped MDP (μ uniform, θ⁰ = 0) keeps a class's
logits identical, and one member's gradient is the lumped visitation divided by the class
size: `per_state_gradient` implements exactly that, so every dynamics here is the unlumped
one. NPG's update A/(1−γ) does not involve d_μ and is the same lumped or not.

Iteration counts of 1e15–1e50 are out of reach of discrete PG; they come from the gradient
flow dθ/dT = ∇V(μ) (t = T/η), integrated by a stiff solver in the arc length of θ with a
restartable local log-clock, and are checked against discrete PG where that is feasible.

Careless use of the generic tools on the lumped MDP gives other dynamics: `driver.run(
"softmax-pg", mdp)` follows the shared-logit gradient (n times the per-member one).

References:
    Li, Wei, Chi, Chen, "Softmax policy gradient methods can take exponential time to
    converge", Math. Programming 201 (2023) / arXiv 2102.11270 (revised Dec 2022): §3
    (the MDP), Lemma 1 (optimal values), Theorems 1–3, constraints (35), Step 7
    (M_modified). pglab's notes: theory.md §5.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from scipy.linalg.lapack import dgetrf as _getrf, dgetrs as _getrs

from pglab.theory.evaluation import evaluate, softmax_policy
from pglab.theory.mdp import FiniteMDP
from pglab.theory.precision import float64

A0, A1, A2 = 0, 1, 2
NUM_ACTIONS = 3
MEAN_GAP_EPS = 0.07  # Theorem 1's criterion (revised version)
MAX_GAP_EPS = 0.15  # Theorem 1's criterion in v1 / Theorem 2
_NUMBER = (int, float, np.integer, np.floating)


def _fail(msg: str):
    raise ValueError(msg)


def _positive_number(x) -> bool:
    return (isinstance(x, _NUMBER) and not isinstance(x, (bool, np.bool_))
            and math.isfinite(x) and x > 0)


# --------------------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class HardParams:
    """The hard instance's constants (theory.md §5 "Validation" defaults).

    Set sizes follow Li et al. §3: |S₁| = c_b1(1−γ)|S|, |S₂| = c_b2(1−γ)|S| and each of the
    2H booster sets has c_m(1−γ)|S| states; H = c_h/(1−γ), so γ = 1 − c_h/H by default;
    τ_s = 0.5γ^{2s/3}, r_s = 0.5γ^{2s/3+5/6}, p = c_p(1−γ).

    pglab's choices ([R] in theory.md §5):

    * Filler states. Under (35) the prescribed sets cannot add up to |S| (about 50% is left
      over at γ = 0.981). The rest are single-action, reward-0 states that move to the
      absorbing state 0: they add μ-mass that never reaches a key state, have V = V* = 0
      and count (with gap 0) in the mean over all |S| states.
    * Lumping. S₁, S₂, every booster set and the filler states are one weighted state each.
      Class sizes are real numbers, not rounded: the lumped dynamics depend on them only
      through the weights, and rounding would matter only for sets of a few states.
    * |S₁| ≥ 1 forces |S| ≥ 79776/(c_m(1−γ)) (at c_b1 = c_m/79776); checked.
    * Step 7's condition c_m·c_h > 0.18 is *not* enforced: theory.md's own defaults give
      0.95 × 0.189 = 0.17955 < 0.18. It is reported by `step7_margin`.
    * If `gamma` is given, the relation H = c_h/(1−γ) is dropped and the strict checks use the
      effective ratio H(1−γ) in place of c_h.
    * The modified boosters do change the key states' dynamics (through d_μ), contrary to
      the paper's remark (theory.md §5 finding 5); `modified=False` gives the unmodified M
      of Thms 2–3 for comparison.
    * Thresholds and step size: τ_s = 0.5γ^{2s/3} for key states s = 1..H (1, 2 = S₁, S₂),
      η = 0.99(1−γ)²/5 (`default_step_size`), inside Thm 1's η < (1−γ)²/5.

    `strict=False` keeps only what the construction itself needs (H ≥ 3, γ ∈ (0, 1),
    probabilities in range, the sets fit into |S|, positive set sizes) so that tests can
    build tiny instances outside (35).

    Raises:
        ValueError: naming the field and its allowed range.
    """

    H: int = 10
    """chain length H ≥ 3 (primary states 3..H)."""
    num_states: float = 1e9
    """|S|, the number of unlumped states (a float: classes are lumped; may be 1e50)."""
    gamma: float | None = None
    """discount; default 1 − c_h/H."""
    c_m: float = 0.95
    """booster-set size constant, |Ŝ| = c_m(1−γ)|S|; (35): c_m < 1."""
    c_h: float = 0.189
    """horizon constant H = c_h/(1−γ); (35): c_h < 0.19."""
    c_b1: float | None = None
    """|S₁| = c_b1(1−γ)|S|; default c_m/79776, (35): c_b1/c_m ≤ 1/79776."""
    c_b2: float | None = None
    """|S₂| = c_b2(1−γ)|S|; default 8c_m, (35): 8 ≤ c_b2/c_m ≤ 15."""
    c_p: float = 1.0 / 2017
    """p = c_p(1−γ); (35): c_p < 1/2016."""
    modified: bool = True
    """M_modified (Step 7; Thm 1's instance): boosters of primaries s ≥ 3 and of adjoints s̄,
    s ≥ 1, get a second action a0; Ŝ₁, Ŝ₂ stay single-action."""
    strict: bool = True
    """enforce Li et al.'s constraints (35) and Thm 1's γ > 0.96 and |S₁| ≥ 1."""

    def __post_init__(self):
        if isinstance(self.H, bool) or not isinstance(self.H, (int, np.integer)):
            _fail(f"H must be an integer >= 3, got {self.H!r}")
        if self.H < 3:
            _fail(f"H is {self.H}, must be >= 3 (primary states are 3..H)")
        object.__setattr__(self, "H", int(self.H))
        for name in ("modified", "strict"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                _fail(f"{name} must be True or False, got {getattr(self, name)!r}")
            object.__setattr__(self, name, bool(getattr(self, name)))
        if self.c_b1 is None and _positive_number(self.c_m):
            object.__setattr__(self, "c_b1", self.c_m / 79776)
        if self.c_b2 is None and _positive_number(self.c_m):
            object.__setattr__(self, "c_b2", 8.0 * self.c_m)
        for name in ("num_states", "c_m", "c_h", "c_p", "c_b1", "c_b2"):
            x = getattr(self, name)
            if not _positive_number(x):
                _fail(f"{name} must be a finite number > 0, got {x!r}")
            object.__setattr__(self, name, float(x))
        if self.gamma is None:
            if self.c_h >= self.H:
                _fail(f"c_h is {self.c_h}, must be < H = {self.H} so that γ = 1 − c_h/H > 0")
            object.__setattr__(self, "gamma", 1.0 - self.c_h / self.H)
        else:
            g = self.gamma
            if not _positive_number(g) or not float(g) < 1.0:
                _fail(f"gamma is {g!r}, must be in (0, 1)")
            object.__setattr__(self, "gamma", float(g))
        if self.p > 1.0:
            _fail(f"c_p is {self.c_p}, must be <= 1/(1−γ) = {1 / (1 - self.gamma):.6g} "
                  "so that p = c_p(1−γ) is a probability")
        if self.strict:
            self._check_strict()
        prescribed = self.prescribed_states
        if prescribed > self.num_states * (1 + 1e-12):
            _fail(f"num_states is {self.num_states:.6g}, but the prescribed sets (state 0, "
                  f"primaries, adjoints, S₁, S₂, boosters) need {prescribed:.6g}; increase "
                  "num_states or lower c_m, c_b1, c_b2")

    def _check_strict(self):
        g = self.gamma
        if not 0.96 < g < 1.0:
            _fail(f"gamma is {g:.6g}, must be in (0.96, 1) (Li et al. Thm 1); with the default "
                  f"γ = 1 − c_h/H this needs H > c_h/0.04 = {self.c_h / 0.04:.4g} "
                  "(or pass strict=False)")
        if not self.c_m < 1.0:
            _fail(f"c_m is {self.c_m}, must be < 1 (Li et al. (35))")
        h_ratio = self.h_ratio
        if not h_ratio < 0.19:
            _fail(f"c_h is {h_ratio:.6g} (= H(1−γ)), must be < 0.19 (Li et al. (35))")
        if not self.c_b1 / self.c_m <= 1.0 / 79776 * (1 + 1e-12):
            _fail(f"c_b1 is {self.c_b1:.6g}, must be <= c_m/79776 = {self.c_m / 79776:.6g} "
                  "(Li et al. (35))")
        if not 8.0 * (1 - 1e-12) <= self.c_b2 / self.c_m <= 15.0 * (1 + 1e-12):
            _fail(f"c_b2 is {self.c_b2:.6g}, must be in [8c_m, 15c_m] = "
                  f"[{8 * self.c_m:.6g}, {15 * self.c_m:.6g}] (Li et al. (35))")
        if not self.c_p < 1.0 / 2016:
            _fail(f"c_p is {self.c_p:.6g}, must be < 1/2016 (Li et al. (35))")
        if self.size_s1 < 1.0:
            need = 1.0 / (self.c_b1 * (1 - g))
            _fail(f"num_states is {self.num_states:.6g}, must be >= 1/(c_b1(1−γ)) = {need:.6g} "
                  "so that |S₁| >= 1 (= 79776/(c_m(1−γ)) at the default c_b1)")

    # --- derived quantities ---
    @property
    def h_ratio(self) -> float:
        """H(1−γ): equals c_h unless γ was given."""
        return self.H * (1.0 - self.gamma)

    @property
    def step7_margin(self) -> float:
        """c_m·H(1−γ) − 0.18: Step 7 of Li et al. asks for > 0 (theory.md's defaults: < 0)."""
        return self.c_m * self.h_ratio - 0.18

    @property
    def p(self) -> float:
        return self.c_p * (1.0 - self.gamma)

    @property
    def size_s1(self) -> float:
        return self.c_b1 * (1.0 - self.gamma) * self.num_states

    @property
    def size_s2(self) -> float:
        return self.c_b2 * (1.0 - self.gamma) * self.num_states

    @property
    def size_booster(self) -> float:
        return self.c_m * (1.0 - self.gamma) * self.num_states

    @property
    def prescribed_states(self) -> float:
        """State 0, H−2 primaries, H adjoints, S₁, S₂ and the 2H booster sets."""
        return (1 + (self.H - 2) + self.H + self.size_s1 + self.size_s2
                + 2 * self.H * self.size_booster)

    @property
    def size_filler(self) -> float:
        return max(self.num_states - self.prescribed_states, 0.0)

    def class_sizes(self) -> dict:
        """Sizes of the lumped classes: {"s1", "s2", "booster", "filler"}."""
        return {"s1": self.size_s1, "s2": self.size_s2, "booster": self.size_booster,
                "filler": self.size_filler}

    def tau(self, s):
        """τ_s = 0.5γ^{2s/3}, the crossing threshold of key state s."""
        return 0.5 * self.gamma ** (2.0 * np.asarray(s, dtype=np.float64) / 3.0)

    def reward(self, s):
        """r_s = 0.5γ^{2s/3+5/6}."""
        return 0.5 * self.gamma ** (2.0 * np.asarray(s, dtype=np.float64) / 3.0 + 5.0 / 6.0)

    def default_step_size(self) -> float:
        """η = 0.99(1−γ)²/5, inside Thm 1's range η < (1−γ)²/5."""
        return 0.99 * (1.0 - self.gamma) ** 2 / 5.0


# --------------------------------------------------------------------------------------
# The lumped MDP
# --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class HardLayout:
    """Where each class of Li et al.'s MDP sits in the lumped `FiniteMDP` (4H + 2 states).

    Index map (H = chain length):

    * 0: the absorbing state 0;
    * 1 .. H−2: primary states s = 3..H (`primary[s-3]`);
    * H−1 .. 2H−2: adjoint states s̄ = 1̄..H̄ (`adjoint[s-1]`);
    * 2H−1, 2H: the buffers S₁, S₂. There are no primary states 1 and 2: S₁ and S₂ play their
      role (1̄'s a1 goes to Unif(S₁), 2̄'s to Unif(S₂)), so `key(1)`, `key(2)` are S₁, S₂ and
      V*(S_i) = γ^{2i} continues V*(s) = γ^{2s};
    * 2H+1 .. 3H: boosters Ŝ_s of key state s = 1..H (Ŝ₁, Ŝ₂ feed S₁, S₂) (`booster[s-1]`);
    * 3H+1 .. 4H: boosters Ŝ_s̄ of adjoint s̄, s = 1..H (`adjoint_booster[s-1]`);
    * 4H+1: the filler class (weight 0 if there is none).

    `weights[i]` is the number of unlumped states in class i (1 for single states).
    """

    H: int
    weights: tuple
    state0: int
    primary: tuple
    adjoint: tuple
    s1: int
    s2: int
    booster: tuple
    adjoint_booster: tuple
    filler: int

    @property
    def num_lumped(self) -> int:
        return 4 * self.H + 2

    @property
    def total_states(self) -> float:
        """|S|: the number of unlumped states."""
        return float(sum(self.weights))

    def key(self, s: int) -> int:
        """Index of key state s = 1..H (S₁, S₂ for s = 1, 2, else primary s)."""
        if not 1 <= s <= self.H:
            _fail(f"key state s is {s}, must be in 1..{self.H}")
        return self.s1 if s == 1 else self.s2 if s == 2 else self.primary[s - 3]

    def keys(self) -> tuple:
        """Indices of key states 1..H."""
        return tuple(self.key(s) for s in range(1, self.H + 1))

    def names(self) -> tuple:
        """Short labels per lumped index ("3", "3bar", "S1", "B3", "B3bar", "filler", ...)."""
        H = self.H
        out = ["0"] + [f"{s}" for s in range(3, H + 1)] + [f"{s}bar" for s in range(1, H + 1)]
        out += ["S1", "S2"] + [f"B{s}" for s in range(1, H + 1)]
        out += [f"B{s}bar" for s in range(1, H + 1)] + ["filler"]
        return tuple(out)


def _layout(H: int, weights) -> HardLayout:
    return HardLayout(
        H=H, weights=tuple(float(w) for w in weights), state0=0,
        primary=tuple(range(1, H - 1)), adjoint=tuple(range(H - 1, 2 * H - 1)),
        s1=2 * H - 1, s2=2 * H, booster=tuple(range(2 * H + 1, 3 * H + 1)),
        adjoint_booster=tuple(range(3 * H + 1, 4 * H + 1)), filler=4 * H + 1)


def _class_weights(params: HardParams, sizes: dict | None) -> np.ndarray:
    H = params.H
    sz = params.class_sizes() if sizes is None else sizes
    missing = {"s1", "s2", "booster", "filler"} - set(sz)
    if missing:
        _fail(f"sizes lacks {', '.join(sorted(missing))}; it needs s1, s2, booster, filler")
    for k in ("s1", "s2", "booster"):
        if not float(sz[k]) > 0:
            _fail(f"sizes[{k!r}] is {sz[k]}, must be > 0")
    if not float(sz["filler"]) >= 0:
        _fail(f"sizes['filler'] is {sz['filler']}, must be >= 0")
    w = np.ones(4 * H + 2)
    lay = _layout(H, w)
    w[lay.s1], w[lay.s2] = sz["s1"], sz["s2"]
    w[list(lay.booster)] = sz["booster"]
    w[list(lay.adjoint_booster)] = sz["booster"]
    w[lay.filler] = sz["filler"]
    return w


@float64
def hard_mdp(params: HardParams, sizes: dict | None = None) -> tuple[FiniteMDP, HardLayout]:
    """The exactly lumped MDP of Li et al. §3 (M_modified of Step 7 if `params.modified`).

    Args:
        params: the constants.
        sizes: optional class sizes {"s1", "s2", "booster", "filler"} replacing those of
            `params` (for tests on tiny instances); |S| is then their total plus the 2H − 1
            single states, and `params.num_states` is not used.

    Returns:
        (mdp, layout): mdp has 4H + 2 states, 3 actions (a0, a1, a2 = indices 0, 1, 2; masked
        where a state has fewer) and ρ = class sizes / |S|, so ρᵀV is the mean of V over all
        |S| unlumped states (Li et al.'s μ, uniform over S). layout maps classes to indices.

    References:
        Li et al. (2023) §3 (the MDP M), Step 7 (M_modified); theory.md §5.
    """
    H, g = params.H, params.gamma
    w = _class_weights(params, sizes)
    lay = _layout(H, w)
    S = lay.num_lumped
    P = np.zeros((S, NUM_ACTIONS, S))
    r = np.zeros((S, NUM_ACTIONS))
    mask = np.zeros((S, NUM_ACTIONS), dtype=bool)
    tau, rew, p = params.tau, params.reward, params.p
    adj = lambda s: lay.adjoint[s - 1]  # noqa: E731

    def act(i, a, reward, dest):
        mask[i, a] = True
        r[i, a] = reward
        for j, prob in dest:
            P[i, a, j] += prob

    act(lay.state0, A0, 0.0, [(lay.state0, 1.0)])
    for s in range(3, H + 1):
        i = lay.key(s)
        act(i, A0, rew(s) + g ** 2 * p * tau(s - 2), [(lay.state0, 1.0)])
        act(i, A1, 0.0, [(adj(s - 1), 1.0)])
        act(i, A2, rew(s), [(adj(s - 2), p), (lay.state0, 1.0 - p)])
    for s in range(1, H + 1):
        # Adjoint 1̄ (2̄) continues to Unif(S₁) (Unif(S₂)): the lumped S₁ (S₂).
        act(adj(s), A0, g * tau(s), [(lay.state0, 1.0)])
        act(adj(s), A1, 0.0, [(lay.key(s), 1.0)])
    for i, c in ((lay.s1, g ** 2), (lay.s2, g ** 4)):
        act(i, A0, -c, [(lay.state0, 1.0)])
        act(i, A1, c, [(lay.state0, 1.0)])
    for s in range(1, H + 1):
        b, bb, k = lay.booster[s - 1], lay.adjoint_booster[s - 1], lay.key(s)
        act(b, A1, 0.0, [(k, 1.0)])
        act(bb, A1, 0.0, [(adj(s), 1.0)])
        if params.modified:
            if s >= 3:  # Ŝ₁, Ŝ₂ stay single-action (Step 7)
                act(b, A0, 0.9 * g * tau(s), [(lay.state0, 0.9), (k, 0.1)])
            act(bb, A0, 0.9 * g ** 2 * tau(s), [(lay.state0, 0.9), (adj(s), 0.1)])
    act(lay.filler, A0, 0.0, [(lay.state0, 1.0)])
    rho = w / w.sum()
    return FiniteMDP(P, r, g, rho, mask), lay


def lemma1_optimal_values(params: HardParams, layout: HardLayout) -> np.ndarray:
    """V* of Li et al. Lemma 1 on the lumped states (a1 optimal everywhere).

    V*(s) = γ^{2s} (key states, S₁ = 1, S₂ = 2), V*(s̄) = γ^{2s+1}, boosters γ^{2s+1} and
    γ^{2s+2}; state 0 and filler states 0.
    """
    g, H = params.gamma, params.H
    v = np.zeros(layout.num_lumped)
    for s in range(1, H + 1):
        v[layout.key(s)] = g ** (2 * s)
        v[layout.adjoint[s - 1]] = g ** (2 * s + 1)
        v[layout.booster[s - 1]] = g ** (2 * s + 1)
        v[layout.adjoint_booster[s - 1]] = g ** (2 * s + 2)
    return v


@float64
def unlumped_hard_mdp(params: HardParams, sizes: dict) -> tuple[FiniteMDP, np.ndarray]:
    """The same MDP with every class expanded into its members (integer `sizes`; for tests).

    A transition into a class spreads uniformly over its members (Li et al.'s Unif(S₁),
    Unif(S₂); other classes are entered only at the start). ρ is uniform over all states.

    Returns:
        (mdp, member_of): member_of[j] is the lumped index of unlumped state j.
    """
    for k, n in sizes.items():
        if float(n) != int(n):
            _fail(f"sizes[{k!r}] is {n}, must be an integer to build the unlumped MDP")
    lumped, lay = hard_mdp(params, sizes)
    n = np.asarray(lay.weights).astype(int)
    keep = n > 0
    member_of = np.repeat(np.arange(lay.num_lumped)[keep], n[keep])
    Pl = np.asarray(lumped.P)
    P = Pl[member_of][:, :, member_of] / n[member_of][None, None, :]
    N = member_of.size
    mdp = FiniteMDP(P, np.asarray(lumped.r)[member_of], params.gamma, np.full(N, 1.0 / N),
                    np.asarray(lumped.mask)[member_of])
    return mdp, member_of


# --------------------------------------------------------------------------------------
# Dynamics: the unlumped per-state updates, on the lumped MDP (JAX)
# --------------------------------------------------------------------------------------

def inverse_weights(layout: HardLayout) -> np.ndarray:
    """1/class size per lumped state (0 for an empty filler class, which has no member)."""
    w = np.asarray(layout.weights)
    return np.where(w > 0, 1.0 / np.where(w > 0, w, 1.0), 0.0)


@float64
def per_state_gradient(theta, mdp: FiniteMDP, inv_w):
    """One unlumped member's softmax gradient d_μ(member) π A/(1−γ), d_μ(member) = d_μ(class)/n.

    With μ uniform over the unlumped states and identical logits within a class (true for
    θ⁰ = 0 by symmetry), every member of a class of size n has visitation d_μ(class)/n, where
    d_μ(class) is the lumped MDP's visitation. The gradient of V(μ) with respect to a class's
    *shared* logit is n times larger; softmax PG on the unlumped MDP does not follow it.

    Args:
        theta: lumped logits [S, A]. mdp: from `hard_mdp`. inv_w: `inverse_weights` [S].

    References:
        Agarwal et al. (JMLR 2021) Lemma C.1; Li et al. (2023) §3 (μ uniform, θ⁰ = 0).
    """
    pi = softmax_policy(theta, mdp)
    _, _, a, d = evaluate(pi, mdp)
    return (d * inv_w)[:, None] * pi * a / (1.0 - mdp.gamma)


@float64
def softmax_pg_step_lumped(theta, mdp: FiniteMDP, inv_w, step_size):
    """θ ← θ + η·`per_state_gradient`: one unlumped softmax-PG iteration, on the lumped MDP.

    References:
        Li et al. (2023) eq. (8) (softmax PG with exact gradients).
    """
    return theta + step_size * per_state_gradient(theta, mdp, inv_w)


@float64
def npg_step(theta, mdp: FiniteMDP, step_size=1.0):
    """θ ← θ + η A/(1−γ). A is a per-state quantity, so this *is* the unlumped NPG update.

    References:
        Agarwal et al. (JMLR 2021) §5.3 (tabular softmax NPG); theory.md §5.
    """
    pi = softmax_policy(theta, mdp)
    _, _, a, _ = evaluate(pi, mdp)
    return theta + step_size * a / (1.0 - mdp.gamma)


# --------------------------------------------------------------------------------------
# The numerical problem: the lumped MDP as numpy arrays, V*, thresholds
# --------------------------------------------------------------------------------------

class _Lumped:
    """Exact evaluation on the lumped MDP in numpy (with raw LAPACK).

    At 4H + 2 states a jitted JAX call costs ~3× more in dispatch than the whole numpy
    evaluation, and the flow's solver calls it ~10⁴ times from Python.
    """

    def __init__(self, mdp: FiniteMDP):
        self.mask = np.asarray(mdp.mask)
        self.S, self.A = self.mask.shape
        self.P = np.asarray(mdp.P)
        self.Pflat = self.P.reshape(self.S * self.A, self.S)
        self.r = np.asarray(mdp.r)
        self.g = float(mdp.gamma)
        self.rho = np.asarray(mdp.rho)
        self.log_mask = np.where(self.mask, 0.0, -np.inf)
        self.eye = np.eye(self.S)

    def policy(self, theta):
        z = theta + self.log_mask
        e = np.exp(z - z.max(1, keepdims=True))
        return e / e.sum(1, keepdims=True)

    def evaluate(self, pi):
        """(LU, V, Q, A, d_ρ) of π; A pairwise and 0 on masked actions."""
        M = self.eye - self.g * np.einsum("sa,sat->st", pi, self.P)
        lu = _getrf(M)[:2]
        v = _getrs(*lu, (pi * self.r).sum(1))[0]
        d = (1.0 - self.g) * _getrs(*lu, self.rho, trans=1)[0]
        # FiniteMDP stores zeros in masked rows of P and r: masked q are 0 already.
        q = self.r + self.g * (self.Pflat @ v).reshape(self.S, self.A)
        adv = np.einsum("sb,sab->sa", pi, q[:, :, None] - q[:, None, :])
        return lu, v, q, np.where(self.mask, adv, 0.0), d

    def optimal_values(self, max_iters: int = 1000):
        """V* by Howard's policy iteration (switch only on a strict gain, so ties cannot cycle)."""
        pi = np.eye(self.A)[np.argmax(np.where(self.mask, self.r, -np.inf), 1)]
        for _ in range(max_iters):
            _, v, q, _, _ = self.evaluate(pi)
            qm = np.where(self.mask, q, -np.inf)
            best = np.argmax(qm, 1)
            cur = (pi * q).sum(1)
            gain = qm[np.arange(self.S), best] - cur
            switch = gain > 1e-12 * (1.0 + np.abs(cur))
            if not switch.any():
                return v
            pi = np.where(switch[:, None], np.eye(self.A)[best], pi)
        _fail(f"policy iteration did not converge in {max_iters} iterations")


@dataclass(frozen=True)
class Problem:
    """An instance ready for the dynamics: the lumped MDP and its layout, 1/class sizes, V*
    (policy iteration), key-state indices (s = 1..H), thresholds τ_s and the default η."""

    params: HardParams
    mdp: FiniteMDP
    layout: HardLayout
    inv_w: np.ndarray
    vstar: np.ndarray
    keys: np.ndarray
    taus: np.ndarray
    step_size: float


@float64
def make_problem(params: HardParams, sizes: dict | None = None) -> Problem:
    """Build the lumped MDP (see `hard_mdp`; `sizes` overrides the class sizes) and V*."""
    mdp, lay = hard_mdp(params, sizes)
    vstar = _Lumped(mdp).optimal_values()
    return Problem(params, mdp, lay, inverse_weights(lay), vstar, np.asarray(lay.keys()),
                   params.tau(np.arange(1, params.H + 1)), params.default_step_size())


@dataclass(frozen=True)
class Crossings:
    """When softmax PG (discrete or flow) or NPG met each criterion, in iterations.

    crossing[s] = t_s(τ_s) = min{t : V^{(t)}(s) ≥ τ_s} for key states s = 1..H (1, 2 = S₁,
    S₂); mean_gap_iter = min{t : (1/|S|)Σ_{all |S| states}(V* − V^{(t)}) ≤ mean_eps};
    max_gap_iter = min{t : max_s (V*(s) − V^{(t)}(s)) ≤ max_eps}. None = not met within the
    budget. Discrete runs give integers (t = 0 is θ⁰); the flow gives t = T/η, fractional.
    iterations: how far the run went (updates made, or t at the end of the flow).
    """

    crossing: dict
    mean_gap_iter: float | None
    max_gap_iter: float | None
    iterations: float
    step_size: float
    extra: dict = field(default_factory=dict)

    def primary_log10(self) -> list:
        """log₁₀ t_s for primary states s = 3..H (None where not crossed)."""
        return [None if self.crossing[s] is None or self.crossing[s] <= 0
                else math.log10(self.crossing[s]) for s in sorted(self.crossing) if s >= 3]


def _problem(params) -> Problem:
    if isinstance(params, Problem):
        return params
    if isinstance(params, HardParams):
        return make_problem(params)
    raise TypeError(f"expected HardParams or Problem, got {type(params).__name__}")


# --------------------------------------------------------------------------------------
# Discrete softmax PG (JAX loop) and NPG (numpy loop)
# --------------------------------------------------------------------------------------

@jax.jit
def _discrete_pg_loop(theta0, mdp, inv_w, vstar, keys, taus, eta, iters, mean_eps, max_eps):
    """Softmax PG until every criterion is met or `iters` updates; first hits (−1 = never)."""
    none = jnp.asarray(-1, jnp.int64)

    def cond(c):
        t, _, cross, tm, tx = c
        return (t <= iters) & (jnp.any(cross < 0) | (tm < 0) | (tx < 0))

    def body(c):
        t, theta, cross, tm, tx = c
        pi = softmax_policy(theta, mdp)
        v, _, a, d = evaluate(pi, mdp)
        gap = vstar - v
        cross = jnp.where((cross < 0) & (v[keys] >= taus), t, cross)
        tm = jnp.where((tm < 0) & (mdp.rho @ gap <= mean_eps), t, tm)
        tx = jnp.where((tx < 0) & (jnp.max(jnp.where(mdp.rho > 0, gap, 0.0)) <= max_eps), t, tx)
        done = ~(jnp.any(cross < 0) | (tm < 0) | (tx < 0))
        # Same update as `softmax_pg_step_lumped`, sharing this iteration's evaluation.
        grad = (d * inv_w)[:, None] * pi * a / (1.0 - mdp.gamma)
        theta = jnp.where(done | (t == iters), theta, theta + eta * grad)
        return t + 1, theta, cross, tm, tx

    c0 = (jnp.asarray(0, jnp.int64), theta0, jnp.full(keys.shape, none), none, none)
    t, theta, cross, tm, tx = jax.lax.while_loop(cond, body, c0)
    return t - 1, theta, cross, tm, tx


@float64
def discrete_pg_crossing_times(params: HardParams | Problem, iters: int,
                               step_size: float | None = None, mean_eps: float = MEAN_GAP_EPS,
                               max_eps: float = MAX_GAP_EPS, theta0=None) -> Crossings:
    """Plain discrete softmax PG θ ← θ + η∇V(μ) (unlumped per-state gradient), θ⁰ = 0.

    One jitted `lax.while_loop`, stopping once every key state has crossed τ_s and both gap
    criteria hold, or at t = iters. ~10 µs per iteration at H = 4 on one core: feasible to
    ~1e6 iterations, i.e. only on tiny (relaxed) instances.

    Args:
        params: the instance (or a prebuilt `make_problem`).
        iters: the largest t examined (updates made ≤ iters).
        step_size: η (default 0.99(1−γ)²/5).

    Returns:
        `Crossings` with integer iterations; iterations = updates made; extra["theta"] the
        final logits.

    References:
        Li et al. (2023) eq. (8), Thm 1 and the crossing time t_s(τ) of §5.
    """
    pr = _problem(params)
    eta = pr.step_size if step_size is None else float(step_size)
    if not eta > 0:
        _fail(f"step_size is {eta}, must be > 0")
    if int(iters) < 0:
        _fail(f"iters is {iters}, must be >= 0")
    th = jnp.zeros(pr.mdp.r.shape) if theta0 is None else jnp.asarray(theta0, jnp.float64)
    out = jax.device_get(_discrete_pg_loop(
        th, pr.mdp, jnp.asarray(pr.inv_w), jnp.asarray(pr.vstar), jnp.asarray(pr.keys),
        jnp.asarray(pr.taus), eta, int(iters), mean_eps, max_eps))
    t, theta, cross, tm, tx = out
    opt = lambda x: None if int(x) < 0 else int(x)  # noqa: E731
    return Crossings({s: opt(cross[s - 1]) for s in range(1, pr.params.H + 1)}, opt(tm),
                     opt(tx), int(t), eta, {"theta": np.asarray(theta)})


@float64
def npg_iterations(params: HardParams | Problem, iters: int = 10_000, step_size: float = 1.0,
                   mean_eps: float = MEAN_GAP_EPS, max_eps: float = MAX_GAP_EPS) -> Crossings:
    """NPG θ ← θ + η A/(1−γ), η = 1, θ⁰ = 0, on the same instance; records as softmax PG.

    A does not involve d_μ, so the lumped update equals the unlumped one and the trajectory
    does not depend on |S| at all; only the mean-gap weights do (through 1/|S| for the single
    states), which does not move the counts.

    References:
        Agarwal et al. (JMLR 2021) §5.3; theory.md §5 (4–9 and 11–26 iterations).
    """
    pr = _problem(params)
    ev = _Lumped(pr.mdp)
    H = pr.params.H
    theta = np.zeros(pr.mdp.r.shape)
    cross = {s: None for s in range(1, H + 1)}
    tm = tx = None
    t = 0
    for t in range(int(iters) + 1):
        pi = ev.policy(theta)
        _, v, _, a, _ = ev.evaluate(pi)
        gap = pr.vstar - v
        for s in range(1, H + 1):
            if cross[s] is None and v[pr.keys[s - 1]] >= pr.taus[s - 1]:
                cross[s] = t
        if tm is None and ev.rho @ gap <= mean_eps:
            tm = t
        if tx is None and np.max(np.where(ev.rho > 0, gap, 0.0)) <= max_eps:
            tx = t
        if tm is not None and tx is not None and None not in cross.values():
            break
        if t < int(iters):
            theta = theta + step_size * a / (1.0 - ev.g)
    return Crossings(cross, tm, tx, t, float(step_size), {"theta": theta})


# --------------------------------------------------------------------------------------
# Gradient flow
# --------------------------------------------------------------------------------------

class _FlowSystem:
    """The per-state softmax-PG flow dx/dt = η∇V (t in iterations) on reduced logits.

    Softmax PG conserves Σ_a θ(s,a) in each state (Σ_a π A = 0) and the softmax ignores it,
    so a state with k allowed actions has k − 1 free logits x; its last allowed logit is
    −Σ x (θ⁰ = 0 sums to zero). The Jacobian is analytic (checked against jax.jacfwd).

    Advantages are not differences of computed Q values. Several of them are differences of
    two O(0.3) numbers that agree to 1e-20 and better: at the adjoint boosters B_s̄,
    Q(a0) − Q(a1) = 0.9γ(γτ_s − V(s̄)), and V(s̄) − γτ_s ∝ π(a1|s̄) ≈ e⁻⁵⁰ before s crosses;
    at a primary s, Q(a0) − Q(a2) = pγ(γτ_{s−2} − V((s−2)̄)), as small before s − 2 crosses.
    Formed in float64 they are one-ulp residues (~5e-17 relative) instead of 1e-20 or less,
    and over 1e33 iterations that residue moves B_s̄'s logits by O(1), which brings the late
    escapes forward by up to two orders of magnitude (H = 12, 14). The float64 MDP itself
    has the same defect: its rewards γτ_s and 0.9γ²τ_s are rounded independently. So the
    pairwise differences G_ab = Q_a − Q_b are taken in closed form from the construction
    (`_q_gaps`), as products of small factors, and A_a = Σ_b π_b G_ab. V and d_μ still come
    from the linear solve; of what is formed from them, only V(s) − τ_s is a difference, and
    it is small only while s crosses. The Jacobian uses the same A; its δQ differences are
    weighted 0.1 against 1 and do not cancel.
    """

    def __init__(self, pr: Problem, eta: float, taus, mean_eps, max_eps):
        self.ev = _Lumped(pr.mdp)
        self.S, self.A = self.ev.S, self.ev.A
        self.mask = self.ev.mask
        self.c = eta * np.asarray(pr.inv_w) / (1.0 - self.ev.g)
        self.vstar, self.keys, self.taus = pr.vstar, pr.keys, np.asarray(taus)
        self.eps = np.array([mean_eps, max_eps])
        cols, free = [], []
        for st in range(self.S):
            acts = np.flatnonzero(self.mask[st])
            for a in acts[:-1]:
                col = np.zeros(self.S * self.A)
                col[st * self.A + a], col[st * self.A + acts[-1]] = 1.0, -1.0
                cols.append(col)
                free.append(st * self.A + a)
        self.E = np.stack(cols, 1)
        self.free = np.asarray(free)
        self.n = len(free)
        self.state_of = np.repeat(np.arange(self.S), self.A)
        self.same_state = self.state_of[:, None] == self.state_of[None, :]
        self._gap_setup(pr)

    def _gap_setup(self, pr: Problem):
        par, lay = pr.params, pr.layout
        H, g, p = par.H, par.gamma, par.p
        s = np.arange(3, H + 1)
        self.key_of = np.asarray(lay.keys())
        self.adjoint_of = np.asarray(lay.adjoint)
        self.primary_of = np.asarray(lay.primary, dtype=int)
        self.booster_of = np.asarray(lay.booster)
        self.adjoint_booster_of = np.asarray(lay.adjoint_booster)
        # The construction's τ_s, not the caller's crossing thresholds (`taus`).
        self.tau_dyn = par.tau(np.arange(1, H + 1))
        # The V-free part of Q(a0) − Q(a1) at primary s: r_s − γ²τ_{s−1} + γ²pτ_{s−2}, where
        # γ²τ_{s−1} = √γ·r_s, so the first difference (~0.7% of r_s) is r_s(1 − √γ).
        self.g01_primary_const = (-par.reward(s) * math.expm1(0.5 * math.log1p(-(1.0 - g)))
                                  + g ** 2 * p * par.tau(s - 2))
        self.g01_buffer = (-2.0 * g ** 2, -2.0 * g ** 4)  # S₁, S₂: rewards ∓γ², ∓γ⁴
        self.buffers = (lay.s1, lay.s2)
        self.gamma, self.p = g, p

    def _q_gaps(self, pi, v):
        """G[s, 0, 1] = Q_a0 − Q_a1 and G[s, 0, 2] = Q_a0 − Q_a2 from Li et al.'s construction.

        With D_s = V(s) − τ_s (key states, S₁, S₂ for s = 1, 2) and the adjoints' a0 reward
        γτ_s, V(s̄) = π₀γτ_s + π₁γV(s) gives (exactly; the identity behind Li et al.'s Lemma 8)
            Δ_s := V(s̄) − γτ_s = γ π(a1|s̄) D_s,
        and then, action by action (Li et al. §3, Step 7):
            adjoint s̄:     Q0 − Q1 = γτ_s − γV(s)                      = −γ D_s
            booster B_s:   Q0 − Q1 = 0.9γτ_s + 0.1γV(s) − γV(s)         = −0.9γ D_s
            booster B_s̄:   Q0 − Q1 = 0.9γ²τ_s + 0.1γV(s̄) − γV(s̄)       = −0.9γ Δ_s
            primary s:     Q0 − Q2 = γ²pτ_{s−2} − pγV((s−2)̄)            = −pγ Δ_{s−2}
                           Q0 − Q1 = r_s + γ²pτ_{s−2} − γV((s−1)̄)
                                   = r_s(1 − √γ) + γ²pτ_{s−2} − γΔ_{s−1}
            S₁, S₂:        Q0 − Q1 = −2γ², −2γ⁴.
        Entries of actions a state lacks are 0 or unused (masked later).
        """
        g, p = self.gamma, self.p
        D = v[self.key_of] - self.tau_dyn
        Delta = g * pi[self.adjoint_of, A1] * D
        g01 = np.zeros(self.S)
        g02 = np.zeros(self.S)
        g01[self.adjoint_of] = -g * D
        g01[self.booster_of] = -0.9 * g * D
        g01[self.adjoint_booster_of] = -0.9 * g * Delta
        g01[list(self.buffers)] = self.g01_buffer
        if self.primary_of.size:
            g01[self.primary_of] = self.g01_primary_const - g * Delta[1:-1]
            g02[self.primary_of] = -p * g * Delta[:-2]
        return g01, g02

    def advantages(self, pi, v):
        """A_a = Σ_b π_b (Q_a − Q_b) [S, A] from the closed-form gaps; 0 on masked actions."""
        g01, g02 = self._q_gaps(pi, v)
        g12 = g02 - g01
        p0, p1, p2 = pi[:, A0], pi[:, A1], pi[:, A2]
        adv = np.stack([p1 * g01 + p2 * g02, -p0 * g01 + p2 * g12, -p0 * g02 - p1 * g12], 1)
        return np.where(self.mask, adv, 0.0)

    def reduce(self, theta):
        """Free logits of θ [S, A] after removing each state's mean (which the flow keeps)."""
        th = np.where(self.mask, np.asarray(theta, np.float64).reshape(self.S, self.A), 0.0)
        k = self.mask.sum(1, keepdims=True)
        th = np.where(self.mask, th - th.sum(1, keepdims=True) / k, 0.0)
        return th.reshape(-1)[self.free]

    def theta(self, x):
        return (self.E @ x).reshape(self.S, self.A)

    def _solve(self, x):
        """(π, LU, V, Q, A, d) with A from `advantages`, not from the generic Q differences."""
        pi = self.ev.policy(self.theta(x))
        lu, v, q, _, d = self.ev.evaluate(pi)
        return pi, lu, v, q, self.advantages(pi, v), d

    def rhs(self, x):
        pi, _, _, _, adv, d = self._solve(x)
        return ((self.c * d)[:, None] * pi * adv).reshape(-1)[self.free]

    def jac(self, x):
        """∂F/∂x, with R = (I − γP_π)⁻¹: δV = R(πA∘δθ), δQ = γPδV,
        δA = δQ − Σ_b π_b δQ_b − Σ_b π_b A_b δθ_b and δdᵀ = γ dᵀ δP_π R."""
        pi, lu, _, _, adv, d = self._solve(x)
        S, SA, so = self.S, self.S * self.A, self.state_of
        R = _getrs(*lu, self.ev.eye)[0]
        pif, advf = pi.reshape(-1), adv.reshape(-1)
        pa = pif * advf
        dpi = np.where(self.same_state, -pif[:, None] * pif[None, :], 0.0) + np.diag(pif)
        U = np.zeros((S, SA))
        U[so, np.arange(SA)] = pa
        dQ = np.where(self.mask.reshape(-1)[:, None], self.ev.g * self.ev.Pflat @ (R @ U), 0.0)
        pidQ = (pi.reshape(S, self.A, 1) * dQ.reshape(S, self.A, SA)).sum(1)
        dA = dQ - pidQ[so] - U[so]
        dd = self.ev.g * (self.ev.Pflat @ R).T @ (d[so][:, None] * dpi)
        cd = (self.c * d)[so]
        J = (self.c[so][:, None] * dd[so] * pa[:, None] + cd[:, None] * dpi * advf[:, None]
             + (cd * pif)[:, None] * dA)
        return J[self.free] @ self.E

    def observe(self, x):
        """Distances to go, ≤ 0 once met: τ_s − V(s) for s = 1..H, then the two gap criteria."""
        v = self._solve(x)[2]
        gap = self.vstar - v
        rho = self.ev.rho
        crit = [rho @ gap, np.max(np.where(rho > 0, gap, 0.0))]
        return np.concatenate([self.taus - v[self.keys], np.asarray(crit) - self.eps])

    # --- the arc-length system: y = (x, ℓ), ℓ = log t − log t₀ (the local clock) ---
    def arc_rhs(self, y, log_t0):
        f = self.rhs(y[:-1])
        nf = np.sqrt(f @ f)
        return np.append(f / nf, np.exp(-(log_t0 + y[-1])) / nf)

    def arc_jac(self, y, log_t0):
        x = y[:-1]
        f, J = self.rhs(x), self.jac(x)
        nf = np.sqrt(f @ f)
        fh = f / nf
        inv_t = np.exp(-(log_t0 + y[-1]))
        out = np.zeros((self.n + 1, self.n + 1))
        out[:-1, :-1] = (J - np.outer(fh, fh @ J)) / nf
        out[-1, :-1] = -inv_t * (J.T @ f) / nf ** 3
        out[-1, -1] = -inv_t / nf
        return out


@float64
def flow_crossing_times(params: HardParams | Problem, taus=None, t_max: float = 1e80,
                        rtol: float = 1e-6, atol: float = 1e-8, step_size: float | None = None,
                        mean_eps: float = MEAN_GAP_EPS, max_eps: float = MAX_GAP_EPS,
                        t_start: float = 1.0, max_steps: int = 200_000,
                        theta0=None, snapshots=()) -> Crossings:
    """Crossing times of the gradient flow dθ/dT = ∇V(μ), reported in iterations t = T/η.

    The flow (per-state gradient, as unlumped softmax PG follows) is integrated in t
    directly, dθ/dt = η∇V, by scipy's Radau with an analytic Jacobian:

    * [0, t_start]: plainly in t.
    * Then in the arc length σ of the logits, dθ/dσ = F/‖F‖, with the clock carried as
      dℓ/dσ = 1/(t‖F‖), ℓ = log t. An escape is a blow-up θ(s,a1) ≈ −log(K(t* − t)): in t the
      steps shrink geometrically towards t* and the final escape is shorter than float64's
      resolution of t ~ 1e25, while in σ it is nearly a straight line. t itself is never
      stepped, so the 1e50 range costs nothing extra.
    * The clock is local and restartable: ℓ counts from log t₀, and after every crossing the
      solver restarts from the current θ with t₀ ← t (offset kept as a Python float), so the
      clock's error control rtol·|ℓ| is relative to the time since the last event.

    Crossings are located on the dense output by brentq. Accuracy: rtol = 1e-6 reproduces
    rtol = 1e-9 to ~2e-6 relative on H = 10, |S| = 1e12, and rtol = 1e-5 reproduces
    rtol = 1e-8 to 1e-4 relative at H = 12, 14 (|S| = 50(1−γ)⁻⁶). Tolerances cannot show
    an error in the right-hand side itself: that accuracy rests on `_FlowSystem`'s
    closed-form advantages, checked component by component against mpmath.

    Args:
        taus: thresholds τ_s for key states s = 1..H (default 0.5γ^{2s/3}).
        t_max: stop at this many iterations.
        rtol: Radau's relative tolerance (logits and clock).
        atol: Radau's absolute tolerance (logits and clock).
        step_size: η converting flow time into iterations (default 0.99(1−γ)²/5).
        t_start: iterations integrated plainly in t before switching to σ.
        theta0: initial logits [S, A] (default 0); per-state means are dropped.
        snapshots: iteration counts at which to keep the state: the first step ending at
            or after each is recorded (not interpolated), as long as the run gets there.

    Returns:
        `Crossings` with fractional iterations; extra has solver statistics (steps,
        restarts, seconds), t_end, the final θ and "snapshots", a list of (t, θ).

    Raises:
        ValueError: on bad arguments or a failed integration.

    References:
        Li et al. (2023) Thms 1–3 and t_s(τ) (§5); theory.md §5 [R] (flow, t = T/η).
    """
    from scipy.integrate import Radau
    from scipy.optimize import brentq

    pr = _problem(params)
    H = pr.params.H
    eta = pr.step_size if step_size is None else float(step_size)
    if not eta > 0:
        _fail(f"step_size is {eta}, must be > 0")
    taus = pr.taus if taus is None else np.asarray(taus, dtype=np.float64)
    if taus.shape != (H,):
        _fail(f"taus must have one threshold per key state 1..{H}, got shape {taus.shape}")
    if not 0 < t_start < t_max:
        _fail(f"t_start is {t_start}, must be in (0, t_max = {t_max})")
    if not (0 < rtol < 1 and atol > 0):
        _fail(f"rtol is {rtol}, atol is {atol}; need 0 < rtol < 1 and atol > 0")
    fs = _FlowSystem(pr, eta, taus, mean_eps, max_eps)
    n = fs.n
    x = np.zeros(n) if theta0 is None else fs.reduce(theta0)
    hit = np.full(H + 2, np.nan)
    hit[fs.observe(x) <= 0] = 0.0
    stats = {"steps": 0, "restarts": 0}
    wall = time.perf_counter()
    pending = sorted(float(u) for u in snapshots)
    kept = []

    def keep(t, y):
        while pending and t >= pending[0]:
            pending.pop(0)
            kept.append((float(t), fs.theta(y[:n])))

    def record(sol, clock):
        """Criteria first met inside the last step, located on its dense output."""
        new = np.isnan(hit) & (fs.observe(sol.y[:n]) <= 0)
        if new.any():
            dense = sol.dense_output()
            lo, hi = sol.t_old, sol.t
            for i in np.flatnonzero(new):
                g = lambda u, i=i: fs.observe(dense(u)[:n])[i]  # noqa: E731
                if g(lo) <= 0:
                    uc = lo
                elif g(hi) > 0:  # the interpolant misses what the step end shows
                    uc = hi
                else:
                    uc = brentq(g, lo, hi, xtol=1e-14 * max(abs(hi), 1.0), rtol=1e-14)
                hit[i] = clock(uc, dense(uc))
        return bool(new.any())

    def step(sol, where):
        msg = sol.step()
        stats["steps"] += 1
        if sol.status == "failed":
            _fail(f"flow integration failed at t = {where:.6g}: {msg}")

    sol = Radau(lambda _, y: fs.rhs(y), 0.0, x, t_bound=t_start, rtol=rtol, atol=atol,
                jac=lambda _, y: fs.jac(y))
    while sol.status == "running" and np.isnan(hit).any():
        step(sol, sol.t)
        record(sol, lambda u, y: float(u))
        keep(float(sol.t), sol.y)
    t_now = float(sol.t)

    def arc_solver(x0, log_t0):
        return Radau(lambda _, y: fs.arc_rhs(y, log_t0), 0.0, np.append(x0, 0.0),
                     t_bound=np.inf, rtol=rtol, atol=atol,
                     jac=lambda _, y: fs.arc_jac(y, log_t0))

    log_t0 = math.log(t_now)
    sol = arc_solver(sol.y, log_t0)
    while np.isnan(hit).any() and t_now < t_max and stats["steps"] < max_steps:
        step(sol, t_now)
        t_now = math.exp(log_t0 + sol.y[-1])
        keep(t_now, sol.y)
        if record(sol, lambda u, y, l0=log_t0: math.exp(l0 + y[-1])):
            log_t0 += sol.y[-1]
            sol = arc_solver(sol.y[:-1], log_t0)
            stats["restarts"] += 1
    opt = lambda v: None if np.isnan(v) or v > t_max else float(v)  # noqa: E731
    extra = {**stats, "seconds": time.perf_counter() - wall, "t_end": t_now,
             "theta": fs.theta(sol.y[:n]), "snapshots": kept}
    return Crossings({s: opt(hit[s - 1]) for s in range(1, H + 1)}, opt(hit[H]),
                     opt(hit[H + 1]), t_now, eta, extra)


# --------------------------------------------------------------------------------------
# The study: regimes, |S| sweep, validation, plot
# --------------------------------------------------------------------------------------

REGIMES = {"pre-asymptotic": 0.045, "theorem": 50.0}
"""κ = |S|(1−γ)⁶ per regime. theorem: theory.md's |S| ≈ 50(1−γ)⁻⁶ (Thm 1 needs |S| ≥
c₃(1−γ)⁻⁶); pre-asymptotic: κ ≪ 1, chosen so that H = 10 gives |S| ≈ 1e9 as in theory.md."""

# Tiny relaxed instance on which discrete PG reaches every criterion in ~1e5 iterations.
VALIDATION_H = 4
VALIDATION_SIZES = {"s1": 1, "s2": 1, "booster": 1, "filler": 0}


def regime_num_states(H: int, regime: str, c_h: float = 0.189) -> float:
    """|S| = κ(1−γ)⁻⁶ with γ = 1 − c_h/H and κ = `REGIMES[regime]`."""
    if regime not in REGIMES:
        _fail(f"regime is {regime!r}, must be one of {', '.join(REGIMES)}")
    return REGIMES[regime] * (c_h / H) ** -6


def _row(group: str, params: HardParams, pg: Crossings, npg: Crossings, regime=None,
         seconds=0.0) -> dict:
    H = params.H
    keys = list(range(1, H + 1))
    logs = [None if not pg.crossing[s] else math.log10(pg.crossing[s]) for s in keys]
    # Increments log t_s − log t_{s−2} along the primary chain (s ≥ 5: both primary).
    inc = [None if logs[s - 1] is None or logs[s - 3] is None else logs[s - 1] - logs[s - 3]
           for s in range(5, H + 1)]
    return {
        "group": group, "regime": regime, "H": H, "num_states": params.num_states,
        "gamma": params.gamma, "kappa": params.num_states * (1 - params.gamma) ** 6,
        "step_size": pg.step_size, "modified": params.modified, "key_states": keys,
        "pg_crossing": [pg.crossing[s] for s in keys], "pg_log10_crossing": logs,
        "pg_log10_increments": inc, "pg_mean_gap_iter": pg.mean_gap_iter,
        "pg_max_gap_iter": pg.max_gap_iter, "npg_crossing": [npg.crossing[s] for s in keys],
        "npg_mean_gap_iter": npg.mean_gap_iter, "npg_max_gap_iter": npg.max_gap_iter,
        "flow_steps": pg.extra.get("steps"), "seconds": seconds,
    }


@float64
def hard_validation(rtol: float = 1e-6, step_multipliers=(1.0, 8.0),
                    progress: Callable[[str], None] | None = None) -> list[dict]:
    """Flow vs discrete softmax PG on the tiny relaxed instance (H = 4, class sizes 1).

    For each η = m·0.99(1−γ)²/5: discrete PG runs to every criterion where that takes
    ≤ ~1.5e5 iterations (m = 8); at m = 1 to t_4 (2.6e5 iterations), the gap criteria
    (≈1e6 iterations) are left to the flow.

    Returns:
        rows {"group": "validation", "multiplier", "step_size", "criterion", "discrete",
        "flow", "rel_diff"}.
    """
    pr = make_problem(HardParams(H=VALIDATION_H, num_states=100.0, strict=False),
                      VALIDATION_SIZES)
    rows = []
    for m in step_multipliers:
        eta = m * pr.step_size
        if progress:
            progress(f"validation: flow vs discrete PG at η = {m:g}·η₀")
        fl = flow_crossing_times(pr, rtol=rtol, atol=rtol * 1e-2, step_size=eta)
        crit = dict(fl.crossing, mean=fl.mean_gap_iter, max=fl.max_gap_iter)
        budget = [v for v in crit.values() if v is not None and v <= 3e5]
        dis = discrete_pg_crossing_times(pr, iters=int(1.01 * max(budget)) + 2, step_size=eta)
        dcrit = dict(dis.crossing, mean=dis.mean_gap_iter, max=dis.max_gap_iter)
        for k, f in crit.items():
            d = dcrit[k]
            if d is None or f is None:
                continue
            rows.append({"group": "validation", "multiplier": m, "step_size": eta,
                         "criterion": str(k), "discrete": d, "flow": f,
                         "rel_diff": abs(f - d) / max(d, 1.0)})
    return rows


@float64
def hard_study(H_values=(6, 8, 10), regimes=("pre-asymptotic", "theorem"),
               sweep_H: int | None = None,
               sweep_num_states=(1e7, 1e8, 1e9, 1e10, 1e11, 1e12),
               rtol: float = 1e-5, validate: bool = True, modified: bool = True,
               progress: Callable[[str], None] | None = None) -> list[dict]:
    """Softmax PG vs NPG on Li et al.'s instance: the rows of `pglab theory hard`'s table.

    For each H and regime (|S| = κ(1−γ)⁻⁶, `REGIMES`) and for each |S| of the sweep at
    H = sweep_H (default max(H_values)): softmax PG's crossing times t_s and iterations to
    mean gap ≤ 0.07 / max gap ≤ 0.15 from the gradient flow, and NPG's (η = 1) counts.
    With `validate`, also the flow-vs-discrete rows of `hard_validation`. The defaults take
    about 30 s on two shared cores (12 flow runs at rtol = 1e-5, ~3e-5 relative accuracy,
    plus ~4 s of validation).

    Args:
        progress: called with a short message before each run (e.g. a rich progress bar).

    Returns:
        JSON-ready dicts; "group" is "regimes", "sweep" or "validation".

    References:
        Li et al. (2023) Thms 1–3; theory.md §5 "Validation" for the expected numbers.
    """
    H_values = tuple(int(h) for h in H_values)
    if not H_values:
        _fail("H_values must name at least one chain length")
    for r in regimes:
        regime_num_states(3, r)  # validates the name
    sweep_H = max(H_values) if sweep_H is None else int(sweep_H)
    jobs = [("regimes", H, r, regime_num_states(H, r)) for H in H_values for r in regimes]
    jobs += [("sweep", sweep_H, None, float(n)) for n in sweep_num_states]
    rows = []
    for group, H, regime, N in jobs:
        params = HardParams(H=H, num_states=N, modified=modified)
        if progress:
            progress(f"{group}: H = {H}, |S| = {N:.3g}" + (f" ({regime})" if regime else ""))
        t0 = time.perf_counter()
        pr = make_problem(params)
        pg = flow_crossing_times(pr, rtol=rtol, atol=rtol * 1e-2)
        npg = npg_iterations(pr)
        rows.append(_row(group, params, pg, npg, regime, time.perf_counter() - t0))
    if validate:
        rows += hard_validation(progress=progress)
    return rows


def plot_hard(rows: list[dict], path) -> Path:
    """Three panels from `hard_study` rows, log-scale iteration axes.

    (a) log₁₀ t_s vs primary state s for every (H, regime); (b) iterations to mean gap ≤ 0.07
    vs H, softmax PG per regime and NPG; (c) the same vs |S| at fixed H (the sweep).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pglab.plotting import save_figure

    reg = [r for r in rows if r.get("group") == "regimes"]
    sweep = [r for r in rows if r.get("group") == "sweep"]
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.8))
    ax = axes[0]
    styles = {"pre-asymptotic": "--", "theorem": "-"}
    hs = sorted({r["H"] for r in reg})
    color = {h: f"C{i}" for i, h in enumerate(hs)}
    for r in reg:
        s = [k for k, lg in zip(r["key_states"], r["pg_log10_crossing"]) if k >= 3 and lg]
        lg = [lg for k, lg in zip(r["key_states"], r["pg_log10_crossing"]) if k >= 3 and lg]
        ax.plot(s, lg, styles.get(r["regime"], "-"), marker="o", ms=3, color=color[r["H"]],
                label=f"H={r['H']}, {r['regime']} (|S|={r['num_states']:.2g})")
    ax.set_xlabel("primary state s")
    ax.set_ylabel(r"$\log_{10} t_s$ (softmax PG iterations to $V(s)\geq\tau_s$)")
    ax.set_title("Crossing times along the chain")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)

    ax = axes[1]
    for regime in dict.fromkeys(r["regime"] for r in reg):
        rr = sorted((r for r in reg if r["regime"] == regime), key=lambda r: r["H"])
        pts = [(r["H"], r["pg_mean_gap_iter"]) for r in rr if r["pg_mean_gap_iter"]]
        if pts:
            ax.plot(*zip(*pts), styles.get(regime, "-"), marker="o",
                    label=f"softmax PG, {regime}")
    # NPG's counts do not depend on |S|: one line unless the regimes disagree.
    npg = {}
    for r in reg:
        npg.setdefault(r["H"], set()).add(r["npg_mean_gap_iter"])
    if all(len(v) == 1 for v in npg.values()):
        pts = [(h, next(iter(v))) for h, v in sorted(npg.items()) if next(iter(v))]
        if pts:
            ax.plot(*zip(*pts), ":", marker="s", color="k", label="NPG (η=1), every |S|")
    else:
        for regime in dict.fromkeys(r["regime"] for r in reg):
            rr = sorted((r for r in reg if r["regime"] == regime), key=lambda r: r["H"])
            pts = [(r["H"], r["npg_mean_gap_iter"]) for r in rr if r["npg_mean_gap_iter"]]
            if pts:
                ax.plot(*zip(*pts), ":", marker="s", label=f"NPG (η=1), {regime}")
    if hs:
        ax.set_xticks(hs)
    ax.set_yscale("log")
    ax.set_xlabel("chain length H  (γ = 1 − 0.189/H)")
    ax.set_ylabel("iterations to mean gap ≤ 0.07")
    ax.set_title("Softmax PG vs NPG")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3, which="both")

    ax = axes[2]
    if sweep:
        sw = sorted(sweep, key=lambda r: r["num_states"])
        n = [r["num_states"] for r in sw]
        for key, lab, st in (("pg_mean_gap_iter", "softmax PG: mean gap ≤ 0.07", "-o"),
                             ("pg_max_gap_iter", "softmax PG: max gap ≤ 0.15", "-^"),
                             ("npg_mean_gap_iter", "NPG: mean gap ≤ 0.07", ":s"),
                             ("npg_max_gap_iter", "NPG: max gap ≤ 0.15", ":v")):
            pts = [(a, r[key]) for a, r in zip(n, sw) if r[key]]
            if pts:
                ax.plot(*zip(*pts), st, label=lab)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(f"|S| sweep at H = {sw[0]['H']}")
        ax.legend(fontsize=7)
    else:
        ax.set_title("|S| sweep (none run)")
    ax.set_xlabel("|S| (unlumped states)")
    ax.set_ylabel("iterations")
    ax.grid(alpha=0.3, which="both")
    fig.suptitle("Li et al.'s hard instance: softmax PG takes exponential time, NPG does not")
    fig.tight_layout()
    return save_figure(fig, path)


def table_rows(rows: list[dict]) -> list[dict]:
    """The flat table of `hard_study` rows (regimes and |S| sweep): iterations of softmax PG
    and NPG to mean gap ≤ 0.07 and max gap ≤ 0.15, and the last primary crossing time."""
    out = []
    for r in rows:
        if r.get("group") not in ("regimes", "sweep"):
            continue
        logs = [x for x in r["pg_log10_crossing"] if x is not None]
        out.append({"group": r["group"], "regime": r["regime"] or "", "H": r["H"],
                    "num_states": r["num_states"], "gamma": r["gamma"],
                    "S_times_(1-gamma)^6": r["kappa"],
                    "pg_iters_mean_gap_0.07": r["pg_mean_gap_iter"],
                    "npg_iters_mean_gap_0.07": r["npg_mean_gap_iter"],
                    "pg_iters_max_gap_0.15": r["pg_max_gap_iter"],
                    "npg_iters_max_gap_0.15": r["npg_max_gap_iter"],
                    "pg_log10_t_H": logs[-1] if logs else None})
    return out


def crossing_rows(rows: list[dict]) -> list[dict]:
    """log₁₀ t_s of softmax PG for the primary states s = 3..H, one row per `hard_study` row
    of the regimes and the sweep; columns up to the largest H (None past a row's own H or
    where s has not crossed)."""
    rows = [r for r in rows if r.get("group") in ("regimes", "sweep")]
    top = max((r["H"] for r in rows), default=2)
    out = []
    for r in rows:
        logs = dict(zip(r["key_states"], r["pg_log10_crossing"]))
        row = {"group": r["group"], "regime": r["regime"] or "", "H": r["H"],
               "num_states": r["num_states"]}
        row.update({f"s={s}": None if logs.get(s) is None else round(logs[s], 3)
                    for s in range(3, top + 1)})
        out.append(row)
    return out


def validation_rows(rows: list[dict]) -> list[dict]:
    """The flow-vs-discrete-PG check rows of `hard_study` (empty without `validate`)."""
    return [{k: v for k, v in r.items() if k != "group"} for r in rows
            if r.get("group") == "validation"]
