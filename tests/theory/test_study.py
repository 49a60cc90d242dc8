"""Theory studies: the spec's errors, --scale, the runner's numbers, resume, and the report.

One tiny study (|S| = 5, |A| = 3 like conftest's `mdp`, so compiled evaluation code is
shared; 3 methods, T = 60) runs once per test session and is shared by the tests below.
"""

import csv
import json
import fcntl
import math
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from pglab.results.theory_report import is_theory_sweep, write_theory_report
from pglab.runner.spec import SpecError
from pglab.theory.driver import iterations_to_eps, run
from pglab.theory.experiments import build_mdp
from pglab.theory.methods import default_step_size
from pglab.theory.study import (
    cells,
    is_theory_spec,
    load_theory_study,
    n_runs,
    parse_theory_study,
    plan_lines,
    run_theory_study,
    scaled_theory_study,
)

TINY = """\
kind: theory
name: tiny
iterations: 60
eps: 1.0e-2
mdp: {family: random, actions: 3}
states: [5]
gammas: [0.5, 0.8]
seeds: [0, 1]
methods:
  npg: {step_size: [0.5, default]}
  pga: {step_size: [default, 1.0]}
  entropy-npg: {step_size: [default, 0.5*default]}
"""


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="session")
def study_dir(tmp_path_factory):
    """The tiny study, run once per test session: under `pytest -n 2` the first worker runs
    it under a file lock and the other reuses it (compiling its programs is most of this
    file's time). Tests only read it; the one that resumes a study works on a copy."""
    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # this session's directory, shared by its workers
    out = root / "theory_study_tiny"
    with open(root / "theory_study_tiny.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (out / "results.csv").exists():
            run_theory_study(parse_theory_study(TINY, "tiny.yaml"), out, quiet=True)
    return out


# ----------------------------------------------------------------------------- the spec


@pytest.mark.parametrize("edit, where, key, words", [
    (("iterations: 60", "iteration: 60"), 3, "iteration", "did you mean 'iterations'"),
    (("  npg: {", "  npgg: {"), 10, "methods.npgg", "did you mean 'npg'"),
    (("  npg: {", "  reinforce: {"), 10, "methods.reinforce", "exact methods"),
    (("gammas: [0.5, 0.8]", "gammas: [0.5, 1.0]"), 7, "gammas.1", "[0, 1)"),
    (("[0.5, default]", "[-0.5, default]"), 10, "methods.npg.step_size.0", "> 0"),
    (("[0.5, default]", "[0.5, fast]"), 10, "methods.npg.step_size.1", "'default'"),
    (("eps: 1.0e-2", "eps: 0"), 4, "eps", "> 0"),
    (("states: [5]", "states: [5, 0]"), 6, "states.1", "positive integer"),
    (("{step_size: [0.5, default]}", "{step_size: [0.5], tau: 0.1}"), 10,
     "methods.npg.tau", "allowed keys: step_size"),
    (("[default, 0.5*default]", "[3*default]"), 12, "methods.entropy-npg.step_size.0",
     "(1−γ)/τ"),
    (("kind: theory", "kind: rl"), 1, "kind", "kind: theory"),
    (("family: random", "family: bandit"), 5, "mdp.family", "fixed size"),
])
def test_parse_errors_name_the_line_and_key(edit, where, key, words):
    text = TINY.replace(*edit)
    assert text != TINY
    with pytest.raises(SpecError) as e:
        parse_theory_study(text, "spec.yaml")
    msg = str(e.value)
    assert msg.startswith(f"spec.yaml:{where}: {key}: "), msg
    assert words in msg


def test_cpi_takes_no_step_size_and_defaults_resolve():
    with pytest.raises(SpecError, match=r"spec.yaml:10: methods.cpi.step_size: .*fixes its own"):
        parse_theory_study(TINY.replace("npg: {step_size: [0.5, default]}",
                                        "cpi: {step_size: [1.0]}"), "spec.yaml")
    st = parse_theory_study(TINY.replace("npg: {step_size: [0.5, default]}", "cpi: {}"))
    cpi = next(m for m in st.methods if m.name == "cpi")
    assert cpi.labels == ("rule",)
    ent = next(m for m in st.methods if m.name == "entropy-npg")
    assert ent.labels == ("default", "0.5*default") and ent.tau is None  # τ auto


def test_scaled_keeps_ends_and_two_values():
    st = parse_theory_study(TINY.replace("states: [5]", "states: [5, 10, 20, 40, 80]")
                            .replace("seeds: [0, 1]", "seeds: [0, 1, 2, 3]")
                            .replace("[0.5, default]", "[0.1, 0.5, 1.0, 5.0, default]"))
    small = scaled_theory_study(st, 0.2)
    assert small.iterations == 12 and small.scale == 0.2
    assert small.states == (5, 80) and small.gammas == (0.5, 0.8) and small.seeds == (0, 1)
    npg = next(m for m in small.methods if m.name == "npg")
    assert npg.labels == ("0.1", "default")
    assert scaled_theory_study(st, 0.5).states == (5, 20, 80)
    assert scaled_theory_study(st, 1.0) is st
    assert small.study_id != st.study_id  # a scaled study is another study
    with pytest.raises(ValueError, match=r"--scale must lie in \(0, 1\]"):
        scaled_theory_study(st, 0)


def test_spec_sniffing_and_the_shipped_study(tmp_path):
    assert is_theory_spec("studies/theory_rates.yaml")
    assert not is_theory_spec("studies/td3_ald.yaml")
    assert not is_theory_spec(tmp_path / "missing.yaml")
    broken = tmp_path / "broken.yaml"
    broken.write_text("kind: theory\nstates: [5\n")
    assert is_theory_spec(broken)  # so its YAML error comes from the theory parser
    with pytest.raises(SpecError, match="broken.yaml:3:1: invalid YAML"):
        load_theory_study(broken)
    st = load_theory_study("studies/theory_rates.yaml")
    assert {m.name for m in st.methods} == {"pga", "softmax-pg", "log-barrier-pg", "npg",
                                             "entropy-npg", "cpi"}
    assert max(st.gammas) >= 0.99
    lines = plan_lines(st)
    assert f"{n_runs(st)} runs" in lines[-1] and "estimated" in lines[-1]


# ----------------------------------------------------------------------------- running


def test_runner_matches_a_direct_driver_run(study_dir):
    rows = _rows(study_dir / "results.csv")
    eps = 1e-2
    for method, step, gamma, seed in (("npg", "0.5", 0.8, 1), ("pga", "default", 0.5, 0),
                                      ("pga", "1", 0.8, 0)):
        row = next(r for r in rows if r["method"] == method and r["step_size"] == step
                   and float(r["gamma"]) == gamma and int(r["seed"]) == seed)
        mdp = build_mdp("random", 5, 3, gamma, seed)
        eta = default_step_size(method, mdp) if step == "default" else float(step)
        assert math.isclose(float(row["eta"]), eta, rel_tol=1e-12)
        tr = run(method, mdp, 60, step_size=eta, eps=eps)
        hit = iterations_to_eps(tr.gaps, eps)
        assert (None if row["iterations_to_eps"] == "" else int(row["iterations_to_eps"])) \
            == hit
        assert int(row["iterations"]) == int(tr.iterations)
        assert float(row["final_gap"]) == pytest.approx(float(tr.gaps[int(tr.iterations)]),
                                                        rel=1e-9, abs=1e-12)
    # The bounds the theory covers hold on every covered run that reached ε.
    for r in rows:
        if r["bound_applies"] == "True" and r["iterations_to_eps"]:
            assert int(r["iterations_to_eps"]) <= float(r["bound_iterations"]), r
    assert {r["bound"] for r in rows} == {"Agarwal Thm 5.3", "Agarwal Thm 4.1",
                                          "Cen Thm 1 + entropy bonus"}


def test_rerun_skips_finished_cells_and_resumes_a_killed_one(study_dir, tmp_path):
    study_dir = Path(shutil.copytree(study_dir, tmp_path / "copy"))
    st = parse_theory_study(TINY, "tiny.yaml")
    summaries = {c.id: study_dir / c.id / "summary.csv" for c in cells(st)}
    before = {k: p.stat().st_mtime_ns for k, p in summaries.items()}
    # A study killed mid-cell leaves no summary (it is written last): remove one.
    lost = cells(st)[3].id
    summaries[lost].unlink()
    run_theory_study(st, study_dir, quiet=True)
    after = {k: p.stat().st_mtime_ns for k, p in summaries.items()}
    assert [k for k in before if before[k] != after[k]] == [lost]
    rows = _rows(study_dir / "results.csv")
    keys = [(r["method"], r["states"], r["gamma"], r["seed"], r["step_size"]) for r in rows]
    assert len(keys) == len(set(keys)) == n_runs(st) == 24
    assert not list(study_dir.rglob("*.tmp"))  # atomic writes leave no temp files


def test_another_spec_in_the_same_dir_is_refused(study_dir, tmp_path):
    other = parse_theory_study(TINY.replace("iterations: 60", "iterations: 61"), "other.yaml")
    with pytest.raises(SpecError, match="holds another theory study"):
        run_theory_study(other, study_dir, quiet=True)
    with pytest.raises(SpecError, match="holds another theory study"):
        run_theory_study(parse_theory_study(TINY), study_dir, scale=0.5, quiet=True)
    (tmp_path / "stray.txt").write_text("x")
    with pytest.raises(SpecError, match="not a sweep directory"):
        run_theory_study(other, tmp_path, quiet=True)


# ----------------------------------------------------------------------------- report


def test_report_writes_md_html_pngs_and_csvs(study_dir, tmp_path):
    assert is_theory_sweep(study_dir) and not is_theory_sweep(tmp_path)
    out = write_theory_report(study_dir, tmp_path / "report")
    assert out == tmp_path / "report"
    for name in ("gap_vs_iteration.png", "iterations_vs_horizon.png",
                 "iterations_vs_states.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (out / "report.md").read_text()
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 3 and "<img" in html
    assert "scale 1" in md and "Agarwal Thm 5.3" in md and "bound" in md
    table = _rows(out / "iterations_to_eps.csv")
    assert len(table) == 3 * 2  # methods × γ at the one |S|
    assert {r["method"] for r in table} == {"npg", "pga", "entropy-npg"}
    check = {r["method"]: r for r in _rows(out / "bound_check.csv")}
    assert all(r["violations"] == "0" for r in check.values())
    assert len(_rows(out / "runs.csv")) == 24
    assert np.isfinite([float(r["bound_iterations"]) for r in table]).all()
    with pytest.raises(ValueError, match="no plan.json"):
        write_theory_report(tmp_path)


def test_pglab_sweep_and_report_dispatch_on_kind_theory(tmp_path, capsys):
    """`pglab sweep` runs a `kind: theory` spec with the theory runner (dry run prints its
    plan and writes nothing), and `pglab report` on its directory writes the theory report."""
    from pglab.cli import main
    from pglab.runner.spec import is_theory_spec

    spec = tmp_path / "tiny.yaml"
    spec.write_text(TINY.replace("iterations: 60", "iterations: 20"))
    assert is_theory_spec(spec) and not is_theory_spec(tmp_path / "missing.yaml")
    out = tmp_path / "sweep"
    assert main(["sweep", str(spec), "--out", str(out), "--dry-run"]) == 0
    assert not out.exists() and "tiny" in capsys.readouterr().err
    assert main(["sweep", str(spec), "--out", str(out), "--quiet"]) == 0
    assert json.loads((out / "plan.json").read_text())["kind"] == "theory"
    assert main(["report", str(out)]) == 0
    html = (out / "report" / "report.html").read_text()
    assert "data:image/png;base64" in html and (out / "report" / "report.md").exists()
