"""Observation types of the perceivability task, by name in :data:`OBS_TYPES` (config key ``obs_type``):
``space(model)`` and batched ``observe(model, state)``.

``"dict"``: ``{"state": robot state, "clarity": (1,), "time_to_go": (1,)}``, float32. ``"flat"``: the same
numbers as one float32 ``Box`` in the order ``state``, ``clarity``, ``time_to_go``
(:class:`clarity_gym.envs.flat.FlatObservation`; ``model.flat_layout()``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from ..flat import FlatObservation

__all__ = ["OBS_TYPES", "DictObservation"]


class DictObservation:
    """``{"state": (x1, x2) (Dubins: + heading), "clarity": (1,), "time_to_go": (1,)}``, float32."""

    @staticmethod
    def parts(model) -> dict:
        """The boxes by key, in the flat order."""
        return {
            "state": spaces.Box(model.state_low.astype(np.float32), model.state_high.astype(np.float32), dtype=np.float32),
            "clarity": spaces.Box(0.0, 1.0, (1,), np.float32),
            "time_to_go": spaces.Box(0.0, np.float32(model.config.horizon), (1,), np.float32),
        }

    @staticmethod
    def space(model) -> spaces.Dict:
        return spaces.Dict(DictObservation.parts(model))

    @staticmethod
    def observe(model, state) -> dict:
        x = state.x.astype(np.float32)
        np.minimum(np.maximum(x, model.state_low.astype(np.float32)), model.state_high.astype(np.float32), out=x)
        ttg = np.maximum(model.config.horizon - state.step * model.config.dt, 0.0)
        return {
            "state": x,
            "clarity": np.clip(state.q, 0.0, 1.0).astype(np.float32)[:, None],
            "time_to_go": np.minimum(ttg, model.config.horizon).astype(np.float32)[:, None],
        }


#: Observation types by name (``obs_type`` config key).
OBS_TYPES: dict[str, Any] = {"dict": DictObservation, "flat": FlatObservation(DictObservation)}
