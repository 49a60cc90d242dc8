"""Sweep backends side by side: one reduced slice of the TD3-ALD study on every backend setup.

    .venv/bin/python benchmarks/sweep_speed.py [--scale 0.005] [--configs d] [--env Hopper-v5]
                                               [--repeats 2]

The slice is ``studies/td3_ald.yaml`` restricted to ``--configs`` on ``--env`` and shrunk
with ``--scale`` (the README's rule). Every setup runs the same slice from an empty sweep
directory as a fresh ``pglab sweep`` process (start-up and compiles included), in
alternating order, ``--repeats`` times:

* ``local``: one process; the grid points of a configuration train as one vmapped batch
  with their seeds (``--max-lanes 16``), on two CPUs where there are two (TD3's critic-only
  updates run beside the envs: `pglab.runtime.training_cpus`), so it counts as two cores;
* ``local-seeds``: one process, a batch per grid point (its seeds only, ``--max-lanes`` =
  seeds): the multi-seed path without grid batching;
* ``process``: ``--workers 2`` processes, one run per task (``--max-lanes 1``);
* ``process-batched``: ``--workers 2`` processes, batches of ``--max-lanes 4``.

It prints each setup's median wall time, env steps per second and the ratio to
``process``; then what the full study would cost (env steps, core-hours) at the measured
per-core rate of the setup with the best rate per core used. Results go to benchmarks/RESULTS.md by hand, with this
command.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent
PGLAB = [sys.executable, "-m", "pglab.cli"]

SETUPS = {
    "local": ["--backend", "local", "--max-lanes", "16"],
    "local-seeds": ["--backend", "local", "--max-lanes", "{seeds}"],
    "process": ["--backend", "process", "--workers", "2", "--max-lanes", "1"],
    "process-batched": ["--backend", "process", "--workers", "2", "--max-lanes", "4"],
}


def slice_spec(configs: list[str], env: str) -> dict:
    spec = yaml.safe_load((ROOT / "studies" / "td3_ald.yaml").read_text())
    spec["envs"] = [env]
    spec["configs"] = {k: v for k, v in spec["configs"].items() if k in configs}
    spec["name"] = f"td3_ald_slice_{''.join(configs)}"
    return spec


def run_setup(name: str, spec_path: Path, scale: float, seeds: int, scratch: Path) -> float:
    out = scratch / name
    args = [a.replace("{seeds}", str(seeds)) for a in SETUPS[name]]
    cmd = PGLAB + ["sweep", str(spec_path), "--scale", str(scale), "--out", str(out),
                   "--quiet", *args]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=scratch)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.stderr.write(proc.stderr[-3000:])
        raise SystemExit(f"{name}: pglab sweep failed: {' '.join(cmd)}")
    subprocess.run(["rm", "-rf", str(out)], check=True)
    return wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scale", type=float, default=0.005)
    ap.add_argument("--configs", default="d")
    ap.add_argument("--env", default="Hopper-v5")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--setups", default=",".join(SETUPS))
    args = ap.parse_args()

    from pglab.runner import expand, load_sweep, parse_sweep, scaled

    configs = args.configs.split(",")
    spec = slice_spec(configs, args.env)
    sweep = scaled(parse_sweep(yaml.safe_dump(spec, sort_keys=False)), args.scale)
    plan = expand(sweep, "unused", args.scale)
    setups = args.setups.split(",")
    print(f"slice: configs {', '.join(configs)} on {args.env}, scale {args.scale:g}: "
          f"{plan.n_runs} runs, {plan.env_steps:,} env steps; cpus {os.cpu_count()}")
    walls: dict[str, list[float]] = {s: [] for s in setups}
    with tempfile.TemporaryDirectory(prefix="sweep_speed_") as tmp:
        scratch = Path(tmp)
        spec_path = scratch / "slice.yaml"
        spec_path.write_text(yaml.safe_dump(spec, sort_keys=False))
        for r in range(args.repeats):
            order = setups if r % 2 == 0 else setups[::-1]
            for name in order:
                w = run_setup(name, spec_path, args.scale, len(sweep.seeds), scratch)
                walls[name].append(w)
                print(f"  repeat {r + 1}: {name:16s} {w:7.1f} s", flush=True)
    med = {s: statistics.median(w) for s, w in walls.items()}
    ref = med.get("process")
    print("\nsetup             median s   env steps/s   vs process")
    for s in setups:
        rate = plan.env_steps / med[s]
        ratio = f"{ref / med[s]:.2f}×" if ref else "–"
        print(f"{s:16s} {med[s]:9.1f} {rate:13,.0f} {ratio:>12s}")
    # The cost of a full run is about CPU time: the setup with the best rate per core used.
    # `process` runs two workers; `local` takes a second CPU for the envs when there is one.
    cores = {s: 2 if s.startswith("process") else min(2, os.cpu_count() or 1) for s in setups}
    per_core_of = {s: plan.env_steps / med[s] / cores[s] for s in setups}
    best = max(per_core_of, key=per_core_of.get)
    per_core = per_core_of[best]
    print("per core used: " + ", ".join(f"{s} {r:,.0f}" for s, r in per_core_of.items()))
    full = expand(load_sweep(ROOT / "studies" / "td3_ald.yaml"), "unused")
    core_h = full.env_steps / per_core / 3600
    print(f"\nfull study: {full.n_runs:,} runs, {full.env_steps:,} env steps; at {best}'s "
          f"{per_core:,.0f} env steps/s per core: {core_h:,.0f} core-hours "
          f"({core_h / 24:,.0f} core-days); evaluation is included in the measured rate")
    print(json.dumps({"medians_s": med, "env_steps": plan.env_steps, "full_env_steps":
                      full.env_steps, "full_core_hours": core_h}))


if __name__ == "__main__":
    main()
