"""Claiming run directories: one trainer at a time (the lock), what a killed claim leaves
behind is still claimable, finished and foreign directories are not touched, and CSVs
survive a torn last line."""

import json
import os
import subprocess
import sys
import time

import pytest

from pglab.training.lock import RunLock, RunLocked
from pglab.training.rundir import EVAL_COLUMNS, CSVLog, claim_run_dir

CONFIG = {"algo": "td3", "env_id": "Pendulum-v1", "seed": 0, "steps": 400}


def test_a_second_trainer_is_refused_with_the_holder_s_pid(tmp_path):
    run = tmp_path / "run"
    with claim_run_dir(run, CONFIG) as status:
        assert status == "new"
        assert (run / "lock").read_text().split()[0] == str(os.getpid())
        with pytest.raises(RunLocked) as e:
            with claim_run_dir(run, CONFIG):
                pass
        msg = str(e.value)
        assert f"{run} is being trained by pid {os.getpid()}" in msg and "\n" not in msg
    assert (run / "lock").read_text() == ""   # released: the next holder writes its name
    with claim_run_dir(run, CONFIG) as status:
        assert status == "resume"


def test_the_lock_of_another_process_is_refused_and_a_dead_one_s_taken_over(tmp_path):
    run = tmp_path / "run"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from pglab.training.lock import RunLock; "
         f"RunLock({str(run)!r}).acquire(); print('held', flush=True); time.sleep(60)"],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(RunLocked, match=f"pid {holder.pid}"):
            RunLock(run).acquire()
    finally:
        holder.kill()
        holder.wait()
    # The holder died without releasing anything; its pid is still in the file.
    assert (run / "lock").read_text().split()[0] == str(holder.pid)
    with RunLock(run):
        assert (run / "lock").read_text().split()[0] == str(os.getpid())


def test_a_finished_run_loses_a_dead_trainer_s_name_but_not_a_live_one(tmp_path):
    """A trainer killed after a run's done.json but before it released the run's lock (it
    holds every claimed run until all are trained) leaves the finished run's lock file
    naming a dead pid: the next claim blanks it without taking the run; a live holder's
    name stays."""
    run = tmp_path / "run"
    with claim_run_dir(run, CONFIG):
        (run / "done.json").write_text(json.dumps({"step": 400}))
    (run / "lock").write_text("12345 elsewhere\n")
    with claim_run_dir(run, CONFIG) as status:
        assert status == "done" and (run / "lock").read_text() == ""
    with RunLock(run):   # another trainer, alive (its own descriptor of the lock)
        with claim_run_dir(run, CONFIG) as status:
            assert status == "done"
            assert (run / "lock").read_text().split()[0] == str(os.getpid())


def test_a_claim_killed_before_config_json_landed_is_claimable(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "lock").write_text("12345 elsewhere\n")
    (run / ".config.json.abc123.tmp").write_text('{"half": ')
    with claim_run_dir(run, CONFIG) as status:
        assert status == "new"
        assert sorted(p.name for p in run.iterdir()) == ["config.json", "lock"]


def test_stale_temporaries_are_removed_under_the_lock(tmp_path):
    run = tmp_path / "run"
    with claim_run_dir(run, CONFIG):
        pass
    (run / ".eval.csv.x1y2.tmp").write_text("step\n")
    (run / ".done.json.x1y2.tmp").write_text("{")
    with claim_run_dir(run, CONFIG) as status:
        assert status == "resume"
    assert sorted(p.name for p in run.iterdir()) == ["config.json", "lock"]


def test_foreign_and_finished_directories_are_left_untouched(tmp_path):
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="not a pglab run directory"):
        with claim_run_dir(foreign, CONFIG):
            pass
    assert [p.name for p in foreign.iterdir()] == ["notes.txt"]   # no lock file either
    run = tmp_path / "run"
    with claim_run_dir(run, CONFIG):
        pass
    (run / "done.json").write_text(json.dumps({"step": 400}))
    (run / "lock").unlink()
    before = {p.name: p.stat().st_mtime_ns for p in run.iterdir()}
    time.sleep(0.01)
    with claim_run_dir(run, CONFIG) as status:
        assert status == "done"
    assert {p.name: p.stat().st_mtime_ns for p in run.iterdir()} == before
    with pytest.raises(ValueError, match="different config"):
        with claim_run_dir(run, {**CONFIG, "seed": 1}):
            pass


def test_a_longer_budget_reopens_a_finished_run(tmp_path):
    run = tmp_path / "run"
    with claim_run_dir(run, CONFIG):
        pass
    (run / "done.json").write_text(json.dumps({"step": 400}))
    with claim_run_dir(run, {**CONFIG, "steps": 800}) as status:
        assert status == "resume" and not (run / "done.json").exists()
    assert json.loads((run / "config.json").read_text())["steps"] == 800


def test_a_torn_last_row_is_dropped_when_resuming(tmp_path):
    log = CSVLog(tmp_path / "eval.csv", EVAL_COLUMNS)
    for step in (0, 100, 200):
        log.append({"step": step, "return_mean": -1.5, "return_std": 0.0,
                    "episode_length_mean": 50.0, "wall_time": 1.0})
    with open(tmp_path / "eval.csv", "a") as f:
        f.write("300,-1.2")   # a write cut short by a full disk or a power loss
    log.sync()
    log.truncate_after(200)
    assert [r["step"] for r in log.rows()] == ["0", "100", "200"]
    log.append({"step": 300, "return_mean": -1.0})
    assert (tmp_path / "eval.csv").read_text().splitlines()[-1] == "300,-1.0,,,"


def _hold_lock(run):
    """A process holding the lock of ``run`` (as another trainer would)."""
    holder = subprocess.Popen(
        [sys.executable, "-c", "import time; from pglab.training.lock import RunLock; "
         f"RunLock({str(run)!r}).acquire(); print('held', flush=True); time.sleep(60)"],
        stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    return holder


def test_pglab_train_on_a_run_being_trained_refuses_in_one_line(capsys, tmp_path):
    from pglab.cli import main

    run = tmp_path / "run"
    holder = _hold_lock(run)
    try:
        code = main(["train", "--algo", "td3", "--env", "Pendulum-v1", "--steps", "200",
                     "--quiet", "--cpu", "none", "--out", str(run)])
    finally:
        holder.kill()
        holder.wait()
    err = capsys.readouterr().err
    assert code == 2 and f"is being trained by pid {holder.pid}" in " ".join(err.split())
    assert "Traceback" not in err and [p.name for p in run.iterdir()] == ["lock"]
