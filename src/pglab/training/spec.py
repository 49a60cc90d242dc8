"""What a training run is: the protocol both loop families share, their loop configs, and
the `RunSpec` that names one config on one env for one or more seeds.

Nothing here trains: `pglab.training.offpolicy` and `pglab.training.onpolicy` take a
`RunSpec`, and `pglab.training.group` holds what both loops do with its run directories.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from pglab.agents import ALGORITHMS, agent_config
from pglab.config import check_choice, check_int, config_to_dict
from pglab.envs.vector import VECTORIZATION
from pglab.training.rundir import versions

__all__ = ["RunProtocol", "LoopConfig", "OnPolicyLoopConfig", "RunSpec", "default_loop_config",
           "run_dirs", "TrainingDiverged", "WandbSettings"]


@dataclass(frozen=True)
class RunProtocol:
    """What every training loop shares: the budget, the evaluation protocol (the TD3-ALD
    paper's: every 10 000 steps over 10 episodes) and checkpointing."""

    steps: int = 1_000_000
    """Env steps per seed."""
    eval_every: int = 10_000
    """Env steps between evaluations (TD3-ALD paper: 10 000)."""
    eval_episodes: int = 10
    """Episodes per evaluation (TD3-ALD paper: 10)."""
    eval_seed_offset: int = 100
    """Evaluation episodes are seeded with seed + this (TD3's main.py uses 100)."""
    checkpoint_every: int = 0
    """Env steps between checkpoints; 0 means at every evaluation."""
    keep_checkpoints: int = 2
    """Newest checkpoints kept per run directory."""
    max_episode_steps: int | None = None
    """Override the env's time limit."""

    def __post_init__(self):
        check_int("steps", self.steps, 1)
        check_int("eval_every", self.eval_every, 1)
        check_int("eval_episodes", self.eval_episodes, 1)
        check_int("eval_seed_offset", self.eval_seed_offset, 0)
        check_int("checkpoint_every", self.checkpoint_every, 0)
        check_int("keep_checkpoints", self.keep_checkpoints, 1)
        if self.max_episode_steps is not None:
            check_int("max_episode_steps", self.max_episode_steps, 1)

    @property
    def checkpoint_interval(self) -> int:
        return self.checkpoint_every or self.eval_every


@dataclass(frozen=True)
class LoopConfig(RunProtocol):
    """Settings of the off-policy loop. Defaults: the TD3-ALD paper's evaluation protocol and
    the TD3 paper's loop (10 000 random warm-up steps as for HalfCheetah/Ant, 1e6 replay, one
    update per env step)."""

    learning_starts: int = 10_000
    """No updates for this many steps (TD3: 10k; 1k on small tasks)."""
    random_steps: int | None = None
    """Uniformly random actions for this many steps, then the (noisy) policy; None means
    learning_starts, TD3's coupling. 0: the policy acts from the first step, as in OpenAI
    Baselines' DDPG (no random warm-up)."""
    buffer_size: int = 1_000_000
    """Replay capacity in transitions."""
    train_freq: int = 1
    """Vector steps between update phases (env steps when n_envs is 1)."""
    gradient_steps: int = 1
    """Updates per update phase."""
    n_envs: int = 1
    """Envs each seed steps at once (a sync vector env with SAME_STEP autoreset): a vector
    step stores n_envs transitions and updates gradient_steps times, so the update-to-data
    ratio is gradient_steps / n_envs per env step. steps, learning_starts and the eval, log
    and checkpoint intervals count env steps; steps rounds up to whole vector steps."""
    log_every: int = 1_000
    """Env steps between train.csv rows."""
    normalize_obs: bool = False
    """Running observation normalisation (`pglab.data.ObsNormalizer`, unclipped: the
    statistics and rounding of gymnasium's NormalizeObservation)."""

    def __post_init__(self):
        super().__post_init__()
        check_int("learning_starts", self.learning_starts, 0)
        if self.random_steps is not None:
            check_int("random_steps", self.random_steps, 0)
        check_int("buffer_size", self.buffer_size, 1)
        check_int("train_freq", self.train_freq, 1)
        check_int("gradient_steps", self.gradient_steps, 1)
        check_int("n_envs", self.n_envs, 1)
        check_int("log_every", self.log_every, 1)

    @property
    def random_action_steps(self) -> int:
        return self.learning_starts if self.random_steps is None else self.random_steps


@dataclass(frozen=True)
class OnPolicyLoopConfig(RunProtocol):
    """Settings of the on-policy loop (rollout sizes are the agent's: n_envs, n_steps); the
    budget is rounded up to whole rollouts and evaluations happen at rollout boundaries."""

    vectorization: str = "sync"
    """sync (one process, exact resume) or async (a subprocess per sub-env)."""

    def __post_init__(self):
        super().__post_init__()
        check_choice("vectorization", self.vectorization, VECTORIZATION)


def default_loop_config(algo: str) -> RunProtocol:
    """The loop config of ``algo``'s family, with its defaults."""
    if ALGORITHMS[algo].family == "on-policy":
        return OnPolicyLoopConfig()
    return LoopConfig()


# Characters W&B refuses in a project name.
_WANDB_PROJECT_FORBIDDEN = "/\\#?%:"


@dataclass(frozen=True)
class WandbSettings:
    """Where a run's Weights & Biases run goes (`pglab.training.tracking.WandbTracker`)."""

    project: str
    """The W&B project."""
    group: str | None = None
    """The W&B group; None: the spec's out directory when it holds several seeds (so
    each configuration's seeds form one group), else no group."""

    def __post_init__(self):
        if not isinstance(self.project, str) or not self.project.strip():
            raise ValueError(f"wandb project must be a non-empty name, got {self.project!r}")
        bad = sorted(set(self.project) & set(_WANDB_PROJECT_FORBIDDEN))
        if bad or len(self.project) > 128:
            raise ValueError(f"wandb project {self.project!r} is not a W&B project name "
                             f"(at most 128 characters, none of {_WANDB_PROJECT_FORBIDDEN})")
        if self.group is not None and (not isinstance(self.group, str)
                                       or not self.group.strip() or len(self.group) > 128):
            raise ValueError(f"wandb group must be None or a non-empty name of at most 128 "
                             f"characters, got {self.group!r}")

    def record(self) -> dict:
        """As config.json holds it."""
        return {"project": self.project, "group": self.group}


@dataclass(frozen=True)
class RunSpec:
    """One config on one env for one or more seeds."""

    algo: str
    env_id: str
    seeds: tuple[int, ...]
    out: Path
    agent: Any = None
    loop: Any = None
    """`LoopConfig` (off-policy) or `OnPolicyLoopConfig`; None: the family's defaults."""
    preset: str | None = None
    seed_dirs: bool | None = None
    """Put each seed in out/seed=S/; None means exactly when there are several seeds."""
    tensorboard: bool = False
    """Also write TensorBoard scalars to RUN/tensorboard/ (needs pip install 'pglab[tensorboard]')."""
    cpu: int | str | tuple[int, int] | None = "auto"
    """CPUs while training (see `pglab.runtime.training_cpus`): "auto" (several seeds and
    CPUs: per-core seed groups, `pglab.training.seed_groups`; else the least busy CPU),
    "one", "none"/None, a CPU index, or an (update, host) pair (envs on the host CPU while
    critic-only updates run on the other; `pglab.training.update_thread`)."""
    callbacks: tuple = ()
    """Callables told of each evaluation and log row (`pglab.training.callbacks`); True
    from one stops that seed's run cleanly. Not part of the run's identity."""
    hyperparams: str | None = None
    """The tuned settings the configs started from (`pglab.hyperparams`, e.g. "zoo"), or
    None; recorded in config.json only when set, so other runs' config.json is unchanged."""
    wandb: WandbSettings | None = None
    """Also log every row to a Weights & Biases run per seed (`pglab.training.tracking`;
    needs pip install 'pglab[wandb]'). Recorded in config.json when set; not part of the
    run's identity."""
    video_every: int | None = None
    """Record the first episode of every N-th evaluation (the first, N+1-th, ...) to
    RUN/videos/step_NNNNNNNNN.mp4 (needs pip install 'pglab[video]'); None: no videos.
    Recorded in config.json when set; not part of the run's identity."""

    def __post_init__(self):
        if self.algo not in ALGORITHMS:
            raise ValueError(f"unknown algorithm {self.algo!r}; choose one of "
                             f"{', '.join(ALGORITHMS)}")
        if not self.seeds:
            raise ValueError("seeds must name at least one seed")
        for s in self.seeds:
            check_int("seed", s, 0, 2 ** 31 - 1)
        if len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"seeds must be distinct, got {list(self.seeds)}")
        if self.agent is None:
            object.__setattr__(self, "agent", agent_config(self.algo, self.preset))
        if self.loop is None:
            object.__setattr__(self, "loop", default_loop_config(self.algo))
        object.__setattr__(self, "out", Path(self.out))
        if self.wandb is not None and not isinstance(self.wandb, WandbSettings):
            raise ValueError(f"wandb must be a WandbSettings or None, got {self.wandb!r}")
        if self.video_every is not None:
            check_int("video_every", self.video_every, 1)

    @property
    def eval_render_mode(self) -> str | None:
        """The evaluation env's render mode: "rgb_array" when recording videos."""
        return None if self.video_every is None else "rgb_array"

    @property
    def wandb_group(self) -> str | None:
        """The W&B group of this spec's seeds (`WandbSettings.group`)."""
        if self.wandb is None:
            return None
        if self.wandb.group is not None:
            return self.wandb.group
        return str(self.out) if self.per_seed_dirs else None

    @property
    def per_seed_dirs(self) -> bool:
        """Whether each seed has its own ``out/seed=S/``: `seed_dirs`, or several seeds."""
        return len(self.seeds) > 1 if self.seed_dirs is None else self.seed_dirs

    def config_json(self, seed: int) -> dict:
        loop = {k: v for k, v in config_to_dict(self.loop).items() if k != "steps"}
        if loop.get("n_envs") == 1:
            del loop["n_envs"]   # as before the field existed: those run directories resume
        out = {"algo": self.algo, "preset": self.preset, "env_id": self.env_id, "seed": seed,
               "steps": self.loop.steps, "agent": config_to_dict(self.agent), "loop": loop,
               "agent_type": type(self.agent).__name__, "versions": versions(),
               "created": datetime.now(timezone.utc).isoformat(timespec="seconds")}
        if self.hyperparams is not None:
            out["hyperparams"] = self.hyperparams
        out.update(self.tracking_json())
        return out

    def tracking_json(self) -> dict:
        """The config.json keys of `wandb` and `video_every`, each only when set (other runs'
        config.json stays as it was; `pglab.training.rundir.IDENTITY_EXCLUDED` names them)."""
        out: dict = {}
        if self.wandb is not None:
            out["wandb"] = self.wandb.record()
        if self.video_every is not None:
            out["video_every"] = self.video_every
        return out


def run_dirs(spec: RunSpec) -> list[Path]:
    """The run directory of each seed: ``out`` alone, or ``out/seed=S`` for several seeds."""
    return [spec.out / f"seed={s}" if spec.per_seed_dirs else spec.out for s in spec.seeds]


class TrainingDiverged(ValueError):
    """A loss or Q-value became NaN or infinite."""
