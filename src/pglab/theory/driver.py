"""The driver: run a method for T iterations or until the gap V*(ρ) − V^{π_t}(ρ) ≤ ε.

`run` is one `lax.while_loop` compiled once per (method, T); everything else — the MDP, the
hyperparameters, the starting state, ε — is traced, so `jax.vmap` over step sizes, seeds or
MDPs of one shape reuses the same compiled program. Records are written into buffers of
length T+1; entries after the stop are NaN.
"""

from __future__ import annotations

from functools import lru_cache, partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pglab.theory.evaluation import optimal, soft_optimal, softmax_policy
from pglab.theory.methods import Hyper, Method, hyper, make_method
from pglab.theory.mdp import FiniteMDP
from pglab.theory.precision import float64


class Trace(NamedTuple):
    """What a run records. values[t] = V^{π_t}(ρ) for t = 0..iterations; gaps = V*(ρ) − values;
    objectives[t] = the regularised objective (soft value V_τ(ρ) for entropy-npg, L_λ(θ) on μ
    for log-barrier-pg, V(ρ) otherwise); iterations = updates made; state = the final state."""

    values: Any
    gaps: Any
    objectives: Any
    iterations: Any
    optimal_value: Any
    state: Any


def _run(method: Method, iters: int, mdp: FiniteMDP, hp: Hyper, state, eps):
    vstar = mdp.rho @ optimal(mdp)[0]
    dtype = mdp.P.dtype
    nan = jnp.full(iters + 1, jnp.nan, dtype)

    def cond(c):
        t, done = c[0], c[1]
        return (t <= iters) & ~done

    def body(c):
        t, _, st, vals, objs = c
        new, info = method.step(st, mdp, hp)
        vals = vals.at[t].set(info["value"])
        objs = objs.at[t].set(info["objective"])
        done = vstar - info["value"] <= eps
        # π_t reached ε: keep π_t as the final state (its update is discarded).
        st = jax.tree.map(lambda a, b: jnp.where(done | (t == iters), a, b), st, new)
        return t + 1, done, st, vals, objs

    t, _, st, vals, objs = jax.lax.while_loop(cond, body, (0, False, state, nan, nan))
    return Trace(vals, vstar - vals, objs, t - 1, vstar, st)


@lru_cache(maxsize=None)
def compiled_run(method_name: str, iters: int, **method_options):
    """The jitted `run(mdp, hp, state, eps) -> Trace` for one method and T; cached so repeated
    calls (tests, sweeps) compile once. vmap it for sweeps (inside `float64_scope()`)."""
    method = make_method(method_name, **method_options)
    return float64(jax.jit(partial(_run, method, iters)))


@float64
def run(method_name: str, mdp: FiniteMDP, iters: int, step_size=1.0, tau=0.1, lam=0.01,
        mu=None, eps=None, seed: int = 0, init_theta=None, **method_options) -> Trace:
    """Run `method_name` on `mdp` for at most `iters` updates (stop early once gap ≤ eps).

    Args:
        init_theta: starting logits [S, A] for the softmax methods (default zeros = uniform);
            for pga/cpi the starting policy is softmax(init_theta).
        seed: seeds the sampled methods.
    """
    method = make_method(method_name, **method_options)
    hp = hyper(mdp, step_size, tau, lam, mu)
    state = initial_state(method, mdp, hp, seed, init_theta)
    eps_v = jnp.asarray(-jnp.inf if eps is None else eps, mdp.P.dtype)
    return compiled_run(method_name, int(iters), **method_options)(mdp, hp, state, eps_v)


@float64
def initial_state(method: Method, mdp: FiniteMDP, hp: Hyper, seed: int = 0, init_theta=None):
    state = method.init(mdp, hp, jax.random.key(seed))
    if init_theta is not None:
        theta = jnp.asarray(init_theta, mdp.P.dtype)
        if theta.shape != mdp.r.shape:
            raise ValueError(f"init_theta must have shape {mdp.r.shape}, got {theta.shape}")
        if "theta" in state:
            state = {**state, "theta": theta}
        elif "pi" in state:
            state = {**state, "pi": softmax_policy(theta, mdp)}
    return state


def iterations_to_eps(gaps, eps) -> int | None:
    """First t with gap_t ≤ eps, or None."""
    g = np.asarray(gaps)
    hit = np.flatnonzero(np.nan_to_num(g, nan=np.inf) <= eps)
    return int(hit[0]) if hit.size else None


@float64
def soft_optimal_value(mdp: FiniteMDP, tau) -> float:
    return float(mdp.rho @ soft_optimal(mdp, tau)[0])


