"""`pglab report`: a synthetic sweep directory of known numbers → report files and values."""

import csv
import json
import re
from pathlib import Path

import numpy as np
import pytest

from pglab.results.report import load_plan, report_command, write_report

ENVS = ["EnvA-v0", "EnvB-v0"]
SEEDS = [0, 1, 2]
N_EVALS, EVAL_EVERY, LAST_K = 10, 100, 3
NOISE = {0: -1.0, 1: 0.0, 2: 1.0}  # seed offsets: mean 0, population std sqrt(2/3)

# Level of each grid point on each task; a run's returns climb linearly to its level.
TD3 = {"lr=1e-05": ({"lr": 1e-5}, {"EnvA-v0": 60.0, "EnvB-v0": 80.0}),
       "lr=0.001": ({"lr": 1e-3}, {"EnvA-v0": 100.0, "EnvB-v0": 75.0}),
       "lr=0.01": ({"lr": 1e-2}, {"EnvA-v0": 20.0, "EnvB-v0": 10.0})}
ALD = {f"beta={b},exploration_sigma={s}": ({"beta": b, "exploration_sigma": s}, levels)
       for (b, s), levels in {
           (1e-05, 0.1): {"EnvA-v0": 90.0, "EnvB-v0": 40.0},
           (1e-05, 0.2): {"EnvA-v0": 70.0, "EnvB-v0": 95.0},
           (0.0001, 0.1): {"EnvA-v0": 30.0, "EnvB-v0": 30.0},
           (0.0001, 0.2): {"EnvA-v0": 50.0, "EnvB-v0": 20.0}}.items()}
PPO = {"default": ({}, {"EnvA-v0": 40.0, "EnvB-v0": 50.0})}
SAC = {"default": ({}, {"EnvA-v0": 0.0, "EnvB-v0": 0.0})}
CONFIGS = {"td3": ("td3", ["lr"], TD3, SEEDS), "td3-ald": ("td3-ald", ["beta",
           "exploration_sigma"], ALD, SEEDS), "ppo": ("ppo", [], PPO, [0]),
           "sac": ("sac", [], SAC, SEEDS)}
PARTIAL = ("td3-ald", "EnvB-v0", "beta=1e-05,exploration_sigma=0.2", 2)  # 6 evaluations
MISSING = ("td3", "EnvA-v0", "lr=0.01", 1)                               # never started


def returns(level, seed, n=N_EVALS):
    return level * np.arange(n) / (N_EVALS - 1) + NOISE[seed]


def final(level, seed, n=N_EVALS):
    """Hand computation: the mean of the last LAST_K evaluations."""
    return float(np.mean(returns(level, seed, n)[n - LAST_K:n]))


def write_eval(d: Path, ys):
    d.mkdir(parents=True, exist_ok=True)
    lines = ["step,return_mean,return_std,episode_length_mean,wall_time"]
    lines += [f"{i * EVAL_EVERY},{float(y)!r},1.0,200.0,{float(i)}" for i, y in enumerate(ys)]
    (d / "eval.csv").write_text("\n".join(lines) + "\n")


