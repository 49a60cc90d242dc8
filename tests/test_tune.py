"""`pglab tune`: spec errors with file, line and key; the objective's normalisation; a study
killed with SIGKILL mid-trial and rerun (the trial resumes from its checkpoint, nothing is
duplicated), a pruned trial recorded as pruned, and the report of the tune directory."""

import csv
import json
import os
import signal
import subprocess
import sys

import optuna
import pytest

from pglab.cli import main
from pglab.tune import SpecError, parse_tune
from pglab.tune.study import combine, seed_score


# REINFORCE is the cheapest agent to compile. Every trial below uses the same lr, so one
# compiled program serves the study; max_episode_steps (a loop setting, not compiled in)
# makes a trial deterministically worse: with a 5-step limit every evaluation returns 5,
# with 50 steps these seeds' policies return 45 to 50.
SPEC = """\
name: tiny
envs: [CartPole-v1]
seeds: [0, 1]
steps: 256
evaluation: {every: 64, episodes: 1}
settings: {policy_hidden: [8], value_hidden: [8], n_steps: 64, n_envs: 1}
configs:
  reinforce:
    algo: reinforce
search:
  lr: {type: float, low: 1.0e-4, high: 1.0e-2, log: true}
  max_episode_steps: {type: categorical, choices: [5, 50]}
objective: {last_k: 2}
pruning: {startup_trials: 2}
"""


