"""Exact softmax PG: pglab's compiled driver vs a straightforward numpy loop, side by side.

Random MDP with |S| = 100, |A| = 4, γ = 0.9. Measured in one process, alternating the two
implementations, each timing the median of `--repeats` runs:

1. single run: T iterations of θ ← θ + η d_ρ π A/(1−γ);
2. a sweep of 64 step sizes: pglab vmaps one compiled program over η; the numpy peer loops
   over η (what a user would write without JAX);
3. the floor: one dense linear solve of size |S| (numpy and jax), since every exact
   iteration needs at least one (pglab's does one LU factorisation and two solves).

Both implementations compute the same iterates; the benchmark checks they agree before timing.

    .venv/bin/python benchmarks/theory_speed.py [--iters 2000] [--repeats 5]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

import pglab
from pglab.theory import float64_scope, random_mdp
from pglab.theory.driver import compiled_run, initial_state
from pglab.theory.methods import hyper, make_method


def numpy_softmax_pg(P, r, gamma, rho, eta, iters, p_pi=None):
    """The peer: a plain numpy loop, one exact iteration at a time. Returns V^{π_t}(ρ).

    `p_pi` forms P_π[s, s'] = Σ_a π(a|s) P(s'|s, a); the default is the einsum a user
    would write first, `blas_p_pi` the batched matmul a user who profiles would switch to.
    """
    p_pi = naive_p_pi if p_pi is None else p_pi
    S, A, _ = P.shape
    theta = np.zeros((S, A))
    eye = np.eye(S)
    values = np.empty(iters + 1)
    for t in range(iters + 1):
        z = theta - theta.max(1, keepdims=True)
        pi = np.exp(z)
        pi /= pi.sum(1, keepdims=True)
        P_pi = p_pi(pi, P)
        r_pi = (pi * r).sum(1)
        M = eye - gamma * P_pi
        v = np.linalg.solve(M, r_pi)
        d = (1 - gamma) * np.linalg.solve(M.T, rho)
        q = r + gamma * P @ v
        a = q - (pi * q).sum(1, keepdims=True)
        values[t] = rho @ v
        if t < iters:
            theta = theta + eta * d[:, None] * pi * a / (1 - gamma)
    return values


def naive_p_pi(pi, P):
    return np.einsum("sa,sat->st", pi, P)


def blas_p_pi(pi, P):
    return np.matmul(pi[:, None, :], P)[:, 0, :]


def median_time(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=100)
    ap.add_argument("--actions", type=int, default=4)
    ap.add_argument("--iters", type=int, default=2000)
    ap.add_argument("--sweep", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()

    mdp = random_mdp(args.states, args.actions, 0.9, seed=0)
    P, r, rho = (np.asarray(x) for x in (mdp.P, mdp.r, mdp.rho))
    gamma = float(mdp.gamma)
    T = args.iters
    # The step sizes Agarwal Thm 5.1 admits, η ≤ (1−γ)³/8, spread over two decades.
    etas = np.geomspace(1e-2, 1.0, args.sweep) * (1 - gamma) ** 3 / 8

    method = make_method("softmax-pg")
    run = compiled_run("softmax-pg", T)
    hp = hyper(mdp, etas[-1])
    state = initial_state(method, mdp, hp)
    eps = jnp.asarray(-jnp.inf)
    sweep = jax.jit(jax.vmap(lambda h: run(mdp, h, state, eps)))
    # The same sweep as a sequential loop inside one program, for comparison with vmap.
    sweep_map = jax.jit(lambda hs: jax.lax.map(lambda h: run(mdp, h, state, eps), hs))
    hps = jax.vmap(lambda e: hyper(mdp, e))(jnp.asarray(etas))

    # Same iterates: the comparison is between implementations of one algorithm.
    ref = numpy_softmax_pg(P, r, gamma, rho, etas[-1], T, blas_p_pi)
    err = np.max(np.abs(ref - np.asarray(run(mdp, hp, state, eps).values)))
    assert err < 1e-9, f"pglab and numpy disagree by {err}"
    assert np.max(np.abs(numpy_softmax_pg(P, r, gamma, rho, etas[0], T, naive_p_pi)
                         - np.asarray(sweep(hps).values)[0])) < 1e-9
    assert np.max(np.abs(np.asarray(sweep(hps).values) - np.asarray(sweep_map(hps).values))) < 1e-12

    subset = etas[:: max(1, args.sweep // 8)]  # numpy sweeps are timed on 8 and scaled
    scale = args.sweep / len(subset)
    cases = {
        ("single", "pglab"): lambda: run(mdp, hp, state, eps).values.block_until_ready(),
        ("single", "numpy (einsum)"): lambda: numpy_softmax_pg(P, r, gamma, rho, etas[-1], T),
        ("single", "numpy (BLAS)"): lambda: numpy_softmax_pg(P, r, gamma, rho, etas[-1], T,
                                                             blas_p_pi),
        ("sweep", "pglab"): lambda: sweep(hps).values.block_until_ready(),
        ("sweep", "pglab (lax.map)"): lambda: sweep_map(hps).values.block_until_ready(),
        ("sweep", "numpy (einsum)"): lambda: [numpy_softmax_pg(P, r, gamma, rho, e, T)
                                              for e in subset],
        ("sweep", "numpy (BLAS)"): lambda: [numpy_softmax_pg(P, r, gamma, rho, e, T, blas_p_pi)
                                            for e in subset],
    }
    times = {k: [] for k in cases}
    for _ in range(args.repeats):  # alternate, so machine noise hits every case alike
        for k, fn in cases.items():
            times[k].append(median_time(fn, 1) * (scale if k[0] == "sweep" and
                                                  not k[1].startswith("pglab") else 1))
    med = {k: statistics.median(v) for k, v in times.items()}

    M = np.eye(args.states) - gamma * blas_p_pi(np.full(r.shape, 1 / args.actions), P)
    b = r.mean(1)
    np_solve = median_time(lambda: [np.linalg.solve(M, b) for _ in range(1000)],
                           args.repeats) / 1000
    # A solve inside a compiled loop has no dispatch cost. The matrix changes every step (as
    # in PG) so XLA cannot hoist the factorisation out of the loop.
    eye = jnp.eye(args.states)
    Mj, bj = jnp.asarray(M), jnp.asarray(b)
    loop = jax.jit(lambda M, b: jax.lax.fori_loop(
        0, 1000, lambda i, x: jnp.linalg.solve(M + 1e-12 * x[0] * eye, b), jnp.zeros_like(b)))
    loop(Mj, bj).block_until_ready()
    j_solve = median_time(lambda: loop(Mj, bj).block_until_ready(), args.repeats) / 1000

    n = T + 1
    print(f"# theory_speed: exact softmax PG, |S|={args.states}, |A|={args.actions}, "
          f"γ={gamma}, T={T}, sweep={args.sweep} step sizes in [0.01, 1]·(1−γ)³/8, "
          f"repeats={args.repeats} (medians)")
    print(f"# {platform.machine()}, {os.cpu_count()} cores, jax {jax.__version__}, "
          f"numpy {np.__version__}; agreement with the peers: max |ΔV| = {err:.1e}")
    print("| case | implementation | time (s) | iterations/s | pglab speed-up |")
    print("|---|---|---|---|---|")
    for case, mult in (("single", 1), ("sweep", args.sweep)):
        base = med[(case, "pglab")]
        for impl in ("pglab", "pglab (lax.map)", "numpy (einsum)", "numpy (BLAS)"):
            if (case, impl) not in med:
                continue
            t = med[(case, impl)]
            label = "single run" if case == "single" else f"sweep of {args.sweep}"
            print(f"| {label} | {impl} | {t:.3f} | {n * mult / t:,.0f} | "
                  f"{t / base:.1f}× |")
    per_it = med[("single", "pglab")] / n
    per_sweep = med[("sweep", "pglab")] / (n * args.sweep)
    print()
    per_map = med[("sweep", "pglab (lax.map)")] / (n * args.sweep)
    print(f"pglab: {per_it * 1e6:.1f} µs per iteration (single), {per_sweep * 1e6:.1f} µs per "
          f"(iteration, step size) in the vmapped sweep, {per_map * 1e6:.1f} µs with lax.map")
    print(f"floor, one dense {args.states}×{args.states} solve: numpy {np_solve * 1e6:.1f} µs, "
          f"jax inside a compiled loop {j_solve * 1e6:.1f} µs")
    print(f"pglab iteration = {per_it / j_solve:.2f} solves (it does one LU factorisation, two "
          f"triangular solves and O(|S|²|A|) products)")


if __name__ == "__main__":
    pglab.configure_cpu()  # as `pglab theory` runs, before JAX starts
    with float64_scope():  # the sweep and the solve floor below are jitted here, in float64
        main()