@float64
def run_chunked(method_name: str, mdp: FiniteMDP, iters: int, chunk: int = 10_000,
                step_size=1.0, tau=0.1, lam=0.01, mu=None, eps=None, seed: int = 0,
                init_theta=None, progress=None, **method_options) -> Trace:
    """`run` in compiled chunks of `chunk` updates, calling `progress(done, total)` between
    them. The numbers equal one long `run` (the state, keys included, carries over); at most
    two programs are compiled (the chunk and the remainder)."""
    method = make_method(method_name, **method_options)
    hp = hyper(mdp, step_size, tau, lam, mu)
    state = initial_state(method, mdp, hp, seed, init_theta)
    eps_v = jnp.asarray(-jnp.inf if eps is None else eps, mdp.P.dtype)
    iters = int(iters)
    vals, objs, done, vstar = [], [], 0, None
    while True:
        k = min(max(int(chunk), 1), iters - done)  # k = 0 only when iters = 0
        tr = compiled_run(method_name, k, **method_options)(mdp, hp, state, eps_v)
        n = int(tr.iterations)
        first = 0 if done == 0 else 1  # a chunk's first record repeats the previous last one
        vals.append(np.asarray(tr.values[first:n + 1]))
        objs.append(np.asarray(tr.objectives[first:n + 1]))
        vstar, state = float(tr.optimal_value), tr.state
        done += n
        if progress is not None:
            progress(done, iters)
        if n < k or done >= iters:
            break
    pad = np.full(iters + 1 - (done + 1), np.nan)
    values = np.concatenate(vals + [pad])
    objectives = np.concatenate(objs + [pad])
    return Trace(values, vstar - values, objectives, done, vstar, state)


@lru_cache(maxsize=None)
def _compiled_sweep(method_name: str, iters: int, batch: str, **method_options):
    method = make_method(method_name, **method_options)
    one = partial(_run, method, iters)
    if batch == "vmap":
        return jax.jit(jax.vmap(one, in_axes=(None, 0, 0, None)))
    # lax.map: one program, the runs one after another; each stops at its own ε.
    return jax.jit(lambda mdp, hps, states, eps: jax.lax.map(
        lambda x: one(mdp, x[0], x[1], eps), (hps, states)))


@float64
def run_sweep(method_name: str, mdp: FiniteMDP, iters: int, step_sizes, tau=0.1, lam=0.01,
              mu=None, eps=None, seeds=None, init_theta=None, batch: str = "auto",
              **method_options) -> Trace:
    """One compiled program running a run per step size (and per seed, for sampled methods).

    Every field of the returned `Trace` gains a leading axis of len(step_sizes); `seeds`
    (default 0, 1, 2, ...) pairs with the step sizes. Equal to separate `run` calls.
    `batch` is "vmap" (runs side by side), "map" (`lax.map`, one after another) or "auto":
    map on the CPU, where a batched LU runs its matrices sequentially anyway and a vmapped
    while_loop keeps every run going until the slowest stops (benchmarks/RESULTS.md:
    ≈ 30% faster), vmap on accelerators (unmeasured here).
    """
    if batch == "auto":
        batch = "map" if jax.default_backend() == "cpu" else "vmap"
    if batch not in ("map", "vmap"):
        raise ValueError(f"batch is {batch!r}, must be 'auto', 'map' or 'vmap'")
    etas = np.atleast_1d(np.asarray(step_sizes, dtype=np.float64))
    seeds = np.arange(etas.size) if seeds is None else np.atleast_1d(np.asarray(seeds))
    if seeds.shape != etas.shape:
        raise ValueError(f"seeds must pair with step_sizes: got {seeds.size} seeds for "
                         f"{etas.size} step sizes")
    method = make_method(method_name, **method_options)
    hps = jax.vmap(lambda e: hyper(mdp, e, tau, lam, mu))(jnp.asarray(etas))
    states = [initial_state(method, mdp, hyper(mdp, 1.0, tau, lam, mu), int(s), init_theta)
              for s in seeds]
    states = jax.tree.map(lambda *x: jnp.stack(x), *states)
    eps_v = jnp.asarray(-jnp.inf if eps is None else eps, mdp.P.dtype)
    return _compiled_sweep(method_name, int(iters), batch, **method_options)(mdp, hps, states,
                                                                             eps_v)


def trajectory_fn(method_name: str, iters: int, **method_options):
    """The pure `(mdp, hp, state) -> (states, infos)` recording every iterate: states[t] is the
    state after t updates and infos[t] the step's record of π_t, for t = 0..iters (the
    update made at t = iters is computed and dropped, as in `run`). vmap/jit it freely."""
    method = make_method(method_name, **method_options)

    def trajectory(mdp, hp, state):
        def body(st, _):
            new, info = method.step(st, mdp, hp)
            return new, (st, info)

        _, (states, infos) = jax.lax.scan(body, state, None, length=iters + 1)
        return states, infos

    return float64(trajectory)


@lru_cache(maxsize=None)
def compiled_trajectory(method_name: str, iters: int, **method_options):
    return float64(jax.jit(trajectory_fn(method_name, iters, **method_options)))


@float64
def trajectory(method_name: str, mdp: FiniteMDP, iters: int, step_size=1.0, tau=0.1, lam=0.01,
               mu=None, seed: int = 0, init_theta=None, **method_options):
    """Every iterate of a run (see `trajectory_fn`); memory grows with iters × |state|."""
    method = make_method(method_name, **method_options)
    hp = hyper(mdp, step_size, tau, lam, mu)
    state = initial_state(method, mdp, hp, seed, init_theta)
    return compiled_trajectory(method_name, int(iters), **method_options)(mdp, hp, state)
