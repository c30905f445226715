"""``ClarityLanding-v0``: precision landing of a planar quadrotor on an uncertain site (paper Sec. IV-D, Fig. 4).

The functional core (:class:`LandingModel`: ``reset`` / ``step`` / ``observe`` over a leading batch axis)
serves the single env below and batched use; :class:`ClarityLandingEnv` is a thin ``gym.Env`` shell.

The vehicle estimates the horizontal position ``m`` of its landing site with a scalar Kalman filter.
A measurement ``y = m + v``, ``v ~ N(0, R(x))``, with ``R(x) = R0 + R1 x2^2``
(:class:`clarity_gym.sensing.AltitudeNoise`) is taken continuously, so the information rate
``gamma(x) = C^2 / R(x)`` grows as the vehicle descends; the site drifts as a Wiener process of intensity
``Q``. The filter's variance is ``P = 1/q - 1`` and its clarity obeys ``dq/dt = gamma (1-q)^2 - Q q^2``
(eq. clarity_dynamics), stepped exactly by :func:`clarity_gym.clarity.clarity_step`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

from ..clarity import clarity_step, information_rate
from ..config import check_choice, check_number, check_pair
from ..dynamics import PlanarQuadrotor, wrap_angle
from ..sensing import AltitudeNoise
from .base import ModelEnv, row_info
from .rendering import PygameCanvas

__all__ = [
    "LandingConfig",
    "LandingModel",
    "LandingState",
    "ClarityLandingEnv",
    "landing_barrier",
    "kalman_site_update",
    "action_to_thrusts",
    "thrusts_to_action",
    "split_observation",
    "OBS_TYPES",
]

#: Keys that change the observation or action space; they cannot change at ``reset(options=...)``.
SPACE_KEYS = frozenset({"obs_type", "x_limit", "ceiling", "max_speed", "max_pitch_rate"})


def landing_barrier(x2, q):
    """The paper's safe set ``h(x, q) = q - 4 / (4 + x2^2) >= 0``, i.e. ``x2 >= 2 sigma`` with
    ``sigma^2 = 1/q - 1`` (Sec. IV-D). Works on floats and arrays."""
    return q - 4.0 / (4.0 + x2 * x2)


def action_to_thrusts(action, max_rotor_thrust):
    """Normalised action in ``[-1, 1]^2`` (clipped) to rotor thrusts ``T_i = (a_i + 1)/2 * max_rotor_thrust``."""
    a = np.minimum(np.maximum(action, -1.0), 1.0)
    return (a + 1.0) * (0.5 * max_rotor_thrust)


def thrusts_to_action(thrusts, max_rotor_thrust):
    """Inverse of :func:`action_to_thrusts` on ``[0, max_rotor_thrust]^2``: ``a = 2 T / T_max - 1``."""
    return np.asarray(thrusts) * (2.0 / max_rotor_thrust) - 1.0


@dataclass(frozen=True)
class LandingConfig:
    """Every parameter of the landing task. Defaults: the Fig. 4 setup (SPEC section 3).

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
    landing_altitude: float = 0.2  #: m; the vehicle has landed once x2 <= landing_altitude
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
    crash_cost: float = 10.0  #: for leaving the bounds or flipping
    obs_type: str = "dict"
    trail_length: int = 3000  #: rendered trail, in steps
    render_size: int = 400  #: rgb_array frames are (render_size, render_size, 3)

    def __post_init__(self):
        for key in ("mass", "inertia", "arm", "gravity"):
            check_number(key, getattr(self, key), low=0, low_open=True)
        if self.max_rotor_thrust is not None:
            check_number("max_rotor_thrust", self.max_rotor_thrust, low=0, low_open=True)
        try:
            self.make_dynamics()
        except ValueError as e:
            raise ValueError(f"config key 'max_rotor_thrust': {e}") from None
        check_number("x_limit", self.x_limit, low=0, low_open=True)
        check_number("ceiling", self.ceiling, low=0, low_open=True)
        check_number("max_speed", self.max_speed, low=0, low_open=True)
        check_number("max_pitch", self.max_pitch, low=0, low_open=True, high=math.pi)
        check_number("max_pitch_rate", self.max_pitch_rate, low=0, low_open=True)
        check_number("landing_altitude", self.landing_altitude, low=0, low_open=True)
        s = check_pair("start", self.start)
        if not (abs(s[0]) <= self.x_limit and self.landing_altitude < s[1] <= self.ceiling):
            raise ValueError(
                f"config key 'start' must satisfy |x1| <= x_limit and landing_altitude < x2 <= ceiling, got {self.start!r}"
            )
        object.__setattr__(self, "start", s)
        v = check_pair("start_velocity", self.start_velocity, low=-self.max_speed, high=self.max_speed)
        object.__setattr__(self, "start_velocity", v)
        check_number("start_pitch", self.start_pitch, low=-self.max_pitch, high=self.max_pitch)
        if self.site != "random":
            check_number("site", self.site, low=-self.x_limit, high=self.x_limit)
        check_number("site_prior", self.site_prior, low=-self.x_limit, high=self.x_limit)
        check_number("q0", self.q0, low=0, high=1, low_open=True, high_open=True)
        if not isinstance(self.site_drift, bool):
            raise ValueError(f"config key 'site_drift' must be a bool, got {self.site_drift!r}")
        check_number("C", self.C, low=0)
        check_number("R0", self.R0, low=0, low_open=True)
        check_number("R1", self.R1, low=0)
        check_number("Q", self.Q, low=0)
        check_number("horizon", self.horizon, low=0, low_open=True)
        check_number("dt", self.dt, low=0, low_open=True)
        for key in ("landing_bonus", "speed_cost", "time_cost", "safety_cost", "crash_cost"):
            check_number(key, getattr(self, key), low=0)
        check_number("error_scale", self.error_scale, low=0, low_open=True)
        check_choice("obs_type", self.obs_type, set(OBS_TYPES))
        check_number("trail_length", self.trail_length, low=0, integer=True)
        check_number("render_size", self.render_size, low=16, integer=True)

    @property
    def n_steps(self) -> int:
        """Steps per episode: ``round(horizon / dt)``."""
        return max(1, int(round(self.horizon / self.dt)))

    @property
    def prior_variance(self) -> float:
        return 1.0 / self.q0 - 1.0

    def make_dynamics(self) -> PlanarQuadrotor:
        return PlanarQuadrotor(self.mass, self.inertia, self.arm, self.gravity, self.max_rotor_thrust)

    def make_noise(self) -> AltitudeNoise:
        """``R(x) = R0 + R1 max(x2, 0)^2``."""
        return AltitudeNoise(self.R0, self.R1, index=1)


