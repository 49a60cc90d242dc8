"""The long version of the crash-consistency harness: hundreds of SIGKILLs, each followed by
a rerun to completion that must give the uninterrupted run's files bit for bit.

    .venv/bin/python benchmarks/crash_kills.py [--random 60] [--sweep-random 4] [--seed 0]
                                               [--work DIR] [--batch 25]

Cases (`pglab.crashtest`; tests/training/test_crash_consistency.py is the CI share):

* aimed, TD3 (Pendulum-v1, (16, 16) nets, 400 steps, checkpoints every 100) and PPO
  (CartPole-v1, 512 steps, checkpoints every 128): every hit of every fault point a fresh
  run passes (the claim, every CSV append, every file of every checkpoint, each marker,
  rename, prune and file deletion, done.json), and the resume-side points of runs killed
  first at a staging point (CSV truncation, replacing a damaged checkpoint, reopening a
  finished run for a longer budget);
* aimed, TD3 with two seeds as one vmapped batch: every point of the second lane's
  checkpoints, and the first lane's renames (kills between the lanes' checkpoints);
* random instants in every family (``--random``), several runs per trial process;
* ``process``-backend sweeps killed through their parent while a worker is at a named
  point, at random instants (``--sweep-random``), and while the sweep claims its directory
  (plan.json, sweep.yaml); every sweep kill also checks that the pool workers are gone
  within 5 s.

Prints kills survived / tried per family and every failure; results go to
benchmarks/RESULTS.md by hand, with this command. Run it on one free core
(``taskset -c N``): ~10 minutes here.
"""

from __future__ import annotations

import argparse
import collections
import sys
import tempfile
import time
from pathlib import Path

from pglab.crashtest import Case, Harness


def fresh_cases() -> list[Case]:
    out = []
    # TD3: 5 evaluations, 4 train rows, 4 checkpoints × (agent.npz, replay.npz, loop.json),
    # prunes at 300 (step 100) and 400 (step 200), 4 files deleted per pruned checkpoint.
    td3 = (["claim.locked@1", "atomic-write@1:config.json"]
           + [f"csv.append@{k}:eval.csv" for k in range(1, 6)]
           + [f"csv.append@{k}:train.csv" for k in range(1, 5)]
           + [f"checkpoint.file@{k}" for k in range(1, 13)]
           + [f"checkpoint.complete@{k}" for k in range(1, 5)]
           + [f"checkpoint.renamed@{k}" for k in range(1, 5)]
           + [f"atomic-write@{k}:*/COMPLETE" for k in range(1, 5)]
           + [f"atomic-write@{k}:*/replay.npz" for k in (1, 4)]
           + [f"prune.aside@{k}" for k in (1, 2)]
           + [f"prune.deleting@{k}" for k in range(1, 9)]
           + ["atomic-write@1:done.json"])
    out += [Case("td3", r, checkpointed=_after_first("td3", r)) for r in td3]
    # PPO: 5 evaluations, 4 rollouts, 4 checkpoints × (agent.npz, loop.json).
    ppo = (["claim.locked@1", "atomic-write@1:config.json"]
           + [f"csv.append@{k}:eval.csv" for k in range(1, 6)]
           + [f"csv.append@{k}:train.csv" for k in range(1, 5)]
           + [f"checkpoint.file@{k}" for k in range(1, 9)]
           + [f"checkpoint.complete@{k}" for k in range(1, 5)]
           + [f"checkpoint.renamed@{k}" for k in range(1, 5)]
           + [f"atomic-write@{k}:*/COMPLETE" for k in range(1, 5)]
           + [f"prune.aside@{k}" for k in (1, 2)]
           + [f"prune.deleting@{k}" for k in range(1, 7)]
           + ["atomic-write@1:done.json"])
    out += [Case("ppo", r, checkpointed=_after_first("ppo", r)) for r in ppo]
    # Two lanes: the second lane's checkpoints, and the first's renames.
    x2 = ([f"checkpoint.file@{k}:seed=1/*" for k in range(1, 13)]
          + [f"checkpoint.renamed@{k}:seed=0/*" for k in range(1, 5)]
          + [f"checkpoint.renamed@{k}:seed=1/*" for k in range(1, 5)]
          + [f"prune.deleting@{k}:seed=1/*" for k in (1, 5)])
    out += [Case("td3x2", r) for r in x2]
    return out


def _after_first(family: str, rule: str) -> bool:
    """Whether the point ``rule`` of a fresh run comes after its first checkpoint is in
    place (at step 100 or 128, after that step's train row, evaluation row and files)."""
    name, _, rest = rule.partition("@")
    n = int(rest.split(":")[0]) if rest else 1
    if name == "checkpoint.file":
        return n > {"td3": 3, "ppo": 2}[family]
    if name == "csv.append":
        return n > (2 if "eval.csv" in rule else 1)
    if name == "atomic-write":
        return "done.json" in rule or (n > 1 and ("COMPLETE" in rule or "replay" in rule))
    return name in ("checkpoint.complete", "checkpoint.renamed", "prune.aside",
                    "prune.deleting") and (n > 1 or not name.startswith("checkpoint.comp"))


