"""`pglab demo`: the main job on its embedded default.

It runs the theory experiments and a short deep-RL comparison at a scale that finishes in a
few minutes on 2 cores and writes their plots, tables (CSV) and a short `report.md` under
the output directory.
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
class Demo:
    """Run the demo: exact methods vs their bounds, vanilla vs natural gradients on the
    two-state problem and the LQR, eNAC vs REINFORCE on the LQR, Li et al.'s hard instance,
    the continuous bandit, TD3 vs TD3-ALD on Pendulum and PPO vs TRPO on CartPole; plots
    and report.md."""

    out: Path = Path("demo-output")
    """output directory for plots, tables and report.md"""
    quiet: bool = False
    """no progress display"""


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

def _compare(out, quiet):
    from pglab.theory.experiments import build_mdp, compare
    from pglab.theory.plots import plot_compare

    mdp = build_mdp("random", 10, 3, 0.9, seed=0)
    with progress_bar("compare", quiet) as update:
        res = compare(mdp, iters=20_000, eps=1e-2, progress=update)
    res["mdp"]["name"] = "random"
    plot_compare(res, out / "compare.png")
    return ("compare", "Exact methods and their bounds",
            "Random MDP (|S| = 10, |A| = 3, γ = 0.9, seed 0), each method at the step size its "
            "theory prescribes (entropy-npg with Cen et al.'s τ = (1−γ)ε/(4 log|A|)); dashed "
            "lines are the theorems' bounds; the table's bound column is the theorem's "
            "iteration count for ε = 0.01.", res["table"])


def _exact_vs_sampled(out, quiet):
    from pglab.theory.experiments import build_mdp, exact_vs_sampled
    from pglab.theory.plots import plot_exact_vs_sampled

    with status("exact vs Monte Carlo gradients", quiet):
        res = exact_vs_sampled(build_mdp("random", 10, 3, 0.9, seed=0), iters=2000)
    plot_exact_vs_sampled(res, out / "exact_vs_sampled.png")
    return ("exact_vs_sampled", "Exact vs Monte Carlo gradients",
            "The same MDP: softmax PG with exact gradients against REINFORCE (reward-to-go, "
            "per-state baseline), both at η = 0.1, and closed-form NPG against NPG with the "
            "Fisher estimated from the same rollouts, both at η = 0.01 (at 0.1 the noisy "
            "natural step collapses rarely sampled actions); 16 episodes of 100 steps per "
            "iteration, 3 seeds (band: range).", res["table"])


def _two_state(out, quiet):
    from pglab.theory import paths

    with status("two-state problem", quiet):
        res = paths.two_state_comparison((0.01, 0.1, 1.0), 100_000, mu="rho")
    paths.plot_two_state(res, out / "two_state.png")
    return ("two_state", "Vanilla vs natural gradient: the two-state problem",
            "Stay/switch MDP, γ = 0.99, ρ = δ_{s1}, from π(stay|s1) = π(switch|s2) = 0.95. "
            "Softmax PG collapses onto the plateau; NPG is done in a few steps.",
            paths.table_rows(res))


def _lqr(out, quiet):
    from pglab.theory import lqr

    res = lqr.lqr_comparison(lqr.ScalarLQR(), -0.2, 1.0, 0.05)
    lqr.plot_lqr(res, out / "lqr.png")
    return ("lqr", "Vanilla vs natural gradient: the scalar LQR",
            f"x' = x + u, r = −x² − 0.1u², γ = 0.9, policy N(u | kx, σ²), fixed-length steps "
            f"of 0.05 from (k, σ) = (−0.2, 1). Optimal gain k* = {res.k_star:.5g}.",
            lqr.table_rows(res))


def _hard(out, quiet):
    from pglab.theory import hard

    with status("hard instance", quiet) as say:
        rows = hard.hard_study((6, 8, 10), progress=say)
    hard.plot_hard(rows, out / "hard.png")
    return ("hard", "Softmax PG can take exponential time (Li et al.)",
            "Iterations of softmax PG (η = 0.99(1−γ)²/5, from the gradient flow) and NPG "
            "(η = 1) until the mean gap over all states is ≤ 0.07, in the pre-asymptotic "
            "regime and at |S| ≈ 50(1−γ)⁻⁶.", hard.table_rows(rows))


DEEP_STEPS, DEEP_SEEDS = 5_000, (0, 1)
ONPOLICY_STEPS = 15_000


def _td3_vs_td3_ald(out, quiet):
    import dataclasses
    import shutil

    from pglab.agents import agent_config
    from pglab.results import learning_curve, plot_learning_curves
    from pglab.training.offpolicy import train
    from pglab.training.spec import LoopConfig, RunSpec, run_dirs

    loop = LoopConfig(steps=DEEP_STEPS, learning_starts=1_000, eval_every=1_000,
                      eval_episodes=3, log_every=1_000)
    groups, rows = {}, []
    for algo in ("td3", "td3-ald"):
        cfg = dataclasses.replace(agent_config(algo), actor_hidden=(64, 64),
                                  critic_hidden=(64, 64))
        spec = RunSpec(algo, "Pendulum-v1", DEEP_SEEDS, out / "runs" / algo, cfg, loop)
        shutil.rmtree(spec.out, ignore_errors=True)  # the demo shows today's code, always
        train(spec, quiet=quiet)
        groups[algo] = run_dirs(spec)
        steps, mean, std = learning_curve(groups[algo])
        rows.append({"agent": algo, "actor optimiser": cfg.actor_optimizer,
                     "exploration": cfg.exploration, "final return": float(mean[-1]),
                     "± std": float(std[-1]), "best mean return": float(mean.max())})
    plot_learning_curves(groups, out / "td3_vs_td3_ald.png",
                         title=f"Pendulum-v1, {len(DEEP_SEEDS)} seeds (band: ± ½ std)")
    return ("td3_vs_td3_ald", "Deep agents: TD3 vs TD3-ALD on Pendulum-v1",
            f"TD3 (Adam actor, Gaussian action noise σ = 0.1) against TD3-ALD (the same TD3 "
            f"with the annealed RMSProp-preconditioned Langevin actor, β = 1e-4, r = 0.25, "
            f"no action noise); (64, 64) networks, {DEEP_STEPS} env steps after 1000 random "
            f"ones, evaluation every 1000 steps over 3 noiseless episodes, seeds "
            f"{', '.join(map(str, DEEP_SEEDS))} trained together by one vmapped update. Run "
            f"directories are under runs/.", rows)


def _nac_lqr(out, quiet):
    from pglab.agents.nac import nac_vs_reinforce, plot_nac_vs_reinforce

    with status("eNAC vs REINFORCE on the scalar LQR", quiet):
        result = nac_vs_reinforce()
    plot_nac_vs_reinforce(result, out / "nac_lqr.png")
    rows = [{"method": name, "steps": len(run.k) - 1, "final k": float(run.k[-1]),
             "final σ": float(run.sigma[-1]), "k*": float(result.k_star)}
            for name, run in (("eNAC", result.nac), ("REINFORCE", result.reinforce))]
    return ("nac_lqr", "Episodic natural actor-critic vs REINFORCE on the scalar LQR",
            "Sampled gradients (100 episodes of 50 steps per iteration) with fixed-length steps "
            "in (k, σ) from (−0.2, 1): eNAC's compatible critic recovers the natural gradient "
            "and reaches the optimal gain k* while σ is still large; REINFORCE shrinks σ first "
            "and stops short of k* (Peters & Schaal 2008; theory.md §7).", rows)


def _ppo_vs_trpo(out, quiet):
    import dataclasses
    import shutil

    from pglab.agents import agent_config
    from pglab.results import learning_curve, plot_learning_curves
    from pglab.training import train
    from pglab.training.spec import OnPolicyLoopConfig, RunSpec, run_dirs

    loop = OnPolicyLoopConfig(steps=ONPOLICY_STEPS, eval_every=5_000, eval_episodes=3)
    # PPO with rl-baselines3-zoo's CartPole settings; TRPO with its defaults.
    configs = {"ppo": dict(n_envs=8, n_steps=32, minibatch_size=256, gae_lambda=0.8,
                           gamma=0.98, epochs=20, lr=1e-3), "trpo": dict(n_steps=512)}
    groups, rows = {}, []
    for algo, changes in configs.items():
        cfg = dataclasses.replace(agent_config(algo), **changes)
        spec = RunSpec(algo, "CartPole-v1", DEEP_SEEDS, out / "runs" / algo, cfg, loop)
        shutil.rmtree(spec.out, ignore_errors=True)
        train(spec, quiet=quiet)
        groups[algo] = run_dirs(spec)
        steps, mean, std = learning_curve(groups[algo])
        rows.append({"agent": algo, "final return": float(mean[-1]), "± std": float(std[-1]),
                     "best mean return": float(mean.max())})
    plot_learning_curves(groups, out / "ppo_vs_trpo.png",
                         title=f"CartPole-v1, {len(DEEP_SEEDS)} seeds (band: ± ½ std)")
    return ("ppo_vs_trpo", "On-policy agents: PPO vs TRPO on CartPole-v1",
            f"PPO (clipped surrogate; rl-zoo's CartPole settings: 8 envs × 32 steps, 20 epochs) "
            f"against TRPO (δ = 0.01, 10 CG iterations, backtracking line search; 512-step "
            f"rollouts); {ONPOLICY_STEPS} env steps, evaluation every 5000 steps over 3 "
            f"deterministic episodes, seeds {', '.join(map(str, DEEP_SEEDS))} trained together. "
            f"500 is the maximum return.", rows)


def _bandit(out, quiet):
    from pglab.bandit_study import bandit_study, plot_bandit

    with status("continuous bandit: Langevin actor vs action noise", quiet):
        study = bandit_study(seeds=20)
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
            f"{cfg['steps']} steps, 20 seeds.", rows)


SECTIONS = (_compare, _exact_vs_sampled, _two_state, _lqr, _nac_lqr, _hard, _bandit,
            _td3_vs_td3_ald, _ppo_vs_trpo)


def main(cfg: Demo) -> int:
    out = cfg.out
    out.mkdir(parents=True, exist_ok=True)
    console = Console(stderr=True)
    sections, timings = [], {}
    for section in SECTIONS:
        t0 = time.perf_counter()
        stem, title, text, rows = section(out, cfg.quiet)
        write_csv(rows, out / f"{stem}.csv")
        timings[stem] = time.perf_counter() - t0
        sections.append((title, text, f"{stem}.png", rows))
        if not cfg.quiet:
            console.print(f"[bold]demo[/]: {title} ({timings[stem]:.0f} s)")

    lines = ["# pglab demo", "",
             f"Made by `pglab demo --out {out}` in {sum(timings.values()):.0f} s "
             f"({', '.join(f'{k} {v:.0f} s' for k, v in timings.items())}).", ""]
    for title, text, png, table in sections:
        lines += [f"## {title}", "", text, "", f"![{title}]({png})", "", _md_table(table), ""]
    atomic_write(out / "report.md", "\n".join(lines))
    atomic_write(out / "timings.json", json.dumps(timings, indent=2))
    Console().print(f"demo written to {out}/ (report.md, {len(sections)} plots)")
    return 0