def kalman_site_update(estimate, q, q_next, site_next, Q, dt, noise):
    """Mean update of the scalar site filter over one step, consistent with the exact clarity step.

    ``P = 1/q - 1`` is predicted to ``P- = P + Q dt`` (the site's random walk) and updated with the step's
    averaged measurement ``y = m + v``, ``Var v = R_eff = P- P+ / (P- - P+)`` (``~ R / dt``), the one
    measurement variance for which the discrete update lands exactly on ``P+ = 1/q_next - 1``. The gain is
    ``K = 1 - P+ / P-``; ``estimate + K (y - estimate)`` is written as
    ``estimate + K (m - estimate) + sqrt(K P+) noise`` (same law, no division by ``P- - P+``), so an error of
    variance ``P`` becomes one of variance ``P+``. ``noise`` is a standard normal sample.
    """
    P_pred = 1.0 / q - 1.0 + Q * dt
    P_next = 1.0 / q_next - 1.0
    K = np.clip(1.0 - P_next / P_pred, 0.0, 1.0)
    return estimate + K * (site_next - estimate) + np.sqrt(K * P_next) * noise


@dataclass
class LandingState:
    """Batched env state: vehicle ``x (B, 6)``; ``estimate``, clarity ``q``, true ``site``, ``step``,
    ``min_h`` (lowest ``h`` so far) and ``h`` (current), all ``(B,)``."""

    x: np.ndarray
    estimate: np.ndarray
    q: np.ndarray
    site: np.ndarray
    step: np.ndarray
    h: np.ndarray
    min_h: np.ndarray

    FIELDS = ("x", "estimate", "q", "site", "step", "h", "min_h")

    def index(self, i):
        return LandingState(*(getattr(self, f)[i] for f in self.FIELDS))


