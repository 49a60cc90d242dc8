"""`pglab theory ...` commands: configs (tyro dataclasses; field docstrings are `--help`) and
thin handlers over `pglab.theory.experiments` and friends."""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from rich.console import Console
from rich.table import Table

from pglab.io import write_csv
from pglab.progress import progress_bar
from pglab.theory.precision import float64

Algo = Literal["pga", "softmax-pg", "log-barrier-pg", "npg", "entropy-npg", "cpi",
               "policy-iteration", "value-iteration", "reinforce", "sample-npg"]


@dataclass(frozen=True)
class MDPOptions:
    mdp: str = "random"
    """random, bandit, two-state, chain, hard, or PATH.npz (arrays P, r, gamma, rho[, mask])"""
    states: int | None = None
    """|S|: default 10 for random and chain; for hard, the number of unlumped states
    (default the theorem's regime 50(1−γ)⁻⁶)"""
    actions: int = 3
    """|A| for random; the number of arms for bandit"""
    gamma: float = 0.9
    """discount γ in [0, 1) (ignored by hard, whose γ = 1 − 0.189/chain-length)"""
    seed: int = 0
    """seed of the random MDP / bandit rewards and of the sampled methods"""
    chain_length: int = 6
    """hard only: chain length H of the Li et al. instance. Its MDP is exactly lumped (one
    state per class of identical states, ρ = class sizes/|S|); softmax-pg on it follows the
    lumped MDP's own gradient, not Li et al.'s per-state dynamics (see `pglab theory hard`)"""

    def build(self):
        from pglab.theory.experiments import build_mdp

        if (self.states is not None and self.states < 1) or self.actions < 1:
            raise ValueError(f"--states and --actions must be >= 1, got {self.states}, "
                             f"{self.actions}")
        try:
            return build_mdp(self.mdp, self.states, self.actions, self.gamma, self.seed,
                             self.chain_length)
        except ValueError as e:
            if self.mdp != "hard":
                raise
            raise ValueError(f"--mdp hard with --states {self.states} and --chain-length "
                             f"{self.chain_length}: {e}") from None


@dataclass(frozen=True)
class TheoryRun(MDPOptions):
    """Run one tabular method on a finite MDP and report V^{π_t}(ρ), the gap and iterations to ε."""

    algo: Algo = "npg"
    """method to run"""
    step_size: float | None = None
    """step size η (default: the one the method's theory prescribes)"""
    tau: float = 0.1
    """entropy temperature τ > 0 (entropy-npg)"""
    lam: float = 0.01
    """log-barrier strength λ > 0 (log-barrier-pg)"""
    iters: int = 1000
    """maximum number of iterations T"""
    eps: float | None = None
    """stop as soon as V*(ρ) − V^{π_t}(ρ) ≤ eps"""
    episodes: int = 16
    """Monte Carlo episodes per iteration (reinforce, sample-npg)"""
    horizon: int = 100
    """episode length (reinforce, sample-npg)"""
    json: bool = False
    """print one JSON object (algo, iterations, values, optimal_value, final_gap, ...)"""
    plot: Path | None = None
    """write a PNG of the gap (log-log) and value over iterations"""
    quiet: bool = False
    """no progress bar"""


@float64
def theory_run(cfg: TheoryRun) -> int:
    from pglab.theory.experiments import run_method

    mdp = cfg.build()
    with progress_bar(f"{cfg.algo}", cfg.quiet) as update:
        rec = run_method(mdp, cfg.algo, cfg.iters, cfg.step_size, cfg.tau, cfg.lam, cfg.eps,
                         cfg.seed, progress=update, episodes=cfg.episodes,
                         horizon=cfg.horizon)
    rec["mdp"]["name"] = cfg.mdp
    if cfg.plot is not None:
        from pglab.theory.plots import plot_run

        plot_run(rec, cfg.plot)
    if cfg.json:
        sys.stdout.write(json.dumps(rec) + "\n")
        return 0
    c = Console()
    c.print(f"[bold]{cfg.algo}[/] on {cfg.mdp} (|S|={mdp.num_states}, |A|={mdp.num_actions}, "
            f"γ={float(mdp.gamma):g}), η = {rec['step_size']:.4g}")
    c.print(f"  iterations       {rec['iterations']}")
    c.print(f"  V*(ρ)            {rec['optimal_value']:.10g}")
    c.print(f"  V^π_T(ρ)         {rec['values'][-1]:.10g}")
    c.print(f"  final gap        {rec['final_gap']:.4g}")
    if cfg.eps is not None:
        c.print(f"  iterations to ε  {rec['iterations_to_eps']}")
    if "soft_values" in rec:
        c.print(f"  soft gap         {rec['soft_optimal_value'] - rec['soft_values'][-1]:.4g}")
    if cfg.plot is not None:
        c.print(f"  plot             {cfg.plot}")
    return 0


