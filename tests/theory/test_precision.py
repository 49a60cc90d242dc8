"""The lab's float64 is scoped to its own calls: in a plain process (JAX's default float32)
its entry points return float64, equal to the same calls made inside `float64_scope()`, and
the deep agents beside it stay float32.

The checks run in a fresh interpreter: the other tests here run inside the scope
(conftest.py), which would hide an entry point that forgot to enter it.
"""

import json
import subprocess
import sys
import textwrap

import numpy as np

from pglab.theory.mdp import random_mdp

PLAIN_PROCESS = textwrap.dedent("""
    import dataclasses, json, tempfile
    from pathlib import Path
    import pglab
    pglab.configure_cpu()
    import jax, jax.numpy as jnp, numpy as np
    import pglab.theory as th
    from pglab.agents import ALGORITHMS
    from pglab.theory import (bounds, driver, experiments, gradients, hard, lqr, methods, paths,
                              study)

    m = th.random_mdp(4, 2, 0.9, seed=1)
    theta = np.random.default_rng(0).normal(size=(4, 2))
    path = Path(tempfile.mkdtemp()) / "m.npz"
    m.save(path)
    hp = methods.hyper(m, 0.5)
    npg = methods.make_method("npg")
    state = driver.initial_state(npg, m, hp)
    small_hard = hard.HardParams(H=4, num_states=100.0, strict=False)
    tiny = study.parse_theory_study(
        "kind: theory\\nname: t\\niterations: 30\\neps: 1.0e-2\\nmdp: {family: random, "
        "actions: 2}\\nstates: [4]\\ngammas: [0.8]\\nseeds: [0]\\nmethods:\\n"
        "  npg: {step_size: [0.5, default]}\\n")

    CALLS = {
        "FiniteMDP": lambda: th.random_mdp(4, 2, 0.9, seed=1),
        "FiniteMDP.load": lambda: th.FiniteMDP.load(path),
        "value": lambda: th.value(th.softmax_policy(theta, m), m),
        "evaluate": lambda: th.evaluate(th.softmax_policy(theta, m), m, tau=0.1),
        "optimal": lambda: th.optimal(m),
        "soft_optimal": lambda: th.soft_optimal(m, 0.1),
        "softmax_gradient": lambda: gradients.softmax_gradient(theta, m, m.rho),
        "fisher_softmax": lambda: gradients.fisher_softmax(theta, m, m.rho),
        "driver.run": lambda: driver.run("softmax-pg", m, 50, step_size=0.5),
        "driver.run sampled": lambda: driver.run("reinforce", m, 5, step_size=0.1, episodes=4,
                                                 horizon=10),
        "run_chunked": lambda: driver.run_chunked("npg", m, 30, chunk=10),
        "run_sweep": lambda: driver.run_sweep("softmax-pg", m, 20, [0.1, 1.0]),
        "trajectory": lambda: driver.trajectory("npg", m, 5),
        "compiled_run": lambda: driver.compiled_run("npg", 10)(m, hp, state, jnp.asarray(-1.0)),
        "Method.step": lambda: npg.step(state, m, hp),
        "bounds.npg_gap_bound": lambda: bounds.npg_gap_bound(m, 1.0, 10),
        "bounds.mismatch_coefficient": lambda: bounds.mismatch_coefficient(m),
        "bounds.entropy_npg_bounds": lambda: bounds.entropy_npg_bounds(m, 0.1, 1.0),
        "hard.npg_iterations": lambda: dataclasses.asdict(hard.npg_iterations(small_hard, 300)),
        "hard.discrete_pg": lambda: dataclasses.asdict(
            hard.discrete_pg_crossing_times(small_hard, 300)),
        "lqr.lqr_return": lambda: lqr.lqr_return(lqr.ScalarLQR(), -0.5, 1.0),
        "lqr.gradient_path": lambda: lqr.gradient_path(lqr.ScalarLQR(), -0.2, 1.0, "natural",
                                                       steps=50),
        "lqr.mc_return": lambda: lqr.mc_return(lqr.ScalarLQR(), -0.5, 1.0, jax.random.key(0),
                                               episodes=100, horizon=20),
        "paths.two_state_comparison": lambda: paths.two_state_comparison((0.1,), iters=200),
        "experiments.run_method": lambda: experiments.run_method(m, "npg", 20),
        "study.run_cell": lambda: [{k: v for k, v in r.items() if k != "wall_s"}
                                   for r in study.run_cell(tiny, study.cells(tiny)[0])[0]],
    }

    def numbers(x):
        leaves = [jax.random.key_data(v) if jnp.issubdtype(getattr(v, "dtype", None),
                                                           jax.dtypes.prng_key) else v
                  for v in jax.tree_util.tree_leaves(x)]
        return [np.asarray(v) for v in leaves
                if not isinstance(v, str) and np.asarray(v).dtype.kind in "fiub"]

    bad = []
    for name, call in CALLS.items():
        plain = numbers(call())
        with th.float64_scope():
            scoped = numbers(call())
        floats = [a.dtype.name for a in plain if a.dtype.kind == "f"]
        if not floats or set(floats) != {"float64"}:
            bad.append(f"{name}: float dtypes {sorted(set(floats))}")
        elif len(plain) != len(scoped) or not all(
                np.array_equal(a, b, equal_nan=True) for a, b in zip(plain, scoped)):
            bad.append(f"{name}: differs from the same call inside float64_scope()")

    # The deep agents in the same process: one TD3 update, float32 throughout.
    entry = ALGORITHMS["td3"]
    cfg = dataclasses.replace(entry.default_config(), actor_hidden=(8, 8),
                              critic_hidden=(8, 8), batch_size=16)
    agent = entry.make(cfg, 3, 2)
    r = np.random.default_rng(0)
    batch = {"obs": r.standard_normal((16, 3)), "action": r.uniform(-1, 1, (16, 2)),
             "reward": r.standard_normal(16), "next_obs": r.standard_normal((16, 3))}
    batch = {k: jnp.asarray(v, jnp.float32) for k, v in batch.items()}
    batch["terminated"] = jnp.asarray(r.random(16) < 0.3)
    new, metrics = agent.update(agent.init(jax.random.key(0)), batch, True)
    leaves = jax.tree_util.tree_leaves((new, metrics))
    td3 = sorted({x.dtype.name for x in leaves if jnp.issubdtype(x.dtype, jnp.floating)})
    print(json.dumps({"bad": bad, "n": len(CALLS), "td3": td3,
                      "default": jnp.asarray(0.1).dtype.name,
                      "x64": jax.config.read("jax_enable_x64"),
                      "value": float(th.value(th.softmax_policy(theta, m), m))}))
""")


def test_entry_points_are_float64_in_a_plain_process_and_the_deep_agents_float32():
    out = subprocess.run([sys.executable, "-c", PLAIN_PROCESS], capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["bad"] == [] and res["n"] >= 24
    # TD3's parameters, optimiser states and metrics are float32, and so is the process
    # default: importing and running the lab flipped nothing.
    assert res["td3"] == ["float32"] and res["default"] == "float32" and res["x64"] is False
    # A value float32 cannot give: V(ρ) of the same policy by a numpy float64 solve.
    m = random_mdp(4, 2, 0.9, seed=1)
    P, r, g, rho = np.asarray(m.P), np.asarray(m.r), float(m.gamma), np.asarray(m.rho)
    theta = np.random.default_rng(0).normal(size=(4, 2))
    pi = np.exp(theta) / np.exp(theta).sum(1, keepdims=True)
    v = np.linalg.solve(np.eye(4) - g * np.einsum("sa,sat->st", pi, P), (pi * r).sum(1))
    assert abs(res["value"] - rho @ v) <= 1e-14 * abs(rho @ v)
