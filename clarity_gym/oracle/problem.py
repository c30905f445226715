"""The perceivability problem (paper Sec. III): the augmented system of eq. perc,

    dx/dt = f(x, u),   dq/dt = g(x, q) = gamma(x) (1 - q)^2 - Q q^2,   gamma(x) = C(x)^2 / R(x),

with a finite control set standing in for ``U`` (the max in eq. HJB is taken over it). The equations
themselves live in :mod:`clarity_gym.dynamics`, :mod:`clarity_gym.sensing` and :mod:`clarity_gym.clarity`;
this module only bundles them.
"""

from __future__ import annotations

import dataclasses
import enum
import itertools
import math
from dataclasses import dataclass

import numpy as np
import torch

from ..dynamics import Dynamics
from ..sensing import Sensor

__all__ = ["PerceivabilityProblem", "fingerprint"]


def fingerprint(obj):
    """A JSON-able canonical description of ``obj`` (dataclasses by type and fields, numbers, arrays).

    Used as the oracle's cache key: every parameter that affects a solve must show up here. Raises
    ``ValueError`` for objects it cannot describe faithfully (then the caller must not cache).
    """
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return repr(float(obj))  # exact round-trip
    if isinstance(obj, enum.Enum):
        return f"{type(obj).__qualname__}.{obj.name}"
    if isinstance(obj, (np.ndarray, torch.Tensor)):
        a = np.asarray(obj.detach().cpu() if isinstance(obj, torch.Tensor) else obj, dtype=np.float64)
        return {"array": [repr(float(v)) for v in a.ravel()], "shape": list(a.shape)}
    if isinstance(obj, (list, tuple)):
        return [fingerprint(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): fingerprint(v) for k, v in sorted(obj.items(), key=lambda kv: str(kv[0]))}
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        fields = {f.name: fingerprint(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
        return {"type": f"{type(obj).__module__}.{type(obj).__qualname__}", "fields": fields}
    raise ValueError(f"cannot fingerprint {type(obj).__qualname__} {obj!r} for the oracle cache; pass cache=False")


@dataclass(frozen=True)
class PerceivabilityProblem:
    """Robot ``dynamics``, a ``sensor`` (``gamma(x) = sensor.information_rate(x)``) and decay ``Q``.

    ``controls``: the finite control set, ``(n_u, m)`` in physical units; by default a grid of
    ``controls_per_axis`` values per control axis over ``[u_low, u_high]`` (odd counts include 0 and
    the box's corners and edge midpoints).
    """

    dynamics: Dynamics
    sensor: Sensor
    Q: float = 0.001
    controls: tuple | None = None
    controls_per_axis: int = 3

    def __post_init__(self):
        if not isinstance(self.dynamics, Dynamics):
            raise ValueError(f"dynamics must be a clarity_gym.dynamics.Dynamics, got {self.dynamics!r}")
        if not isinstance(self.sensor, Sensor):
            raise ValueError(f"sensor must be a clarity_gym.sensing.Sensor, got {self.sensor!r}")
        if isinstance(self.Q, bool) or not isinstance(self.Q, (int, float)) or not (math.isfinite(self.Q) and self.Q >= 0):
            raise ValueError(f"Q must be a finite number >= 0, got {self.Q!r}")
        n = self.controls_per_axis
        if isinstance(n, bool) or not isinstance(n, int) or n < 2:
            raise ValueError(f"controls_per_axis must be an integer >= 2, got {n!r}")
        if self.controls is not None:
            u = np.asarray(self.controls, dtype=np.float64)
            m = self.dynamics.control_dim
            if u.ndim != 2 or u.shape[1] != m or len(u) == 0 or not np.all(np.isfinite(u)):
                raise ValueError(f"controls must be a non-empty finite (n_u, {m}) array, got {self.controls!r}")
            lo, hi = self.dynamics.u_low, self.dynamics.u_high
            if np.any(u < lo - 1e-12) or np.any(u > hi + 1e-12):
                raise ValueError(f"controls must lie in [{lo}, {hi}], got {self.controls!r}")
            object.__setattr__(self, "controls", tuple(tuple(float(v) for v in row) for row in u))

    def control_set(self) -> np.ndarray:
        """The controls the max of eq. HJB runs over, ``(n_u, m)``."""
        if self.controls is not None:
            return np.array(self.controls, dtype=np.float64)
        lo, hi = self.dynamics.u_low, self.dynamics.u_high
        axes = [np.linspace(a, b, self.controls_per_axis) for a, b in zip(lo, hi)]
        u = np.array(list(itertools.product(*axes)), dtype=np.float64)
        clipped = np.asarray(self.dynamics.clip_control(u))  # e.g. a ball norm limit
        return np.unique(np.round(clipped, 12), axis=0)

    def information_rate(self, x):
        """``gamma(x) = C(x)^2 / R(x)`` of the sensor at robot state ``x (..., n)``."""
        g = self.sensor.information_rate(x)
        if isinstance(x, torch.Tensor):
            g = torch.as_tensor(g, device=x.device).to(x.dtype)
            return g.expand(x.shape[:-1]) if g.ndim == 0 else g
        return np.broadcast_to(np.asarray(g, dtype=np.float64), np.shape(x)[:-1])

    def fingerprint(self) -> dict:
        return {
            "dynamics": fingerprint(self.dynamics),
            "sensor": fingerprint(self.sensor),
            "Q": fingerprint(float(self.Q)),
            "controls": fingerprint(self.control_set()),
        }
