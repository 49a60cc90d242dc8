"""The evaluation protocol shared by the on- and off-policy loops.

Every evaluation runs ``episodes`` episodes of the deterministic policy on each seed's own
evaluation env, all seeds in lockstep (one batched policy call per step), and reseeds the
first episode with ``seed + seed_offset``: every evaluation of a run starts from the same
states and none touches the training envs or their random streams.
"""

from __future__ import annotations

from typing import Any, Callable, Protocol, Sequence

import numpy as np

__all__ = ["EvalLane", "evaluate"]


class EvalLane(Protocol):
    seed: int
    eval_env: Any

    def prepare_eval(self) -> None:
        """Sync what the eval env needs from training (normalisation statistics)."""

    def eval_obs(self, obs: np.ndarray) -> np.ndarray:
        """The observation as the policy sees it."""

    def to_env(self, action: np.ndarray) -> np.ndarray:
        """The policy's action as the env takes it."""


def evaluate(act: Callable, states: Any, lanes: Sequence[EvalLane], episodes: int,
             seed_offset: int) -> list[tuple[float, float, float]]:
    """Returns per lane (return mean, return std, episode length mean)."""
    n = len(lanes)
    for lane in lanes:
        lane.prepare_eval()
    obs = [lane.eval_obs(lane.eval_env.reset(seed=lane.seed + seed_offset)[0])
           for lane in lanes]
    returns: list[list[float]] = [[] for _ in range(n)]
    lengths: list[list[int]] = [[] for _ in range(n)]
    ep_ret, ep_len = [0.0] * n, [0] * n
    active = [True] * n
    while any(active):
        actions = np.asarray(act(states, np.stack(obs).astype(np.float32)))
        for i, lane in enumerate(lanes):
            if not active[i]:
                continue
            o, r, term, trunc, _ = lane.eval_env.step(lane.to_env(actions[i]))
            ep_ret[i] += float(r)
            ep_len[i] += 1
            if term or trunc:
                returns[i].append(ep_ret[i])
                lengths[i].append(ep_len[i])
                ep_ret[i], ep_len[i] = 0.0, 0
                if len(returns[i]) == episodes:
                    active[i] = False
                    continue
                o, _ = lane.eval_env.reset()
            obs[i] = lane.eval_obs(o)
    return [(float(np.mean(r)), float(np.std(r)), float(np.mean(ln)))
            for r, ln in zip(returns, lengths)]