def resume_cases() -> list[Case]:
    out = []
    for family, last in (("td3", 3), ("ppo", 3)):
        for k in (1, 2, last):
            stage = f"killed:checkpoint.renamed@{k}"
            out += [Case(family, "atomic-write@1:eval.csv", stage, True),
                    Case(family, "atomic-write@1:train.csv", stage, True),
                    Case(family, "claim.locked@1", stage, True),
                    Case(family, "checkpoint.file@1", stage, True)]
        out += [Case(family, "checkpoint.aside@1", f"killed-damaged:checkpoint.renamed@{last}",
                     True),
                Case(family, "checkpoint.renamed@1", f"killed-damaged:checkpoint.renamed@{last}",
                     True),
                Case(family, "atomic-write@1:eval.csv", "killed:csv.append@4:train.csv", True)]
    out += [Case("td3", "claim.done-removed@1", "shorter:300", True),
            Case("td3", "atomic-write@1:config.json", "shorter:300", True),
            Case("td3", "checkpoint.file@1", "shorter:200", True)]
    out += [Case("td3x2", "atomic-write@1:eval.csv", "killed:checkpoint.renamed@2:seed=1/*",
                 True)]
    return out


SWEEP_AIMED = ["claim.locked@1=pause", "checkpoint.file@1=pause", "checkpoint.file@4=pause",
               "checkpoint.complete@2=pause", "prune.deleting@1=pause",
               "csv.append@3=pause:*train.csv", "atomic-write@1=pause:*/done.json"]
SWEEP_CLAIM = ["atomic-write@1=kill:*/sweep.yaml", "atomic-write@1=kill:*/plan.json"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--random", type=int, default=60, help="random kills of single runs")
    ap.add_argument("--sweep-random", type=int, default=4, help="random kills of sweeps")
    ap.add_argument("--batch", type=int, default=25, help="cases per trial process")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--work", type=Path, default=None)
    args = ap.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="pglab-crash-"))
    t0 = time.perf_counter()
    results = []
    with Harness(work, seed=args.seed) as h:
        aimed = fresh_cases() + resume_cases()
        for i in range(0, len(aimed), args.batch):
            batch = aimed[i:i + args.batch]
            results += [("aimed", o) for o in h.kill_cases(batch)]
            _progress(results, t0)
        # One family per trial: runs of one length, so that one random instant finds most
        # of them mid-run.
        families = ["td3", "ppo", "td3x2"]
        plan = sorted((families[k % 3] for k in range(args.random)), key=families.index)
        for i in range(0, len(plan), 10):
            results += [("random", o) for o in h.random_kills(plan[i:i + 10])]
            _progress(results, t0)
        for rule in SWEEP_AIMED:
            results += [("aimed", h.kill_sweep(rule))]
        for _ in range(args.sweep_random):
            results += [("random", h.kill_sweep(None))]
        for rule in SWEEP_CLAIM:
            o = h.kill_sweep(rule)
            o.case = Case("sweep-claim", rule)
            results += [("aimed", o)]
        _progress(results, t0)
    table = collections.defaultdict(lambda: [0, 0, 0])
    for kind, o in results:
        if not o.killed:
            continue
        row = table[o.case.family, kind]
        row[0] += 1
        row[1] += o.survived
        row[2] += bool(o.checkpoints)
    print(f"# crash_kills: seed {args.seed}, {time.perf_counter() - t0:.0f} s, work {work}")
    print("| family | kills | survived | with a checkpoint on disk at the kill |")
    print("|---|---|---|---|")
    for (family, kind), (n, ok, ck) in sorted(table.items()):
        print(f"| {family} ({kind}) | {n} | {ok} | {ck} |")
    n = sum(r[0] for r in table.values())
    ok = sum(r[1] for r in table.values())
    print(f"| all | {n} | {ok} | {sum(r[2] for r in table.values())} |")
    not_killed = sum(not o.killed for _, o in results)
    if not_killed:
        print(f"({not_killed} random cases had finished before their kill: not counted)")
    for kind, o in results:
        if o.killed and o.problems:
            print(f"FAILED {o.case.label}: {'; '.join(o.problems)[:500]}")
    return 0 if ok == n else 1


def _progress(results, t0) -> None:
    bad = sum(1 for _, o in results if o.killed and o.problems)
    print(f"[{time.perf_counter() - t0:6.0f} s] {len(results)} cases, {bad} failed",
          file=sys.stderr, flush=True)


if __name__ == "__main__":
    raise SystemExit(main())
