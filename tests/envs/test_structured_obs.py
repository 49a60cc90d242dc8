"""Dict and Tuple observations: flattened for every deep agent by gymnasium's own
FlattenObservation, recorded in spaces.json, and taken back as the env returns them by the
loaded and exported policies; images and deeper nesting refused in one paragraph.

The envs are built here, with Pendulum's sizes (flat observation 3, one action) so the tiny
agents compile the programs the loop tests compile: a goal-conditioned reacher
(``{observation, achieved_goal, desired_goal}``, gymnasium's robotics convention) and a
Tuple of a Box and a Discrete(2, start=-1) (one-hot in the flat vector).
"""

import csv
import json
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces

import pglab
from pglab.envs import continuous_spec, make_env, make_vec_env, policy_spec, supports_state
from pglab.envs.make import flattened_structure, observation_structure
from pglab.export import export_policy
from pglab.policy import NumpyPolicy, flatten_structured

GOAL_ID, TUPLE_ID = "pglab-test/GoalReach-v0", "pglab-test/TupleReach-v0"
_LINE = spaces.Box(-2.0, 2.0, (1,), np.float32)


class _Reach(gymnasium.Env):
    """A point on a line pushed by the action towards a target; get_state/set_state make
    it snapshottable (pglab.envs.state) for exact resume."""

    action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self):
        self.pos, self.mode = np.zeros(1, np.float32), 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos = self.np_random.uniform(-1, 1, 1).astype(np.float32)
        self.mode = int(self.np_random.integers(-1, 1))     # which target (-1 or 0)
        return self._obs(), {}

    def step(self, action):
        self.pos = np.clip(self.pos + 0.2 * np.clip(action, -1, 1), -2, 2).astype(np.float32)
        dist = float(abs(self.pos[0] - self._target()))
        return self._obs(), -dist, dist < 0.05, False, {}

    def get_state(self):
        return {"pos": self.pos.copy(), "mode": self.mode}

    def set_state(self, state):
        self.pos, self.mode = state["pos"].copy(), state["mode"]


class GoalReach(_Reach):
    observation_space = spaces.Dict({"observation": _LINE, "achieved_goal": _LINE,
                                     "desired_goal": _LINE})

    def _target(self):
        return 0.5 if self.mode == 0 else -0.5

    def _obs(self):
        return {"observation": self.pos.copy(), "achieved_goal": self.pos.copy(),
                "desired_goal": np.array([self._target()], np.float32)}


class TupleReach(GoalReach):
    observation_space = spaces.Tuple((_LINE, spaces.Discrete(2, start=-1)))

    def _obs(self):
        return self.pos.copy(), self.mode


class _Fixed(gymnasium.Env):
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)


class ImageObs(_Fixed):
    observation_space = spaces.Box(0, 255, (8, 8, 3), np.uint8)


class PixelsInDict(_Fixed):
    observation_space = spaces.Dict({"pixels": ImageObs.observation_space, "x": _LINE})


class NestedDict(_Fixed):
    observation_space = spaces.Dict({"robot": spaces.Dict({"x": _LINE}), "goal": _LINE})


for _id, _cls in ((GOAL_ID, GoalReach), (TUPLE_ID, TupleReach),
                  ("pglab-test/ImageObs-v0", ImageObs),
                  ("pglab-test/PixelsInDict-v0", PixelsInDict),
                  ("pglab-test/NestedDictObs-v0", NestedDict)):
    gymnasium.register(_id, entry_point=_cls, max_episode_steps=40)


def _strip(rows):
    return [{k: v for k, v in r.items() if k not in ("wall_time", "steps_per_second")}
            for r in rows]


def _read(path):
    with open(path) as f:
        return _strip(list(csv.DictReader(f)))


def _final_agent(run_dir, step):
    with np.load(run_dir / "checkpoints" / f"step_{step:09d}" / "agent.npz") as z:
        return {k: z[k] for k in z.files if k != "header"}


def _train_and_resume(tmp_path, algo, env_id, steps, cut, config):
    """A run straight to ``steps``, and one stopped at ``cut`` (mid-episode) then resumed:
    the two give the same logs and the same final agent, bit for bit."""
    opts = dict(eval_every=cut, eval_episodes=1, config=config, quiet=True, cpu="none")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        full = pglab.train(algo, env_id, out=tmp_path / "full", steps=steps, **opts)[0]
        pglab.train(algo, env_id, out=tmp_path / "cut", steps=cut, **opts)
        resumed = pglab.train(algo, env_id, out=tmp_path / "cut", steps=steps, **opts)[0]
    for name in ("eval.csv", "train.csv"):
        assert _read(full.dir / name) == _read(resumed.dir / name)
    a, b = _final_agent(full.dir, steps), _final_agent(resumed.dir, steps)
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    return full


def test_flatten_structured_is_gymnasiums_flatten():
    space = spaces.Dict({"b": spaces.Box(-1, 1, (2, 3)), "a": spaces.Discrete(4, start=-2),
                         "c": spaces.MultiBinary((2, 2)), "d": spaces.Box(0, 5, (), np.int64)},
                        seed=0)
    structure = observation_structure(space)
    assert [k for k, _ in structure["spaces"]] == list(space.spaces)   # flattening order
    samples = [space.sample() for _ in range(4)]
    want = np.stack([spaces.flatten(space, x) for x in samples])
    flat, single = flatten_structured(structure, samples[1])
    assert single and np.array_equal(flat, want[1:2])
    stacked = {k: np.stack([x[k] for x in samples]) for k in space.spaces}
    flat, single = flatten_structured(structure, stacked)
    assert not single and np.array_equal(flat, want)
    tup = spaces.Tuple((spaces.Box(-1, 1, (2,)), spaces.Discrete(3)), seed=1)
    x = tup.sample()
    flat, single = flatten_structured(observation_structure(tup), x)
    assert single and np.array_equal(flat[0], spaces.flatten(tup, x))
    assert flatten_structured(structure, want[0]) is None   # a flat vector stays one
    with pytest.raises(ValueError, match=r"exactly the keys \['a', 'b', 'c', 'd'\]"):
        flatten_structured(structure, {"a": 0})
    with pytest.raises(ValueError, match="outside Discrete"):
        flatten_structured(structure, {**samples[0], "a": 2})
    with pytest.raises(ValueError, match="same size"):
        flatten_structured(structure, {**stacked, "a": np.zeros(3, np.int64)})