class LandingModel:
    """Pure functions of the landing task for a config; every array has a leading batch axis ``B``."""

    def __init__(self, config: LandingConfig):
        self.config = config
        self.dynamics = config.make_dynamics()
        self.noise = config.make_noise()
        c = config
        self.state_high = np.array([c.x_limit, c.ceiling, math.pi, c.max_speed, c.max_speed, c.max_pitch_rate])
        self.state_low = np.array([-c.x_limit, 0.0, -math.pi, -c.max_speed, -c.max_speed, -c.max_pitch_rate])
        self._obs_low = self.state_low.astype(np.float32)
        self._obs_high = self.state_high.astype(np.float32)
        # out of bounds: |x1| > x_limit, x2 > ceiling, |x3| > max_pitch, a speed over max_speed, |dx3| > max_pitch_rate
        self._oob_high = np.array([c.x_limit, c.ceiling, c.max_pitch, c.max_speed, c.max_speed, c.max_pitch_rate])
        self._oob_low = -self._oob_high
        self._oob_low[1] = -math.inf

    # -- spaces ---------------------------------------------------------------------------------
    def action_space(self) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, (2,), np.float32)

    def observation_space(self) -> spaces.Space:
        return OBS_TYPES[self.config.obs_type].space(self)

    # -- sensing ----------------------------------------------------------------------------------
    def information_rate(self, x):
        """``gamma(x) = C^2 / R(x)`` (eq. clarity_dynamics)."""
        return information_rate(self.config.C, self.noise(x))

    # -- core -----------------------------------------------------------------------------------
    def reset(self, rng: np.random.Generator, batch: int = 1) -> LandingState:
        cfg = self.config
        x = np.zeros((batch, 6))
        x[:, :2] = cfg.start
        x[:, 2] = cfg.start_pitch
        x[:, 3:5] = cfg.start_velocity
        if cfg.site == "random":
            site = cfg.site_prior + math.sqrt(cfg.prior_variance) * rng.standard_normal(batch)
            site = np.clip(site, -cfg.x_limit, cfg.x_limit)
        else:
            site = np.full(batch, float(cfg.site))
        q = np.full(batch, float(cfg.q0))
        h = landing_barrier(x[:, 1], q)
        return LandingState(x, np.full(batch, float(cfg.site_prior)), q, site, np.zeros(batch, np.int64), h, h.copy())

    def rotor_thrusts(self, action: np.ndarray) -> np.ndarray:
        """Normalised action to rotor thrusts (:func:`action_to_thrusts`)."""
        return action_to_thrusts(action, self.dynamics.max_rotor_thrust)

    def control(self, action: np.ndarray) -> np.ndarray:
        """Normalised action to ``(u1, u2)`` = (total thrust, torque)."""
        return self.dynamics.from_rotor_thrusts(self.rotor_thrusts(action))

    def step(self, state: LandingState, action: np.ndarray, rng: np.random.Generator):
        """Advance every env by ``dt``; returns ``(state, reward, terminated, truncated, metrics)``.

        The sensor samples at the start of the step and its information rate is held for ``dt`` (exact
        clarity step); the filter mean follows :func:`kalman_site_update`; the vehicle moves by RK4 with
        the rotor thrusts held.
        """
        cfg = self.config
        B = len(state.q)
        gamma = self.information_rate(state.x)
        q = clarity_step(state.q, gamma, cfg.Q, cfg.dt)
        site = state.site
        if cfg.site_drift and cfg.Q > 0:
            site = site + math.sqrt(cfg.Q * cfg.dt) * rng.standard_normal(B)
        estimate = kalman_site_update(state.estimate, state.q, q, site, cfg.Q, cfg.dt, rng.standard_normal(B))
        x = self.dynamics.step(state.x, self.control(action), cfg.dt)
        x[:, 2] = wrap_angle(x[:, 2])
        h = landing_barrier(x[:, 1], q)
        step = state.step + 1
        new = LandingState(x, estimate, q, site, step, h, np.minimum(state.min_h, h))
        metrics = self.metrics(new)
        landed, crashed = metrics["landed"], metrics["crashed"]
        r_time = np.full(B, -cfg.time_cost * cfg.dt)
        r_safety = -cfg.safety_cost * np.maximum(-h, 0.0) * cfg.dt
        touchdown_speed = np.hypot(x[:, 3], x[:, 4])
        r_landing = np.where(
            landed,
            cfg.landing_bonus * np.exp(-0.5 * (metrics["landing_error"] / cfg.error_scale) ** 2)
            - cfg.speed_cost * touchdown_speed,
            0.0,
        )
        r_crash = np.where(crashed, -cfg.crash_cost, 0.0)
        rewards = {"time": r_time, "safety": r_safety, "landing": r_landing, "crash": r_crash}
        reward = r_time + r_safety + r_landing + r_crash
        metrics["rewards"] = rewards
        terminated = landed | crashed
        truncated = (step >= cfg.n_steps) & ~terminated
        return new, reward, terminated, truncated, metrics

    def metrics(self, state: LandingState) -> dict:
        """Per-env ``h``, ``min_h``, ``h_violated`` (``min_h < 0``: ever violated), ``clarity``,
        ``sigma`` (``sqrt(1/q - 1)``), ``site``, ``site_estimate``, ``landing_error`` (``|x1 - site|``),
        ``landed``, ``crashed`` (out of bounds or flipped), ``t``."""
        cfg = self.config
        x = state.x
        landed = x[:, 1] <= cfg.landing_altitude
        out = ((x < self._oob_low) | (x > self._oob_high)).any(1)
        return {
            "h": state.h,
            "min_h": state.min_h,
            "h_violated": state.min_h < 0.0,
            "clarity": state.q,
            "sigma": np.sqrt(1.0 / state.q - 1.0),
            "site": state.site,
            "site_estimate": state.estimate,
            "landing_error": np.abs(x[:, 0] - state.site),
            "landed": landed & ~out,
            "crashed": out,
            "t": state.step * cfg.dt,
        }

    def observe(self, state: LandingState):
        return OBS_TYPES[self.config.obs_type].observe(self, state)

    def clipped_state(self, state: LandingState) -> np.ndarray:
        x = state.x.astype(np.float32)
        # float32 rounding (and the last step below the ground) can leave the bounds: clip to them.
        return np.minimum(np.maximum(x, self._obs_low, out=x), self._obs_high, out=x)

    def clipped_estimate(self, state: LandingState) -> np.ndarray:
        lim = np.float32(self.config.x_limit)
        return np.clip(state.estimate.astype(np.float32), -lim, lim)[:, None]