def make_sweep(root: Path) -> Path:
    runs = []
    for cname, (algo, keys, grid, seeds) in CONFIGS.items():
        for env in ENVS:
            for gname, (gvals, levels) in grid.items():
                for seed in seeds:
                    rel = f"{cname}/{env}/{gname}/seed={seed}"
                    runs.append({"id": f"{cname}-{env}-{gname}-{seed}", "config": cname,
                                 "env": env, "grid": gvals, "grid_name": gname, "seed": seed,
                                 "run_dir": rel})
                    d = root / rel
                    if cname == "sac":  # no evaluations: one header-only eval.csv, rest absent
                        if seed == 0:
                            write_eval(d, [])
                        continue
                    if (cname, env, gname, seed) == MISSING:
                        continue
                    n = 6 if (cname, env, gname, seed) == PARTIAL else N_EVALS
                    write_eval(d, returns(levels[env], seed, n))
                    if n == N_EVALS:
                        (d / "done.json").write_text("{}")
    plan = {"name": "unit", "kind": "rl", "scale": 0.01, "created": "2025-01-01T00:00:00",
            "steps": (N_EVALS - 1) * EVAL_EVERY, "eval_every": EVAL_EVERY, "eval_episodes": 2,
            "seeds": SEEDS, "envs": ENVS,
            "configs": {c: {"algo": a, "preset": None, "grid_keys": k, "summary": f"{c} runs"}
                        for c, (a, k, _, _) in CONFIGS.items()},
            "runs": runs}
    (root / "plan.json").write_text(json.dumps(plan, indent=1))
    return root


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    sweep = make_sweep(tmp_path_factory.mktemp("sweep"))
    md = write_report(sweep, last_k=LAST_K, smoothing=2)
    return sweep, md.parent


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def header(path):
    return Path(path).read_text().splitlines()[0].split(",")


def test_report_files_and_default_location(report):
    sweep, out = report
    assert out == sweep / "report"
    names = {p.name for p in out.iterdir()}
    assert {"report.md", "report.html", "best_hyperparameters.csv", "aggregate.csv",
            "best_across_tasks.csv", "runs.csv", "status.csv", "configs.csv",
            "aggregate_iqm.png", "sensitivity_td3.png", "sensitivity_td3-ald.png"} <= names
    assert {f"{stem}_{e}.png" for stem in ("curves", "across") for e in ENVS} <= names
    # Gridless configurations get no sensitivity plot; run directories are untouched.
    assert not any(n.startswith(("sensitivity_ppo", "sensitivity_sac")) for n in names)
    done = sweep / "td3/EnvA-v0/lr=0.001/seed=0"
    assert sorted(p.name for p in done.iterdir()) == ["done.json", "eval.csv"]


def test_header_counts(report):
    _, out = report
    md = (out / "report.md").read_text()
    # 18 td3 + 24 td3-ald + 2 ppo + 6 sac runs; 1 partial, 1 td3 and 6 sac missing.
    assert "50 planned; 42 complete, 1 partial" in md
    assert "7 missing" in md
    runs = read_csv(out / "runs.csv")
    assert len(runs) == 50
    assert sum(r["status"] == "missing" for r in runs) == 7
    status = {(r["config"], r["env"]): r for r in read_csv(out / "status.csv")}
    assert status[("td3", "EnvA-v0")] == {"config": "td3", "env": "EnvA-v0", "complete": "8",
                                          "partial": "0", "missing": "1"}


def test_best_grid_point_per_task_and_its_numbers(report):
    _, out = report
    rows = {(r["env"], r["config"]): r for r in read_csv(out / "best_hyperparameters.csv")}
    assert header(out / "best_hyperparameters.csv") == [
        "env", "config", "grid_name", "final_mean", "final_std", "seeds", "partial",
        "grid_points"]
    assert rows[("EnvA-v0", "td3")]["grid_name"] == "lr=0.001"
    assert rows[("EnvB-v0", "td3")]["grid_name"] == "lr=1e-05"
    assert rows[("EnvA-v0", "td3-ald")]["grid_name"] == "beta=1e-05,exploration_sigma=0.1"
    assert rows[("EnvA-v0", "td3-ald")]["grid_points"] == "4/4"
    # The partial seed (6 evaluations) still leaves this grid point best on EnvB.
    r = rows[("EnvB-v0", "td3-ald")]
    assert r["grid_name"] == "beta=1e-05,exploration_sigma=0.2"
    finals = [final(95.0, 0), final(95.0, 1), final(95.0, 2, n=6)]
    assert float(r["final_mean"]) == pytest.approx(np.mean(finals))
    assert float(r["final_std"]) == pytest.approx(np.std(finals))
    assert (r["seeds"], r["partial"]) == ("3", "1")
    # Complete seeds: level·(7+8+9)/27 + noise, so mean level·8/9, std sqrt(2/3).
    r = rows[("EnvA-v0", "td3")]
    assert float(r["final_mean"]) == pytest.approx(100.0 * 8 / 9)
    assert float(r["final_std"]) == pytest.approx(np.sqrt(2 / 3))
    # One seed: std 0.
    r = rows[("EnvA-v0", "ppo")]
    assert (r["grid_name"], r["seeds"], float(r["final_std"])) == ("default", "1", 0.0)
    assert float(r["final_mean"]) == pytest.approx(final(40.0, 0))
    # No evaluations: a row without a grid point or numbers.
    r = rows[("EnvA-v0", "sac")]
    assert (r["grid_name"], r["final_mean"], r["seeds"]) == ("", "", "0")


