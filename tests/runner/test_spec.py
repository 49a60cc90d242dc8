"""Sweep specs: validation with line numbers, expansion into run directories, --scale."""

import json
import textwrap

import pytest

from pglab.runner import SpecError, expand, parse_sweep, scaled, write_plan
from pglab.runner.spec import grid_name, grid_points

GOOD = textwrap.dedent("""\
    name: demo
    envs: [CartPole-v1, Acrobot-v1]
    seeds: [0, 1, 2]
    steps: 2000
    evaluation: {every: 500, episodes: 4}
    settings: {policy_hidden: [16], value_hidden: [16]}
    configs:
      fast:
        algo: ppo
        grid:
          lr: [1.0e-4, 3.0e-4, 1.0e-3]
          clip_eps: [0.1, 0.2]
      slow:
        algo: a2c
        settings: {n_steps: 8}
    """)


def test_a_good_spec_expands_into_deterministic_directories_and_stable_ids(tmp_path):
    sweep = parse_sweep(GOOD, "good.yaml")
    assert [c.name for c in sweep.configs] == ["fast", "slow"]
    assert len(grid_points(sweep.configs[0])) == 6
    plan = expand(sweep, tmp_path / "out")
    assert plan.n_runs == (6 + 1) * 2 * 3 and plan.env_steps == plan.n_runs * 2000
    g = plan.groups[0]
    assert g.spec.out == tmp_path / "out" / "fast" / "CartPole-v1" / "lr=0.0001,clip_eps=0.1"
    assert g.run_dirs[0].name == "seed=0" and g.spec.agent.lr == 1e-4
    assert g.spec.agent.policy_hidden == (16,) and g.spec.loop.eval_every == 500
    assert plan.groups[-1].grid_name == "default" and plan.groups[-1].spec.agent.n_steps == 8
    again = expand(parse_sweep(GOOD, "good.yaml"), tmp_path / "elsewhere")
    assert [x.ids for x in plan.groups] == [x.ids for x in again.groups]  # ids: content only
    ids = [i for x in plan.groups for i in x.ids]
    assert len(set(ids)) == len(ids)
    write_plan(plan)
    data = json.loads((tmp_path / "out" / "plan.json").read_text())
    assert len(data["runs"]) == plan.n_runs and data["configs"]["fast"]["grid_keys"] == \
        ["lr", "clip_eps"]
    assert data["runs"][0]["run_dir"] == "fast/CartPole-v1/lr=0.0001,clip_eps=0.1/seed=0"
    write_plan(plan)  # the same plan again: accepted
    other = expand(parse_sweep(GOOD.replace("steps: 2000", "steps: 3000"), "good.yaml"),
                   tmp_path / "out")
    with pytest.raises(SpecError, match="holds another sweep"):
        write_plan(other)


@pytest.mark.parametrize("edit,needle", [
    (("seeds: [0, 1, 2]", "seeds: [0, 1, 2]\nseed_count: 3"),
     "bad.yaml:4: seed_count: unknown key; allowed keys: name, envs, seeds"),
    (("      lr: [1.0e-4", "      lrr: [1.0e-4"),
     "bad.yaml:11: configs.fast.grid.lrr: unknown key 'lrr'"),
    (("      clip_eps: [0.1, 0.2]", "      clip_eps: [0.1, 1.5]"),
     "bad.yaml:12: configs.fast.grid.clip_eps: grid point {'lr': 0.0001, 'clip_eps': 1.5}: "),
    (("    algo: a2c", "    algo: a3c"),
     "bad.yaml:14: configs.slow.algo: unknown algorithm 'a3c'; did you mean"),
    (("steps: 2000", "steps: -5"), "bad.yaml:4: steps: must be a positive integer"),
    (("envs: [CartPole-v1, Acrobot-v1]", "envs: [CartPole-v1, CartPole-v1]"),
     "bad.yaml:2: envs: lists an env twice"),
    (("    settings: {n_steps: 8}", "    settings: {n_step: 8}"),
     "bad.yaml:15: configs.slow.settings.n_step: unknown key 'n_step'"),
    (("  fast:", "  fa/st:"), "configuration names must be plain names"),
    (("evaluation: {every: 500, episodes: 4}", "evaluation: {every: 500, episodes: [4"),
     "bad.yaml:6:9: invalid YAML"),
])
def test_bad_specs_name_the_line_and_the_key(edit, needle):
    with pytest.raises(SpecError) as e:
        parse_sweep(GOOD.replace(*edit), "bad.yaml")
    assert needle in str(e.value)


def test_the_scale_rule():
    sweep = parse_sweep(GOOD, "good.yaml")
    assert scaled(sweep, 1) is sweep
    s = scaled(sweep, 0.1)
    assert s.steps == 200 and s.eval_every == 20        # ≥ 10 evaluations per run
    assert s.eval_episodes == 2                          # max(2, ⌈√0.1 · 4⌉ = 2)
    assert s.seeds == (0, 1)                             # max(2, ⌈0.3⌉)
    assert s.configs[0].grid == {"lr": (1e-4, 1e-3), "clip_eps": (0.1, 0.2)}  # ends kept
    half = scaled(sweep, 0.7)
    assert half.configs[0].grid["lr"] == (1e-4, 3e-4, 1e-3) and half.seeds == (0, 1, 2)
    assert half.eval_every == 140 and half.eval_episodes == 4
    with pytest.raises(ValueError, match=r"--scale must lie in \(0, 1\]"):
        scaled(sweep, 0)


def test_grid_names():
    assert grid_name({}) == "default"
    assert grid_name({"beta": 1e-5, "exploration_sigma": 0.1}) == \
        "beta=1e-05,exploration_sigma=0.1"
    assert grid_name({"policy_hidden": [64, 64]}) == "policy_hidden=[64_64]"
