"""The batch axis of the policy contract: an observation with or without a leading batch axis (dicts of
arrays too), as ``predict`` takes it and the library's wrappers hand it on."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

__all__ = ["batch_obs", "is_batched", "unbatch_obs"]


def is_batched(observation, observation_space: spaces.Space) -> bool:
    """True if ``observation`` has a leading batch axis relative to ``observation_space``."""
    if isinstance(observation_space, spaces.Dict):
        key = next(iter(observation_space.spaces))
        return is_batched(observation[key], observation_space[key])
    return np.ndim(observation) == len(observation_space.shape) + 1


def batch_obs(observation, observation_space: spaces.Space):
    """Add a leading batch axis of 1 (dicts of arrays too)."""
    if isinstance(observation_space, spaces.Dict):
        return {k: np.asarray(v)[None] for k, v in observation.items()}
    return np.asarray(observation)[None]


def unbatch_obs(observation, i: int = 0):
    """Row ``i`` of a batched observation (dicts of arrays too)."""
    if isinstance(observation, dict):
        return {k: v[i] for k, v in observation.items()}
    return observation[i]