def test_sensitivity_marginalises_by_max(report):
    _, out = report
    rows = read_csv(out / "sensitivity_td3-ald.csv")
    assert header(out / "sensitivity_td3-ald.csv")[:5] == ["config", "env", "key", "value",
                                                            "grid_name"]
    got = {(r["env"], r["key"], r["value"]): r["grid_name"] for r in rows}
    # beta = 1e-4 on EnvA: best over sigma is sigma = 0.2 (level 50 > 30).
    assert got[("EnvA-v0", "beta", "0.0001")] == "beta=0.0001,exploration_sigma=0.2"
    assert got[("EnvA-v0", "exploration_sigma", "0.1")] == "beta=1e-05,exploration_sigma=0.1"
    assert len(rows) == 2 * 2 * 2  # 2 envs × 2 keys × 2 values
    td3 = [r for r in read_csv(out / "sensitivity_td3.csv") if r["env"] == "EnvA-v0"]
    assert [r["value"] for r in td3] == ["1e-05", "0.001", "0.01"]  # numeric order
    assert [r["seeds"] for r in td3] == ["3", "3", "2"]  # the missing run


def test_best_across_tasks_and_normalisation(report):
    _, out = report
    rows = {r["config"]: r for r in read_csv(out / "best_across_tasks.csv")}
    assert rows["td3"]["grid_name"] == "lr=0.001"  # not best on EnvB, best on average
    assert rows["td3-ald"]["grid_name"] == "beta=1e-05,exploration_sigma=0.2"
    assert rows["sac"]["grid_name"] == ""
    # Hand normalisation of td3 lr=1e-3: per-task min and max over every scored run.
    lo = {"EnvA-v0": final(20.0, 0), "EnvB-v0": final(10.0, 0)}
    hi = {"EnvA-v0": final(100.0, 2), "EnvB-v0": final(95.0, 1)}
    norm = {r["env"]: r for r in read_csv(out / "normalisation.csv")}
    for e in ENVS:
        assert float(norm[e]["min"]) == pytest.approx(lo[e])
        assert float(norm[e]["max"]) == pytest.approx(hi[e])
    level = {"EnvA-v0": 100.0, "EnvB-v0": 75.0}
    expected = np.mean([np.mean([(final(level[e], s) - lo[e]) / (hi[e] - lo[e]) for s in SEEDS])
                        for e in ENVS])
    assert float(rows["td3"]["normalised_score"]) == pytest.approx(expected)
    assert "EnvA-v0 final_mean" in header(out / "best_across_tasks.csv")


def test_aggregate_iqm_and_ci(report):
    _, out = report
    assert header(out / "aggregate.csv") == ["config", "iqm", "ci_low", "ci_high", "mean",
                                             "runs", "tasks"]
    rows = {r["config"]: r for r in read_csv(out / "aggregate.csv")}
    for c in ("td3", "td3-ald", "ppo"):
        iqm, lo, hi = (float(rows[c][k]) for k in ("iqm", "ci_low", "ci_high"))
        assert lo <= iqm <= hi and 0.0 <= lo and hi <= 1.0
    assert rows["td3"]["runs"] == "6" and rows["ppo"]["runs"] == "2"
    assert rows["sac"]["iqm"] == "" and rows["sac"]["tasks"] == "0"
    # ppo: one seed per task, two scores: the IQM of two values is their mean.
    lo = {"EnvA-v0": final(20.0, 0), "EnvB-v0": final(10.0, 0)}
    hi = {"EnvA-v0": final(100.0, 2), "EnvB-v0": final(95.0, 1)}
    z = [(final(lv, 0) - lo[e]) / (hi[e] - lo[e]) for e, lv in zip(ENVS, (40.0, 50.0))]
    assert float(rows["ppo"]["iqm"]) == pytest.approx(np.mean(z))