@dataclass(frozen=True)
class TheoryCompare(MDPOptions):
    """All exact methods on one MDP: gap vs iteration with each theoretical bound, and a table
    of iterations to ε."""

    iters: int = 10_000
    """iterations T per method"""
    eps: float = 1e-2
    """target gap ε for the table"""
    tau: float = 0.01
    """entropy temperature τ of entropy-npg (its curve is the soft gap V*_τ − V_τ)"""
    plot: Path = Path("theory-compare.png")
    """where to write the log-log plot"""
    json: bool = False
    """print the table as JSON instead of a rich table"""
    quiet: bool = False
    """no progress bar"""


@float64
def theory_compare(cfg: TheoryCompare) -> int:
    from pglab.theory.experiments import compare
    from pglab.theory.plots import plot_compare

    mdp = cfg.build()
    with progress_bar("compare", cfg.quiet) as update:
        result = compare(mdp, cfg.iters, cfg.eps, tau=cfg.tau, progress=update)
    result["mdp"]["name"] = cfg.mdp
    plot_compare(result, cfg.plot)
    rows = result["table"]
    if cfg.json:
        sys.stdout.write(json.dumps({"mdp": result["mdp"], "eps": cfg.eps, "table": rows,
                                     "plot": str(cfg.plot)}) + "\n")
        return 0
    print_table(f"Iterations to gap ≤ {cfg.eps:g} (T = {cfg.iters})", rows)
    Console().print(f"plot: {cfg.plot}")
    return 0


def print_table(title: str, rows: list[dict]) -> None:
    if not rows:
        return
    t = Table(title=title)
    for k in rows[0]:
        t.add_column(k)
    for r in rows:
        t.add_row(*[_fmt(v) for v in r.values()])
    console = Console()
    if not console.is_terminal:  # piped output: don't squeeze columns into 80 characters
        console = Console(width=200)
    console.print(t)


def _fmt(v) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


@dataclass(frozen=True)
class TheoryHard:
    """Li et al.'s hard instance: iterations of softmax PG (gradient flow, checked against
    discrete PG) vs NPG as the chain length and |S| grow, in the pre-asymptotic regime and
    the theorem's regime |S| ≈ 50(1−γ)⁻⁶."""

    chain_lengths: tuple[int, ...] = (6, 8, 10)
    """chain lengths H to study (γ = 1 − 0.189/H)"""
    plot: Path = Path("theory-hard.png")
    """where to write the plot"""
    table: Path | None = None
    """also write the table as CSV here"""
    json: bool = False
    """print the rows as JSON"""
    quiet: bool = False
    """no progress display"""


@dataclass(frozen=True)
class TheoryLQR:
    """Scalar LQR x' = Ax + Bu with policy N(u | kx, σ²): vanilla vs natural gradient paths
    in (k, σ) from the closed-form return, gradient and Fisher."""

    A: float = 1.0
    """dynamics coefficient A"""
    B: float = 1.0
    """control coefficient B"""
    Q: float = 1.0
    """state cost Q ≥ 0"""
    R: float = 0.1
    """control cost R > 0"""
    gamma: float = 0.9
    """discount γ in [0, 1)"""
    k0: float = -0.2
    """initial gain k"""
    sigma0: float = 1.0
    """initial exploration standard deviation σ > 0"""
    step_length: float = 0.05
    """length of each normalised gradient step in (k, σ)"""
    plot: Path = Path("theory-lqr.png")
    """where to write the plot"""
    json: bool = False
    """print the paths' endpoints as JSON"""


@dataclass(frozen=True)
class TheoryTwoState:
    """The two-state stay/switch problem: softmax PG stalls on a plateau, NPG does not."""

    step_sizes: tuple[float, ...] = (0.01, 0.1, 1.0)
    """step sizes η to compare"""
    iters: int = 100_000
    """iterations per run"""
    uniform_mu: bool = False
    """optimise V(μ) with μ uniform (Agarwal's assumption) instead of μ = ρ = δ_{s1}"""
    plot: Path = Path("theory-two-state.png")
    """where to write the plot"""
    json: bool = False
    """print the table as JSON"""
    quiet: bool = False
    """no progress display"""