# ------------------------------------------------------------------------------- observation types
class DictObservation:
    """``{"state": (x1, x2, x3, dx1, dx2, dx3), "site_estimate": (1,), "clarity": (1,)}``, float32."""

    @staticmethod
    def space(model: LandingModel) -> spaces.Dict:
        lim = model.config.x_limit
        return spaces.Dict(
            {
                "state": spaces.Box(model._obs_low, model._obs_high, dtype=np.float32),
                "site_estimate": spaces.Box(-lim, lim, (1,), np.float32),
                "clarity": spaces.Box(0.0, 1.0, (1,), np.float32),
            }
        )

    @staticmethod
    def observe(model: LandingModel, state: LandingState) -> dict:
        return {
            "state": model.clipped_state(state),
            "site_estimate": model.clipped_estimate(state),
            "clarity": state.q.astype(np.float32)[:, None],
        }


class FlatObservation:
    """One float32 vector ``(x1, x2, x3, dx1, dx2, dx3, site_estimate, clarity)`` (for ``MlpPolicy``)."""

    @staticmethod
    def space(model: LandingModel) -> spaces.Box:
        lim = model.config.x_limit
        lo = np.append(model._obs_low, [-lim, 0.0]).astype(np.float32)
        hi = np.append(model._obs_high, [lim, 1.0]).astype(np.float32)
        return spaces.Box(lo, hi, dtype=np.float32)

    @staticmethod
    def observe(model: LandingModel, state: LandingState) -> np.ndarray:
        return np.concatenate(
            [model.clipped_state(state), model.clipped_estimate(state), state.q.astype(np.float32)[:, None]], 1
        )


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