def test_make_env_flattens_and_snapshots_with_the_wrapper_in_place():
    env = make_env(GOAL_ID, seed=0, normalize_obs=True)   # normalises the flat vector
    assert env.observation_space.shape == (3,)
    assert flattened_structure(env) == observation_structure(GoalReach.observation_space)
    assert continuous_spec(env).flatten == flattened_structure(env)
    assert supports_state(env)
    raw = make_env(GOAL_ID, flatten_obs=False)
    assert isinstance(raw.observation_space, spaces.Dict) and flattened_structure(raw) is None
    vec = make_vec_env(TUPLE_ID, 2)
    assert vec.single_observation_space.shape == (3,)
    assert policy_spec(make_env(TUPLE_ID)).flatten["type"] == "Tuple"
    assert all(supports_state(e) for e in vec.envs)
    vec.close()


@pytest.mark.parametrize("env_id,needle", [
    ("pglab-test/ImageObs-v0", r"Box\(0, 255, \(8, 8, 3\), uint8\): it is a Box of shape "
                               r"\(8, 8, 3\), an image"),
    ("pglab-test/PixelsInDict-v0", r"its entry 'pixels' is a Box of shape \(8, 8, 3\)"),
    ("pglab-test/NestedDictObs-v0", r"its entry 'robot' is itself a Dict"),
])
def test_images_and_nesting_are_one_paragraph(tmp_path, env_id, needle):
    for algo in ("td3", "ppo"):
        with pytest.raises(ValueError, match=needle) as e, warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)   # "learning_starts ≥ steps"
            pglab.train(algo, env_id, out=tmp_path / algo, steps=100, quiet=True, cpu="none")
        msg = str(e.value)
        assert "\n" not in msg and repr(env_id) in msg and algo.upper() in msg
        assert "Dict or Tuple of Box (at most 2-D), Discrete and MultiBinary" in msg
        assert not (tmp_path / algo).exists()


def test_off_policy_goal_env_trains_resumes_exactly_and_evaluates(tmp_path):
    # DDPG: TD3's loop and actor with one compiled update (no delayed actor step).
    config = {"actor_hidden": [16, 16], "critic_hidden": [16, 16], "batch_size": 32,
              "learning_starts": 50, "log_every": 50, "normalize_obs": True}
    run = _train_and_resume(tmp_path, "ddpg", GOAL_ID, 200, 100, config)
    spaces_json = json.loads((run.dir / "spaces.json").read_text())
    assert spaces_json["flatten"] == observation_structure(GoalReach.observation_space)
    config = json.loads((run.dir / "config.json").read_text())
    assert config["observation"] == {"flatten": spaces_json["flatten"]}

    policy = pglab.load_policy(run.dir)
    env = gymnasium.make(GOAL_ID)              # the env's own Dict observations
    obs, _ = env.reset(seed=3)
    flat = spaces.flatten(env.observation_space, obs)
    np.testing.assert_array_equal(policy(obs), policy(flat))
    batch = {k: np.stack([v, -v]) for k, v in obs.items()}
    np.testing.assert_allclose(policy(batch)[0], policy(obs), rtol=1e-6)
    # pglab's evaluation (flat observations) = the loop's last evaluation = the same
    # episode driven by the env's Dict observations.
    last = run.evaluations[-1]["return_mean"]
    assert pglab.evaluate(policy, GOAL_ID, episodes=1, seed=100)["mean"] == pytest.approx(last)
    assert pglab.evaluate(policy, env, episodes=1, seed=100)["mean"] == pytest.approx(last)

    export_policy(run.dir, tmp_path / "p.npz")   # checks its actions on flat vectors
    exported = NumpyPolicy.load(tmp_path / "p.npz")
    assert exported.metadata["observation"]["flatten"] == spaces_json["flatten"]
    np.testing.assert_allclose(exported(batch), policy(batch), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(exported(obs), policy(obs), rtol=1e-6, atol=1e-6)
    with pytest.raises(ValueError, match="or the env's Dict observations"):
        exported(np.zeros(4))


def test_on_policy_tuple_env_trains_resumes_exactly_and_evaluates(tmp_path):
    # A2C: PPO's loop (sync sub-envs snapshotted mid-episode at 128) for half the compile.
    config = {"policy_hidden": [16], "value_hidden": [16], "n_steps": 64, "n_envs": 2,
              "obs_normalization": True, "checkpoint_every": 128}
    run = _train_and_resume(tmp_path, "a2c", TUPLE_ID, 256, 128, config)
    assert json.loads((run.dir / "spaces.json").read_text())["flatten"]["type"] == "Tuple"

    policy = pglab.load_policy(run.dir)
    env = gymnasium.make(TUPLE_ID)
    obs, _ = env.reset(seed=5)
    assert isinstance(obs, tuple)
    np.testing.assert_array_equal(policy(obs), policy(spaces.flatten(env.observation_space, obs)))
    last = run.evaluations[-1]["return_mean"]
    assert pglab.evaluate(policy, env, episodes=1, seed=100)["mean"] == pytest.approx(last)
