"""Sweeps end to end on each backend: rerun skips, a killed sweep resumes to the same
results, a killed worker is retried, and the report reads the result."""

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pglab.cli import main
from pglab.runner import expand, run_plan, write_plan

SPEC = """\
name: tiny
envs: [CartPole-v1]
seeds: [0, 1]
steps: 512
evaluation: {every: 256, episodes: 1}
settings: {policy_hidden: [16], value_hidden: [16], max_episode_steps: 50, n_steps: 64,
           n_envs: 2}
configs:
  ppo:
    algo: ppo
    settings: {minibatch_size: 64, epochs: 2}
    grid: {lr: [3.0e-4, 1.0e-3]}
"""
# The backends' own tests: one group of two runs (a run per worker or Ray task).
SMALL = SPEC.replace("name: tiny", "name: small").split("configs:")[0] + """\
configs:
  a2c:
    algo: a2c
"""


def rows(path):
    with open(path) as f:
        return [{k: v for k, v in r.items() if k not in ("wall_time", "steps_per_second")}
                for r in csv.DictReader(f)]


def results(out):
    """Every run's eval.csv and train.csv rows (timings dropped), by run directory."""
    return {str(p.parent.relative_to(out)): (rows(p), rows(p.parent / "train.csv"))
            for p in sorted(Path(out).glob("*/*/*/seed=*/eval.csv"))}


def complete(out, n_runs=4):
    res = results(out)
    assert len(res) == n_runs
    for run, (ev, tr) in res.items():
        assert [r["step"] for r in ev] == ["0", "256", "512"], run
        steps = [r["step"] for r in tr]
        assert steps == sorted(set(steps), key=int) and steps[-1] == "512", run
        assert (Path(out) / run / "done.json").exists()
    return res


def test_local_sweep_completes_and_a_rerun_does_nothing(capsys, tmp_path):
    out = tmp_path / "sweep"
    spec = tmp_path / "tiny.yaml"
    spec.write_text(SPEC)
    assert main(["sweep", str(spec), "--out", str(out), "--quiet"]) == 0
    res = complete(out)
    mtimes = {p: p.stat().st_mtime_ns for p in out.glob("*/*/*/seed=*/done.json")}
    assert main(["sweep", str(spec), "--out", str(out), "--quiet"]) == 0
    assert {p: p.stat().st_mtime_ns for p in mtimes} == mtimes
    assert results(out) == res
    err = capsys.readouterr().err
    assert "4 runs, 2,048 env steps" in err and "sweep complete" in err
    assert main(["report", str(out)]) == 0
    report = (out / "report" / "report.md").read_text()
    assert "curves_CartPole-v1.png" in report and (out / "report" / "report.html").exists()


def test_dry_run_prints_the_plan_and_writes_nothing(capsys, tmp_path):
    spec = tmp_path / "tiny.yaml"
    spec.write_text(SPEC)
    assert main(["sweep", str(spec), "--out", str(tmp_path / "never"), "--dry-run"]) == 0
    err = " ".join(capsys.readouterr().err.split())
    assert "ppo: ppo, 2 grid points (lr ∈ [0.0003, 0.001])" in err
    assert "4 runs, 2,048 env steps; estimated" in err
    assert not (tmp_path / "never").exists()


