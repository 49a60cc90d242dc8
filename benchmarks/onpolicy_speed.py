"""On-policy PPO: pglab's host loop vs Stable-Baselines3's PPO, side by side.

HalfCheetah-v5, rollouts of 2048 transitions, the same settings on both sides:

- policy and value MLPs (64, 64) tanh, separate networks, orthogonal initialisation (gain √2
  hidden, 0.01 policy output, 1 value output), state-independent log σ initialised to 0
  (SB3: `net_arch=dict(pi=[64, 64], vf=[64, 64])`, `activation_fn=Tanh`, `ortho_init=True`,
  `log_std_init=0.0`);
- 10 epochs of minibatch 64 per rollout, one Adam (lr 3e-4, ε 1e-5) over both networks,
  the learning rate decayed linearly to 0 over the run: the update after rollout k of N uses
  3e-4 · (1 − (k − 1)/N) (pglab's `lr_annealing`; SB3 evaluates its schedule at
  progress_remaining = 1 − k/N, one rollout later, so it gets
  `lambda p: 3e-4 * (p + 1/N)`, which gives the same learning rate at every update);
- γ 0.99, GAE λ 0.95, clip ε 0.2, value clipping 0.2 (SB3 `clip_range_vf=0.2`), value
  coefficient 0.5, no entropy bonus, max gradient norm 0.5, advantages normalised per
  minibatch;
- observation normalisation and reward scaling by the running std of the discounted return,
  both clipped at ±10 (SB3: `VecNormalize(norm_obs=True, norm_reward=True, clip_obs=10,
  clip_reward=10, gamma=0.99)` around its `DummyVecEnv`; pglab: the defaults of
  `PPOConfig`, whose code-level optimisations are all on; the worker checks every field);
- Gaussian actions clipped to the action box for the env, log-probabilities those of the
  unclipped samples; time-limit truncations bootstrap from V of the final observation.

Not identical, and not removable through SB3's API (neither changes the work done): SB3's
clipped value loss is mean((V_old + clip(V − V_old, ±0.2) − R)²), pglab's (OpenAI baselines
ppo2's) ½·mean(max of the unclipped and the clipped squared error); torch's std in the
advantage normalisation is the unbiased one, jax's the biased one. By design SB3 evaluates
V(s) at every env step of a rollout (and V of each truncated episode's final observation),
pglab evaluates the values and old log-probabilities in one batch inside the update; that
difference is part of what is measured.

Cases: 1 env with n_steps 2048, and 8 synchronous envs with n_steps 256 per env (the same
2048-transition rollout). pglab steps a gymnasium sync vector env from its own loop; SB3 a
`DummyVecEnv` from `make_vec_env`.

The rate is env steps per second *including the updates*, over rollouts 2 … N = 1 +
`--iterations`, each with its update; the first rollout and its update (which for pglab is
when the jitted programs compile) are outside it, as are process start, imports, env
creation and pglab's evaluation (one episode at step 0 and one after the last update) and
final checkpoint; SB3 runs no evaluation.

How each side is timed. pglab: train.csv has one row per rollout + update, written after the
update's metrics are on the host; its `wall_time` is seconds since the loop started. The
measured segment runs from the first row to the last: rate = (step_last − step_first) /
(wall_last − wall_first). The first row's wall_time (step-0 evaluation, first rollout and
first update, all compilation included) is reported as "first iteration". SB3: a callback
records the time in `on_rollout_start` of the second rollout (SB3 calls it right after the
first `train()`, having only reset the rollout buffer) and in `on_training_end` (right after
the last `train()`); rate = (total_timesteps − 2048) / elapsed. Both segments thus hold
rollouts 2 … N, their updates and each side's per-iteration logging.

Each measurement runs in its own subprocess (so threads and peak memory are its own),
alternating pglab and SB3 for `--repeats` rounds; the table gives medians and the peak memory
(VmHWM) of every measurement. pglab's training pins its process to one CPU (`RunSpec`'s
default `cpu="auto"`, the least busy one, as in the off-policy benchmark); SB3 is not
pinned and runs with torch's default intra-op threads (reported in the header), or with
`--torch-threads`.

SB3 needs torch, which pglab must never depend on, so it runs in its own venv:

    python3.11 -m venv .venv-bench
    .venv-bench/bin/pip install -r benchmarks/requirements-peers.txt
    .venv/bin/python benchmarks/onpolicy_speed.py [--iterations 6] [--repeats 3]

`--quick` (one measured iteration, one repeat) only checks that everything runs.
`--torch-threads 0,1` measures SB3 both with torch's default threads and with one, and
judges the targets (pglab ≥ 3× SB3 in each case) against the faster. Multi-threaded torch
suffers badly when other work shares the cores, so quote results from a quiet machine only;
the output warns when the load average says otherwise.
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

RESULT = "ONPOLICY_SPEED_RESULT "

ENV_ID = "HalfCheetah-v5"
HIDDEN = (64, 64)
ROLLOUT = 2048  # transitions per rollout, in every case
EPOCHS = 10
MINIBATCH = 64
LR = 3e-4
ADAM_EPS = 1e-5
GAMMA = 0.99
GAE_LAMBDA = 0.95
CLIP = 0.2
VALUE_COEF = 0.5
ENTROPY_COEF = 0.0
MAX_GRAD_NORM = 0.5
OBS_CLIP = REWARD_CLIP = 10.0
TARGET = 3.0


# ---------------------------------------------------------------------------------------
# workers: each runs in a fresh subprocess and prints one RESULT line of JSON


def check_pglab_config(cfg) -> None:
    """Fail loudly if pglab's PPO defaults ever drift from the settings SB3 is given."""
    want = {"objective": "clip", "policy_hidden": HIDDEN, "value_hidden": HIDDEN,
            "activation": "tanh", "log_std_init": 0.0, "epochs": EPOCHS,
            "minibatch_size": MINIBATCH, "lr": LR, "adam_eps": ADAM_EPS, "gamma": GAMMA,
            "gae_lambda": GAE_LAMBDA, "clip_eps": CLIP, "value_coef": VALUE_COEF,
            "entropy_coef": ENTROPY_COEF, "max_grad_norm": MAX_GRAD_NORM,
            "obs_clip": OBS_CLIP, "reward_clip": REWARD_CLIP}
    bad = {k: (getattr(cfg, k), v) for k, v in want.items() if getattr(cfg, k) != v}
    bad.update({s: (cfg.on(s), True) for s in
                ("orthogonal_init", "obs_normalization", "reward_scaling",
                 "advantage_normalization", "lr_annealing", "gradient_clipping",
                 "value_clipping") if not cfg.on(s)})
    if bad:
        raise SystemExit("onpolicy_speed: pglab's PPOConfig differs from the benchmark's "
                         "settings (field: (pglab, wanted)): " + repr(bad))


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

    from pglab.agents import PPOConfig
    from pglab.training import train
    from pglab.training.spec import OnPolicyLoopConfig, RunSpec

    cfg = dataclasses.replace(PPOConfig(), n_envs=args.n_envs, n_steps=ROLLOUT // args.n_envs)
    check_pglab_config(cfg)
    steps = ROLLOUT * (1 + args.iterations)
    # eval_every beyond the run: evaluation (and the checkpoint) only at step 0 and after
    # the last row, outside the measured segment.
    loop = OnPolicyLoopConfig(steps=steps, eval_every=10 ** 9, eval_episodes=1)
    with tempfile.TemporaryDirectory(prefix="onpolicy_speed_") as tmp:
        out = Path(tmp) / "run"
        t0 = time.perf_counter()
        train(RunSpec(algo="ppo", env_id=ENV_ID, seeds=(args.seed,), out=out, agent=cfg,
                      loop=loop), quiet=True)  # cpu="auto": pinned to one CPU
        run_s = time.perf_counter() - t0
        with open(out / "train.csv", newline="") as f:
            rows = [(int(float(r["step"])), float(r["wall_time"]),
                     float(r["steps_per_second"])) for r in csv.DictReader(f)]
    if len(rows) != 1 + args.iterations or rows[-1][0] != steps:
        raise SystemExit(f"onpolicy_speed: expected {1 + args.iterations} train.csv rows up "
                         f"to step {steps}, got {[r[0] for r in rows]}")
    (s0, w0, _), (s1, w1, _) = rows[0], rows[-1]
    measured_s = w1 - w0
    return {"impl": "pglab", "n_envs": args.n_envs, "rate": (s1 - s0) / measured_s,
            "measured_s": measured_s, "measured_steps": s1 - s0,
            "row_rates": [r for _, _, r in rows[1:]], "first_iter_s": w0, "run_s": run_s,
            "peak_rss_mib": peak_rss_mib(),
            "versions": {"jax": jax.__version__, "jaxlib": jaxlib.__version__,
                         "numpy": np.__version__, "gymnasium": gymnasium.__version__,
                         "mujoco": mujoco.__version__},
            "xla_flags": os.environ.get("XLA_FLAGS", ""),
            "cpu_devices": len(jax.devices("cpu"))}


def worker_sb3(args) -> dict:
    import gymnasium
    import mujoco
    import numpy as np
    import stable_baselines3
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    if args.torch_threads:
        torch.set_num_threads(args.torch_threads)

    class Timer(BaseCallback):
        """Wall time at the start of the second rollout and at the end of learn().
        SB3's learn() loop is collect_rollouts (on_rollout_start after the buffer reset,
        on_step per env step, on_rollout_end), then train(); on_training_end follows the
        last train(). So the interval covers rollouts 2 … N, each with its update."""

        def __init__(self):
            super().__init__()
            self.rollouts, self.t_learn, self.t_start, self.t_end = 0, None, None, None

        def _on_training_start(self) -> None:
            self.t_learn = time.perf_counter()

        def _on_rollout_start(self) -> None:
            self.rollouts += 1
            if self.rollouts == 2:
                self.t_start = time.perf_counter()

        def _on_step(self) -> bool:
            return True

        def _on_training_end(self) -> None:
            self.t_end = time.perf_counter()

    n_iterations = 1 + args.iterations
    total = ROLLOUT * n_iterations

    def lr_schedule(progress_remaining: float) -> float:
        # SB3 calls it with 1 − k/N at the update after rollout k; pglab's lr_annealing
        # uses 1 − (k − 1)/N there. The shift makes every update's learning rate the same.
        return LR * min(1.0, progress_remaining + 1.0 / n_iterations)

    env = make_vec_env(ENV_ID, n_envs=args.n_envs, seed=args.seed, vec_env_cls=DummyVecEnv)
    env = VecNormalize(env, norm_obs=True, norm_reward=True, clip_obs=OBS_CLIP,
                       clip_reward=REWARD_CLIP, gamma=GAMMA)
    model = PPO("MlpPolicy", env, learning_rate=lr_schedule, n_steps=ROLLOUT // args.n_envs,
                batch_size=MINIBATCH, n_epochs=EPOCHS, gamma=GAMMA, gae_lambda=GAE_LAMBDA,
                clip_range=CLIP, clip_range_vf=CLIP, normalize_advantage=True,
                ent_coef=ENTROPY_COEF, vf_coef=VALUE_COEF, max_grad_norm=MAX_GRAD_NORM,
                use_sde=False, target_kl=None,
                policy_kwargs={"net_arch": {"pi": list(HIDDEN), "vf": list(HIDDEN)},
                               "activation_fn": torch.nn.Tanh, "ortho_init": True,
                               "log_std_init": 0.0, "optimizer_kwargs": {"eps": ADAM_EPS}},
                device="cpu", seed=args.seed, verbose=0)
    timer = Timer()
    t0 = time.perf_counter()
    model.learn(total_timesteps=total, callback=timer)
    run_s = time.perf_counter() - t0
    if model.num_timesteps != total or timer.rollouts != n_iterations:
        raise SystemExit(f"onpolicy_speed: SB3 ran {model.num_timesteps} steps in "
                         f"{timer.rollouts} rollouts, expected {total} in {n_iterations}")
    measured_s = timer.t_end - timer.t_start
    return {"impl": "sb3", "n_envs": args.n_envs, "rate": (total - ROLLOUT) / measured_s,
            "measured_s": measured_s, "measured_steps": total - ROLLOUT,
            "first_iter_s": timer.t_start - timer.t_learn, "run_s": run_s,
            "peak_rss_mib": peak_rss_mib(),
            "torch_threads": torch.get_num_threads(),
            "torch_interop_threads": torch.get_num_interop_threads(),
            "versions": {"torch": torch.__version__, "stable-baselines3":
                         stable_baselines3.__version__, "numpy": np.__version__,
                         "gymnasium": gymnasium.__version__, "mujoco": mujoco.__version__}}


# ---------------------------------------------------------------------------------------
# the driver: runs the workers, alternating, and prints the table


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=6,
                    help="measured rollouts (each with its update) after the first, untimed "
                         f"one (default 6: {ROLLOUT * 7} env steps per run)")
    ap.add_argument("--repeats", type=int, default=3, help="alternating rounds (default 3)")
    ap.add_argument("--envs", type=int_list, default=[1, 8], metavar="N[,N...]",
                    help=f"the cases: sync envs per run, each with n_steps {ROLLOUT}/N "
                         "(default 1,8)")
    ap.add_argument("--quick", action="store_true",
                    help="tiny run to check that everything works: 1 measured iteration, "
                         "1 repeat (not a measurement)")
    ap.add_argument("--peer-python", default=str(DEFAULT_PEER),
                    help="python of the venv with torch and stable-baselines3 "
                         "(default .venv-bench/bin/python)")
    ap.add_argument("--skip-peer", action="store_true", help="measure pglab only")
    ap.add_argument("--torch-threads", type=int_list, default=[0], metavar="N[,N...]",
                    help="torch.set_num_threads in the SB3 worker; 0 = torch's default "
                         "(the default). A list such as 0,1 measures SB3 once per setting "
                         "in every round, and the targets are judged against the fastest")
    ap.add_argument("--worker", choices=("pglab", "sb3"), help=argparse.SUPPRESS)
    ap.add_argument("--n-envs", type=int, default=1, help=argparse.SUPPRESS)
    ap.add_argument("--seed", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.quick:
        args.iterations, args.repeats = 1, 1

    if args.worker:
        if args.worker == "sb3":
            args.torch_threads = args.torch_threads[0]
        res = (worker_pglab if args.worker == "pglab" else worker_sb3)(args)
        print(RESULT + json.dumps(res), flush=True)
        return

    if args.iterations < 1 or args.repeats < 1:
        ap.error("--iterations and --repeats must be positive")
    bad = [n for n in args.envs if n < 1 or ROLLOUT % n or (ROLLOUT // n) < 1]
    if bad:
        ap.error(f"--envs: each must divide the rollout of {ROLLOUT} transitions, got {bad}")
    peer = not args.skip_peer
    if peer and not Path(args.peer_python).exists():
        raise SystemExit(f"onpolicy_speed: no peer python at {args.peer_python}; "
                         f"{PEER_HOWTO}")
    pglab_python = sys.executable
    load0 = os.getloadavg()[0]
    t_all = time.perf_counter()

    def sb3_keys(n):
        return [f"sb3:{n}:{t}" for t in args.torch_threads] if peer else []

    results: dict[str, list[dict]] = {}
    for n in args.envs:
        results[f"pglab:{n}"] = []
        results.update({k: [] for k in sb3_keys(n)})

    def note(r, what):
        print(f"# repeat {r + 1}/{args.repeats}: {what}", file=sys.stderr, flush=True)

    options = ["--iterations", str(args.iterations)]  # forwarded to every worker
    for r in range(args.repeats):  # alternate, so machine noise hits every case alike
        for n in args.envs:
            note(r, f"pglab, {n} env{'s' * (n != 1)}")
            results[f"pglab:{n}"].append(run_worker(__file__, RESULT, pglab_python, "pglab", options, n_envs=n))
            for t, key in zip(args.torch_threads, sb3_keys(n)):
                note(r, f"SB3, {n} env{'s' * (n != 1)}, --torch-threads {t}")
                results[key].append(run_worker(__file__, RESULT, args.peer_python, "sb3", options, n_envs=n,
                                               torch_threads=t))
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

    def case_label(n):
        return f"{n} env{'s' * (n != 1)} × {ROLLOUT // n} steps"

    pv = results[f"pglab:{args.envs[0]}"][0]
    vers = pv["versions"]
    n_it = 1 + args.iterations
    print(f"# onpolicy_speed: PPO {ENV_ID}, policy and value {HIDDEN} tanh (separate), "
          f"rollout {ROLLOUT} transitions, {EPOCHS} epochs × minibatch {MINIBATCH}, Adam "
          f"{LR:g} (ε {ADAM_EPS:g}) linear to 0, obs/reward normalisation on; {n_it} rollouts "
          f"per run, the last {args.iterations} (with their updates) measured; "
          f"repeats={args.repeats} (medians)"
          + ("  [--quick: a smoke test, not a measurement]" if args.quick else ""))
    print(f"# {platform.machine()}, {os.cpu_count()} cores ({cpu_model()}), load average "
          f"{load0:.2f} at start, {load1:.2f} at the end; pglab: jax {vers['jax']}, "
          f"jaxlib {vers['jaxlib']}, XLA_FLAGS='{pv['xla_flags']}', pinned to one CPU "
          f"(cpu=auto); numpy {vers['numpy']}, gymnasium {vers['gymnasium']}, mujoco "
          f"{vers['mujoco']}")
    if peer:
        first = sb3_keys(args.envs[0])
        svv = results[first[0]][0]["versions"]
        threads = "; ".join(f"--torch-threads {k.rsplit(':', 1)[1]}: torch.get_num_threads() "
                            f"= {results[k][0]['torch_threads']}, interop "
                            f"{results[k][0]['torch_interop_threads']}" for k in first)
        print(f"# peer: stable-baselines3 {svv['stable-baselines3']}, torch {svv['torch']} "
              f"({threads}), numpy {svv['numpy']}, gymnasium {svv['gymnasium']}, mujoco "
              f"{svv['mujoco']}; DummyVecEnv + VecNormalize, unpinned")
    print("| case | implementation | env steps/s | per repeat | first iteration (s) | "
          "peak RSS (MiB) | process (s) | pglab speed-up |")
    print("|---|---|---|---|---|---|---|---|")

    def row(case, impl, key, ref_rate):
        rate = med(key, "rate")
        print(f"| {case} | {impl} | {rate:,.0f} | {reps(key, 'rate')} | "
              f"{med(key, 'first_iter_s'):,.1f} | {med(key, 'peak_rss_mib'):,.0f} | "
              f"{med(key, 'process_s'):,.1f} | {ref_rate / rate:.1f}× |")

    for n in args.envs:
        p = med(f"pglab:{n}", "rate")
        row(case_label(n), "pglab", f"pglab:{n}", p)
        for key in sb3_keys(n):
            row(case_label(n), sb3_label(key), key, p)
    print()
    print("pglab speed-up = pglab's env steps/s ÷ that row's, in the same case. Rates are "
          f"over rollouts 2 … {n_it} with their updates ({args.iterations * ROLLOUT} env "
          "steps; process start, imports, env creation, the first rollout and update, "
          "compilation and evaluation excluded). \"first iteration\": pglab, the first "
          "train.csv row's wall_time (step-0 evaluation of one episode, first rollout, "
          "first update, all compilation); SB3, learn() start to the second rollout's "
          "start. \"process (s)\" is the whole subprocess, all of those included.")
    if peer:
        for i, n in enumerate(args.envs, 1):
            keys = sb3_keys(n)
            best = max(keys, key=lambda k: med(k, "rate"))
            ratio = med(f"pglab:{n}", "rate") / med(best, "rate")
            vs = f"SB3's fastest setting, {sb3_label(best)}" if len(keys) > 1 else "SB3"
            print(f"case {i} ({case_label(n)}): pglab ÷ {vs} = {ratio:.2f}× (target ≥ "
                  f"{TARGET:g}×: {'met' if ratio >= TARGET else 'not met'})")
    for n in args.envs:
        rr = [x for res in results[f"pglab:{n}"] for x in res["row_rates"]]
        if len(rr) > 1:
            print(f"pglab {case_label(n)}, train.csv rows in the measured segment: "
                  f"{min(rr):,.0f} … {max(rr):,.0f} steps/s (per rollout + update)")
    for n in args.envs:
        for key in sb3_keys(n):
            print(f"peak memory, {case_label(n)}, {sb3_label(key)} ÷ pglab: "
                  f"{med(key, 'peak_rss_mib') / med(f'pglab:{n}', 'peak_rss_mib'):.2f}×")
    if max(load0, load1) > 0.5:
        print(f"warning: load average {max(load0, load1):.2f} on {os.cpu_count()} cores: other "
              f"work shares the CPUs"
              + (", and multi-threaded torch slows down far more under load than "
                 "single-threaded pglab" if peer else "")
              + ": rerun on a quiet machine before quoting numbers")
    print(f"benchmark wall time: {total_s:,.0f} s")


if __name__ == "__main__":
    main()
