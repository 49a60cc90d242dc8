"""Off-policy TD3: pglab's host loop vs Stable-Baselines3's TD3, side by side.

HalfCheetah-v5, actor and critics (64, 64) tanh, batch 100, one update per env step after
a random warm-up (10 000 steps; SB3 `learning_starts=10000`), TD3 defaults otherwise
(policy delay 2, target noise 0.2 clipped at 0.5, τ = 0.005, γ = 0.99, Adam 1e-3 for both,
Gaussian action noise σ = 0.1, replay 1e6). The rate is env steps per second *including
the updates*, over the measured segment only: the `--measure-steps` steps after the
warm-up. Process start, imports, JIT compilation, the warm-up and evaluation are outside it.

Cases, each measurement in its own subprocess (so threads and peak memory are its own),
alternating pglab and SB3 for `--repeats` rounds; the table gives medians:

1. single seed: pglab (1 seed) vs SB3 (1 seed);
2. `--seeds` seeds: pglab's seeds in one process (aggregate = seeds × per-seed rate) vs
   SB3 running the seeds one after another, whose aggregate is its single-seed rate;
3. `--seeds` seeds on two cores: what `pglab train --seeds` does on a machine with two
   allowed CPUs (the worker restricts itself to the first two, like ``taskset -c A,B``):
   the seeds in two per-core groups, one process each (`pglab.training.seed_groups`;
   aggregate = the sum of the groups' rates), vs two SB3 processes started at once, one
   seed each (aggregate = the sum of their rates); the target is ≥ 4× that pair;
4. peak memory (VmHWM, the child's maximum resident set) of every measurement (case 3:
   the largest process).

How each side is timed. pglab: the child first runs a short untimed training with the same
agent config and number of seeds, so the jitted programs are compiled and cached; the timed
run logs a train.csv row every 1000 steps, and the measured time is the difference of the
rows' `wall_time` at the end of the warm-up and at the last step (evaluation at step 0 and
at the end falls outside it). Case 3's group processes start fresh and compile on their
first update, just after the warm-up, so their segment starts at the first train.csv row
after that (one log interval later) and ends at the last step. SB3: a callback records the time when `num_timesteps`
reaches `learning_starts` and at the end of `learn()`; there is no evaluation callback.

SB3 needs torch, which pglab must never depend on, so it runs in its own venv:

    python3.11 -m venv .venv-bench
    .venv-bench/bin/pip install -r benchmarks/requirements-peers.txt
    .venv/bin/python benchmarks/offpolicy_speed.py [--measure-steps 5000] [--repeats 3]

`--quick` (warm-up 1000, 500 measured steps, one repeat) only checks that everything runs.
SB3 runs with torch's default intra-op threads (reported in the header); `--torch-threads 0,1`
measures it both with the default and with one thread, and judges the targets against the
faster. Multi-threaded torch suffers badly when other work shares the cores (on a loaded
2-core machine it ran ~20× slower than with one thread), so quote results from a quiet
machine only; the output warns when the load average says otherwise.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

from peers import DEFAULT_PEER, PEER_HOWTO, cpu_model, int_list, peak_rss_mib, run_worker

RESULT = "OFFPOLICY_SPEED_RESULT "

ENV_ID = "HalfCheetah-v5"
HIDDEN = (64, 64)
BATCH = 100
BUFFER = 1_000_000


# ---------------------------------------------------------------------------------------
# workers: each runs in a fresh subprocess and prints one RESULT line of JSON


def log_every_for(warmup: int) -> int:
    """A train.csv interval that puts a row exactly at the end of the warm-up."""
    return 1000 if warmup % 1000 == 0 else warmup


def worker_pglab(args) -> dict:
    import pglab

    pglab.configure_cpu()  # what `pglab train` runs with, before JAX starts
    import csv
    import dataclasses

    import gymnasium
    import jax
    import jaxlib
    import mujoco
    import numpy as np

    from pglab.agents import agent_config
    from pglab.runtime import parse_cpu
    from pglab.training.offpolicy import train
    from pglab.training.spec import LoopConfig, RunSpec

    seeds = tuple(range(args.n_seeds))
    cpu = parse_cpu(args.pglab_cpu)
    cfg = dataclasses.replace(agent_config("td3"), actor_hidden=HIDDEN, critic_hidden=HIDDEN,
                              activation="tanh", batch_size=BATCH)
    with tempfile.TemporaryDirectory(prefix="offpolicy_speed_") as tmp:
        # Untimed: compiles and caches every program the timed run calls (same agent config,
        # same number of seeds, so the same shapes), with a small buffer.
        t0 = time.perf_counter()
        pre = LoopConfig(steps=2 * BATCH + 10, learning_starts=2 * BATCH, buffer_size=10_000,
                         eval_every=10 ** 9, eval_episodes=1, log_every=10 ** 9)
        train(RunSpec("td3", ENV_ID, seeds=seeds, out=Path(tmp) / "compile", agent=cfg,
                      loop=pre, cpu=cpu), quiet=True)
        compile_s = time.perf_counter() - t0

        steps = args.warmup + args.measure_steps
        loop = LoopConfig(steps=steps, learning_starts=args.warmup, buffer_size=BUFFER,
                          eval_every=10 ** 9, eval_episodes=1,
                          log_every=log_every_for(args.warmup))
        out = Path(tmp) / "timed"
        t0 = time.perf_counter()
        train(RunSpec("td3", ENV_ID, seeds=seeds, out=out, agent=cfg, loop=loop, cpu=cpu),
              quiet=True)
        run_s = time.perf_counter() - t0
        run_dir = out / "seed=0" if len(seeds) > 1 else out
        with open(run_dir / "train.csv", newline="") as f:
            rows = [(int(float(r["step"])), float(r["wall_time"]),
                     float(r["steps_per_second"])) for r in csv.DictReader(f)]
    wall = {step: w for step, w, _ in rows}
    measured_s = wall[steps] - wall[args.warmup]
    per_seed = args.measure_steps / measured_s
    return {"impl": "pglab", "seeds": len(seeds), "per_seed": per_seed,
            "aggregate": per_seed * len(seeds), "measured_s": measured_s,
            "row_rates": [r for s, _, r in rows if s > args.warmup],
            "compile_s": compile_s, "run_s": run_s, "peak_rss_mib": peak_rss_mib(),
            "versions": {"jax": jax.__version__, "jaxlib": jaxlib.__version__,
                         "numpy": np.__version__, "gymnasium": gymnasium.__version__,
                         "mujoco": mujoco.__version__},
            "xla_flags": os.environ.get("XLA_FLAGS", ""),
            "cpu_devices": len(jax.devices("cpu"))}


def groups_log_every(warmup: int, measure_steps: int) -> int:
    """Case 3's train.csv interval: the usual one where the measured segment spans at least
    two, else a fifth of the segment (`--quick`)."""
    every = log_every_for(warmup)
    return every if measure_steps >= 2 * every else max(1, measure_steps // 5)


def worker_pglab_groups(args) -> dict:
    """`pglab train --seeds` on two CPUs: `pglab.training.train` with ``cpu="auto"`` in a
    process allowed two CPUs, which trains the seeds as two per-core groups."""
    import pglab

    pglab.configure_cpu()
    import csv
    import dataclasses
    import resource

    from pglab.agents import agent_config
    from pglab.training import train
    from pglab.training.seed_groups import seed_groups
    from pglab.training.spec import LoopConfig, RunSpec

    allowed = sorted(os.sched_getaffinity(0))
    if len(allowed) < 2:
        raise SystemExit("offpolicy_speed: case 3 needs two allowed CPUs")
    os.sched_setaffinity(0, set(allowed[:2]))
    cfg = dataclasses.replace(agent_config("td3"), actor_hidden=HIDDEN, critic_hidden=HIDDEN,
                              activation="tanh", batch_size=BATCH)
    steps = args.warmup + args.measure_steps
    every = groups_log_every(args.warmup, args.measure_steps)
    start = (args.warmup // every + 1) * every   # the first row after the first update
    loop = LoopConfig(steps=steps, learning_starts=args.warmup, buffer_size=BUFFER,
                      eval_every=10 ** 9, eval_episodes=1, log_every=every)
    with tempfile.TemporaryDirectory(prefix="offpolicy_speed_") as tmp:
        spec = RunSpec("td3", ENV_ID, seeds=tuple(range(args.n_seeds)), out=Path(tmp) / "run",
                       agent=cfg, loop=loop)   # cpu="auto", as `pglab train` builds it
        groups = seed_groups(spec)
        t0 = time.perf_counter()
        train(spec, quiet=True)
        run_s = time.perf_counter() - t0
        rates, measured = [], []
        for g in groups:
            with open(spec.out / f"seed={g.seeds[0]}" / "train.csv", newline="") as f:
                wall = {int(float(r["step"])): float(r["wall_time"]) for r in csv.DictReader(f)}
            measured.append(wall[steps] - wall[start])
            rates.append(len(g.seeds) * (steps - start) / measured[-1])
    aggregate = sum(rates)
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024  # kB on Linux
    return {"impl": "pglab", "seeds": args.n_seeds, "per_seed": aggregate / args.n_seeds,
            "aggregate": aggregate, "measured_s": max(measured), "run_s": run_s,
            "groups": [{"cpu": g.cpu, "seeds": list(g.seeds), "aggregate": r}
                       for g, r in zip(groups, rates)],
            "measured_from": start, "peak_rss_mib": max(peak_rss_mib(), children)}


def worker_sb3(args) -> dict:
    import gymnasium
    import mujoco
    import numpy as np
    import stable_baselines3
    import torch
    from stable_baselines3 import TD3
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise

    if args.torch_threads:
        torch.set_num_threads(args.torch_threads)

    class Timer(BaseCallback):
        """Wall time when num_timesteps reaches learning_starts, and at the end of learn().
        SB3 calls on_step after a step's env transition and before that step's update, so
        the interval covers steps learning_starts+1 … total, each with its update."""

        def __init__(self, start: int):
            super().__init__()
            self.start, self.t_start, self.t_end = start, None, None

        def _on_step(self) -> bool:
            if self.num_timesteps == self.start:
                self.t_start = time.perf_counter()
            return True

        def _on_training_end(self) -> None:
            self.t_end = time.perf_counter()

    env = gymnasium.make(ENV_ID)
    act_dim = env.action_space.shape[0]
    model = TD3("MlpPolicy", env, learning_rate=1e-3, buffer_size=BUFFER,
                learning_starts=args.warmup, batch_size=BATCH, tau=0.005, gamma=0.99,
                train_freq=1, gradient_steps=1,
                action_noise=NormalActionNoise(np.zeros(act_dim), 0.1 * np.ones(act_dim)),
                policy_delay=2, target_policy_noise=0.2, target_noise_clip=0.5,
                policy_kwargs={"net_arch": list(HIDDEN), "activation_fn": torch.nn.Tanh},
                device="cpu", seed=args.seed, verbose=0)
    timer = Timer(args.warmup)
    t0 = time.perf_counter()
    model.learn(total_timesteps=args.warmup + args.measure_steps, callback=timer)
    run_s = time.perf_counter() - t0
    measured_s = timer.t_end - timer.t_start
    rate = args.measure_steps / measured_s
    return {"impl": "sb3", "seeds": 1, "per_seed": rate, "aggregate": rate,
            "measured_s": measured_s, "run_s": run_s, "peak_rss_mib": peak_rss_mib(),
            "torch_threads": torch.get_num_threads(),
            "torch_interop_threads": torch.get_num_interop_threads(),
            "versions": {"torch": torch.__version__, "stable-baselines3":
                         stable_baselines3.__version__, "numpy": np.__version__,
                         "gymnasium": gymnasium.__version__, "mujoco": mujoco.__version__}}


# ---------------------------------------------------------------------------------------
# the driver: runs the workers, alternating, and prints the table


def at_once(calls: list) -> dict:
    """Run the worker ``calls`` concurrently; one result: their rates summed, the largest
    peak memory and the longest process."""
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(len(calls)) as pool:
        res = list(pool.map(lambda call: call(), calls))
    total = sum(x["aggregate"] for x in res)
    return {**res[0], "seeds": len(res), "aggregate": total, "per_seed": total / len(res),
            "peak_rss_mib": max(x["peak_rss_mib"] for x in res),
            "process_s": max(x["process_s"] for x in res)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--measure-steps", type=int, default=5000,
                    help="env steps timed after the warm-up (default 5000)")
    ap.add_argument("--warmup", type=int, default=10_000,
                    help="random warm-up steps before the first update (default 10000)")
    ap.add_argument("--repeats", type=int, default=3, help="alternating rounds (default 3)")
    ap.add_argument("--seeds", type=int, default=5,
                    help="seeds of cases 2 (pglab in one process) and 3 (pglab's "
                         "per-core groups on two CPUs) (default 5; 1 skips both)")
    ap.add_argument("--quick", action="store_true",
                    help="tiny run to check that everything works: warm-up 1000, 500 "
                         "measured steps, 1 repeat (not a measurement)")
    ap.add_argument("--peer-python", default=str(DEFAULT_PEER),
                    help="python of the venv with torch and stable-baselines3 "
                         "(default .venv-bench/bin/python)")
    ap.add_argument("--skip-peer", action="store_true", help="measure pglab only")
    ap.add_argument("--torch-threads", type=int_list, default=[0], metavar="N[,N...]",
                    help="torch.set_num_threads in the SB3 worker; 0 = torch's default "
                         "(the default). A list such as 0,1 measures SB3 once per setting "
                         "in every round, and the targets are judged against the fastest")
    ap.add_argument("--pglab-cpu", nargs="+", default=["auto"], metavar="CPU",
                    help="pglab's --cpu settings to measure, e.g. auto one (default auto); "
                         "the targets are judged with the first")
    ap.add_argument("--worker", choices=("pglab", "pglab-groups", "sb3"),
                    help=argparse.SUPPRESS)
    ap.add_argument("--n-seeds", type=int, default=1, help=argparse.SUPPRESS)
    ap.add_argument("--seed", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.quick:
        args.warmup, args.measure_steps, args.repeats = 1000, 500, 1

    if args.worker:
        if args.worker == "sb3":
            args.torch_threads = args.torch_threads[0]
        args.pglab_cpu = args.pglab_cpu[0]   # a worker measures one setting
        res = {"pglab": worker_pglab, "pglab-groups": worker_pglab_groups,
               "sb3": worker_sb3}[args.worker](args)
        print(RESULT + json.dumps(res), flush=True)
        return

    if args.warmup < 2 * BATCH:
        ap.error(f"--warmup must be at least {2 * BATCH} (updates sample batches of {BATCH})")
    if args.measure_steps < 1 or args.repeats < 1 or args.seeds < 1:
        ap.error("--measure-steps, --repeats and --seeds must be positive")
    peer = not args.skip_peer
    if peer and not Path(args.peer_python).exists():
        raise SystemExit(f"offpolicy_speed: no peer python at {args.peer_python}; "
                         f"{PEER_HOWTO}")
    pglab_python = sys.executable
    n = args.seeds
    sb3_keys = [f"sb3:{t}" for t in args.torch_threads] if peer else []
    # Case 3: needs two CPUs and several seeds.
    two_cores = n > 1 and len(os.sched_getaffinity(0)) >= 2
    pair_keys = [f"sb3pair:{t}" for t in args.torch_threads] if peer and two_cores else []
    load0 = os.getloadavg()[0]
    t_all = time.perf_counter()

    cpus = args.pglab_cpu
    results: dict[str, list[dict]] = {**{f"pglab1:{c}": [] for c in cpus},
                                      **{f"pglabN:{c}": [] for c in cpus},
                                      **{k: [] for k in sb3_keys},
                                      "pglabG": [], **{k: [] for k in pair_keys}}

    def note(r, what):
        print(f"# repeat {r + 1}/{args.repeats}: {what}", file=sys.stderr, flush=True)

    options = ["--warmup", str(args.warmup), "--measure-steps", str(args.measure_steps)]  # forwarded to every worker
    for r in range(args.repeats):  # alternate, so machine noise hits every case alike
        for c in cpus:
            note(r, f"pglab, 1 seed, --cpu {c}")
            results[f"pglab1:{c}"].append(run_worker(__file__, RESULT, pglab_python, "pglab",
                                                     options, n_seeds=1, pglab_cpu=c))
        for t, key in zip(args.torch_threads, sb3_keys):
            note(r, f"SB3, 1 seed, --torch-threads {t}")
            results[key].append(run_worker(__file__, RESULT, args.peer_python, "sb3", options, seed=0,
                                           torch_threads=t))
        if n > 1:
            for c in cpus:
                note(r, f"pglab, {n} seeds, --cpu {c}")
                results[f"pglabN:{c}"].append(run_worker(__file__, RESULT, pglab_python, "pglab",
                                                         options, n_seeds=n, pglab_cpu=c))
        if two_cores:
            note(r, f"pglab, {n} seeds, per-core groups on 2 CPUs")
            results["pglabG"].append(run_worker(__file__, RESULT, pglab_python, "pglab-groups",
                                                options, n_seeds=n))
        for t, key in zip(args.torch_threads, pair_keys):
            note(r, f"SB3, two processes at once, --torch-threads {t}")
            results[key].append(at_once([lambda seed=seed: run_worker(
                __file__, RESULT, args.peer_python, "sb3", options, seed=seed, torch_threads=t)
                for seed in (0, 1)]))
    total_s = time.perf_counter() - t_all
    load1 = os.getloadavg()[0]

    def med(key, field):
        return statistics.median(x[field] for x in results[key])

    def reps(key, field):
        return ", ".join(f"{x[field]:,.0f}" for x in results[key])

    def sb3_label(key):
        x = results[key][0]
        how = "default" if key.endswith(":0") else "set"
        return f"SB3 (torch {x['torch_threads']} thread{'s' * (x['torch_threads'] != 1)}, {how})"

    head1, headN = f"pglab1:{cpus[0]}", f"pglabN:{cpus[0]}"   # the targets' settings
    pv = results[head1][0]
    vers = pv["versions"]
    print(f"# offpolicy_speed: TD3 {ENV_ID}, actor and critics {HIDDEN} tanh, batch {BATCH}, "
          f"1 update per env step, {args.warmup} random warm-up steps, {args.measure_steps} "
          f"measured steps after them, replay {BUFFER:.0e}, repeats={args.repeats} (medians)"
          + ("  [--quick: a smoke test, not a measurement]" if args.quick else ""))
    print(f"# {platform.machine()}, {os.cpu_count()} cores ({cpu_model()}), load average "
          f"{load0:.2f} at start, {load1:.2f} at the end; pglab: jax {vers['jax']}, "
          f"jaxlib {vers['jaxlib']}, XLA_FLAGS='{pv['xla_flags']}'; numpy {vers['numpy']}, "
          f"gymnasium {vers['gymnasium']}, mujoco {vers['mujoco']}")
    if peer:
        svv = results[sb3_keys[0]][0]["versions"]
        threads = "; ".join(f"--torch-threads {k[4:]}: torch.get_num_threads() = "
                            f"{results[k][0]['torch_threads']}, interop "
                            f"{results[k][0]['torch_interop_threads']}" for k in sb3_keys)
        print(f"# peer: stable-baselines3 {svv['stable-baselines3']}, torch {svv['torch']} "
              f"({threads}), numpy {svv['numpy']}, gymnasium {svv['gymnasium']}, mujoco "
              f"{svv['mujoco']}")
    print("| case | implementation | env steps/s (all seeds) | per seed | per repeat "
          "(all seeds) | peak RSS (MiB) | process (s) | pglab speed-up |")
    print("|---|---|---|---|---|---|---|---|")

    def row(case, impl, key, ref_rate, runs=1):
        """`runs` > 1: that many runs in sequence (same aggregate rate, `runs`× the time)."""
        agg, per = med(key, "aggregate"), med(key, "per_seed")
        proc = med(key, "process_s") * runs
        print(f"| {case} | {impl} | {agg:,.0f} | {per:,.0f} | {reps(key, 'aggregate')} | "
              f"{med(key, 'peak_rss_mib'):,.0f} | {proc:,.1f} | {ref_rate / agg:.1f}× |")

    p1 = med(head1, "aggregate")
    for c in cpus:
        row("1 seed", f"pglab (--cpu {c})", f"pglab1:{c}", p1)
    for key in sb3_keys:
        row("1 seed", sb3_label(key), key, p1)
    if n > 1:
        pn = med(headN, "aggregate")
        for c in cpus:
            row(f"{n} seeds", f"pglab ({n} seeds, one process, --cpu {c})", f"pglabN:{c}", pn)
        for key in sb3_keys:
            row(f"{n} seeds", f"{sb3_label(key)}, {n} runs in sequence", key, pn, runs=n)
    if two_cores:
        pg = med("pglabG", "aggregate")
        row(f"{n} seeds, 2 cores", f"pglab ({n} seeds, per-core groups: pglab train --seeds "
            f"on 2 CPUs)", "pglabG", pg)
        for key in pair_keys:
            row(f"{n} seeds, 2 cores", f"{sb3_label(key)}, two processes at once", key, pg)
    print()
    print("pglab speed-up = pglab's aggregate env steps/s ÷ that row's, in the same case. "
          "Rates are over the measured segment only (updates included; process start, "
          "imports, compilation, warm-up and evaluation excluded); \"process (s)\" is the "
          "whole subprocess, all of those included.")
    if n > 1 and peer:
        print(f"SB3's {n}-seed rows are its single-seed measurements: {n} runs in sequence "
              f"have the single-seed rate as their aggregate and take {n}× the time, at the "
              f"single run's peak memory.")
    if peer:
        best = max(sb3_keys, key=lambda k: med(k, "aggregate"))
        sb = med(best, "aggregate")
        vs = f"SB3's fastest setting, {sb3_label(best)}" if len(sb3_keys) > 1 else "SB3"
        r1 = p1 / sb
        print(f"case 1 (1 seed): pglab ÷ {vs} = {r1:.2f}× (target ≥ 4×: "
              f"{'met' if r1 >= 4 else 'not met'})")
        if n > 1:
            rn = pn / sb
            print(f"case 2 ({n} seeds): pglab ÷ {vs} = {rn:.2f}× (target ≥ 8×: "
                  f"{'met' if rn >= 8 else 'not met'})")
        if pair_keys:
            best_pair = max(pair_keys, key=lambda k: med(k, "aggregate"))
            rg = pg / med(best_pair, "aggregate")
            how = f" ({sb3_label(best_pair)}, the faster)" if len(pair_keys) > 1 else ""
            print(f"case 3 ({n} seeds on 2 cores): pglab per-core groups ÷ two SB3 processes "
                  f"at once{how} = {rg:.2f}× (target ≥ 4×: {'met' if rg >= 4 else 'not met'})")
    if two_cores:
        groups = "; ".join(f"seed{'s' * (len(g['seeds']) > 1)} "
                           f"{','.join(map(str, g['seeds']))} on CPU {g['cpu']}: "
                           f"{g['aggregate']:,.0f}" for g in results["pglabG"][0]["groups"])
        print(f"case 3: pglab's groups ({groups} env steps/s in repeat 1) are timed from step "
              f"{results['pglabG'][0]['measured_from']:,} (the first row after each group "
              f"process's first update, which compiles); SB3's pair is seeds 0 and 1 started "
              f"together, the sum of their rates; peak RSS is the largest process's")
    elif n > 1:
        print("case 3 skipped: it needs two allowed CPUs")
    if n > 1:
        print(f"pglab {n}-seed aggregate ÷ pglab single-seed = {pn / p1:.2f}× "
              f"(per seed: {med(headN, 'per_seed'):,.0f} vs {p1:,.0f} steps/s)")
    comp = ", ".join(f"{med(k, 'compile_s'):.1f} s ({lbl})" for k, lbl in
                     ((head1, "1 seed"), (headN, f"{n} seeds")) if results[k])
    print(f"pglab's untimed compile run (imports excluded), per process: {comp}")
    rr = [x for res in results[head1] for x in res["row_rates"]]
    if len(rr) > 1:
        print(f"pglab 1 seed, train.csv rows in the measured segment: {min(rr):,.0f} … "
              f"{max(rr):,.0f} steps/s (per {log_every_for(args.warmup)} steps)")
    for key in sb3_keys:
        print(f"peak memory, {sb3_label(key)} ÷ pglab (1 seed): "
              f"{med(key, 'peak_rss_mib') / med(head1, 'peak_rss_mib'):.2f}×")
    if max(load0, load1) > 0.5:
        print(f"warning: load average {max(load0, load1):.2f} on {os.cpu_count()} cores: other "
              f"work shares the CPUs"
              + (", and multi-threaded torch slows down far more under load than "
                 "single-threaded pglab" if peer else "")
              + ": rerun on a quiet machine before quoting numbers")
    print(f"benchmark wall time: {total_s:,.0f} s")


if __name__ == "__main__":
    main()
