"""Experiments of the theory lab as plain functions returning JSON-ready dicts.

The CLI (`pglab theory ...`) and the demo are thin wrappers around these.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Callable

import numpy as np

from pglab.theory import mdp as mdps
from pglab.theory.driver import iterations_to_eps, run_chunked, soft_optimal_value
from pglab.theory.methods import ALL_METHODS, EXACT_METHODS, default_step_size, make_method
from pglab.theory.precision import float64

MDP_NAMES = ("random", "bandit", "two-state", "chain", "hard")


@float64
def build_mdp(name: str, states: int | None = None, actions: int = 3, gamma: float = 0.9,
              seed: int = 0, chain_length: int = 6) -> mdps.FiniteMDP:
    """An MDP by name (see `MDP_NAMES`) or from a `.npz` path.

    `states`/`actions` size `random` (S, A; S defaults to 10), `bandit` (A arms, seeded
    Unif[0,1] rewards) and `chain` (S states, default 10). `hard` is the exactly lumped Li et
    al. instance with chain length `chain_length` and |S| = `states` unlumped states (default
    the theorem's regime 50(1−γ)⁻⁶; γ = 1 − 0.189/H). Softmax PG on the lumped MDP follows
    its shared-logit gradient, which is n× the per-member one of a class of n states; Li et
    al.'s dynamics are `pglab.theory.hard`'s. NPG is the same on both.
    """
    n = 10 if states is None else int(states)
    if name.endswith(".npz") or Path(name).suffix == ".npz":
        return mdps.FiniteMDP.load(name)
    if name == "random":
        return mdps.random_mdp(n, actions, gamma, seed)
    if name == "bandit":
        rewards = np.random.default_rng(seed).uniform(0.0, 1.0, size=actions)
        return mdps.bandit(rewards, gamma)
    if name == "two-state":
        return mdps.two_state(gamma)
    if name == "chain":
        return mdps.chain(n, gamma)
    if name == "hard":
        from pglab.theory.hard import HardParams, hard_mdp, regime_num_states

        size = regime_num_states(chain_length, "theorem") if states is None else float(states)
        return hard_mdp(HardParams(H=chain_length, num_states=size))[0]
    raise ValueError(f"--mdp must be one of {', '.join(MDP_NAMES)} or a path ending in .npz, "
                     f"got {name!r}")


@float64
def run_method(mdp: mdps.FiniteMDP, algo: str, iters: int, step_size: float | None = None,
               tau: float = 0.1, lam: float = 0.01, eps: float | None = None, seed: int = 0,
               init_theta=None, progress: Callable[[int, int], None] | None = None,
               episodes: int = 16, horizon: int = 100, chunk: int = 10_000) -> dict:
    """Run one method and return the JSON record of `pglab theory run --json`.

    Fields: algo, iterations, step_size, values (V^{π_t}(ρ), t = 0..iterations),
    optimal_value (V*(ρ)), gaps, final_gap, iterations_to_eps, and for entropy-npg also
    soft_values (V_τ^{π_t}(ρ)) and soft_optimal_value (V*_τ(ρ)); for log-barrier-pg
    regularised_values (L_λ(θ_t) on μ = ρ).
    """
    if algo not in ALL_METHODS:
        raise ValueError(f"--algo must be one of {', '.join(ALL_METHODS)}, got {algo!r}")
    if iters < 0:
        raise ValueError(f"--iters is {iters}, must be >= 0")
    if eps is not None and not eps > 0:
        raise ValueError(f"--eps is {eps}, must be > 0")
    if tau <= 0:
        raise ValueError(f"--tau is {tau}, must be > 0")
    eta = default_step_size(algo, mdp, tau, lam) if step_size is None else float(step_size)
    if not eta > 0 or not math.isfinite(eta):
        raise ValueError(f"--step-size is {eta}, must be a finite number > 0")
    if algo == "entropy-npg" and eta > (1 - float(mdp.gamma)) / tau * (1 + 1e-12):
        raise ValueError(f"--step-size is {eta}, entropy-npg needs 0 < η ≤ (1−γ)/τ = "
                         f"{(1 - float(mdp.gamma)) / tau:.6g}")
    options = {"episodes": episodes, "horizon": horizon} if algo in ("reinforce", "sample-npg") \
        else {}
    tr = run_chunked(algo, mdp, int(iters), chunk=chunk, step_size=eta, tau=tau, lam=lam,
                     eps=eps, seed=seed, init_theta=init_theta, progress=progress, **options)
    n = int(tr.iterations)
    values = [float(v) for v in tr.values[: n + 1]]
    gaps = [float(g) for g in tr.gaps[: n + 1]]
    out = {
        "algo": algo,
        "mdp": {"states": mdp.num_states, "actions": mdp.num_actions,
                "gamma": float(mdp.gamma)},
        "step_size": eta,
        "iterations": n,
        "values": values,
        "gaps": gaps,
        "optimal_value": float(tr.optimal_value),
        "final_gap": gaps[-1],
        "eps": eps,
        "iterations_to_eps": None if eps is None else iterations_to_eps(gaps, eps),
    }
    if algo == "entropy-npg":
        out["tau"] = tau
        out["soft_values"] = [float(v) for v in tr.objectives[: n + 1]]
        out["soft_optimal_value"] = soft_optimal_value(mdp, tau)
    if algo == "log-barrier-pg":
        out["lambda"] = lam
        out["regularised_values"] = [float(v) for v in tr.objectives[: n + 1]]
    if algo in ("reinforce", "sample-npg"):
        out.update(seed=seed, episodes=episodes, horizon=horizon)
    return out


# --------------------------------------------------------------------------------------
# compare: every exact method on one MDP, with its bound
# --------------------------------------------------------------------------------------

def _min_optimal_action_prob(mdp, step_size, iters):
    """c_T = min_{1≤t≤T} min_s π_t(a*(s)|s) along softmax PG (the running c of Mei's Thm 4)."""
    from pglab.theory.driver import trajectory
    from pglab.theory.evaluation import optimal, softmax_policy

    states, _ = trajectory("softmax-pg", mdp, iters, step_size=step_size)
    pi = softmax_policy(states["theta"][1:], mdp)
    p = np.asarray((pi * optimal(mdp)[2]).sum(-1).min(-1))
    return np.minimum.accumulate(p)


@float64
def bound_curve(algo: str, mdp: mdps.FiniteMDP, t: np.ndarray, rec: dict, eps: float) -> dict:
    """The theorem's gap bound at iteration counts `t` for one method, and its iteration count
    for `eps`. Returns {"name", "t", "gap", "iterations_for_eps", "kind"}; kind "min" means
    the theorem bounds min_{t'≤t} gap_t' (not the last iterate)."""
    from pglab.theory import bounds

    g = float(mdp.gamma)
    S, A = mdp.num_states, mdp.num_actions
    D = float(bounds.mismatch_coefficient(mdp))
    t = np.asarray(t, dtype=float)
    eta = rec["step_size"]
    if algo == "pga":
        gap = np.sqrt(64 * g * S * A * D**2 / ((1 - g) ** 6 * t))
        return dict(name="Agarwal Thm 4.1", formula="√(64γ|S||A|D²/((1−γ)⁶t))", t=t, gap=gap, kind="min",
                    iterations_for_eps=float(bounds.pga_iterations(mdp, eps)))
    if algo == "log-barrier-pg":
        gap = np.sqrt(320 * S**2 * A**2 * D**2 / ((1 - g) ** 6 * t))
        return dict(name="Agarwal Cor 5.3", formula="√(320|S|²|A|²D²/((1−γ)⁶t)), λ tuned per ε", t=t, gap=gap, kind="min",
                    iterations_for_eps=float(bounds.log_barrier_iterations(mdp, eps)))
    if algo == "npg":
        return dict(name="Agarwal Thm 5.3", formula="log|A|/(ηt) + 1/((1−γ)²t)", t=t, gap=np.asarray(bounds.npg_gap_bound(mdp, eta, t)),
                    kind="last", iterations_for_eps=float(bounds.npg_iterations(mdp, eps, eta)))
    if algo == "softmax-pg":
        c = _min_optimal_action_prob(mdp, eta, int(t.max()))
        ci = c[np.clip(t.astype(int) - 1, 0, c.size - 1)]
        # Mei's t counts the initialisation as θ₁: iterate k is his t = k + 1.
        gap = np.asarray(bounds.softmax_pg_gap_bound(mdp, t + 1, ci))
        const = float(bounds.softmax_pg_gap_bound(mdp, 1.0, c[-1]))
        return dict(name="Mei Thm 4", formula="16|S|D²‖1/μ‖/(c²(1−γ)⁶t), running c", t=t, gap=gap, kind="last",
                    iterations_for_eps=const / eps, c=float(c[-1]))
    if algo == "entropy-npg":
        b = bounds.entropy_npg_bounds(mdp, rec["tau"], eta, None, t - 1)
        n = float(bounds.entropy_npg_iterations(mdp, rec["tau"], eta, None, eps / 3)) + 1
        return dict(name="Cen Thm 1", formula="3C₁(1−ητ)^(t−1) on the soft gap", t=t,
                    gap=np.asarray(b.value), kind="last", iterations_for_eps=n)
    if algo == "cpi":
        r_max = float(np.max(np.abs(np.where(np.asarray(mdp.mask), np.asarray(mdp.r), 0.0))))
        eps_t = r_max * np.sqrt(72.0 / t)  # Thm 4.4: ≤ 72R²/ε² updates before 𝔸 < 2ε
        gap = 2 * eps_t * D / (1 - g) ** 3  # Thm 6.2 (normalised ε/(1−γ)²·D) → unnormalised
        n = 72 * r_max**2 * (2 * D / ((1 - g) ** 3 * eps)) ** 2
        return dict(name="Kakade–Langford Thm 4.4+6.2", formula="2RD√(72/t)/(1−γ)³", t=t, gap=gap, kind="min",
                    iterations_for_eps=n)
    if algo in ("value-iteration", "policy-iteration"):
        from pglab.theory.evaluation import optimal

        vstar = np.asarray(optimal(mdp)[0])
        if algo == "value-iteration":  # ‖V*−V^{π_k}‖ ≤ 2γ‖V*−V_k‖/(1−γ), V_0 = 0
            c0 = 2 * np.max(np.abs(vstar)) / (1 - g)
            gap = c0 * g ** (t + 1)
            name, formula = "Singh–Yee greedy loss", "2γ^(t+1)‖V*‖/(1−γ)"
        else:  # PI contracts at least as fast as VI from V^{π_0}
            c0 = rec["gaps_sup0"]
            gap = c0 * g**t
            name, formula = "PI dominates VI", "γ^t‖V*−V^π₀‖"
        n = max(0.0, np.log(c0 / eps) / np.log(1 / g)) if g > 0 else 1.0
        return dict(name=name, formula=formula, t=t, gap=gap, kind="last", iterations_for_eps=float(np.ceil(n)))
    raise ValueError(f"no bound for {algo!r}")


@float64
def compare(mdp: mdps.FiniteMDP, iters: int = 10_000, eps: float = 1e-2,
            tau: float | None = None, lam: float | None = None,
            methods: tuple[str, ...] = EXACT_METHODS,
            progress: Callable[[int, int], None] | None = None) -> dict:
    """Run every exact method at the step size its theory prescribes and attach its bound.

    τ defaults to Cen et al.'s recipe for an ε-optimal unregularised policy,
    τ = (1−γ)ε/(4 log|A|); λ to Agarwal's Cor 5.3, λ = ε(1−γ)/(2D_∞).
    Returns {"mdp", "eps", "methods": {name: record with "gaps", "bound"}, "table": rows}.
    """
    from pglab.theory import bounds
    from pglab.theory.evaluation import optimal, v_pi

    if iters < 1:
        raise ValueError(f"--iters is {iters}, must be >= 1")
    if not eps > 0:
        raise ValueError(f"--eps is {eps}, must be > 0")
    g = float(mdp.gamma)
    A = mdp.num_actions
    if tau is None:
        tau = (1 - g) * eps / (4 * np.log(max(A, 2)))
    if lam is None:
        lam = float(bounds.log_barrier_parameters(mdp, eps)[0])
    vstar = np.asarray(optimal(mdp)[0])
    t_plot = np.unique(np.geomspace(1, iters, 200).astype(int)).astype(float)
    out = {"mdp": {"states": mdp.num_states, "actions": A, "gamma": g}, "eps": eps,
           "tau": tau, "lambda": lam, "methods": {}, "table": []}
    total = len(methods) * iters
    for i, algo in enumerate(methods):
        sub = None if progress is None else (lambda d, n, i=i: progress(i * iters + d, total))
        rec = run_method(mdp, algo, iters, None, tau=tau, lam=lam, progress=sub)
        if algo == "policy-iteration":
            from pglab.theory.evaluation import greedy_policy

            pi0 = greedy_policy(np.zeros(mdp.r.shape), mdp)
            rec["gaps_sup0"] = float(np.max(np.abs(vstar - np.asarray(v_pi(pi0, mdp)))))
        if algo == "entropy-npg":
            rec["gap_kind"] = "soft"
            soft_gaps = rec["soft_optimal_value"] - np.asarray(rec["soft_values"])
            rec["unregularised_gaps"] = rec["gaps"]
            rec["gaps"] = soft_gaps.tolist()
        b = bound_curve(algo, mdp, t_plot, rec, eps)
        rec["bound"] = {k: (v.tolist() if isinstance(v, np.ndarray) else v)
                        for k, v in b.items()}
        out["methods"][algo] = rec
        measured = rec.get("unregularised_gaps", rec["gaps"])
        row = {"method": algo, "step_size": rec["step_size"],
               "iterations_to_eps": iterations_to_eps(measured, eps),
               "bound_iterations": b["iterations_for_eps"],
               "bound": b["name"],
               "final_gap": measured[-1]}
        out["table"].append(row)
        if progress is not None:
            progress((i + 1) * iters, total)
    return out


# --------------------------------------------------------------------------------------
# exact vs sampled gradients on the same MDP
# --------------------------------------------------------------------------------------

PAIRS = (("softmax-pg", "reinforce"), ("npg", "sample-npg"))


@float64
def exact_vs_sampled(mdp: mdps.FiniteMDP, iters: int = 2000, step_sizes=(0.1, 0.01),
                     seeds: tuple[int, ...] = (0, 1, 2), episodes: int = 16,
                     horizon: int = 100, eps: float = 0.1) -> dict:
    """Each exact method beside its Monte Carlo counterpart, same MDP, same step size.

    `step_sizes` pairs with `PAIRS`: softmax PG / REINFORCE, then NPG / sample-NPG (a natural
    step through a noisy Fisher estimate needs a smaller η: at η = 0.1 sample-NPG collapses
    rarely-sampled actions, at 0.01 it converges). Sampled runs are repeated over `seeds`.
    The horizon truncates returns at γ^horizon (negligible for γ = 0.9, H = 100).
    Returns {"methods": {name: {"gaps": [seeds or 1, T+1], "step_size"}}, "table": rows}.
    """
    out = {"mdp": {"states": mdp.num_states, "actions": mdp.num_actions,
                   "gamma": float(mdp.gamma)}, "eps": eps,
           "episodes": episodes, "horizon": horizon, "methods": {}, "table": []}
    for (exact, sampled), step_size in zip(PAIRS, step_sizes):
        for algo in (exact, sampled):
            runs = [run_method(mdp, algo, iters, step_size, seed=s, episodes=episodes,
                               horizon=horizon)
                    for s in (seeds if algo == sampled else seeds[:1])]
            gaps = np.array([r["gaps"] for r in runs])
            out["methods"][algo] = {"gaps": gaps.tolist(), "sampled": algo == sampled,
                                    "step_size": step_size}
            hits = [iterations_to_eps(g, eps) for g in gaps]
            out["table"].append({
                "method": algo, "gradient": "Monte Carlo" if algo == sampled else "exact",
                "step_size": step_size,
                "seeds": len(runs), "final_gap_mean": float(gaps[:, -1].mean()),
                "final_gap_std": float(gaps[:, -1].std()),
                "iterations_to_eps_median": (None if any(h is None for h in hits)
                                             else float(np.median(hits)))})
    return out


__all__ = ["MDP_NAMES", "build_mdp", "run_method", "EXACT_METHODS", "ALL_METHODS",
           "make_method"]
