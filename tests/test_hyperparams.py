"""Tuned settings per env (`pglab.hyperparams`, ``--hyperparams zoo``): every shipped entry
validates through the path users take, the layer sits where the README says, unknown envs
are refused with the list of known ones, sweeps apply it per env, and config.json records it."""

import json
import re
import tomllib
from importlib import resources
from pathlib import Path

import gymnasium
import pytest

import pglab
from pglab.hyperparams import FILES, read_tuned_file, tuned_algorithms, tuned_envs
from pglab.runner import SpecError, expand, parse_sweep
from pglab.settings import build_run_spec, resume_run_spec

ROOT = Path(__file__).resolve().parents[1]
CLASSIC = ("CartPole-v1", "Acrobot-v1", "MountainCar-v0", "MountainCarContinuous-v0",
           "Pendulum-v1")
MUJOCO = ("HalfCheetah-v5", "Hopper-v5", "Walker2d-v5", "Ant-v5", "Humanoid-v5",
          "Swimmer-v5")
CASES = [(algo, env) for algo in sorted(FILES) for env in tuned_envs(algo)]


def _spec(tmp_path, algo, env, **kw):
    return build_run_spec(algo, env, out=tmp_path / "run", hyperparams="zoo", **kw)


@pytest.mark.parametrize("algo", sorted(FILES))
def test_each_file_names_its_source_and_date_at_the_top(algo):
    text = resources.files("pglab.hyperparams").joinpath(FILES[algo]).read_text()
    head = text.split("\nenvs:")[0]
    assert re.search(r"^# Sources?:", head, re.M) and "rl-zoo3 2.9.2" in head
    data, _ = read_tuned_file(algo)
    assert data["source"].startswith("https://") and re.match(r"\d{4}-\d{2}", data["date"])


def test_the_tasks_the_issue_names_have_settings():
    assert tuned_algorithms() == ["ppo", "sac", "td3"]
    for algo in tuned_algorithms():
        assert set(MUJOCO) <= set(tuned_envs(algo)), algo
        assert "Pendulum-v1" in tuned_envs(algo) and "MountainCarContinuous-v0" in tuned_envs(algo)
    assert set(CLASSIC) <= set(tuned_envs("ppo"))
    assert {"InvertedPendulum-v5", "InvertedDoublePendulum-v5", "Reacher-v5"} <= \
        set(tuned_envs("ppo")) & set(tuned_envs("td3"))


@pytest.mark.parametrize("algo, env", CASES)
def test_every_entry_builds_a_valid_run_spec_for_a_registered_env(tmp_path, algo, env):
    gymnasium.spec(env)  # a registered id (raises otherwise)
    spec = _spec(tmp_path, algo, env)
    settings = dict(read_tuned_file(algo)[0]["envs"][env])
    # Every key of the entry reached a field of the agent or loop config, with its value.
    for key, value in settings.items():
        cfg = spec.loop if hasattr(spec.loop, key) and not hasattr(spec.agent, key) \
            else spec.agent
        got = getattr(cfg, key)
        assert (list(got) if isinstance(got, tuple) else got) == value, (key, got, value)
    assert spec.hyperparams == "zoo" and spec.config_json(0)["hyperparams"] == "zoo"


def test_the_facts_of_a_few_entries(tmp_path):
    cart = _spec(tmp_path, "ppo", "CartPole-v1")
    assert (cart.agent.n_envs, cart.agent.n_steps, cart.agent.minibatch_size,
            cart.agent.epochs, cart.agent.lr, cart.loop.steps) == (8, 32, 256, 20, 1e-3, 100_000)
    # lin_0.001 is a linear decay; SB3's PPO has no value clipping; no normalize: none.
    assert cart.agent.on("lr_annealing") and not cart.agent.on("value_clipping")
    assert not cart.agent.on("obs_normalization") and not cart.agent.on("reward_scaling")
    cheetah = _spec(tmp_path, "ppo", "HalfCheetah-v5")
    assert cheetah.agent.value_coef == pytest.approx(2 * 0.58096)  # SB3's MSE vs pglab's ½
    assert cheetah.agent.policy_hidden == (256, 256) and cheetah.agent.activation == "relu"
    assert cheetah.agent.on("obs_normalization") and not cheetah.agent.on("lr_annealing")
    td3 = _spec(tmp_path, "td3", "Pendulum-v1")
    assert (td3.agent.gamma, td3.loop.buffer_size, td3.loop.learning_starts, td3.loop.steps,
            td3.agent.batch_size) == (0.98, 200_000, 10_000, 20_000, 256)
    assert _spec(tmp_path, "td3", "Reacher-v5").loop.learning_starts == 1000  # TD3 paper
    sac = _spec(tmp_path, "sac", "MountainCarContinuous-v0")
    assert (sac.agent.learn_alpha, sac.agent.initial_alpha, sac.loop.train_freq,
            sac.loop.gradient_steps, sac.loop.learning_starts) == (False, 0.1, 32, 32, 0)
    assert _spec(tmp_path, "sac", "Swimmer-v5").agent.gamma == 0.999


