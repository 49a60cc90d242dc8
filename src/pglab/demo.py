"""`pglab demo`: a tour of pglab in about three minutes on two cores.

It runs the theory experiments and a short deep-RL comparison at a scale that finishes in a
few minutes and writes their plots, tables (CSV) and a short `report.md` under the output
directory. `DEFAULT_BUDGET` sets every section's size; `pglab demo --quick` runs the same
sections, plots and tables on `QUICK_BUDGET`, a smoke test of the whole tour whose numbers
are not the demo's findings; it takes about 60 % of the default's time (measured: 115 s of
CPU against 197 s), since both compile the same programs and compiling is most of either.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

from rich.console import Console

from pglab.io import atomic_write, write_csv
from pglab.progress import progress_bar, status


@dataclass(frozen=True)
class Budget:
    """How much each section of the demo runs."""

    exact_iters: int
    """updates per exact method (the theorem-step and the practical-step runs)"""
    sampled_iters: int
    """updates per run of exact vs Monte Carlo gradients"""
    sampled_seeds: int
    """seeds of each Monte Carlo method"""
    two_state_iters: int
    """updates per run on the two-state problem"""
    nac_iterations: int
    """at most this many sampled-gradient steps of eNAC and of REINFORCE on the LQR"""
    hard_chain_lengths: tuple[int, ...]
    """chain lengths H of Li et al.'s instance, in both regimes"""
    hard_sweep_states: tuple[float, ...]
    """|S| of the sweep at the largest H"""
    hard_validate: bool
    """also check the gradient flow against discrete softmax PG"""
    bandit_seeds: int
    """seeds of each continuous-bandit strategy"""
    bandit_steps: int
    """environment steps per bandit run"""
    offpolicy_steps: int
    """env steps per seed of TD3 and TD3-ALD, their random warm-up included"""
    offpolicy_warmup: int
    """random warm-up steps before TD3's first update"""
    offpolicy_eval_every: int
    """env steps between evaluations of TD3 and TD3-ALD"""
    onpolicy_steps: int
    """env steps per seed of PPO and TRPO"""
    onpolicy_eval_every: int
    """env steps between evaluations of PPO and TRPO"""


DEFAULT_BUDGET = Budget(
    exact_iters=20_000, sampled_iters=2000, sampled_seeds=3, two_state_iters=100_000,
    nac_iterations=100, hard_chain_lengths=(6, 8, 10),
    hard_sweep_states=(1e7, 1e8, 1e9, 1e10, 1e11, 1e12), hard_validate=True,
    bandit_seeds=20, bandit_steps=10_000, offpolicy_steps=5_000, offpolicy_warmup=1_000,
    offpolicy_eval_every=1_000, onpolicy_steps=15_000, onpolicy_eval_every=5_000)
"""What `pglab demo` runs: about three minutes on two cores."""

QUICK_BUDGET = Budget(
    exact_iters=2000, sampled_iters=200, sampled_seeds=2, two_state_iters=10_000,
    nac_iterations=20, hard_chain_lengths=(6,), hard_sweep_states=(1e7, 1e9),
    hard_validate=False, bandit_seeds=4, bandit_steps=1000, offpolicy_steps=600,
    offpolicy_warmup=200, offpolicy_eval_every=200, onpolicy_steps=1024,
    onpolicy_eval_every=512)
"""What `pglab demo --quick` runs: every section, plot and table, at little more than the
cost of compiling their programs."""


@dataclass(frozen=True)
class Demo:
    """Run the demo: exact methods vs their bounds (at their theorems' step sizes and at a
    practical one), vanilla vs natural gradients on the two-state problem and the LQR, eNAC
    vs REINFORCE on the LQR, Li et al.'s hard instance, the continuous bandit, TD3 vs
    TD3-ALD on Pendulum and PPO vs TRPO on CartPole; plots, tables and report.md."""

    out: Path = Path("demo-output")
    """output directory for plots, tables and report.md"""
    quiet: bool = False
    """no progress display"""
    quick: bool = False
    """every section on a small budget (about 60 % of the time: compiling stays): checks
    that the tour runs; its numbers are not the demo's results"""

    @property
    def budget(self) -> Budget:
        return QUICK_BUDGET if self.quick else DEFAULT_BUDGET


def _md_table(rows: list[dict]) -> str:
    if not rows:
        return ""
    keys = list(rows[0])

    def fmt(v):
        if v is None:
            return "—"
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(fmt(r[k]) for k in keys) + " |" for r in rows]
    return "\n".join(lines)


