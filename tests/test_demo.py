"""`pglab demo`: users get the default budget, and the tour (run here on the quick budget)
writes every section's plot, table and report entry, with sane numbers."""

import csv
import dataclasses
import json

import pytest

from pglab.demo import DEFAULT_BUDGET, PRACTICAL_STEP, QUICK_BUDGET, SECTIONS, Budget, Demo, main
from pglab.theory.methods import EXACT_METHODS


def test_the_default_demo_runs_the_default_budget():
    assert not Demo().quick and Demo().budget is DEFAULT_BUDGET
    assert Demo(quick=True).budget is QUICK_BUDGET
    # The sizes behind the README's "about three minutes" and the report's findings.
    assert DEFAULT_BUDGET == Budget(
        exact_iters=20_000, sampled_iters=2000, sampled_seeds=3, two_state_iters=100_000,
        nac_iterations=100, hard_chain_lengths=(6, 8, 10),
        hard_sweep_states=(1e7, 1e8, 1e9, 1e10, 1e11, 1e12), hard_validate=True,
        bandit_seeds=20, bandit_steps=10_000, offpolicy_steps=5_000, offpolicy_warmup=1_000,
        offpolicy_eval_every=1_000, onpolicy_steps=15_000, onpolicy_eval_every=5_000)
    for f in dataclasses.fields(Budget):
        quick, default = getattr(QUICK_BUDGET, f.name), getattr(DEFAULT_BUDGET, f.name)
        if isinstance(default, tuple):
            assert set(quick) <= set(default), f.name
        else:
            assert quick <= default, f.name
    # The warm-up leaves updates to make in both budgets.
    for b in (DEFAULT_BUDGET, QUICK_BUDGET):
        assert b.offpolicy_warmup < b.offpolicy_steps


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_quick_demo_writes_every_section(tmp_path):
    assert main(Demo(out=tmp_path, quiet=True, quick=True)) == 0
    report = (tmp_path / "report.md").read_text()
    timings = json.loads((tmp_path / "timings.json").read_text())
    assert len(timings) == len(SECTIONS)
    assert f"`pglab demo --out {tmp_path} --quick`" in report
    for stem in timings:
        assert (tmp_path / f"{stem}.png").stat().st_size > 20_000, stem
        rows = _rows(tmp_path / f"{stem}.csv")
        assert len(rows) >= 2, stem
        assert f"]({stem}.png)" in report
        assert "| " + " | ".join(rows[0]) + " |" in report, stem  # the section's table

    # Exact methods: each at its theorem's step and at a practical one.
    T = QUICK_BUDGET.exact_iters
    exact = {r["method"]: r for r in _rows(tmp_path / "compare.csv")}
    assert list(exact) == list(EXACT_METHODS)
    for name, r in exact.items():
        reached = r["to ε at practical η"]
        assert reached and 0 <= int(reached) <= T, name  # every method gets there in practice
        assert float(r["gap at T (practical η)"]) <= 1e-2, name
        if r["to ε at theorem η"]:  # where the theorem's run gets there, its bound holds
            assert int(r["to ε at theorem η"]) <= float(r["bound's iterations to ε"]), name
    for name in (*PRACTICAL_STEP, "cpi"):  # the 1/β steps and CPI's rule are far too slow
        assert exact[name]["to ε at theorem η"] == "", name
        assert float(exact[name]["gap at T (theorem η)"]) > 1e-2, name
    for name, step in PRACTICAL_STEP.items():
        assert float(exact[name]["practical η"]) == step
        assert float(exact[name]["theorem η"]) < 1e-3, name
    assert "V^{π_t}(ρ) never falls along these runs" in report

    # PPO vs TRPO: the last evaluation over both seeds, the budget and the wall time.
    onpolicy = _rows(tmp_path / "ppo_vs_trpo.csv")
    assert [r["agent"] for r in onpolicy] == ["ppo", "trpo"]
    for r in onpolicy:
        assert int(r["seeds"]) == 2
        assert int(r["env steps per seed"]) >= QUICK_BUDGET.onpolicy_steps  # whole rollouts
        per_seed = [float(x) for x in r["per seed"].split(", ")]
        assert len(per_seed) == 2 and all(0 < x <= 500 for x in per_seed)
        assert float(r["final return"]) == pytest.approx(sum(per_seed) / 2, abs=0.1)
        assert float(r["± std"]) >= 0 and float(r["wall s"]) > 0
    offpolicy = _rows(tmp_path / "td3_vs_td3_ald.csv")
    assert [r["agent"] for r in offpolicy] == ["td3", "td3-ald"]
    assert all(int(r["env steps per seed"]) == QUICK_BUDGET.offpolicy_steps for r in offpolicy)
