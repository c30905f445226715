"""Observation types of the landing task, by name in :data:`OBS_TYPES` (config key ``obs_type``):
``space(model)`` and batched ``observe(model, state)``."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from ..flat import FlatObservation as _Flat

__all__ = ["OBS_TYPES", "DictObservation", "FlatObservation", "split_observation"]


class DictObservation:
    """``{"state": (x1, x2, x3, dx1, dx2, dx3), "site_estimate": (1,), "clarity": (1,)}``, float32."""

    @staticmethod
    def parts(model) -> dict:
        """The boxes by key, in the flat order."""
        lim = model.config.x_limit
        return {
            "state": spaces.Box(model._obs_low, model._obs_high, dtype=np.float32),
            "site_estimate": spaces.Box(-lim, lim, (1,), np.float32),
            "clarity": spaces.Box(0.0, 1.0, (1,), np.float32),
        }

    @staticmethod
    def space(model) -> spaces.Dict:
        return spaces.Dict(DictObservation.parts(model))

    @staticmethod
    def observe(model, state) -> dict:
        return {
            "state": model.clipped_state(state),
            "site_estimate": model.clipped_estimate(state),
            "clarity": state.q.astype(np.float32)[:, None],
        }


#: One float32 vector ``(x1, x2, x3, dx1, dx2, dx3, site_estimate, clarity)`` (for ``MlpPolicy``): the
#: dict observation flattened in the order ``state``, ``site_estimate``, ``clarity`` (the shared
#: :class:`clarity_gym.envs.flat.FlatObservation`).
FlatObservation = _Flat(DictObservation)


#: Observation types by name (``obs_type`` config key): ``space(model)`` and batched ``observe(model, state)``.
OBS_TYPES: dict[str, Any] = {"dict": DictObservation, "flat": FlatObservation}


def split_observation(observation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Batched observation (either type) -> ``(state (B, 6), site_estimate (B,), clarity (B,))`` float64."""
    if isinstance(observation, dict):
        x = np.asarray(observation["state"], np.float64)
        est = np.asarray(observation["site_estimate"], np.float64)[..., 0]
        q = np.asarray(observation["clarity"], np.float64)[..., 0]
        return x, est, q
    o = np.asarray(observation, np.float64)
    return o[..., :6], o[..., 6], o[..., 7]