# Each section runs one experiment and returns (stem, title, text, rows); it writes
# `<stem>.png` itself, and `main` writes `<stem>.csv` and the report.

COMPARE_EPS = 1e-2

PRACTICAL_STEP = {"pga": 1.0, "softmax-pg": 1.0, "log-barrier-pg": 1.0}
"""The practical step of the methods whose theorems prescribe 1/β, β a worst-case smoothness
constant (η ≈ 1e-4 at γ = 0.9): the unit step, NPG's step here and the largest Mei et al.'s
Θ(1/t) lower bounds for softmax PG cover (η ∈ (0, 1]). Chosen by that rule, not tuned:
on the demo's MDP η = 0.1 and η = 10 are stable too (V rises monotonically) and take about
10× more and 5–10× fewer iterations to ε."""

# The theorem's step of the methods without a free one, as the table shows it.
_STEP_RULE = {"cpi": "(1−γ)𝔸/(4R)", "policy-iteration": "none", "value-iteration": "none"}


def _exact_row(mdp, algo: str, theorem: dict, res: dict, iters: int) -> tuple[dict, bool]:
    """One row of the exact-methods table: `theorem` (the compare row at the theorem's step)
    beside the same method at its practical step; and whether V^{π_t}(ρ) never fell along
    the practical run (True where it is the theorem's run)."""
    import numpy as np

    from pglab.theory.driver import iterations_to_eps
    from pglab.theory.experiments import run_method

    step, practical_gaps, monotone = theorem["step_size"], None, True
    if algo in PRACTICAL_STEP:
        step = PRACTICAL_STEP[algo]
        rec = run_method(mdp, algo, iters, step, tau=res["tau"], lam=res["lambda"])
        practical_gaps = rec["gaps"]
        monotone = bool(np.all(np.diff(rec["values"]) >= -1e-12))
    elif algo == "cpi":
        # CPI's α comes from its rule; at α = 1 its update π ← greedy(A^π) is policy
        # iteration (up to ties, which PI breaks by keeping π), run from CPI's own start:
        # the uniform policy, zero logits.
        step = "α = 1 (policy iteration)"
        rec = run_method(mdp, "policy-iteration", iters, init_theta=np.zeros(mdp.r.shape))
        practical_gaps = rec["gaps"]
    if practical_gaps is None:  # the theorem's step is the practical one
        practical = (theorem["iterations_to_eps"], theorem["final_gap"])
    else:
        practical = (iterations_to_eps(practical_gaps, COMPARE_EPS), practical_gaps[-1])
    shown = step if isinstance(step, str) else _STEP_RULE.get(algo, float(step))
    row = {"method": algo, "theorem η": _STEP_RULE.get(algo, float(theorem["step_size"])),
           "to ε at theorem η": theorem["iterations_to_eps"],
           "gap at T (theorem η)": float(theorem["final_gap"]), "bound": theorem["bound"],
           "bound's iterations to ε": float(theorem["bound_iterations"]),
           "practical η": shown, "to ε at practical η": practical[0],
           "gap at T (practical η)": float(practical[1])}
    return row, monotone


def _compare(out, quiet, budget):
    from pglab.theory.experiments import build_mdp, compare
    from pglab.theory.plots import plot_compare

    mdp = build_mdp("random", 10, 3, 0.9, seed=0)
    T = budget.exact_iters
    with progress_bar("compare", quiet) as update:
        res = compare(mdp, iters=T, eps=COMPARE_EPS, progress=update)
    res["mdp"]["name"] = "random"
    plot_compare(res, out / "compare.png")
    with status("exact methods at a practical step", quiet):
        rows, monotone = zip(*(_exact_row(mdp, row["method"], row, res, T)
                               for row in res["table"]))
    stable = ("V^{π_t}(ρ) never falls along these runs" if all(monotone) else
              "V^{π_t}(ρ) falls somewhere along the runs of "
              + ", ".join(r["method"] for r, m in zip(rows, monotone) if not m))
    return ("compare", "Exact methods and their bounds",
            f"Random MDP (|S| = 10, |A| = 3, γ = 0.9, seed 0), T = {T} updates per run, "
            f"ε = {COMPARE_EPS}. The plot and the theorem columns: each method at the step "
            f"size its theory prescribes (entropy-npg with Cen et al.'s τ = (1−γ)ε/(4 log|A|), "
            f"log-barrier-pg with Agarwal's λ = ε(1−γ)/(2D_∞)); dashed lines are the theorems' "
            f"bounds, and the bound columns give the theorem's iteration count for ε. "
            f"Iterations to ε count updates until V*(ρ) − V^{{π_t}}(ρ) ≤ ε (entropy-npg: the "
            f"unregularised gap; — : not within T). The practical columns: pga, softmax-pg "
            f"and log-barrier-pg, whose theorems take η = 1/β with β a worst-case smoothness "
            f"constant, at η = 1 (the unit step, NPG's here, the largest softmax PG's Θ(1/t) "
            f"lower bounds cover; chosen by that rule, not tuned; {stable}); their theorems "
            f"say nothing at that η. CPI's α is set by its rule, and at α = 1 CPI is policy "
            f"iteration (run from CPI's uniform start). npg, entropy-npg, policy and value "
            f"iteration already run at a practical step, so their practical columns repeat "
            f"the theorem's.", list(rows))


