"""Sensing models: how well a robot at state ``x`` measures the quantity at a point ``p``.

A measurement ``y = C(x, p) m + v``, ``v ~ N(0, R(x))`` adds clarity at the information rate
``gamma = C(x, p)^2 / R(x)`` (eq. clarity_dynamics). Every sensor broadcasts ``x`` of shape ``(..., n)``
against ``p`` of shape ``(..., 2)``. ``reach`` bounds the footprint radius (``inf`` when the footprint is
not local), which lets the clarity map update only the cells a sensor can see.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ._backend import clamp_min, indicator, namespace

__all__ = [
    "NoiseModel",
    "ConstantNoise",
    "AltitudeNoise",
    "Sensor",
    "DiskFootprint",
    "CameraCone",
    "RegionSensor",
    "GaussianFootprint",
    "rates_along_step",
]


def _positive(name, v):
    if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be positive and finite, got {v!r}")


def _nonneg(name, v):
    if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
        raise ValueError(f"{name} must be non-negative and finite, got {v!r}")


# --------------------------------------------------------------------------- measurement noise R(x)
class NoiseModel:
    """Measurement noise variance ``R(x) > 0``."""

    def __call__(self, x):  # pragma: no cover - interface
        raise NotImplementedError


@dataclass(frozen=True)
class ConstantNoise(NoiseModel):
    """``R(x) = R`` (returned as a plain float, which broadcasts against anything)."""

    R: float = 1.0

    def __post_init__(self):
        _positive("R", self.R)

    def __call__(self, x):
        return self.R


@dataclass(frozen=True)
class AltitudeNoise(NoiseModel):
    """``R(x) = R0 + R1 * max(x[index], 0)^2``: noise grows smoothly with altitude ``x[index]``."""

    R0: float = 1.0
    R1: float = 0.1
    index: int = 1

    def __post_init__(self):
        _positive("R0", self.R0)
        _nonneg("R1", self.R1)

    def __call__(self, x):
        h = clamp_min(x[..., self.index], 0.0)
        return self.R0 + self.R1 * h * h

    def derivative(self, x):
        """``dR/dx[index]`` (used by CBF Lie derivatives)."""
        return 2.0 * self.R1 * clamp_min(x[..., self.index], 0.0)


# --------------------------------------------------------------------------- sensors
class Sensor:
    """Base: ``information_rate(x, p) = C(x, p)^2 / R(x)``."""

    noise: NoiseModel
    reach: float = math.inf

    def C(self, x, p):  # pragma: no cover - interface
        raise NotImplementedError

    def information_rate(self, x, p):
        """``gamma(x, p) = C(x, p)^2 / R(x)``; ``x[..., :]`` and ``p[..., :]`` broadcast like ``x[..., 0]``
        and ``p[..., 0]`` (add singleton axes to ``x`` to evaluate many points per state)."""
        c = self.C(x, p)
        return c * c / self.noise(x)

    @property
    def rate_level(self) -> float | None:
        """The one positive value :meth:`information_rate` takes (it is that or 0 everywhere), or None
        when the rate varies."""
        return None


def _sqdist(x, p):
    """Squared planar distance between the position ``x[..., :2]`` and points ``p[..., :2]``."""
    d0 = x[..., 0] - p[..., 0]
    d1 = x[..., 1] - p[..., 1]
    return d0 * d0 + d1 * d1


@dataclass(frozen=True)
class DiskFootprint(Sensor):
    """``C = gain`` within ``radius`` of the robot's position, 0 outside (the coverage setup's sensor)."""

    radius: float = 0.1
    gain: float = 1.0
    noise: NoiseModel = field(default_factory=ConstantNoise)

    def __post_init__(self):
        _positive("radius", self.radius)
        _nonneg("gain", self.gain)

    @property
    def reach(self) -> float:
        return self.radius

    def C(self, x, p):
        d2 = _sqdist(x, p)
        return indicator(d2 <= self.radius**2, self.gain, d2)

    def information_rate(self, x, p):
        """``gain^2 / R`` within ``radius``, else 0; with a constant ``R`` one pass over the points (the
        same values as ``C(x, p)^2 / R``)."""
        if isinstance(self.noise, ConstantNoise):
            d2 = _sqdist(x, p)
            return indicator(d2 <= self.radius**2, self.gain * self.gain / self.noise.R, d2)
        return super().information_rate(x, p)

    @property
    def rate_level(self) -> float | None:
        """``gain^2 / R`` with a constant ``R`` (the disk's rate is that or 0), else None (also for a
        subclass with its own :meth:`information_rate`)."""
        if isinstance(self.noise, ConstantNoise) and type(self).information_rate is DiskFootprint.information_rate:
            return self.gain * self.gain / self.noise.R
        return None


@dataclass(frozen=True)
class CameraCone(Sensor):
    """Downward camera with half-angle ``half_angle``: sees ``p`` iff ``|pos - p| <= alt * tan(theta)``.

    The paper's Sec. II example; altitude is ``x[altitude_index]``. ``max_altitude`` (optional) bounds
    the footprint for local map updates.
    """

    half_angle: float = math.radians(30.0)
    altitude_index: int = 2
    gain: float = 1.0
    max_altitude: float = math.inf
    noise: NoiseModel = field(default_factory=ConstantNoise)

    def __post_init__(self):
        if not (0 < self.half_angle < math.pi / 2):
            raise ValueError(f"half_angle must be in (0, pi/2), got {self.half_angle!r}")
        _nonneg("gain", self.gain)

    @property
    def reach(self) -> float:
        return self.max_altitude * math.tan(self.half_angle)

    def C(self, x, p):
        r = x[..., self.altitude_index] * math.tan(self.half_angle)
        d2 = _sqdist(x, p)
        return indicator((d2 <= r * r) & (r >= 0), self.gain, d2)


@dataclass(frozen=True)
class RegionSensor(Sensor):
    """``C = gain`` while the robot is inside the box ``low <= (x1, x2) <= high`` (Fig. 3's square).

    Independent of ``p``: it measures one scalar quantity from anywhere in the region.
    """

    low: tuple[float, float] = (-1.0, 1.0)
    high: tuple[float, float] = (1.0, 3.0)
    gain: float = 1.0
    noise: NoiseModel = field(default_factory=ConstantNoise)

    def __post_init__(self):
        if len(self.low) != 2 or len(self.high) != 2 or not all(h > lo for lo, h in zip(self.low, self.high)):
            raise ValueError(f"region needs low < high in both axes, got low={self.low!r}, high={self.high!r}")
        _nonneg("gain", self.gain)

    def inside(self, x):
        return (
            (x[..., 0] >= self.low[0]) & (x[..., 0] <= self.high[0]) & (x[..., 1] >= self.low[1]) & (x[..., 1] <= self.high[1])
        )

    def C(self, x, p=None):
        c = indicator(self.inside(x), self.gain, x)
        if p is None:
            return c
        return c + 0.0 * p[..., 0]

    def information_rate(self, x, p=None):
        c = self.C(x, p)
        return c * c / self.noise(x)


@dataclass(frozen=True)
class GaussianFootprint(Sensor):
    """Smooth footprint ``C = gain * exp(-|pos - p|^2 / (2 sigma^2))`` (differentiable, for CBF work).

    Cells beyond ``cutoff * sigma`` (default 4, where ``C^2 < 3.4e-7 gain^2``) are treated as unseen by
    the map update; set ``cutoff=inf`` for the exact infinite support.
    """

    sigma: float = 0.05
    gain: float = 1.0
    cutoff: float = 4.0
    noise: NoiseModel = field(default_factory=ConstantNoise)

    def __post_init__(self):
        _positive("sigma", self.sigma)
        _nonneg("gain", self.gain)
        if not self.cutoff > 0:
            raise ValueError(f"cutoff must be positive, got {self.cutoff!r}")

    @property
    def reach(self) -> float:
        return self.cutoff * self.sigma

    def C(self, x, p):
        xp = namespace(x, p)
        d2 = _sqdist(x, p)
        return xp.where(d2 <= self.reach**2, self.gain * xp.exp(-0.5 * d2 / self.sigma**2), 0.0)


def rates_along_step(rate, dynamics, x, u, h, samples: int, project=None):
    """Information rates along the motion from ``x (B, n)`` under ``u (B, m)`` for ``h`` seconds (scalar
    or ``(B,)``): ``rate`` (a function of the state, e.g. ``sensor.information_rate``) at the midpoints of
    ``samples`` equal sub-steps, shape ``(B, samples)``.

    The sub-step states come from ``dynamics.step`` (then ``project``, e.g. a clamp to the domain). A rate
    that is an indicator of a region (Fig. 3's square) so enters a step by the share of the step spent
    inside instead of one sample's all-or-nothing; :func:`clarity_gym.clarity.clarity_along_path` turns
    these rates into clarity exactly.
    """
    xp = namespace(x)
    if xp is np:
        h = np.asarray(h, dtype=np.float64)
    else:
        h = xp.as_tensor(h, dtype=x.dtype, device=x.device)
    h = h.reshape(-1, 1) if h.ndim else h
    out = []
    for j in range(samples):
        xj = dynamics.step(x.copy() if xp is np else x.clone(), u, (j + 0.5) / samples * h)
        out.append(rate(project(xj) if project is not None else xj))
    return xp.stack(out, -1)
