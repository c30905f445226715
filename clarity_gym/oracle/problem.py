"""The perceivability problem (paper Sec. III): the augmented system of eq. perc,

    dx/dt = f(x, u),   dq/dt = g(x, q) = gamma(x) (1 - q)^2 - Q q^2,   gamma(x) = C(x)^2 / R(x),

with a finite control set standing in for ``U`` (the max in eq. HJB is taken over it; optionally
state-dependent, see ``hold_controls``). The equations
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

from ..clarity import clarity_along_path
from ..dynamics import Dynamics
from ..sensing import Sensor, rates_along_step

__all__ = ["PerceivabilityProblem", "fingerprint", "path_clarity"]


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

    ``hold_controls`` (default grid only): for dynamics whose control ``u_i`` enters state coordinate
    ``i`` alone, ``f_i(x, u) = f_i(x, 0) + b_i u_i`` (the single integrator in a current), the centre
    value of each axis (odd ``controls_per_axis``; even counts get it appended) becomes, per state,
    the control that holds that coordinate still, ``u_i = -f_i(x, 0) / b_i`` clipped to the limits
    (e.g. ``u_2 = -w_y``). Optimal paths for a region sensor ride the region's edges (a singular arc of
    eq. hjb_u, where no vertex control is optimal), which a fixed grid of controls can only approximate
    by chattering, each step interpolating across the value's ridge. ``None`` (default): on when the
    dynamics have that structure, off otherwise (e.g. the Dubins boat); ``True`` requires it.
    """

    dynamics: Dynamics
    sensor: Sensor
    Q: float = 0.001
    controls: tuple | None = None
    controls_per_axis: int = 3
    hold_controls: bool | None = None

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
        if self.hold_controls is not None and not isinstance(self.hold_controls, bool):
            raise ValueError(f"hold_controls must be True, False or None, got {self.hold_controls!r}")
        object.__setattr__(self, "_hold", self._hold_structure())
        if self.hold_controls and not self._hold:
            raise ValueError(f"hold_controls=True needs f_i(x, u) = f_i(x, 0) + b_i u_i (a control per state "
                             f"coordinate), which {type(self.dynamics).__name__} does not have")

    def _hold_structure(self) -> bool:
        """Whether ``f_i(x, u) = f_i(x, 0) + b_i u_i`` with constant ``b_i != 0`` (checked at test points)."""
        dyn = self.dynamics
        n, m = dyn.state_dim, dyn.control_dim
        if n != m or dyn.angle_dims:
            return False
        x = torch.as_tensor(np.random.default_rng(0).uniform(-3.0, 3.0, (16, n)))
        f0 = dyn.f(x, torch.zeros(16, m, dtype=x.dtype))
        for j in range(m):
            e = torch.zeros(16, m, dtype=x.dtype)
            e[:, j] = 1.0
            col = dyn.f(x, e) - f0
            b = col[:, j]
            col = col.clone()
            col[:, j] = 0.0
            if col.abs().max() > 1e-12 or (b - b[0]).abs().max() > 1e-12 or abs(float(b[0])) < 1e-12:
                return False
        return True

    @property
    def uses_hold_controls(self) -> bool:
        """Whether the control set is state-dependent (``hold_controls`` in effect)."""
        if self.controls is not None or self.hold_controls is False:
            return False
        return self._hold

    def controls_at(self, x: torch.Tensor, hold: bool = True) -> torch.Tensor:
        """The control set at states ``x (B, n)``, ``(n_u, B, m)``: :meth:`control_set` for every state,
        or with ``hold_controls`` (and ``hold``) the per-state set (same count and order everywhere)."""
        if not (hold and self.uses_hold_controls):
            U = torch.as_tensor(self.control_set(), dtype=x.dtype, device=x.device)
            return U[:, None, :].expand(-1, len(x), -1)
        dyn = self.dynamics
        m, B = dyn.control_dim, len(x)
        f0 = dyn.f(x, torch.zeros(B, m, dtype=x.dtype, device=x.device))
        lo, hi = dyn.u_low, dyn.u_high
        axes = []
        for j in range(m):
            e = torch.zeros(B, m, dtype=x.dtype, device=x.device)
            e[:, j] = 1.0
            b = dyn.f(x, e)[:, j] - f0[:, j]
            hold = (-f0[:, j] / b).clamp(float(lo[j]), float(hi[j]))
            vals = [torch.full((B,), float(v), dtype=x.dtype, device=x.device) for v in np.linspace(lo[j], hi[j], self.controls_per_axis)]
            if self.controls_per_axis % 2:
                vals[self.controls_per_axis // 2] = hold
            else:
                vals.append(hold)
            axes.append(vals)
        U = torch.stack([torch.stack(c, -1) for c in itertools.product(*axes)])  # (n_u, B, m)
        return dyn.clip_control(U)

    def n_controls(self) -> int:
        if not self.uses_hold_controls:
            return len(self.control_set())
        n = self.controls_per_axis + (self.controls_per_axis % 2 == 0)
        return n**self.dynamics.control_dim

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

    def path_rates(self, x: torch.Tensor, u: torch.Tensor, h, samples: int, project=None) -> torch.Tensor:
        """Information rates along the path from ``x (B, n)`` under ``u (B, m)`` for ``h`` seconds:
        :func:`clarity_gym.sensing.rates_along_step` with this problem's rate and dynamics, ``(B, samples)``."""
        return rates_along_step(self.information_rate, self.dynamics, x, u, h, samples, project)

    def fingerprint(self) -> dict:
        return {
            "dynamics": fingerprint(self.dynamics),
            "sensor": fingerprint(self.sensor),
            "Q": fingerprint(float(self.Q)),
            "controls": fingerprint(self.control_set()),
            "hold_controls": self.uses_hold_controls,
        }


#: The clarity step composed over sub-steps of piecewise-constant rate (the clarity core's function).
path_clarity = clarity_along_path
