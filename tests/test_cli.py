"""The `pglab` command: help texts, the JSON contract of `theory run`, clear errors."""

import json
import re
import subprocess
import sys

import numpy as np
import pytest

from pglab.cli import TREE, main
from pglab.theory.mdp import random_mdp


def run_cli(capsys, *args):
    code = main(list(args))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_top_level_help_lists_every_command(capsys):
    code, out, _ = run_cli(capsys, "--help")
    assert code == 0
    for name in TREE:
        assert name in out
    code, out, _ = run_cli(capsys, "theory", "--help")
    assert code == 0
    for name, cmd in TREE["theory"].items():
        assert name in out and cmd.summary in out


@pytest.mark.parametrize("path", [("theory", n) for n in TREE["theory"]] + [("demo",)])
def test_every_leaf_has_help_describing_every_option(capsys, path):
    with pytest.raises(SystemExit) as e:
        main([*path, "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    cmd = TREE[path[0]] if len(path) == 1 else TREE[path[0]][path[1]]
    import dataclasses

    for f in dataclasses.fields(cmd.config()):
        assert "--" + f.name.replace("_", "-") in out, f.name


def test_train_help_lists_the_registries_choices(capsys):
    from pglab.agents import ALGORITHMS, PRESETS

    with pytest.raises(SystemExit) as e:
        main(["train", "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "{" + ",".join(ALGORITHMS) + "}" in out
    assert "{" + ",".join(PRESETS) + "}" in out


def leaves(tree=TREE, path=()):
    for name, node in tree.items():
        if isinstance(node, dict):
            yield from leaves(node, (*path, name))
        else:
            yield (*path, name)


# tyro's hint for an option, at the end of its help line: "(default: X)".
TYRO_HINT = re.compile(r"\(default: [^()]*\)$")


def test_every_option_shows_its_real_default_once(capsys, monkeypatch):
    # Wide enough that each option's help is one line, so each line can be checked alone.
    monkeypatch.setenv("COLUMNS", "1000")
    for path in leaves():
        with pytest.raises(SystemExit) as e:
            main([*path, "--help"])
        assert e.value.code == 0
        out = capsys.readouterr().out
        assert "{None" not in out and "(default: None)" not in out, path
        assert "(default: )" not in out, path  # an empty tuple's hint
        for line in (ln.strip("│ ") for ln in out.splitlines()):
            hint = TYRO_HINT.search(line)
            said = re.search(r"(?i)\b(default|required)\b", line[:hint.start()] if hint else "")
            assert not (hint and said), (path, line)  # the docstring already names it
    # What the options say instead: the docstring's own default, or "(optional)".
    monkeypatch.setenv("COLUMNS", "1000")
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    lines = [ln.strip("│ ") for ln in capsys.readouterr().out.splitlines()]
    lines = {ln.split()[0]: ln for ln in lines if ln.startswith("--")}
    assert lines["--steps"].endswith("Env steps per seed (default 1 000 000).")
    assert lines["--config"].endswith("(optional)")
    assert lines["--cpu"].endswith("(default: auto)")


def test_parsing_keeps_none_for_options_left_out():
    import tyro

    from pglab.cli import help_registry
    from pglab.training.commands import Train

    cfg = tyro.cli(Train, args=["--algo", "td3", "--seeds", "1", "2"],
                   config=(tyro.conf.DisallowNone,), registry=help_registry())
    assert (cfg.algo, cfg.seeds, cfg.steps, cfg.preset, cfg.set) == ("td3", (1, 2), None,
                                                                    None, ())


def test_set_is_repeatable_and_later_values_win(tmp_path):
    import tyro

    from pglab.cli import help_registry
    from pglab.training.commands import Train, run_spec_of

    cfg = tyro.cli(Train, args=["--algo", "td3", "--env", "Pendulum-v1", "--out",
                                str(tmp_path / "r"), "--set", "tau=0.01", "batch_size=64",
                                "--set", "tau=0.02", "--set", "learning_starts=500"],
                   config=(tyro.conf.DisallowNone,), registry=help_registry())
    spec = run_spec_of(cfg)
    assert (spec.agent.tau, spec.agent.batch_size, spec.loop.learning_starts) == \
        (0.02, 64, 500)


def test_top_level_help_says_what_the_demo_does(capsys):
    _, out, _ = run_cli(capsys, "--help")
    line = next(ln for ln in out.splitlines() if ln.strip().startswith("demo "))
    for what in ("four minutes", "bounds", "TD3-ALD", "PPO vs TRPO", "report.md"):
        assert what in line


def test_unknown_command_is_a_clear_error(capsys):
    code, _, err = run_cli(capsys, "theory", "nope")
    assert code == 2 and "unknown command 'nope'" in err


def test_theory_run_json_contract(capsys):
    code, out, _ = run_cli(capsys, "theory", "run", "--algo", "npg", "--states", "5",
                           "--iters", "200", "--eps", "1e-6", "--json", "--quiet")
    assert code == 0
    rec = json.loads(out)
    for key in ("algo", "iterations", "values", "optimal_value", "final_gap",
                "iterations_to_eps"):
        assert key in rec
    assert rec["algo"] == "npg"
    assert len(rec["values"]) == rec["iterations"] + 1
    assert rec["iterations_to_eps"] == rec["iterations"]  # stopped at the first ε-hit
    assert rec["final_gap"] == pytest.approx(rec["optimal_value"] - rec["values"][-1])
    assert 0 <= rec["final_gap"] <= 1e-6


def test_theory_run_entropy_npg_has_soft_fields(capsys):
    code, out, _ = run_cli(capsys, "theory", "run", "--algo", "entropy-npg", "--states", "5",
                           "--iters", "50", "--tau", "0.5", "--json", "--quiet")
    rec = json.loads(out)
    assert code == 0 and len(rec["soft_values"]) == len(rec["values"])
    assert rec["soft_values"][-1] == pytest.approx(rec["soft_optimal_value"], abs=1e-6)
    assert rec["iterations_to_eps"] is None


def test_theory_run_loads_an_npz_and_plots(capsys, tmp_path):
    path = tmp_path / "m.npz"
    random_mdp(5, 3, 0.9, seed=4).save(path)
    png = tmp_path / "run.png"
    code, out, _ = run_cli(capsys, "theory", "run", "--mdp", str(path), "--algo",
                           "policy-iteration", "--iters", "20", "--json", "--quiet",
                           "--plot", str(png))
    rec = json.loads(out)
    assert code == 0 and rec["final_gap"] == pytest.approx(0.0, abs=1e-12)
    assert png.stat().st_size > 10_000


@pytest.mark.parametrize("args, needle", [
    (("--gamma", "1.5"), "gamma is 1.5, must be in [0, 1)"),
    (("--step-size", "-1"), "--step-size is -1.0, must be"),
    (("--eps", "0"), "--eps is 0.0, must be > 0"),
    (("--mdp", "nowhere.npz"), "does not exist"),
    (("--mdp", "cube"), "--mdp must be one of"),
    (("--algo", "entropy-npg", "--step-size", "5"), "needs 0 < η ≤ (1−γ)/τ"),
])
def test_theory_run_bad_input(capsys, args, needle):
    code, _, err = run_cli(capsys, "theory", "run", "--states", "5", "--quiet", *args)
    assert code == 2
    assert needle in " ".join(err.split())


def test_bad_npz_file_is_refused(capsys, tmp_path):
    bad = tmp_path / "bad.npz"
    np.savez(bad, P=np.ones((2, 1, 2)) / 2, r=np.zeros((2, 1)), gamma=0.9,
             rho=np.array([0.3, 0.3]))
    code, _, err = run_cli(capsys, "theory", "run", "--mdp", str(bad), "--quiet")
    assert code == 2 and "rho sums to 0.6" in err


def test_console_script_is_installed():
    """The `pglab` script pyproject installs next to this interpreter, not `python -m`."""
    from pathlib import Path

    script = Path(sys.executable).parent / "pglab"
    assert script.is_file(), f"{script}: no console script (pip install -e . installs it)"
    out = subprocess.run([str(script), "--help"], capture_output=True, text=True,
                         check=True).stdout
    assert "theory" in out and "train" in out and "sweep" in out


def test_theory_compare_writes_plot_and_table(capsys, tmp_path):
    png = tmp_path / "cmp.png"
    code, out, _ = run_cli(capsys, "theory", "compare", "--states", "5", "--iters", "300",
                           "--eps", "0.05", "--plot", str(png), "--json", "--quiet")
    rec = json.loads(out)
    assert code == 0 and png.stat().st_size > 20_000
    methods = [r["method"] for r in rec["table"]]
    assert methods == ["pga", "softmax-pg", "log-barrier-pg", "npg", "entropy-npg", "cpi",
                       "policy-iteration", "value-iteration"]
    assert all(r["bound_iterations"] > 0 for r in rec["table"])


def test_theory_two_state_and_lqr(capsys, tmp_path):
    code, out, _ = run_cli(capsys, "theory", "two-state", "--iters", "2000", "--json",
                           "--quiet", "--plot", str(tmp_path / "ts.png"))
    rows = {(r["method"], r["step_size"]): r for r in json.loads(out)["rows"]}
    assert code == 0
    assert [rows[("npg", e)]["iterations_to_tol"] for e in (0.01, 0.1, 1.0)] == [5, 2, 2]
    assert rows[("softmax-pg", 1.0)]["iterations_to_tol"] is None
    code, out, _ = run_cli(capsys, "theory", "lqr", "--json", "--plot", str(tmp_path / "l.png"))
    rec = json.loads(out)
    ends = {r["gradient"]: r["final_k"] for r in rec["rows"]}
    assert code == 0 and rec["optimal_gain"] == pytest.approx(-0.90755, abs=1e-5)
    assert abs(ends["natural"] - rec["optimal_gain"]) < abs(ends["vanilla"] - rec["optimal_gain"])
    code, _, err = run_cli(capsys, "theory", "lqr", "--k0", "5")
    assert code == 2 and "--k0 is 5.0, which is unstable" in err


def test_theory_hard_bad_chain_length(capsys):
    code, _, err = run_cli(capsys, "theory", "hard", "--chain-lengths", "3", "--quiet")
    assert code == 2 and "--chain-lengths are [3]" in err


# --------------------------------------------------------------------------- idle warm-up


def test_idle_warmup_is_a_warm_up_as_long_as_the_budget():
    from pglab.settings import idle_warmup
    from pglab.training.spec import LoopConfig, OnPolicyLoopConfig

    msg = idle_warmup(LoopConfig(steps=4000))  # learning_starts 10 000 by default
    assert msg is not None and "learning_starts 10,000 ≥ steps 4,000" in msg
    assert "no update ever happens" in msg
    assert idle_warmup(LoopConfig(steps=4000, learning_starts=4000)) is not None
    assert idle_warmup(LoopConfig(steps=4001, learning_starts=4000)) is None
    # Random actions for the whole budget still leave the updates (on random data).
    assert idle_warmup(LoopConfig(steps=4000, learning_starts=100, random_steps=9000)) is None
    assert idle_warmup(OnPolicyLoopConfig(steps=10)) is None  # no warm-up: updates per rollout
    # A run's config.json: steps at the top, learning_starts under loop.
    assert idle_warmup({"steps": 500, "learning_starts": 500}) is not None
    assert idle_warmup({"steps": 500}) is None


def test_train_warns_before_a_run_that_never_updates(capsys, monkeypatch, tmp_path):
    import warnings

    import pglab
    import pglab.api

    started = []
    monkeypatch.setattr(pglab.api, "run_spec", lambda spec, **kw: started.append(spec) or [])
    with pytest.warns(UserWarning, match=r"pglab.train\('td3', 'Pendulum-v1'\): "
                                         r"learning_starts 10,000 ≥ steps 4,000"):
        pglab.train("td3", "Pendulum-v1", out=tmp_path / "a", steps=4000)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        pglab.train("td3", "Pendulum-v1", out=tmp_path / "b", steps=4000,
                    config={"learning_starts": 1000})
    code, _, err = run_cli(capsys, "train", "--algo", "sac", "--env", "Pendulum-v1",
                           "--steps", "4000", "--out", str(tmp_path / "c"))
    assert code == 0 and len(started) == 3
    assert ("pglab train: warning: learning_starts 10,000 ≥ steps 4,000: the random warm-up "
            "covers the whole budget") in " ".join(err.split())


IDLE_SPEC = """\
name: idle
envs: [Pendulum-v1, MountainCarContinuous-v0]
seeds: [0, 1]
steps: 4000
evaluation: {every: 1000, episodes: 2}
configs:
  a:
    algo: td3
    grid: {tau: [0.005, 0.01]}
  b:
    algo: sac
    settings: {learning_starts: 1000}
  c:
    algo: ppo
"""


def test_sweep_plan_names_envs_grids_runs_and_runs_that_never_update(capsys, tmp_path):
    spec = tmp_path / "idle.yaml"
    spec.write_text(IDLE_SPEC)
    assert main(["sweep", str(spec), "--out", str(tmp_path / "never"), "--dry-run"]) == 0
    err = " ".join(capsys.readouterr().err.split())
    assert "3 configurations × 2 envs (Pendulum-v1, MountainCarContinuous-v0), seeds 0, 1" in err
    assert "a: td3, 2 grid points (tau ∈ [0.005, 0.01]) × 2 envs × 2 seeds = 8 runs" in err
    assert "b: sac, 1 grid point (no grid) × 2 envs × 2 seeds = 4 runs" in err
    assert ("warning: a on every env (8 runs): learning_starts 10,000 ≥ steps 4,000") in err
    assert err.count("warning:") == 1  # b starts learning at 1 000, c is on-policy
    assert not (tmp_path / "never").exists()


def test_report_marks_runs_that_never_updated(capsys, tmp_path):
    """Two configurations on one task, one seed each: a's config.json has learning_starts ≥
    steps, b's does not; the report names a and marks its run."""
    runs = []
    for config, starts in (("a", 10_000), ("b", 100)):
        rel = f"{config}/E-v0/default/seed=0"
        d = tmp_path / rel
        d.mkdir(parents=True)
        (d / "config.json").write_text(json.dumps(
            {"algo": "td3", "steps": 4000, "loop": {"learning_starts": starts}}))
        (d / "eval.csv").write_text("step,return_mean,return_std,episode_length_mean,wall_time"
                                    "\n0,-1.0,0.0,10.0,0.0\n4000,-1.0,0.0,10.0,1.0\n")
        (d / "done.json").write_text("{}")
        runs.append({"id": config, "config": config, "env": "E-v0", "grid": {},
                     "grid_name": "default", "seed": 0, "run_dir": rel})
    plan = {"name": "idle", "kind": "rl", "scale": 1.0, "created": "x", "steps": 4000,
            "eval_every": 4000, "eval_episodes": 1, "seeds": [0], "envs": ["E-v0"],
            "configs": {c: {"algo": "td3", "preset": None, "grid_keys": [], "summary": ""}
                        for c in "ab"}, "runs": runs}
    (tmp_path / "plan.json").write_text(json.dumps(plan))
    code, _, _ = run_cli(capsys, "report", str(tmp_path))
    md = " ".join((tmp_path / "report" / "report.md").read_text().split())
    assert code == 0
    assert ("Warning: 1 run never updated (a on every task): learning_starts 10,000 ≥ steps "
            "4,000") in md
    import csv

    with open(tmp_path / "report" / "runs.csv") as f:
        problems = {r["config"]: r["problem"] for r in csv.DictReader(f)}
    assert problems["a"].startswith("never updated: learning_starts 10,000")
    assert problems["b"] == ""