class ClarityLandingEnv(ModelEnv):
    """Land a planar quadrotor on a site it localises on the way down (Agrawal & Panagou, Fig. 4).

    ## Description
    A planar quadrotor (``ddx1 = u1 sin x3 / m``, ``ddx2 = u1 cos x3 / m - g``, ``ddx3 = u2 / J``;
    m = 0.486 kg, J = 0.00383 kg m^2, arm 0.25 m, each rotor 0 to 0.75 m g) starts at rest at (0, 10) m
    and must land on a site at x1 = 2 m. It only knows the site through a scalar Kalman filter: prior
    estimate 0 with clarity 0.1 (std 3 m), measurements ``y = site + v``, ``v ~ N(0, R(x))`` with
    ``R(x) = R0 + R1 x2^2`` (0.01 + 0.2 x2^2), so clarity rises as it descends, following
    ``dq/dt = gamma (1-q)^2 - Q q^2``, ``gamma = C^2 / R(x)``, Q = 0.001 (eq. clarity_dynamics, stepped
    exactly). The true site drifts with intensity Q (``site_drift``), the model the filter assumes.
    The paper's safety constraint is ``x2 >= 2 sigma``, ``sigma^2 = 1/q - 1``:
    ``h(x, q) = q - 4 / (4 + x2^2) >= 0``.

    ## Action space
    ``Box(-1, 1, (2,), float32)``: the two rotor thrusts, ``T_i = (a_i + 1) / 2 * max_rotor_thrust``;
    ``u1 = T1 + T2``, ``u2 = arm (T2 - T1)``. Out-of-box actions are clipped; NaN or inf raise ``ValueError``.

    ## Observation space (``obs_type="dict"``; ``"flat"`` concatenates the same 8 numbers)
    | key             | space                                    | meaning                            |
    |-----------------|------------------------------------------|------------------------------------|
    | `state`         | `Box((6,))`: x1 in [-x_limit, x_limit], x2 in [0, ceiling], x3 in [-pi, pi], velocities | vehicle state |
    | `site_estimate` | `Box(-x_limit, x_limit, (1,))`           | filter mean of the site's x1       |
    | `clarity`       | `Box(0, 1, (1,))`                        | clarity q of the estimate          |

    ## Reward
    Per step ``time = -time_cost dt`` and ``safety = -safety_cost max(-h, 0) dt``; on landing
    ``landing = landing_bonus exp(-e^2 / (2 error_scale^2)) - speed_cost |v|`` with ``e = |x1 - site|``
    and the touchdown speed ``|v|``; ``crash = -crash_cost`` for leaving the bounds or flipping.
    ``info["rewards"]`` holds the terms.

    ## Episode end
    Clarity never reaches 1 when Q > 0, so the constraint cannot hold at x2 = 0: the vehicle has
    *landed* once ``x2 <= landing_altitude`` (0.2 m, where ``h >= 0`` needs q >= 0.990, below the
    steady-state clarity ``q_inf`` = 0.996 there). Terminates on landing or leaving the bounds (``|x1| > x_limit``,
    ``x2 > ceiling``, a speed over ``max_speed``, ``|x3| > max_pitch``, ``|dx3| > max_pitch_rate``);
    truncates after ``round(horizon / dt)`` steps (30 s at 0.01 s).

    ## Info
    ``h``, ``min_h``, ``h_violated`` (h < 0 at some step so far), ``clarity``, ``sigma``, ``site``,
    ``site_estimate``, ``landing_error``, ``landed``, ``crashed``, ``t``, ``rewards``.

    ## Arguments
    ``gym.make("ClarityLanding-v0", render_mode=None, **config)`` with any field of
    :class:`LandingConfig`; ``reset(options={...})`` changes fields from that reset on (except those in
    ``SPACE_KEYS``, which fix the spaces). Unknown keys and invalid values raise ``ValueError`` naming them.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 50}
    env_id = "ClarityLanding-v0"
    config_cls = LandingConfig
    model_cls = LandingModel
    space_keys = SPACE_KEYS

    def _model_step(self, action):
        return self.model.step(self._state, action, self.np_random)

    def _info(self, metrics, reward, terminated):
        metrics = dict(metrics)
        rewards = metrics.pop("rewards", {})
        info = row_info(metrics)
        info["rewards"] = row_info(rewards)
        return info

    def _make_viewer(self):
        return LandingViewer(self.config, self.render_mode, self.metadata["render_fps"])


class LandingViewer(PygameCanvas):
    """pygame drawing (imported on first render): ground, true site (green), estimate with its 2 sigma
    band (orange), the vehicle (body, rotors, thrust direction) and its trail; the band turns red while
    ``h < 0``. ``rgb_array`` draws off-screen and needs no display."""

    def __init__(self, config: LandingConfig, mode: str, fps: int):
        super().__init__(config.render_size, mode, fps, "ClarityLanding-v0")
        self.config = config
        self.size = config.render_size
        # view: x1 in [-x_view, x_view], x2 in [-0.05 span, 0.95 span]
        self.span = min(2.0 * config.x_limit, max(12.0, 1.2 * config.start[1]))

    def _px(self, p):
        n, s = self.size, self.span
        return (int(round((p[0] / s + 0.5) * (n - 1))), int(round((0.95 - p[1] / s) * (n - 1))))

    def draw(self, state: LandingState, trail: np.ndarray) -> np.ndarray:
        pg = self.pygame
        n = self.size
        surf = pg.Surface((n, n))
        surf.fill((235, 242, 250))
        ground = self._px((0.0, 0.0))[1]
        pg.draw.rect(surf, (90, 120, 160), (0, ground, n, n - ground))
        sigma = math.sqrt(1.0 / float(state.q) - 1.0)
        est, site = float(state.estimate), float(state.site)
        lo, hi = self._px((est - 2 * sigma, 0.0))[0], self._px((est + 2 * sigma, 0.0))[0]
        color = (220, 60, 60) if state.h < 0 else (255, 170, 60)
        pg.draw.rect(surf, color, (min(lo, hi), ground - 4, max(2, abs(hi - lo)), 8))
        pg.draw.line(surf, (200, 100, 0), self._px((est, 0.0)), self._px((est, 0.6)), 2)
        pg.draw.line(surf, (30, 160, 60), self._px((site, 0.0)), self._px((site, 0.8)), 3)
        if len(trail) > 1:
            pg.draw.lines(surf, (120, 120, 120), False, [self._px(p) for p in trail], 1)
        x = state.x
        c, s = math.cos(x[2]), math.sin(x[2])
        half = max(self.config.arm, 0.04 * self.span)
        left = self._px((x[0] - half * c, x[1] + half * s))
        right = self._px((x[0] + half * c, x[1] - half * s))
        pg.draw.line(surf, (20, 20, 20), left, right, 4)
        for p in (left, right):
            pg.draw.circle(surf, (60, 60, 200), p, max(2, n // 100))
        up = self._px((x[0] + 0.5 * half * s, x[1] + 0.5 * half * c))
        pg.draw.line(surf, (200, 40, 40), self._px(x[:2]), up, 2)
        return self.present(surf)