def test_bad_spec_is_one_message_with_the_line(capsys, tmp_path):
    spec = tmp_path / "bad.yaml"
    spec.write_text(SPEC.replace("grid: {lr:", "grid: {learning_rate:"))
    assert main(["sweep", str(spec), "--out", str(tmp_path / "never")]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert f"{spec}:12: configs.ppo.grid.learning_rate: unknown key" in err
    assert "Traceback" not in err and not (tmp_path / "never").exists()


def _sweep_cmd(spec, out, *extra):
    return [sys.executable, "-m", "pglab.cli", "sweep", str(spec), "--out", str(out),
            "--quiet", *extra]


def _wait_for(predicate, timeout=240):
    deadline = time.time() + timeout
    while time.time() < deadline:
        if predicate():
            return True
        time.sleep(0.1)
    return False


@pytest.mark.slow
def test_killed_sweep_rerun_equals_an_uninterrupted_sweep(tmp_path):
    spec = tmp_path / "tiny.yaml"
    spec.write_text(SPEC)
    # The reference is an uninterrupted sweep by the CLI in a fresh process, exactly like
    # the killed one (same entry point, same process-level XLA settings).
    subprocess.run(_sweep_cmd(spec, tmp_path / "ref"), check=True)
    ref = complete(tmp_path / "ref")
    out = tmp_path / "sweep"
    proc = subprocess.Popen(_sweep_cmd(spec, out))
    # Kill it once the first group has finished and the second has checkpointed.
    assert _wait_for(lambda: len(list(out.glob("*/*/*/seed=*/done.json"))) >= 2
                     and any(out.glob("ppo/*/lr=0.001/seed=*/checkpoints/step_*")))
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert len(list(out.glob("*/*/*/seed=*/done.json"))) < 4
    subprocess.run(_sweep_cmd(spec, out), check=True)
    assert complete(out) == ref


def test_a_full_disk_is_a_clear_error_and_the_rerun_completes(capsys, tmp_path, monkeypatch):
    """ENOSPC while the second group writes: one clear message; the first group's finished
    runs are untouched, nothing half-written is left, and a rerun completes the sweep."""
    import errno

    spec = tmp_path / "tiny.yaml"
    spec.write_text(SPEC)
    out = tmp_path / "sweep"
    real_fsync = os.fsync

    def fsync(fd):
        if len(list(out.glob("*/*/*/seed=*/done.json"))) >= 2:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_fsync(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    assert main(["sweep", str(spec), "--out", str(out), "--quiet"]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "No space left on device" in err and "rerun the same command" in err
    assert "writing " in err  # the file being written is named
    finished = {p: p.read_bytes() for d in out.glob("*/*/*/seed=*")
                if (d / "done.json").exists() for p in d.rglob("*") if p.is_file()}
    assert len({p.parent for p in finished if p.name == "done.json"}) == 2
    assert not list(out.rglob("*.tmp"))
    monkeypatch.setattr(os, "fsync", real_fsync)
    assert main(["sweep", str(spec), "--out", str(out), "--quiet"]) == 0
    complete(out)
    assert {p: p.read_bytes() for p in finished} == finished


def _children(pid):
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as f:
            return [int(x) for x in f.read().split()]
    except OSError:
        return []


@pytest.mark.slow
def test_process_backend_retries_a_killed_worker(tmp_path):
    spec = tmp_path / "small.yaml"
    spec.write_text(SMALL)
    out = tmp_path / "sweep"
    proc = subprocess.Popen(_sweep_cmd(spec, out, "--backend", "process", "--workers", "2"))

    def a_worker_is_training():
        return any(out.glob("*/*/*/seed=*/checkpoints/step_*"))

    assert _wait_for(a_worker_is_training)
    workers = [c for c in _children(proc.pid)
               if "spawn_main" in Path(f"/proc/{c}/cmdline").read_text()]
    assert workers, "no pool worker found"
    os.kill(workers[0], signal.SIGKILL)
    assert proc.wait(timeout=600) == 0
    complete(out, n_runs=2)


@pytest.mark.slow
def test_ray_backend_runs_the_shipped_study(tmp_path):
    """studies/td3_ald.yaml on Ray: configuration (d) on Hopper-v5 at scale 0.0002 (400
    steps, its 2 × 2 grid, 2 seeds), in batches of 4 lanes: two Ray tasks side by side."""
    import dataclasses

    pytest.importorskip("ray", reason="the ray extra (pip install 'pglab[ray]') is in [dev]")
    from pglab.runner import load_sweep, scaled

    root = Path(__file__).resolve().parents[2]
    full = expand(scaled(load_sweep(root / "studies" / "td3_ald.yaml"), 0.0002),
                  tmp_path / "sweep", 0.0002)
    plan = dataclasses.replace(full, groups=tuple(
        g for g in full.groups if g.config == "d" and g.env == "Hopper-v5"))
    assert plan.n_runs == 8 and plan.groups[0].spec.loop.steps == 400
    write_plan(plan)
    import ray
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        status = run_plan(plan, "ray", quiet=True, max_lanes=4)
    finally:
        ray.shutdown()
    assert not status.failed and len(status.tasks) == 2
    for g in plan.groups:
        for d in g.run_dirs:
            assert (d / "done.json").exists()
            ev = [r["step"] for r in rows(d / "eval.csv")]
            assert ev == [str(s) for s in range(0, 401, 40)], d