def _exact_vs_sampled(out, quiet, budget):
    from pglab.theory.experiments import build_mdp, exact_vs_sampled
    from pglab.theory.plots import plot_exact_vs_sampled

    seeds = tuple(range(budget.sampled_seeds))
    with status("exact vs Monte Carlo gradients", quiet):
        res = exact_vs_sampled(build_mdp("random", 10, 3, 0.9, seed=0),
                               iters=budget.sampled_iters, seeds=seeds)
    plot_exact_vs_sampled(res, out / "exact_vs_sampled.png")
    return ("exact_vs_sampled", "Exact vs Monte Carlo gradients",
            f"The same MDP: softmax PG with exact gradients against REINFORCE (reward-to-go, "
            f"per-state baseline), both at η = 0.1, and closed-form NPG against NPG with the "
            f"Fisher estimated from the same rollouts, both at η = 0.01 (at 0.1 the noisy "
            f"natural step collapses rarely sampled actions); 16 episodes of 100 steps per "
            f"iteration, {budget.sampled_iters} iterations, {len(seeds)} seeds (band: range).",
            res["table"])


def _two_state(out, quiet, budget):
    from pglab.theory import paths

    with status("two-state problem", quiet):
        res = paths.two_state_comparison((0.01, 0.1, 1.0), budget.two_state_iters, mu="rho")
    paths.plot_two_state(res, out / "two_state.png")
    return ("two_state", "Vanilla vs natural gradient: the two-state problem",
            f"Stay/switch MDP, γ = 0.99, ρ = δ_{{s1}}, from π(stay|s1) = π(switch|s2) = 0.95, "
            f"{budget.two_state_iters} updates. Softmax PG collapses onto the plateau; NPG is "
            f"done in a few steps.", paths.table_rows(res))


def _lqr(out, quiet, budget):
    from pglab.theory import lqr

    res = lqr.lqr_comparison(lqr.ScalarLQR(), -0.2, 1.0, 0.05)
    lqr.plot_lqr(res, out / "lqr.png")
    return ("lqr", "Vanilla vs natural gradient: the scalar LQR",
            f"x' = x + u, r = −x² − 0.1u², γ = 0.9, policy N(u | kx, σ²), fixed-length steps "
            f"of 0.05 from (k, σ) = (−0.2, 1). Optimal gain k* = {res.k_star:.5g}.",
            lqr.table_rows(res))


def _hard(out, quiet, budget):
    from pglab.theory import hard

    with status("hard instance", quiet) as say:
        rows = hard.hard_study(budget.hard_chain_lengths,
                               sweep_num_states=budget.hard_sweep_states,
                               validate=budget.hard_validate, progress=say)
    hard.plot_hard(rows, out / "hard.png")
    return ("hard", "Softmax PG can take exponential time (Li et al.)",
            "Iterations of softmax PG (η = 0.99(1−γ)²/5, from the gradient flow) and NPG "
            "(η = 1) until the mean gap over all states is ≤ 0.07, in the pre-asymptotic "
            "regime and at |S| ≈ 50(1−γ)⁻⁶.", hard.table_rows(rows))


DEEP_SEEDS = (0, 1)


def _final_returns(run_dirs) -> list[float]:
    """Each seed's return at the last evaluation all seeds reached."""
    from pglab.results import load_eval

    curves = [load_eval(d) for d in run_dirs]
    n = min(len(c["step"]) for c in curves)
    return [float(c["return_mean"][n - 1]) for c in curves]


