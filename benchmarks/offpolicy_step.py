"""The off-policy loop's jitted step alone: TD3's update + next action, called back to back.

    .venv/bin/python benchmarks/offpolicy_step.py [--seeds 1,5] [--calls 1000] [--like RUN_DIR]

HalfCheetah-v5 dimensions (obs 17, act 6), the offpolicy_speed settings ((64, 64) tanh,
batch 100, actor updated every second call), fixed inputs, the process pinned to one CPU.
`--like RUN_DIR` takes the algorithm, agent config and env dimensions of a run directory
instead (e.g. a TD3-ALD study run: the bound its loop is compared with).
Each case is timed twice: with the calls back to back, and with ≈ 200 µs of host work
between calls that streams through 16 MB of memory, as the env, the replay buffer and
Python do between steps in the loop. The gap between the two is what cache eviction costs
the step; offpolicy_speed's in-loop figure sits near the second.
"""

from __future__ import annotations

import argparse
import statistics
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default="1,5", help="lane counts to measure")
    ap.add_argument("--calls", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--like", default=None, metavar="RUN_DIR",
                    help="algorithm, agent config and env dimensions of this run directory")
    args = ap.parse_args()

    import pglab

    pglab.configure_cpu()  # what `pglab train` runs with, before JAX starts
    import dataclasses

    import numpy as np

    from pglab.agents import agent_config
    from pglab.runtime import pin_to_one_cpu
    from pglab.training.offpolicy import programs

    cpu = pin_to_one_cpu("auto")
    algo = "td3"
    cfg = dataclasses.replace(agent_config("td3"), actor_hidden=(64, 64),
                              critic_hidden=(64, 64), activation="tanh", batch_size=100)
    obs_dim, act_dim = 17, 6
    what = "TD3 (64, 64) tanh, batch 100"
    if args.like:
        from pglab.envs import continuous_spec, make_env
        from pglab.settings import resume_run_spec

        spec = resume_run_spec(args.like, cpu="none")
        algo, cfg = spec.algo, spec.agent
        env = make_env(spec.env_id, 0)
        dims = continuous_spec(env, algo)
        env.close()
        obs_dim, act_dim = dims.obs_dim, dims.act_dim
        what = (f"{algo} like {args.like} ({spec.env_id}; actor {cfg.actor_hidden}, critic "
                f"{cfg.critic_hidden}, batch {cfg.batch_size})")
    big = np.random.default_rng(0).standard_normal(4_000_000).astype(np.float32)

    def host_work(us: float = 200.0) -> None:
        t = time.perf_counter()
        while time.perf_counter() - t < us * 1e-6:
            big[::16].sum()

    print(f"offpolicy_step: {what}, obs {obs_dim}, act {act_dim}; "
          f"pinned to CPU {cpu}; {args.calls} calls × {args.repeats} repeats (medians)")
    print("| seeds | back to back (µs/call) | with 200 µs of host work between (µs/call) |")
    print("|---|---|---|")
    for n in [int(x) for x in args.seeds.split(",")]:
        progs = programs(algo, cfg, obs_dim, act_dim)
        states = progs.init_states(list(range(n)))
        rng = np.random.default_rng(1)
        packed = rng.standard_normal((n, 1, cfg.batch_size, 2 * obs_dim + act_dim + 2)
                                     ).astype(np.float32)
        obs = rng.standard_normal((n, obs_dim)).astype(np.float32)
        done = np.zeros(n, bool)

        def call(i, states):
            states, action, _ = progs.step(states, packed, obs, done, ((i % 2) == 1,),
                                           np.bool_(False))
            np.asarray(action)
            return states

        for i in range(40):  # compile both variants, warm up
            states = call(i, states)
        results = {}
        for gap in (False, True):
            per_repeat = []
            for _ in range(args.repeats):
                total = 0.0
                for i in range(args.calls):
                    if gap:
                        host_work()
                    t = time.perf_counter()
                    states = call(i, states)
                    total += time.perf_counter() - t
                per_repeat.append(total / args.calls * 1e6)
            results[gap] = statistics.median(per_repeat)
        print(f"| {n} | {results[False]:.0f} | {results[True]:.0f} |", flush=True)


if __name__ == "__main__":
    main()
