"""Crash consistency, by fault injection: SIGKILL training at named points (inside
checkpoint writes, pruning, CSV appends and truncations, the run-directory claim, done.json,
a sweep's claim of its directory) and at random instants, rerun to completion, and require
the files of an uninterrupted run, bit for bit (`pglab.crashtest`). A killed sweep's pool
workers must die with it. A full disk or a permission error in the same windows stops the
run with one message naming the file, and the rerun completes.

This is the CI share (21 aimed kills, 10 random ones, 2 sweeps): one or two kills per kind of
point; ``make benchmark-crash`` runs the long version (benchmarks/crash_kills.py): every hit of
every fault point.
"""

import re

import pytest

from pglab.crashtest import Case, Harness, compare_runs

AIMED = [
    # off-policy TD3, one seed: a fresh run (checkpoints at 100, 200, 300, 400; three files
    # each: agent.npz, replay.npz, loop.json)
    Case("td3", "claim.locked@1"),
    Case("td3", "atomic-write@1:config.json"),
    Case("td3", "csv.append@1:eval.csv"),
    Case("td3", "checkpoint.file@1"),
    Case("td3", "checkpoint.complete@1"),
    Case("td3", "checkpoint.renamed@1", checkpointed=True),
    Case("td3", "prune.aside@1", checkpointed=True),
    Case("td3", "prune.deleting@2", checkpointed=True),
    Case("td3", "checkpoint.renamed@4", checkpointed=True),     # the last one, before its prune
    Case("td3", "atomic-write@1:done.json", checkpointed=True),
    # ... and resuming one: truncating its CSVs, replacing a damaged checkpoint of the
    # step it resumes to, reopening a finished run for a longer budget
    Case("td3", "atomic-write@1:eval.csv", "killed:checkpoint.renamed@3", True),
    Case("td3", "atomic-write@1:train.csv", "killed:csv.append@4:train.csv", True),
    Case("td3", "checkpoint.aside@1", "killed-damaged:checkpoint.renamed@3", True),
    Case("td3", "claim.done-removed@1", "shorter:300", True),
    # two seeds as one vmapped batch, killed between the lanes' checkpoints
    Case("td3x2", "checkpoint.file@2:seed=1/*"),
    Case("td3x2", "checkpoint.renamed@2:seed=1/*", checkpointed=True),
    # on-policy PPO (checkpoints at 128 … 512; two files each)
    Case("ppo", "checkpoint.file@3", checkpointed=True),
    Case("ppo", "prune.deleting@1", checkpointed=True),
    Case("ppo", "csv.append@2:train.csv", checkpointed=True),
    Case("ppo", "atomic-write@1:train.csv", "killed:checkpoint.renamed@2", True),
    Case("ppo", "atomic-write@1:done.json", checkpointed=True),
]
RANDOM = ["td3", "ppo"] * 5


@pytest.fixture(scope="module")
def harness(tmp_path_factory):
    with Harness(tmp_path_factory.mktemp("crash"), seed=12) as h:
        yield h


def failures(outcomes):
    return "\n".join(f"{o.case.label} ({o.out}): " + "; ".join(o.problems)
                     for o in outcomes if o.problems)


@pytest.mark.slow
def test_kills_at_named_points_leave_every_run_resumable_to_the_same_result(harness):
    outcomes = harness.kill_cases(AIMED)
    assert not failures(outcomes), failures(outcomes)
    # The kills came where they were aimed, and those meant to find checkpoints found them.
    for o in outcomes:
        assert o.fired == o.case.rule.split(":")[0].split("@")[0], (o.case.label, o.fired)
    assert sum(bool(o.checkpoints) for o in outcomes) >= 12


@pytest.mark.slow
def test_kills_at_random_instants_leave_every_run_resumable_to_the_same_result(harness):
    outcomes = harness.random_kills(RANDOM)
    assert not failures(outcomes), failures(outcomes)
    killed = [o for o in outcomes if o.killed]
    assert len(killed) >= 6 and sum(bool(o.checkpoints) for o in killed) >= 3


@pytest.mark.slow
def test_a_killed_sweep_s_workers_die_with_it_and_the_rerun_finishes_every_run(harness):
    """The issue's scenario: SIGKILL `pglab sweep --backend process --workers 2` while a
    worker is inside a checkpoint write; its workers must be gone within seconds (they used
    to train on, beside the rerun's), and the rerun must finish every run, as if
    uninterrupted."""
    o = harness.kill_sweep("checkpoint.file@4=pause", orphan_timeout=5.0)
    assert o.fired == "checkpoint.file" and o.checkpoints, o
    assert not o.problems, o.problems


@pytest.mark.slow
def test_a_sweep_killed_while_claiming_its_directory_reruns(harness):
    # Killed with sweep.yaml written and plan.json not yet (the long version also kills it
    # inside sweep.yaml's write).
    o = harness.kill_sweep("atomic-write@1=kill:*/plan.json")
    assert not o.problems, o.problems


# ---------------------------------------------------------------------------------------
# a full disk, a permission error (the runner's `pglab train`, with the fault in force)


ARGS = ["train", "--algo", "td3", "--env", "Pendulum-v1", "--steps", "400", "--quiet",
        "--cpu", "none", "--set", "learning_starts=100", "actor_hidden=[16,16]",
        "critic_hidden=[16,16]", "batch_size=32", "eval_every=100", "eval_episodes=1",
        "max_episode_steps=50", "log_every=100"]


@pytest.fixture(scope="module")
def uninterrupted(harness):
    out = harness.work / "disk-ref"
    code, err = harness.cli([*ARGS, "--out", str(out)])
    assert code == 0, err
    return out


@pytest.mark.parametrize("rule", [
    "checkpoint.file@4=enospc", "checkpoint.complete@2=enospc", "prune.aside@1=eacces",
    "prune.deleting@1=enospc", "csv.append@3=enospc", "atomic-write@1=eacces:*/done.json",
])
def test_a_full_disk_or_a_permission_error_names_the_file_and_the_rerun_completes(
        harness, uninterrupted, rule):
    out = harness.work / "disk" / rule.replace("/", "_")
    code, err = harness.cli([*ARGS, "--out", str(out)], faults=rule)
    err = " ".join(err.split())
    assert code == 2 and "Traceback" not in err, err
    written = re.search(r"error writing (\S+):", err)
    assert written and written[1].startswith(str(out)), err
    if "=enospc" in rule:
        assert "No space left on device" in err and "free some space and rerun" in err
    else:
        assert "Permission denied" in err
    code, err = harness.cli([*ARGS, "--out", str(out)])
    assert code == 0, err
    assert not compare_runs(out, uninterrupted)