def _deep_row(algo, groups, wall_s) -> dict:
    from pglab.results import learning_curve

    steps, mean, std = learning_curve(groups[algo])
    return {"agent": algo, "seeds": len(groups[algo]), "env steps per seed": int(steps[-1]),
            "final return": float(mean[-1]), "± std": float(std[-1]),
            "per seed": ", ".join(f"{r:.1f}" for r in _final_returns(groups[algo])),
            "best mean return": float(mean.max()), "wall s": round(wall_s, 1)}


def _td3_vs_td3_ald(out, quiet, budget):
    import dataclasses
    import shutil

    from pglab.agents import agent_config
    from pglab.results import plot_learning_curves
    from pglab.training.offpolicy import train
    from pglab.training.spec import LoopConfig, RunSpec, run_dirs

    b = budget
    loop = LoopConfig(steps=b.offpolicy_steps, learning_starts=b.offpolicy_warmup,
                      eval_every=b.offpolicy_eval_every, eval_episodes=3,
                      log_every=b.offpolicy_eval_every)
    groups, rows = {}, []
    for algo in ("td3", "td3-ald"):
        cfg = dataclasses.replace(agent_config(algo), actor_hidden=(64, 64),
                                  critic_hidden=(64, 64))
        spec = RunSpec(algo, "Pendulum-v1", DEEP_SEEDS, out / "runs" / algo, cfg, loop)
        shutil.rmtree(spec.out, ignore_errors=True)  # the demo shows today's code, always
        t0 = time.perf_counter()
        train(spec, quiet=quiet)
        groups[algo] = run_dirs(spec)
        rows.append({**_deep_row(algo, groups, time.perf_counter() - t0),
                     "actor optimiser": cfg.actor_optimizer, "exploration": cfg.exploration})
    plot_learning_curves(groups, out / "td3_vs_td3_ald.png",
                         title=f"Pendulum-v1, {len(DEEP_SEEDS)} seeds (band: ± ½ std)")
    return ("td3_vs_td3_ald", "Deep agents: TD3 vs TD3-ALD on Pendulum-v1",
            f"TD3 (Adam actor, Gaussian action noise σ = 0.1) against TD3-ALD (the same TD3 "
            f"with the annealed RMSProp-preconditioned Langevin actor, β = 1e-4, r = 0.25, "
            f"no action noise); (64, 64) networks, {b.offpolicy_steps} env steps of which the "
            f"first {b.offpolicy_warmup} are random, evaluation every "
            f"{b.offpolicy_eval_every} steps over 3 noiseless episodes, seeds "
            f"{', '.join(map(str, DEEP_SEEDS))} trained together by one vmapped update. Final "
            f"return: the last evaluation, mean ± std over the seeds; wall s: both seeds' "
            f"training, compilation included. Run directories are under runs/.", rows)


def _nac_lqr(out, quiet, budget):
    from pglab.agents.nac import nac_vs_reinforce, plot_nac_vs_reinforce

    with status("eNAC vs REINFORCE on the scalar LQR", quiet):
        result = nac_vs_reinforce(iterations=budget.nac_iterations)
    plot_nac_vs_reinforce(result, out / "nac_lqr.png")
    rows = [{"method": name, "steps": len(run.k) - 1, "final k": float(run.k[-1]),
             "final σ": float(run.sigma[-1]), "k*": float(result.k_star)}
            for name, run in (("eNAC", result.nac), ("REINFORCE", result.reinforce))]
    return ("nac_lqr", "Episodic natural actor-critic vs REINFORCE on the scalar LQR",
            "Sampled gradients (100 episodes of 50 steps per iteration) with fixed-length steps "
            "in (k, σ) from (−0.2, 1): eNAC's compatible critic recovers the natural gradient "
            "and reaches the optimal gain k* while σ is still large; REINFORCE shrinks σ first "
            "and stops short of k* (Peters & Schaal 2008; theory.md §7).", rows)