def test_spec_errors_name_the_file_line_and_key(tmp_path, capsys):
    def error(text):
        with pytest.raises(SpecError) as e:
            parse_tune(text, "t.yaml")
        return str(e.value)

    assert error(SPEC.replace("  lr: {type: float", "  lrr: {type: float")).startswith(
        "t.yaml:11: search.lrr.low: unknown key 'lrr' for ReinforceConfig; did you mean 'lr'?")
    assert error(SPEC.replace("low: 1.0e-4", "low: -1.0")) == \
        "t.yaml:11: search.lr.low: a log-uniform range needs low > 0, got -1.0"
    assert error(SPEC.replace("log: true}", "log: false}").replace("low: 1.0e-4", "low: -1.0")
                 ) == "t.yaml:11: search.lr.low: lr must lie in (0, inf), got -1.0"
    assert error(SPEC.replace("choices: [5, 50]", "choices: [0, 50]")) == \
        "t.yaml:12: search.max_episode_steps.choices: max_episode_steps must be an integer " \
        "in [1, inf], got 0"
    assert error(SPEC.replace("type: categorical", "type: choice")).startswith(
        "t.yaml:12: search.max_episode_steps.type: must be one of float, int, categorical")
    assert error(SPEC.replace("objective: {last_k: 2}", "objective: {last_k: 0}")) == \
        "t.yaml:13: objective.last_k: must be a positive integer, got 0"
    assert error(SPEC.replace("pruning:", "prunning:")).startswith(
        "t.yaml:14: prunning: unknown key; did you mean 'pruning'?")
    # The sweep part is checked by the sweep's own parser, lines kept.
    assert error(SPEC.replace("algo: reinforce", "algo: reinforse")).startswith(
        "t.yaml:9: configs.reinforce.algo: unknown algorithm 'reinforse'")
    assert error(SPEC.replace("n_envs: 1}", "n_envs: 1, n_env: 3}")).startswith(
        "t.yaml:6: settings.n_env: unknown key 'n_env'")
    assert "search it or fix it, not both" in error(SPEC.replace("n_envs: 1}", "n_envs: 1, lr: 0.1}"))
    # On the command line: one paragraph, exit code 2, nothing created.
    spec = tmp_path / "bad.yaml"
    spec.write_text(SPEC.replace("high: 1.0e-2", "high: 1.0e-5"))
    assert main(["tune", str(spec), "--trials", "2", "--out", str(tmp_path / "never")]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert f"{spec}:11: search.lr.high: must be greater than low (0.0001), got 1e-05" in err
    assert "Traceback" not in err and not (tmp_path / "never").exists()


def test_the_grid_sampler_takes_every_point_of_a_finite_space():
    from pglab.tune.study import grid_points

    finite = parse_tune(SPEC.replace("{type: float, low: 1.0e-4, high: 1.0e-2, log: true}",
                                     "{type: float, low: 0.001, high: 0.003, step: 0.001}"))
    assert [(round(p["lr"], 6), p["max_episode_steps"]) for p in grid_points(finite)] == \
        [(0.001, 5), (0.001, 50), (0.002, 5), (0.002, 50), (0.003, 5), (0.003, 50)]
    with pytest.raises(ValueError, match="search.lr is a continuous float range"):
        grid_points(parse_tune(SPEC))


def test_without_optuna_the_error_names_the_extra(monkeypatch):
    from pglab.tune.study import require_optuna

    monkeypatch.setitem(sys.modules, "optuna", None)   # what a missing package imports as
    with pytest.raises(ValueError, match=r"needs Optuna: pip install 'pglab\[tune\]'"):
        require_optuna()


def test_several_envs_are_normalised_by_a_fixed_reference_range():
    two = SPEC.replace("envs: [CartPole-v1]", "envs: [CartPole-v1, Acrobot-v1]")
    tune = parse_tune(two, "t.yaml")
    # Defaults: random actions (computed once per study) to gymnasium's reward_threshold.
    assert tune.objective.reference == {"CartPole-v1": ("random", 475.0),
                                        "Acrobot-v1": ("random", -100.0)}
    given = parse_tune(two.replace("{last_k: 2}", "{last_k: 2, reference: {Acrobot-v1: "
                                                  "[-500, -50]}}"), "t.yaml")
    assert given.objective.reference["Acrobot-v1"] == (-500.0, -50.0)
    with pytest.raises(SpecError, match=r"t.yaml:1\d: objective.reference.Pendulum-v1: "
                                        r"gymnasium gives Pendulum-v1 no reward_threshold"):
        parse_tune(two.replace("Acrobot-v1", "Pendulum-v1").replace(
            "algo: reinforce", "algo: reinforce\n    settings: {n_steps: 64}"), "t.yaml")
    # A seed's score is the mean of its last k evaluations; envs average after normalising.
    rows = [{"step": s, "return_mean": v} for s, v in ((0, 1.0), (128, 3.0), (256, 5.0))]
    assert seed_score(rows, 2) == 4.0 and seed_score(rows, 2, upto=128) == 2.0
    assert combine({"a": 30.0, "b": -75.0}, {"a": [20.0, 120.0], "b": [-100.0, -50.0]}) == \
        pytest.approx((0.1 + 0.5) / 2)
    assert combine({"a": 30.0}, None) == 30.0


def _states(storage):
    study = optuna.load_study(study_name="tiny", storage=storage)
    return {t.number: t for t in study.trials}


def _eval_rows(run_dir):
    with open(run_dir / "eval.csv") as f:
        return [{k: v for k, v in r.items() if k != "wall_time"} for r in csv.DictReader(f)]


def _eval_steps(run_dir):
    return [int(r["step"]) for r in _eval_rows(run_dir)]


# Every trial's lr is the same (one compile), which Optuna's importances and slice plot
# note; the report must still be written.
@pytest.mark.filterwarnings("ignore:Target and region quantiles:UserWarning",
                            "ignore:Attempting to set identical low and high:UserWarning")
def test_a_killed_study_resumes_its_trial_then_prunes_and_reports(tmp_path, capsys):
    spec = tmp_path / "tiny.yaml"
    spec.write_text(SPEC)
    out = tmp_path / "tune"
    storage = f"sqlite:///{tmp_path / 'shared.db'}"   # --storage: a database outside OUT
    # The trials' parameters are fixed beforehand (Optuna's enqueue_trial), so which trial
    # the pruner stops does not depend on the sampler: two at 50 steps, then one at 5.
    study = optuna.create_study(study_name="tiny", storage=storage, direction="maximize")
    for steps in (50, 50, 5):
        study.enqueue_trial({"lr": 1e-3, "max_episode_steps": steps})
    args = ["tune", str(spec), "--trials", "3", "--out", str(out), "--storage", storage,
            "--pruner", "median", "--quiet"]
    # SIGKILL when trial 1's seed 0 has its step-128 checkpoint and seed 1 does not yet.
    # The rerun, in this process, loads the killed one's compiled programs from the suite's
    # persistent XLA cache (tests/conftest.py), where there is one.
    killed = subprocess.run([sys.executable, "-m", "pglab.cli", *args],
                            env={**os.environ, "PGLAB_FAULTS": "checkpoint.renamed@3:*trial=1/*"},
                            capture_output=True, text=True)
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    trials = _states(storage)
    assert [t.state.name for t in trials.values()] == ["COMPLETE", "RUNNING", "WAITING"]
    seed0 = out / "trial=1" / "CartPole-v1" / "seed=0"
    before = (seed0 / "eval.csv").read_text().splitlines()
    assert not (seed0 / "done.json").exists()

    capsys.readouterr()
    assert main(args) == 0
    assert "trial 1 (resumed): complete" in capsys.readouterr().err
    trials = _states(storage)
    assert len(trials) == 3 and sorted(p.name for p in out.glob("trial=*")) == \
        ["trial=0", "trial=1", "trial=2"]
    # The interrupted trial went on from its checkpoint: its first rows are untouched (a
    # restart would have rewritten their wall times), and it ends exactly as trial 0, which
    # ran the same parameters and seeds uninterrupted: same rows, same reported values.
    assert (seed0 / "eval.csv").read_text().splitlines()[:3] == before[:3]
    for t in (trials[0], trials[1]):
        assert t.state.name == "COMPLETE"
        assert t.params == {"lr": 1e-3, "max_episode_steps": 50}
        assert sorted(t.intermediate_values) == [0, 64, 128, 192, 256]
    assert trials[1].value == trials[0].value > 5
    assert trials[1].intermediate_values == trials[0].intermediate_values
    for s in (0, 1):
        runs = [out / f"trial={n}" / "CartPole-v1" / f"seed={s}" for n in (0, 1)]
        assert _eval_rows(runs[0]) == _eval_rows(runs[1])
        assert [r["step"] for r in _eval_rows(runs[1])] == ["0", "64", "128", "192", "256"]
    # Trial 2 is below the median of the two before it at step 64: pruned there. The seed
    # whose evaluation completed the step stops at it, the other at its next row.
    pruned = trials[2]
    assert pruned.state.name == "PRUNED" and pruned.intermediate_values == {0: 5.0, 64: 5.0}
    for s in (0, 1):
        run = out / "trial=2" / "CartPole-v1" / f"seed={s}"
        assert json.loads((run / "done.json").read_text())["stopped_early"] is True
        assert _eval_steps(run)[:2] == [0, 64] and _eval_steps(run)[-1] <= 128

    # A third run finds the study complete and touches nothing.
    mtimes = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()
              and p.name != "lock"}   # a lock file names its latest holder
    assert main(args) == 0
    assert {p: p.stat().st_mtime_ns for p in mtimes} == mtimes and len(_states(storage)) == 3

    assert main(["report", str(out)]) == 0
    report = out / "report"
    best = json.loads((report / "best_trial.json").read_text())
    assert best["number"] == 0 and best["value"] == trials[0].value
    assert best["params"] == trials[0].params
    assert best["config"]["CartPole-v1"]["agent"]["lr"] == 1e-3
    assert best["config"]["CartPole-v1"]["loop"]["max_episode_steps"] == 50
    with open(report / "trials.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(r["number"], r["state"], r["param max_episode_steps"]) for r in rows] == \
        [("0", "COMPLETE", "50"), ("1", "COMPLETE", "50"), ("2", "PRUNED", "5")]
    for name in ("optimization_history", "slice", "intermediate_values"):
        assert (report / f"{name}.png").stat().st_size > 1000
    md = (report / "report.md").read_text()
    assert f"Trial 0 (`trial=0/`): value {trials[0].value:.6g}" in md and (report / "report.html").exists()
    assert "param_importances.png" in md or "Parameter importances: not drawn" in md
