"""Settings resolution (`pglab.settings`): layers in order, and errors in a --config file
that name the file, the line and the key."""

import pytest

from pglab.agents import ALGORITHMS
from pglab.settings import build_run_spec, resolve_configs


def _spec(tmp_path, text=None, **kw):
    if text is not None:
        (tmp_path / "cfg.yaml").write_text(text)
        kw.setdefault("config_file", tmp_path / "cfg.yaml")
    kw.setdefault("algo", "td3")
    kw.setdefault("env", "Pendulum-v1")
    return build_run_spec(kw.pop("algo"), kw.pop("env"), out=tmp_path / "run", **kw)


def test_layers_apply_in_order_file_then_set_then_options(tmp_path):
    spec = _spec(tmp_path, "algo: td3-ald\nenv: Hopper-v5\nseeds: [3, 4]\nsteps: 700\n"
                           "tau: 0.01\nbeta: 1.0e-3\nagent: {actor_lr: 2.0e-4}\n"
                           "loop.learning_starts: 64\n",
                 algo=None, env=None, assignments=["tau=0.02"], eval_every=100)
    assert (spec.algo, spec.env_id, spec.seeds) == ("td3-ald", "Hopper-v5", (3, 4))
    assert spec.agent.tau == 0.02 and spec.agent.beta == 1e-3 and spec.agent.actor_lr == 2e-4
    assert (spec.loop.steps, spec.loop.learning_starts, spec.loop.eval_every) == (700, 64, 100)
    # Options override the file's own keys.
    assert _spec(tmp_path, "steps: 700\nseed: 5\n", steps=900, seeds=(1,)).loop.steps == 900
    assert _spec(tmp_path, "steps: 700\nseed: 5\n").seeds == (5,)
    # The Python API's dict is a layer of the same kinds of keys.
    spec = _spec(tmp_path, config={"loop": {"learning_starts": 32}, "tau": 0.03, "steps": 50})
    assert (spec.loop.learning_starts, spec.agent.tau, spec.loop.steps) == (32, 0.03, 50)


@pytest.mark.parametrize("text, needle", [
    ("tau: 0.01\nagent:\n  actor_lr: -1\n",
     "cfg.yaml:3: agent.actor_lr: actor_lr must lie in (0, inf), got -1.0"),
    ("tau: 0.01\ntaux: 3\n", "cfg.yaml:2: taux: unknown key 'taux' for TD3Config; did you "
                             "mean 'tau'? (loop settings: "),
    ("loop:\n  learning_starts: many\n",
     "cfg.yaml:2: loop.learning_starts: learning_starts must be an integer, got 'many'"),
    ("- tau\n- 0.01\n", "cfg.yaml:1: (top level): expected a mapping of settings, got list"),
    ("tau: [0.01\n", "cfg.yaml:2:1: invalid YAML: expected ',' or ']'"),
])
def test_a_bad_settings_file_names_the_file_the_line_and_the_key(tmp_path, text, needle):
    with pytest.raises(ValueError) as e:
        _spec(tmp_path, text)
    assert str(e.value).startswith(str(tmp_path)) and needle in str(e.value)


def test_other_errors_name_their_source(tmp_path):
    with pytest.raises(ValueError, match="cannot read the settings file"):
        _spec(tmp_path, config_file=tmp_path / "missing.yaml")
    with pytest.raises(ValueError, match=r"^--set: unknown key 'nosuch'"):
        _spec(tmp_path, "tau: 0.01\n", assignments=["nosuch=1"])
    with pytest.raises(ValueError, match=r"^config: unknown key 'nosuch'"):
        _spec(tmp_path, config={"nosuch": 1})
    # Every algorithm of the registry is named, none from a second list.
    with pytest.raises(ValueError) as e:
        _spec(tmp_path, algo=None)
    assert all(name in str(e.value) for name in ALGORITHMS)


def test_resolve_configs_layers_with_prefixes_and_sub_mappings():
    agent, loop = resolve_configs("ppo", None, [
        ("a", {"agent.clip_eps": 0.1, "loop": {"steps": 64}}), ("b", {"clip_eps": 0.3})])
    assert agent.clip_eps == 0.3 and loop.steps == 64
    with pytest.raises(ValueError, match=r"^b: unknown key 'nope'"):
        resolve_configs("ppo", None, [("a", {}), ("b", {"nope": 1})])