def test_the_layer_sits_after_the_defaults_and_before_config_set_and_options(tmp_path):
    (tmp_path / "cfg.yaml").write_text("n_steps: 64\nepochs: 3\n")
    spec = _spec(tmp_path, "ppo", "CartPole-v1", config_file=tmp_path / "cfg.yaml",
                 assignments=["epochs=5"], steps=512)
    assert (spec.agent.n_steps, spec.agent.epochs, spec.loop.steps) == (64, 5, 512)
    assert spec.agent.n_envs == 8 and spec.agent.gamma == 0.98  # the tuned ones left alone
    # A settings file (or the API's dict) may ask for them too.
    (tmp_path / "cfg.yaml").write_text("hyperparams: zoo\nenv: Acrobot-v1\n")
    spec = build_run_spec("ppo", None, out=tmp_path / "r", config_file=tmp_path / "cfg.yaml")
    assert spec.hyperparams == "zoo" and spec.agent.n_envs == 16
    # Without them nothing changes and config.json has no new key.
    plain = build_run_spec("ppo", "CartPole-v1", out=tmp_path / "p")
    assert plain.agent.n_envs == 1 and "hyperparams" not in plain.config_json(0)


def test_unknown_envs_algorithms_and_sources_are_clear_errors(tmp_path):
    with pytest.raises(ValueError) as e:
        _spec(tmp_path, "ppo", "Hopper-v4")
    msg = str(e.value)
    assert msg.startswith("--hyperparams zoo: no tuned ppo settings for 'Hopper-v4'")
    assert "did you mean 'Hopper-v5'" in msg and all(env in msg for env in tuned_envs("ppo"))
    with pytest.raises(ValueError, match=r"no tuned settings for a2c; they exist for ppo, "
                                         r"sac, td3"):
        _spec(tmp_path, "a2c", "CartPole-v1")
    with pytest.raises(ValueError, match="unknown source 'tuned'; choose zoo"):
        build_run_spec("ppo", "CartPole-v1", out=tmp_path / "r", hyperparams="tuned")
    with pytest.raises(pglab.ConfigError, match="envs with tuned sac settings: Ant-v5"):
        pglab.train("sac", "CartPole-v1", out=tmp_path / "api", hyperparams="zoo")


def test_a_bad_tuned_setting_names_its_file_line_and_key(tmp_path, monkeypatch):
    from pglab import hyperparams
    from pglab.config import load_yaml

    text = "source: x\ndate: '2026'\nenvs:\n  CartPole-v1:\n    n_envs: 8\n    clip_eps: 3\n"
    monkeypatch.setattr(hyperparams, "read_tuned_file",
                        lambda algo: load_yaml(text, "pglab/hyperparams/ppo.yml"))
    with pytest.raises(ValueError, match=r"^pglab/hyperparams/ppo.yml:6: envs.CartPole-v1."
                                         r"clip_eps: clip_eps must lie in \(0, 1\)"):
        _spec(tmp_path, "ppo", "CartPole-v1")


SWEEP = """\
name: tuned
envs: [CartPole-v1, Acrobot-v1]
seeds: [0, 1]
steps: 4096
evaluation: {every: 2048, episodes: 2}
configs:
  zoo:
    algo: ppo
    hyperparams: zoo
    settings: {epochs: 2}
    grid:
      minibatch_size: [128, 256]
  default:
    algo: ppo
"""