def test_probability_of_improvement_by_hand(report):
    _, out = report
    rows = {(r["x"], r["y"]): r for r in read_csv(out / "probability_of_improvement.csv")}
    # Default pairs: every later configuration against every earlier one; sac has no scores.
    assert set(rows) == {("td3-ald", "td3"), ("ppo", "td3"), ("ppo", "td3-ald"),
                         ("sac", "td3"), ("sac", "td3-ald"), ("sac", "ppo")}
    assert rows[("sac", "td3")]["p_improvement"] == ""
    # td3-ald vs td3 at their per-task bests. EnvA: 90 vs 100 → td3 wins all 9 pairs.
    # EnvB: td3-ald 95 (seed 2 partial: 6 evaluations, final 95·4/9 + 1) vs td3 80: the two
    # full seeds beat every td3 seed, the partial one loses to all → 6/9.
    r = rows[("td3-ald", "td3")]
    assert float(r["p_improvement"]) == pytest.approx((0 + 6 / 9) / 2)
    assert float(r["ci_low"]) <= float(r["p_improvement"]) <= float(r["ci_high"])
    assert r["tasks"] == "2"


def test_performance_profiles_by_hand(report):
    _, out = report
    rows = [r for r in read_csv(out / "performance_profiles.csv") if r["config"] == "ppo"]
    lo = {"EnvA-v0": final(20.0, 0), "EnvB-v0": final(10.0, 0)}
    hi = {"EnvA-v0": final(100.0, 2), "EnvB-v0": final(95.0, 1)}
    z = np.array([(final(lv, 0) - lo[e]) / (hi[e] - lo[e]) for e, lv in zip(ENVS, (40.0, 50.0))])
    assert len(rows) == 51
    for r in rows:
        assert float(r["fraction"]) == pytest.approx(np.mean(z > float(r["tau"])))
    assert (out / "performance_profiles.png").is_file()
    assert not [r for r in read_csv(out / "performance_profiles.csv") if r["config"] == "sac"]


def test_langevin_noise_ratio_table(tmp_path):
    sweep = make_sweep(tmp_path / "s")
    g = "beta=1e-05,exploration_sigma=0.1"
    for seed, vals in ((0, [4.0, 2.0, 1.0]), (1, [3.0, 5.0, 0.5])):
        (sweep / "td3-ald" / "EnvA-v0" / g / f"seed={seed}" / "train.csv").write_text(
            "step,langevin_noise_ratio\n" + "".join(f"{i},{v}\n" for i, v in enumerate(vals)))
    md = write_report(sweep, last_k=LAST_K).read_text()
    assert "## Langevin noise against drift" in md
    rows = read_csv(sweep / "report" / "langevin_noise_ratio.csv")
    assert len(rows) == 1 and rows[0]["grid_name"] == g and rows[0]["seeds"] == "2"
    assert float(rows[0]["ratio_median"]) == pytest.approx((2.0 + 3.0) / 2)
    assert float(rows[0]["ratio_last"]) == pytest.approx((1.0 + 0.5) / 2)


def test_compare_names_pairs_and_rejects_unknown_configs(tmp_path):
    sweep = make_sweep(tmp_path / "s")
    write_report(sweep, last_k=LAST_K, compare=[("td3", "ppo")])
    rows = read_csv(sweep / "report" / "probability_of_improvement.csv")
    assert [(r["x"], r["y"]) for r in rows] == [("td3", "ppo")]
    with pytest.raises(ValueError, match="'nope' is not a configuration"):
        write_report(sweep, last_k=LAST_K, compare=[("nope", "td3")])


