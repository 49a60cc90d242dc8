"""make_env, the obs-normalisation state helpers and continuous_spec over gymnasium 1.x."""

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces

from pglab.envs import (
    EnvSpec,
    continuous_spec,
    list_env_ids,
    make_env,
    obs_normalization_state,
    set_obs_normalization_state,
)


class _SpacesEnv(gymnasium.Env):
    """A do-nothing env with the given spaces, for the space checks."""

    def __init__(self, observation_space, action_space):
        self.observation_space, self.action_space = observation_space, action_space

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {}


_BOX_ACT = spaces.Box(-1.0, 1.0, (2,), np.float32)


def _run(env, steps, seed):
    """Reset with seed, take `steps` seeded random actions; return the observations [steps+1]."""
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for _ in range(steps):
        obs, *_ = env.step(env.action_space.sample())
        out.append(obs)
    return np.stack(out)


def test_pendulum_episode_statistics_and_time_limit():
    env = make_env("Pendulum-v1", seed=0)
    env.reset(seed=0)
    total = 0.0
    for t in range(1, 201):
        _, reward, terminated, truncated, info = env.step(env.action_space.sample())
        total += reward
        if t < 200:
            assert not (terminated or truncated) and "episode" not in info
    assert truncated and not terminated
    assert info["episode"]["l"] == 200
    np.testing.assert_allclose(info["episode"]["r"], total, rtol=1e-6)


def test_max_episode_steps_override():
    env = make_env("Pendulum-v1", seed=0, max_episode_steps=5)
    env.reset(seed=0)
    for _ in range(5):
        *_, truncated, info = env.step(env.action_space.sample())
    assert truncated and info["episode"]["l"] == 5
    assert continuous_spec(env).max_episode_steps == 5


def test_unknown_id_suggests_close_ids():
    with pytest.raises(ValueError, match="HalfCheeta-v5") as e:
        make_env("HalfCheeta-v5")
    assert "'HalfCheetah-v5'" in str(e.value)
    assert isinstance(e.value.__cause__, gymnasium.error.Error)


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_wrong_version_suggests_registered_versions():
    with pytest.raises(ValueError, match="Hopper-v9") as e:
        make_env("Hopper-v9")
    assert "'Hopper-v5'" in str(e.value) and "'Hopper-v4'" in str(e.value)
    with pytest.raises(ValueError, match="'Pendulum-v1'"):  # gymnasium's DeprecatedEnv
        make_env("Pendulum-v0")


def test_missing_dependency_names_package_and_extra(monkeypatch):
    def fake_make(*args, **kwargs):
        try:
            raise ModuleNotFoundError("No module named 'mujoco'", name="mujoco")
        except ModuleNotFoundError as err:
            raise gymnasium.error.DependencyNotInstalled("MuJoCo is not installed") from err

    monkeypatch.setattr(gymnasium, "make", fake_make)
    with pytest.raises(ValueError, match=r"'mujoco'.*gymnasium\[mujoco\]") as e:
        make_env("HalfCheetah-v5")
    assert isinstance(e.value.__cause__, gymnasium.error.DependencyNotInstalled)


@pytest.mark.filterwarnings("ignore:.*render_mode:UserWarning")
def test_bad_arguments():
    for kwargs in ({"seed": -1}, {"seed": 1.5}, {"max_episode_steps": 0}):
        with pytest.raises(ValueError, match=next(iter(kwargs))):
            make_env("Pendulum-v1", **kwargs)
    with pytest.raises(ValueError, match="rgb_array"):
        make_env("Pendulum-v1", render_mode="nonsense")


def test_list_env_ids():
    ids = list_env_ids()
    assert ids == sorted(gymnasium.registry) and "Pendulum-v1" in ids
    assert "HalfCheetah-v5" in list_env_ids("halfcheetah")
    assert all(i.lower().startswith("half") for i in list_env_ids("half"))


def test_continuous_spec_pendulum_and_halfcheetah():
    spec = continuous_spec(make_env("Pendulum-v1"))
    assert (spec.obs_dim, spec.act_dim, spec.max_episode_steps) == (3, 1, 200)
    assert spec.act_low.dtype == np.float32 and spec.act_high.dtype == np.float32
    np.testing.assert_array_equal(spec.act_low, [-2.0])
    np.testing.assert_array_equal(spec.act_high, [2.0])
    assert not spec.act_low.flags.writeable

    cheetah = continuous_spec(make_env("HalfCheetah-v5", normalize_obs=True))
    assert (cheetah.obs_dim, cheetah.act_dim, cheetah.max_episode_steps) == (17, 6, 1000)
    assert cheetah == continuous_spec(make_env("HalfCheetah-v5")) and cheetah != spec


def test_continuous_spec_rejects_discrete_actions():
    with pytest.raises(ValueError, match="Box") as e:
        continuous_spec(make_env("CartPole-v1"), algo="DDPG/TD3/SAC")
    msg = str(e.value)
    assert "CartPole-v1" in msg and "DDPG/TD3/SAC" in msg and "Discrete(2)" in msg


