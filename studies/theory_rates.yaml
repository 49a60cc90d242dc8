# Convergence rates of the exact policy-gradient methods against their theorems.
#
# Every method of pglab's exact lab runs with exact gradients on random MDPs (Dirichlet(1)
# transitions, Unif[0,1] rewards, ρ = μ uniform, |A| = 3) of several sizes and discounts,
# over a few step sizes, until its gap V*(ρ) − V^{π_t}(ρ) drops to ε or T updates pass.
# The report draws gap vs iteration (log-log), iterations-to-ε vs 1/(1−γ) and vs |S| with
# each theorem's iterations-to-ε dashed beside the measurement, checks every run a theorem
# covers against it (Agarwal et al. 2021 Thm 4.1, Cor 5.3, Thm 5.3; Mei et al. 2020 Thm 4;
# Cen et al. 2022 Thm 1; Kakade & Langford 2002 Thm 4.4 + 6.2), and fits the measured and
# the bounds' exponents. "default" is the step each theorem prescribes for the cell's MDP
# (PGA (1−γ)³/(2γ|A|), softmax PG (1−γ)³/8, log-barrier 1/β_λ, entropy-NPG (1−γ)/(2τ));
# the fixed steps show how far the practice outruns it.
#
#   pglab sweep studies/theory_rates.yaml               # ≈ 3 min on a 2-core CPU
#   pglab sweep studies/theory_rates.yaml --scale 0.2   # ≈ 30 s: T = 2000, ends of each list
#   pglab report sweeps/theory_rates                    # (sweeps/theory_rates-scale0.2)
#
# Format: pglab/theory/study.py's docstring. tau/lam "auto" are Cen's τ = (1−γ)ε/(4 log|A|)
# and Agarwal's λ = ε(1−γ)/(2D_∞): the settings under which those theorems bound the
# unregularised gap measured here.
kind: theory
name: theory_rates
iterations: 10000
eps: 1.0e-3
mdp: {family: random, actions: 3}
states: [5, 10, 20, 40]
gammas: [0.8, 0.9, 0.95, 0.99]
seeds: [0, 1, 2]
methods:
  pga: {step_size: [default, 0.01, 0.1, 1.0]}
  softmax-pg: {step_size: [default, 1.0, 10.0, 100.0]}
  log-barrier-pg: {step_size: [default, 1.0, 10.0, 100.0], lam: auto}
  npg: {step_size: [0.1, 1.0, 10.0]}
  entropy-npg: {step_size: [0.1, 1.0, 10.0, default], tau: auto}
  cpi: {}