def _ppo_vs_trpo(out, quiet, budget):
    import dataclasses
    import shutil

    from pglab.agents import agent_config
    from pglab.results import plot_learning_curves
    from pglab.training import train
    from pglab.training.spec import OnPolicyLoopConfig, RunSpec, run_dirs

    b = budget
    loop = OnPolicyLoopConfig(steps=b.onpolicy_steps, eval_every=b.onpolicy_eval_every,
                              eval_episodes=3)
    # PPO with rl-baselines3-zoo's CartPole settings; TRPO with its defaults.
    configs = {"ppo": dict(n_envs=8, n_steps=32, minibatch_size=256, gae_lambda=0.8,
                           gamma=0.98, epochs=20, lr=1e-3), "trpo": dict(n_steps=512)}
    groups, rows = {}, []
    for algo, changes in configs.items():
        cfg = dataclasses.replace(agent_config(algo), **changes)
        spec = RunSpec(algo, "CartPole-v1", DEEP_SEEDS, out / "runs" / algo, cfg, loop)
        shutil.rmtree(spec.out, ignore_errors=True)
        t0 = time.perf_counter()
        train(spec, quiet=quiet)
        groups[algo] = run_dirs(spec)
        rows.append(_deep_row(algo, groups, time.perf_counter() - t0))
    plot_learning_curves(groups, out / "ppo_vs_trpo.png",
                         title=f"CartPole-v1, {len(DEEP_SEEDS)} seeds (band: ± ½ std)")
    return ("ppo_vs_trpo", "On-policy agents: PPO vs TRPO on CartPole-v1",
            f"PPO (clipped surrogate; rl-zoo's CartPole settings: 8 envs × 32 steps, 20 epochs) "
            f"against TRPO (δ = 0.01, 10 CG iterations, backtracking line search; 512-step "
            f"rollouts); {b.onpolicy_steps} env steps, evaluation every "
            f"{b.onpolicy_eval_every} steps over 3 deterministic episodes, seeds "
            f"{', '.join(map(str, DEEP_SEEDS))} trained together. 500 is the maximum return. "
            f"Final return: the last evaluation, mean ± std over the seeds (each seed's in "
            f"'per seed'); wall s: both seeds' training, compilation included.", rows)


def _bandit(out, quiet, budget):
    from pglab.bandit_study import bandit_study, plot_bandit

    with status("continuous bandit: Langevin actor vs action noise", quiet):
        study = bandit_study(seeds=budget.bandit_seeds, steps=budget.bandit_steps)
    plot_bandit(study, out / "bandit.png")
    cfg = study["config"]
    rows = [{"strategy": name, "seeds": len(study["seeds"]),
             "reached global max": float(res["hit_rate"]),
             "mean final action": float(res["final_action"].mean())}
            for name, res in study["results"].items()]
    return ("bandit", "The TD3-ALD paper's continuous bandit: Langevin actor vs action noise",
            f"r(a) has a broad local maximum at −0.5 and a narrow global one at "
            f"{study['a_star']:.3f}; the actor a = θ starts at θ₀ = {cfg['theta0']} and follows "
            f"the gradient of a learned critic. Action noise (σ = {cfg['sigma']}) perturbs the "
            f"collected action and an RMSProp actor settles on the local maximum; the "
            f"preconditioned Langevin actor (β = {cfg['beta']}, annealed t^(−{cfg['anneal_r']})) "
            f"collects with the unperturbed action and explores through its own update. "
            f"{cfg['steps']} steps, {len(study['seeds'])} seeds.", rows)


SECTIONS = (_compare, _exact_vs_sampled, _two_state, _lqr, _nac_lqr, _hard, _bandit,
            _td3_vs_td3_ald, _ppo_vs_trpo)


def main(cfg: Demo) -> int:
    out = cfg.out
    out.mkdir(parents=True, exist_ok=True)
    console = Console(stderr=True)
    sections, timings = [], {}
    for section in SECTIONS:
        t0 = time.perf_counter()
        stem, title, text, rows = section(out, cfg.quiet, cfg.budget)
        write_csv(rows, out / f"{stem}.csv")
        timings[stem] = time.perf_counter() - t0
        sections.append((title, text, f"{stem}.png", rows))
        if not cfg.quiet:
            console.print(f"[bold]demo[/]: {title} ({timings[stem]:.0f} s)")

    command = f"pglab demo --out {out}" + (" --quick" if cfg.quick else "")
    lines = ["# pglab demo", "",
             f"Made by `{command}` in {sum(timings.values()):.0f} s "
             f"({', '.join(f'{k} {v:.0f} s' for k, v in timings.items())}).", ""]
    if cfg.quick:
        lines += ["The quick budget: a check that every section runs, not the demo's "
                  "results (run `pglab demo` for those).", ""]
    for title, text, png, table in sections:
        lines += [f"## {title}", "", text, "", f"![{title}]({png})", "", _md_table(table), ""]
    atomic_write(out / "report.md", "\n".join(lines))
    atomic_write(out / "timings.json", json.dumps(timings, indent=2))
    Console().print(f"demo written to {out}/ (report.md, {len(sections)} plots)")
    return 0
