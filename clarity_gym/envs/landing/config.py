"""The landing task's configuration (paper Sec. IV-D, Fig. 4; docs/envs.md)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

from ...clarity import variance_from_clarity
from ...config import MAX_RENDER_SIZE, MAX_SCALE, MAX_STEPS, SCALE, check_bool, check_choice, check_pair, is_name, set_number, set_time_steps
from ...dynamics import PlanarQuadrotor
from ...sensing import AltitudeNoise
from .observations import OBS_TYPES

__all__ = ["RESET_KEYS", "SPACE_KEYS", "LandingConfig"]

#: Keys that change the observation or action space; they cannot change at ``reset(options=...)``.
SPACE_KEYS = frozenset({"obs_type", "x_limit", "ceiling", "max_speed", "max_pitch_rate"})
#: Keys used only by ``reset`` (the start and the site): they may differ between the envs of one batch.
RESET_KEYS = frozenset({"start", "start_velocity", "start_pitch", "site", "site_prior", "q0"})


@dataclass(frozen=True)
class LandingConfig:
    """Every parameter of the landing task. Defaults: the Fig. 4 setup.

    The paper prints no vehicle or sensor values (it cites a standard planar quadrotor); the vehicle
    values are this project's defaults for a small quadrotor, and the sensor values are chosen so that
    the constraint can be met all the way to the landing altitude (``q_inf`` there, 0.996, exceeds ``4 / (4 + landing_altitude^2)`` = 0.990).
    """

    # vehicle (PlanarQuadrotor)
    mass: float = 0.486  #: kg
    inertia: float = 0.00383  #: kg m^2
    arm: float = 0.25  #: m, rotor distance from the centre
    gravity: float = 9.81  #: m/s^2
    max_rotor_thrust: float | None = None  #: N per rotor; None -> 0.75 m g
    # start, at rest unless start_velocity says otherwise
    start: Any = (0.0, 10.0)  #: (x1, x2) m
    start_velocity: Any = (0.0, 0.0)  #: (dx1, dx2) m/s
    start_pitch: float = 0.0  #: rad
    # site and its estimate
    site: Any = 2.0  #: true horizontal site position (m), or "random": drawn from the prior N(site_prior, 1/q0 - 1)
    site_prior: float = 0.0  #: prior estimate (m)
    q0: float = 0.1  #: prior clarity of the estimate (variance 1/q0 - 1 = 9 m^2)
    site_drift: bool = True  #: the true site moves as a Wiener process of intensity Q (the filter's model)
    # sensing: y = site + v, v ~ N(0, R(x)), R(x) = R0 + R1 x2^2, gamma = C^2 / R
    C: float = 1.0
    R0: float = 0.01  #: m^2 s, noise at the ground
    R1: float = 0.2  #: s (m^2 s per m^2 of altitude^2): growth of R with altitude
    Q: float = 0.001  #: m^2/s, site process noise (clarity decay)
    # episode
    landing_altitude: float = 0.2  #: m; the vehicle has touched down once x2 <= landing_altitude
    max_touchdown_speed: float = 1.0  #: m/s; touching down faster is a crash (a hard landing)
    horizon: float = 30.0  #: s
    dt: float = 0.01  #: s
    x_limit: float = 10.0  #: |x1| <= x_limit, else out of bounds
    ceiling: float = 15.0  #: x2 <= ceiling, else out of bounds
    max_speed: float = 20.0  #: |dx1|, |dx2| <= max_speed, else out of bounds
    max_pitch: float = 0.5 * math.pi  #: |x3| <= max_pitch, else the vehicle has flipped
    max_pitch_rate: float = 50.0  #: |dx3| <= max_pitch_rate rad/s, else out of bounds
    # reward
    landing_bonus: float = 10.0  #: reward for landing on the site, scaled by exp(-e^2 / (2 error_scale^2))
    error_scale: float = 0.5  #: m
    speed_cost: float = 1.0  #: per m/s of touchdown speed
    time_cost: float = 0.1  #: per second in the air
    safety_cost: float = 10.0  #: per second and unit of constraint violation max(-h, 0)
    crash_cost: float = 10.0  #: for leaving the bounds, flipping or a hard landing
    tracking_cost: float = 0.0  #: per second and metre of |x1 - site estimate| below tracking_altitude (0: off)
    tracking_altitude: float = math.inf  #: m; the tracking cost applies where x2 <= tracking_altitude
    obs_type: str = "dict"
    trail_length: int = 3000  #: rendered trail, in steps
    render_size: int = 400  #: rgb_array frames are (render_size, render_size, 3)

    #: Fields that only weight the reward: a policy trained on other weights flies the same task
    #: (:func:`agents.sb3_agent.config_differences` lets them differ).
    REWARD_KEYS: ClassVar[frozenset] = frozenset(
        {"landing_bonus", "error_scale", "speed_cost", "time_cost", "safety_cost", "crash_cost", "tracking_cost",
         "tracking_altitude"})
    #: The task's headline metrics, in table order: the ``info`` keys ``clarity-gym evaluate`` summarises and
    #: plots by default (``landed`` as 0/1: its mean over seeds is the landed share).
    METRICS: ClassVar[tuple] = ("landing_error", "min_h", "landed")
    #: Keys that only change the distribution of episodes (start, site and its prior), not what the
    #: observations and actions mean: a model trained on other values runs, with a warning.
    DISTRIBUTION_KEYS: ClassVar[frozenset] = RESET_KEYS

    def __post_init__(self):
        for key in ("mass", "inertia", "arm", "gravity"):
            set_number(self, key, **SCALE)
        if self.max_rotor_thrust is not None:
            set_number(self, "max_rotor_thrust", **SCALE)
        try:
            self.make_dynamics()
        except ValueError as e:
            raise ValueError(f"config keys 'max_rotor_thrust'/'mass'/'gravity': {e}") from None
        set_number(self, "x_limit", **SCALE)
        set_number(self, "ceiling", **SCALE)
        set_number(self, "max_speed", **SCALE)
        set_number(self, "max_pitch", low=0, low_open=True, high=math.pi)
        set_number(self, "max_pitch_rate", **SCALE)
        set_number(self, "landing_altitude", **SCALE)
        set_number(self, "max_touchdown_speed", **SCALE)
        s = check_pair("start", self.start)
        if not (abs(s[0]) <= self.x_limit and self.landing_altitude < s[1] <= self.ceiling):
            raise ValueError(
                f"config key 'start' must satisfy |x1| <= x_limit and landing_altitude < x2 <= ceiling, got {self.start!r}"
            )
        object.__setattr__(self, "start", s)
        v = check_pair("start_velocity", self.start_velocity, low=-self.max_speed, high=self.max_speed)
        object.__setattr__(self, "start_velocity", v)
        set_number(self, "start_pitch", low=-self.max_pitch, high=self.max_pitch)
        if not is_name(self.site, "random"):
            _set_within_x_limit(self, "site")
        _set_within_x_limit(self, "site_prior")
        set_number(self, "q0", low=0, high=1, low_open=True, high_open=True)
        object.__setattr__(self, "site_drift", check_bool("site_drift", self.site_drift))
        set_number(self, "C", low=0, high=MAX_SCALE)
        set_number(self, "R0", **SCALE)
        set_number(self, "R1", low=0, high=MAX_SCALE)
        set_number(self, "Q", low=0, high=MAX_SCALE)
        set_time_steps(self)
        for key in ("landing_bonus", "speed_cost", "time_cost", "safety_cost", "crash_cost", "tracking_cost"):
            set_number(self, key, low=0, high=MAX_SCALE)
        set_number(self, "error_scale", **SCALE)
        set_number(self, "tracking_altitude", low=0, high=MAX_SCALE, allow_inf=True)
        check_choice("obs_type", self.obs_type, set(OBS_TYPES))
        set_number(self, "trail_length", low=0, high=MAX_STEPS, integer=True)
        set_number(self, "render_size", low=16, high=MAX_RENDER_SIZE, integer=True)

    @property
    def n_steps(self) -> int:
        """Steps per episode: ``round(horizon / dt)``."""
        return max(1, int(round(self.horizon / self.dt)))

    @property
    def prior_variance(self) -> float:
        return variance_from_clarity(self.q0)

    def make_dynamics(self) -> PlanarQuadrotor:
        return PlanarQuadrotor(self.mass, self.inertia, self.arm, self.gravity, self.max_rotor_thrust)

    def make_noise(self) -> AltitudeNoise:
        """``R(x) = R0 + R1 max(x2, 0)^2``."""
        return AltitudeNoise(self.R0, self.R1, index=1)


def _set_within_x_limit(config, key: str) -> None:
    """Check a horizontal position ``key`` against ``|x| <= x_limit``, naming both keys."""
    try:
        set_number(config, key, low=-config.x_limit, high=config.x_limit)
    except ValueError as e:
        raise ValueError(f"{e} (x_limit = {config.x_limit!r})") from None
