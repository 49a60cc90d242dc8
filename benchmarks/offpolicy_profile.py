"""Where an off-policy batch's time goes: a study program's config, trained for a few
thousand steps under cProfile on one CPU.

    .venv/bin/python benchmarks/offpolicy_profile.py RUN_GROUP_DIR [--steps 10000] [--cpu 0] [--plain]

RUN_GROUP_DIR is a grid point's directory of a sweep (its ``seed=S`` dirs give the config
and the seeds, e.g. ``sweeps/td3_ald_reduced/c/Hopper-v5/beta=0.0001``). A short untimed
run compiles first; the timed run (fresh directory, evaluations included) prints the
lane-steps/s and, unless ``--plain``, the 25 functions with the most own time.
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import pstats
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("group", help="a grid point's directory holding seed=S run dirs")
    ap.add_argument("--steps", type=int, default=10_000)
    ap.add_argument("--cpu", type=int, default=0)
    ap.add_argument("--plain", action="store_true", help="time only, no profiler")
    args = ap.parse_args()

    import pglab

    pglab.configure_cpu()
    from pglab.settings import resume_run_spec
    from pglab.training.offpolicy import train_batch

    spec = resume_run_spec(Path(args.group), cpu="none")
    loop = dataclasses.replace(spec.loop, steps=args.steps)
    with tempfile.TemporaryDirectory() as tmp:
        warm = dataclasses.replace(spec, out=Path(tmp) / "compile", cpu=args.cpu,
                                   loop=dataclasses.replace(loop, steps=300,
                                                            eval_every=10 ** 9))
        train_batch([warm], quiet=True)
        timed = dataclasses.replace(spec, out=Path(tmp) / "timed", loop=loop, cpu=args.cpu)
        profile = None if args.plain else cProfile.Profile()
        t0 = time.perf_counter()
        if profile:
            profile.enable()
        train_batch([timed], quiet=True)
        if profile:
            profile.disable()
        wall = time.perf_counter() - t0
    if profile:
        pstats.Stats(profile).sort_stats("tottime").print_stats(25)
    print(f"{len(spec.seeds)} lanes × {args.steps} steps in {wall:.1f} s: "
          f"{len(spec.seeds) * args.steps / wall:.0f} lane-steps/s")


if __name__ == "__main__":
    main()