@float64
def theory_hard(cfg: TheoryHard) -> int:
    from pglab.progress import status
    from pglab.theory import hard

    if not cfg.chain_lengths or min(cfg.chain_lengths) < 5:
        raise ValueError(f"--chain-lengths are {list(cfg.chain_lengths)}, each must be >= 5 "
                         "(with the default constants γ = 1 − 0.189/H must exceed 0.96)")
    with status("hard instance", cfg.quiet) as say:
        rows = hard.hard_study(tuple(cfg.chain_lengths), progress=say)
    hard.plot_hard(rows, cfg.plot)
    table = hard.table_rows(rows)
    crossings = hard.crossing_rows(rows)
    checks = hard.validation_rows(rows)
    if cfg.table is not None:
        write_csv(table, cfg.table)
    if cfg.json:
        sys.stdout.write(json.dumps({"rows": rows, "table": table, "crossings": crossings,
                                     "plot": str(cfg.plot)}) + "\n")
        return 0
    print_table("Li et al.'s hard instance: iterations of softmax PG (gradient flow) vs NPG",
                table)
    print_table("Softmax PG crossing times log₁₀ t_s (V(s) ≥ τ_s), primary states s = 3..H",
                crossings)
    print_table("Check: gradient flow vs discrete softmax PG (H = 4 instance)", checks)
    Console().print(f"plot: {cfg.plot}")
    return 0


@float64
def theory_lqr(cfg: TheoryLQR) -> int:
    from pglab.theory import lqr

    system = lqr.ScalarLQR(A=cfg.A, B=cfg.B, Q=cfg.Q, R=cfg.R, gamma=cfg.gamma)
    if not cfg.step_length > 0:
        raise ValueError(f"--step-length is {cfg.step_length}, must be > 0")
    if not cfg.sigma0 > 0:
        raise ValueError(f"--sigma0 is {cfg.sigma0}, must be > 0")
    if not system.stable(cfg.k0):
        lo, hi = system.stable_gains()
        raise ValueError(f"--k0 is {cfg.k0}, which is unstable (γ(A+Bk)² ≥ 1); the stable "
                         f"gains are ({lo:.4g}, {hi:.4g})")
    result = lqr.lqr_comparison(system, cfg.k0, cfg.sigma0, cfg.step_length)
    lqr.plot_lqr(result, cfg.plot)
    rows = lqr.table_rows(result)
    if cfg.json:
        sys.stdout.write(json.dumps({"optimal_gain": result.k_star, "optimal_return":
                                     result.J_star, "rows": rows, "plot": str(cfg.plot)}) + "\n")
        return 0
    print_table("Vanilla vs natural gradient on the scalar LQR", rows)
    Console().print(f"optimal gain k* = {result.k_star:.6g}, J* = {result.J_star:.6g}; "
                    f"plot: {cfg.plot}")
    return 0


@float64
def theory_two_state(cfg: TheoryTwoState) -> int:
    from pglab.progress import status
    from pglab.theory import paths

    with status("two-state: softmax PG and NPG", cfg.quiet):
        result = paths.two_state_comparison(cfg.step_sizes, cfg.iters,
                                            mu="uniform" if cfg.uniform_mu else "rho")
    paths.plot_two_state(result, cfg.plot)
    rows = paths.table_rows(result)
    if cfg.json:
        sys.stdout.write(json.dumps({"optimal_value": result.optimal_value,
                                     "initial_value": result.initial_value, "rows": rows,
                                     "plot": str(cfg.plot)}) + "\n")
        return 0
    print_table(f"Two-state problem: iterations to gap ≤ {result.tol:g}·V*(ρ)", rows)
    Console().print(f"plot: {cfg.plot}")
    return 0


CONFIGS = {"run": TheoryRun, "compare": TheoryCompare, "hard": TheoryHard, "lqr": TheoryLQR,
           "two-state": TheoryTwoState}
HANDLERS = {"run": theory_run, "compare": theory_compare, "hard": theory_hard,
            "lqr": theory_lqr, "two-state": theory_two_state}
