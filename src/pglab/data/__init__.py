"""Experience storage: numpy replay ring buffer (rollout storage and GAE live here too)."""

from pglab.data.replay import ReplayBuffer

__all__ = ["ReplayBuffer"]

from pglab.data.normalize import ObsNormalizer, RewardScaler

__all__ += ["ObsNormalizer", "RewardScaler"]
