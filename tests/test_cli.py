"""The `pglab` command: help texts, the JSON contract of `theory run`, clear errors."""

import json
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
    assert "{None," + ",".join(ALGORITHMS) + "}" in out
    assert "{None," + ",".join(PRESETS) + "}" in out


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