def test_a_sweep_applies_them_per_env_before_its_settings(tmp_path):
    plan = expand(parse_sweep(SWEEP, "tuned.yaml"), tmp_path / "sw")
    specs = {(g.config, g.env, g.grid_name): g.spec for g in plan.groups}
    cart = specs["zoo", "CartPole-v1", "minibatch_size=128"]
    acro = specs["zoo", "Acrobot-v1", "minibatch_size=256"]
    assert (cart.agent.n_envs, cart.agent.n_steps, cart.agent.epochs) == (8, 32, 2)
    assert (acro.agent.n_envs, acro.agent.n_steps, acro.agent.minibatch_size) == (16, 256, 256)
    assert cart.loop.steps == acro.loop.steps == 4096  # the sweep's budget wins
    assert cart.config_json(0)["hyperparams"] == "zoo"
    assert specs["default", "CartPole-v1", "default"].hyperparams is None
    # minibatch 256 divides the tuned CartPole rollout (8 x 32) but not n_steps 128 alone:
    # each key is checked over the tuned settings, not over the defaults.
    parse_sweep(SWEEP.replace("[128, 256]", "[256]").replace("settings: {epochs: 2}",
                                                              "settings: {n_steps: 32}"))


@pytest.mark.parametrize("edit, needle", [
    (("envs: [CartPole-v1, Acrobot-v1]", "envs: [CartPole-v1, LunarLander-v3]"),
     "bad.yaml:9: configs.zoo.hyperparams: hyperparams zoo: no tuned ppo settings for "
     "'LunarLander-v3'"),
    (("hyperparams: zoo", "hyperparams: best"),
     "bad.yaml:9: configs.zoo.hyperparams: hyperparams: unknown source 'best'"),
    (("[128, 256]", "[100]"),
     "bad.yaml:12: configs.zoo.grid.minibatch_size: minibatch_size (100) must divide "
     "n_steps · n_envs = 32 · 8 = 256 (on CartPole-v1, with hyperparams zoo)"),
])
def test_bad_sweep_hyperparams_name_the_line_and_the_key(edit, needle):
    with pytest.raises(SpecError) as e:
        parse_sweep(SWEEP.replace(*edit), "bad.yaml")
    assert needle in str(e.value)


def test_pglab_train_takes_the_option_and_config_json_records_it(tmp_path, capsys):
    from pglab.cli import main
    from pglab.training.commands import Train, run_spec_of
    from pglab.training.rundir import claim_run_dir

    # The option reaches the settings: an env without tuned settings is refused in one line.
    assert main(["train", "--algo", "td3", "--env", "CartPole-v1", "--hyperparams", "zoo",
                 "--out", str(tmp_path / "bad")]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "no tuned td3 settings for 'CartPole-v1'" in err and "Traceback" not in err
    # The run directory `pglab train` claims (training's own call: claim_run_dir with
    # RunSpec.config_json) records them, next to the unchanged fields; --resume keeps them,
    # so a rerun is the same run, not a refused one.
    out = tmp_path / "run"
    spec = run_spec_of(Train(algo="ppo", env="CartPole-v1", out=out, hyperparams="zoo",
                             set=(("epochs=3",),)))
    with claim_run_dir(out, spec.config_json(0)) as status:
        assert status == "new"
    config = json.loads((out / "config.json").read_text())
    assert config["hyperparams"] == "zoo" and config["preset"] is None
    assert (config["agent"]["n_envs"], config["agent"]["epochs"], config["steps"]) == \
        (8, 3, 100_000)
    resumed = resume_run_spec(out)
    assert resumed.hyperparams == "zoo" and resumed.agent == spec.agent
    with claim_run_dir(out, resumed.config_json(0)) as status:
        assert status == "resume"


def test_the_files_are_package_data():
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    patterns = pyproject["tool"]["setuptools"]["package-data"]["pglab.hyperparams"]
    shipped = {p.name for p in resources.files("pglab.hyperparams").iterdir()
               if p.name.endswith(".yml")}
    assert shipped == set(FILES.values())
    assert all(any(Path(name).match(p) for p in patterns) for name in shipped)


def test_the_readme_table_lists_exactly_the_tuned_tasks():
    text = (ROOT / "README.md").read_text()
    section = text[text.index("### Tuned settings per task"):]
    for algo in tuned_algorithms():
        row = re.search(rf"^\| `{algo}` \| (.*) \|$", section, re.M).group(1)
        names = [re.sub(r" \(.*\)$", "", n.strip()) for n in re.split(r"[,;]", row)]
        listed = {n if "-v" in n else f"{n}-v5" for n in names}
        assert listed == set(tuned_envs(algo)), algo