def test_continuous_spec_rejects_unflat_observations():
    dict_obs = spaces.Dict({"pos": spaces.Box(-1, 1, (2,)), "vel": spaces.Box(-1, 1, (2,))})
    with pytest.raises(ValueError, match="FlattenObservation"):
        continuous_spec(_SpacesEnv(dict_obs, _BOX_ACT))
    image = spaces.Box(0, 255, (8, 8, 3), np.uint8)
    with pytest.raises(ValueError, match="_SpacesEnv.*FlattenObservation"):
        continuous_spec(_SpacesEnv(image, _BOX_ACT))
    # The suggested fix works.
    flat = gymnasium.wrappers.FlattenObservation(_SpacesEnv(dict_obs, _BOX_ACT))
    assert continuous_spec(flat).obs_dim == 4


def test_continuous_spec_rejects_unbounded_actions():
    unbounded = spaces.Box(-np.inf, np.inf, (2,), np.float32)
    with pytest.raises(ValueError, match="finite"):
        continuous_spec(_SpacesEnv(spaces.Box(-1, 1, (3,)), unbounded), algo="SAC")


def test_same_seed_same_observations_and_actions():
    a, b = make_env("HalfCheetah-v5", seed=7), make_env("HalfCheetah-v5", seed=7)
    np.testing.assert_array_equal(_run(a, 20, seed=7), _run(b, 20, seed=7))
    c = make_env("HalfCheetah-v5", seed=8)
    assert not np.array_equal(_run(c, 20, seed=8), _run(a, 20, seed=7))
    d, e = make_env("Pendulum-v1", seed=3), make_env("Pendulum-v1", seed=3)
    np.testing.assert_array_equal([d.action_space.sample() for _ in range(5)],
                                  [e.action_space.sample() for _ in range(5)])


def test_normalization_state_round_trips():
    train = make_env("HalfCheetah-v5", seed=0, normalize_obs=True)
    _run(train, 50, seed=0)
    state = obs_normalization_state(train)
    assert set(state) == {"mean", "var", "count"}
    assert state["mean"].shape == state["var"].shape == (17,) and state["count"].shape == ()
    assert state["count"] > 50  # the reset and 50 steps, plus gymnasium's tiny prior count

    resumed = make_env("HalfCheetah-v5", seed=1, normalize_obs=True)
    set_obs_normalization_state(resumed, state)
    for key in state:
        np.testing.assert_array_equal(obs_normalization_state(resumed)[key], state[key])
    # Same statistics, same seeded reset and actions ⇒ the same normalised observations.
    train.action_space.seed(5), resumed.action_space.seed(5)
    np.testing.assert_array_equal(_run(train, 10, seed=5), _run(resumed, 10, seed=5))
    # The returned state is a copy, not a view that later steps overwrite.
    assert not np.array_equal(state["mean"], obs_normalization_state(train)["mean"])


def test_normalization_helpers_without_wrapper_and_bad_state():
    plain = make_env("Pendulum-v1")
    assert obs_normalization_state(plain) is None
    with pytest.raises(ValueError, match="normalize_obs=True"):
        set_obs_normalization_state(plain, {"mean": 0, "var": 1, "count": 1})

    env = make_env("Pendulum-v1", normalize_obs=True)
    good = obs_normalization_state(env)
    with pytest.raises(ValueError, match=r"shape \(17,\).*\(3,\)"):
        set_obs_normalization_state(env, {**good, "mean": np.zeros(17)})
    with pytest.raises(ValueError, match="keys"):
        set_obs_normalization_state(env, {"mean": good["mean"], "var": good["var"]})
    with pytest.raises(ValueError, match="count"):
        set_obs_normalization_state(env, {**good, "count": np.array(0.0)})
    with pytest.raises(ValueError, match="var"):
        set_obs_normalization_state(env, {**good, "var": -np.ones(3)})


def test_env_spec_validates():
    with pytest.raises(ValueError, match="act_low"):
        EnvSpec(obs_dim=3, act_dim=2, act_low=np.zeros(3), act_high=np.ones(2),
                max_episode_steps=None)
    with pytest.raises(ValueError, match="obs_dim"):
        EnvSpec(obs_dim=0, act_dim=1, act_low=[-1], act_high=[1], max_episode_steps=None)


def test_pglab_envs_by_module_id_in_a_process_that_never_imported_pglab():
    """README: gymnasium.make("pglab.envs:pglab/…") works without importing pglab first."""
    import subprocess
    import sys

    code = ("import sys, gymnasium as gym\n"
            "assert not any(m == 'pglab' or m.startswith('pglab.') for m in sys.modules)\n"
            "for i in ('pglab/LQR-v0', 'pglab/TwoState-v0', 'pglab/ContinuousBandit-v0'):\n"
            "    env = gym.make('pglab.envs:' + i); env.reset(seed=0); print(env.spec.id)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["pglab/LQR-v0", "pglab/TwoState-v0",
                                  "pglab/ContinuousBandit-v0"]
