"""The perceivability task's configuration (paper Sec. IV-C, Fig. 3; docs/envs.md).
:mod:`clarity_gym.oracle.tasks` builds the oracle's problem, grid and time step from it, so the HJB oracle
solves exactly the task the env simulates."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar


from ...config import (
    MAGNITUDE, MAX_RENDER_SIZE, MAX_SCALE, SCALE, SPLITS, check_choice, check_pair, is_name, set_number, set_time_steps,
    split_seed,
)
from ...dynamics import DubinsBoat, OceanCurrent, SingleIntegrator
from ...sensing import ConstantNoise, RegionSensor
from .observations import OBS_TYPES

__all__ = ["RESET_KEYS", "SPACE_KEYS", "SPLITS", "PerceiveConfig", "split_seed"]

#: Keys that change the observation or action space; they cannot change at ``reset(options=...)``.
SPACE_KEYS = frozenset({"bounds", "dynamics", "horizon", "obs_type"})
#: Keys used only by ``reset`` (the start): they may differ between the envs of one batch.
RESET_KEYS = frozenset({"start", "heading", "q0", "q0_range", "split"})
#: The most sensor samples per step (``rate_samples``).
MAX_RATE_SAMPLES = 1024

@dataclass(frozen=True)
class PerceiveConfig:
    """Every parameter of the perceivability task. Defaults: the paper's Fig. 3."""

    bounds: tuple[tuple[float, float], tuple[float, float]] = ((-3.0, 3.0), (-3.0, 3.0))
    dynamics: str = "single_integrator"  #: or "dubins"
    max_speed: float = 2.0  #: single integrator: |u_i| <= max_speed; Dubins: forward speed v (m/s)
    max_turn_rate: float = 1.0  #: rad/s, Dubins only
    heading: Any = 0.0  #: initial heading (rad), Dubins only; or "random" (uniform in [-pi, pi))
    region_low: tuple[float, float] = (-1.0, 1.0)  #: sensing square, lower corner
    region_high: tuple[float, float] = (1.0, 3.0)  #: sensing square, upper corner
    C: float = 1.0  #: measurement gain inside the square (0 outside)
    R: float = 1.0  #: measurement noise variance
    Q: float = 0.001  #: process noise of the measured quantity
    current_shear: float = 3.0  #: w_x = max(0, shear * x2)
    current_wy: float = -0.5  #: w_y
    start: Any = (-2.0, -2.0)  #: (x1, x2) or "random" (uniform over the domain)
    q0: Any = 0.0  #: initial clarity, or "random" (uniform over q0_range)
    q0_range: tuple[float, float] = (0.0, 0.5)  #: the range of a random q0
    #: None, or "train" | "val" | "test": each random draw of a reset (start, heading, q0) comes from a
    #: generator seeded with an episode seed in the split's range of :data:`SPLITS` (drawn from the env's
    #: generator), so the splits' starts never coincide.
    split: str | None = None
    horizon: float = 10.0  #: T (s)
    dt: float = 0.05  #: s
    rate_samples: int = 8  #: sub-steps per step at which the sensor is sampled (as the oracle does)
    q_star: float = 0.7  #: target clarity
    reward: str = "gain"  #: "gain" (per-step clarity increase) or "terminal" (q(T) at the last step)
    obs_type: str = "dict"  #: "dict", or "flat" (the same numbers in one Box; see envs.perceive.observations)
    render_size: int = 400

    #: The task's headline metrics, in table order: the ``info`` keys ``clarity-gym evaluate`` summarises and
    #: plots by default (``reached`` as 0/1: ``q >= q_star``; at the last step, the success share).
    METRICS: ClassVar[tuple] = ("q", "reached")
    #: Keys that only change the distribution of episodes (start, heading, prior clarity, split), not what
    #: the observations and actions mean: a model trained on other values runs, with a warning.
    DISTRIBUTION_KEYS: ClassVar[frozenset] = RESET_KEYS

    def __post_init__(self):
        b = tuple(check_pair(f"bounds[{i}]", p, **MAGNITUDE) for i, p in enumerate(_pairs("bounds", self.bounds)))
        if any(hi <= lo for lo, hi in b):
            raise ValueError(f"config key 'bounds' needs low < high on both axes, got {self.bounds!r}")
        object.__setattr__(self, "bounds", b)
        check_choice("dynamics", self.dynamics, {"single_integrator", "dubins"})
        check_choice("reward", self.reward, {"gain", "terminal"})
        check_choice("obs_type", self.obs_type, set(OBS_TYPES))
        set_number(self, "max_speed", **SCALE)
        set_number(self, "max_turn_rate", **SCALE)
        if not is_name(self.heading, "random"):
            set_number(self, "heading", **MAGNITUDE)
        lo, hi = check_pair("region_low", self.region_low, **MAGNITUDE), check_pair("region_high", self.region_high, **MAGNITUDE)
        if not all(h > l for l, h in zip(lo, hi)):
            raise ValueError(f"config keys 'region_low'/'region_high' need low < high, got {self.region_low!r}, {self.region_high!r}")
        object.__setattr__(self, "region_low", lo)
        object.__setattr__(self, "region_high", hi)
        set_number(self, "C", low=0, high=MAX_SCALE)
        set_number(self, "R", **SCALE)
        set_number(self, "Q", low=0, high=MAX_SCALE)
        set_number(self, "current_shear", **MAGNITUDE)
        set_number(self, "current_wy", **MAGNITUDE)
        if not is_name(self.q0, "random"):
            set_number(self, "q0", low=0, high=1)
        q_lo, q_hi = check_pair("q0_range", self.q0_range, low=0, high=1)
        if q_hi < q_lo:
            raise ValueError(f"config key 'q0_range' needs low <= high, got {self.q0_range!r}")
        object.__setattr__(self, "q0_range", (q_lo, q_hi))
        if self.split is not None:
            check_choice("split", self.split, set(SPLITS))
        set_time_steps(self)
        set_number(self, "rate_samples", low=1, high=MAX_RATE_SAMPLES, integer=True)
        set_number(self, "q_star", low=0, high=1)
        set_number(self, "render_size", low=16, high=MAX_RENDER_SIZE, integer=True)
        if not is_name(self.start, "random"):
            s = check_pair("start", self.start)
            (x_lo, x_hi), (y_lo, y_hi) = b
            if not (x_lo <= s[0] <= x_hi and y_lo <= s[1] <= y_hi):
                raise ValueError(f"config key 'start' must lie inside bounds {b}, got {self.start!r}")
            object.__setattr__(self, "start", s)

    @property
    def n_steps(self) -> int:
        """Steps per episode: ``round(horizon / dt)``."""
        return max(1, int(round(self.horizon / self.dt)))

    def make_dynamics(self):
        flow = OceanCurrent(self.current_shear, self.current_wy)
        if self.dynamics == "dubins":
            return DubinsBoat(speed=self.max_speed, max_turn_rate=self.max_turn_rate, flow=flow)
        return SingleIntegrator(max_speed=self.max_speed, norm="box", flow=flow)

    def make_sensor(self) -> RegionSensor:
        return RegionSensor(self.region_low, self.region_high, gain=self.C, noise=ConstantNoise(self.R))


def _pairs(key, value):
    try:
        pairs = tuple(value)
    except TypeError:
        raise ValueError(f"config key {key!r} must be two (low, high) pairs, got {value!r}") from None
    if len(pairs) != 2:
        raise ValueError(f"config key {key!r} must be two (low, high) pairs, got {value!r}")
    return pairs