def test_markdown_links_every_png_and_names_every_section(report):
    _, out = report
    md = (out / "report.md").read_text()
    for section in ("# Sweep report: unit", "## Method", "## Best grid point per task",
                    "## Learning curves of the best grid point per task",
                    "## Sensitivity to the grid", "## Best grid point across all tasks",
                    "## Aggregate comparison across tasks", "## Probability of improvement",
                    "## Performance profiles"):
        assert section in md
    linked = set(re.findall(r"!\[[^\]]*\]\(([^)]+\.png)\)", md))
    assert linked == {p.name for p in out.glob("*.png")}
    for csv_path in out.glob("*.csv"):
        assert f"({csv_path.name})" in md
    assert "No evaluations on EnvA-v0 for: sac." in md
    assert "marginalised by max" in md


def test_html_is_self_contained(report):
    _, out = report
    page = (out / "report.html").read_text()
    srcs = re.findall(r'src="([^"]*)"', page)
    assert len(srcs) == len(list(out.glob("*.png")))
    assert all(s.startswith("data:image/png;base64,") for s in srcs)
    assert page.count("data:image/png;base64,") == len(srcs)
    assert "<table>" in page and "href=" not in page and "<link" not in page


def make_empty_sweep(root: Path) -> Path:
    """One planned run that never started."""
    plan = {"name": "empty", "kind": "rl", "scale": 1.0, "created": "x", "steps": 10,
            "eval_every": 5, "eval_episodes": 1, "seeds": [0], "envs": ["E"],
            "configs": {"a": {"algo": "td3", "preset": None, "grid_keys": [], "summary": ""}},
            "runs": [{"id": "r", "config": "a", "env": "E", "grid": {}, "grid_name": "default",
                      "seed": 0, "run_dir": "a/E/default/seed=0"}]}
    root.mkdir(parents=True, exist_ok=True)
    (root / "plan.json").write_text(json.dumps(plan))
    return root


def test_no_evaluations_at_all(tmp_path):
    md = write_report(make_empty_sweep(tmp_path)).read_text()
    assert "0 complete, 0 partial" in md and "1 missing" in md
    assert "nothing to aggregate" in md
    assert not list((tmp_path / "report").glob("*.png"))
    assert header(tmp_path / "report" / "aggregate.csv")[0] == "config"
    assert header(tmp_path / "report" / "best_hyperparameters.csv")[0] == "env"


def test_custom_out_and_command(tmp_path, capsys):
    sweep = make_empty_sweep(tmp_path / "sweep")  # no plots: keeps the test fast
    out = tmp_path / "elsewhere"
    assert report_command(sweep, out, last_k=2, smoothing=1) == 0
    assert str(out) in capsys.readouterr().out
    assert (out / "report.html").is_file() and not (sweep / "report").exists()


def test_bad_sweep_directories(tmp_path):
    with pytest.raises(ValueError, match="not a sweep directory: no plan.json; run pglab sweep"):
        write_report(tmp_path)
    (tmp_path / "plan.json").write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_plan(tmp_path)
    (tmp_path / "plan.json").write_text(json.dumps({"name": "x", "kind": "rl"}))
    with pytest.raises(ValueError, match="missing key 'scale'"):
        load_plan(tmp_path)
    sweep = make_sweep(tmp_path / "s")
    plan = json.loads((sweep / "plan.json").read_text())
    del plan["runs"][3]["grid_name"]
    (sweep / "plan.json").write_text(json.dumps(plan))
    with pytest.raises(ValueError, match=r"runs\[3\] lacks key 'grid_name'"):
        load_plan(sweep)
    with pytest.raises(ValueError, match="last_k"):
        write_report(sweep, last_k=0)
