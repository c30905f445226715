"""The landing task's functional core: :class:`LandingModel` (``reset`` / ``step`` / ``observe`` over a
leading batch axis), shared by the single env, the native vector env and the CBF baselines.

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

import numpy as np
from gymnasium import spaces

from ..._backend import numpy_backend
from ...clarity import clarity_step, information_rate, variance_from_clarity
from ...dynamics import wrap_angle
from ..base import BatchState, reset_each, row_normals
from .config import LandingConfig
from .observations import OBS_TYPES

__all__ = [
    "REWARD_TERMS",
    "LandingModel",
    "LandingState",
    "action_to_thrusts",
    "kalman_site_update",
    "landing_barrier",
    "required_clarity",
    "thrusts_to_action",
]


#: The reward's terms: ``info["reward_<term>"]``.
REWARD_TERMS = ("time", "safety", "landing", "crash", "tracking")


def required_clarity(x2):
    """The clarity the landing constraint ``x2 >= 2 sigma`` needs at altitude ``x2``: ``4 / (4 + x2^2)``
    (``sigma^2 = 1/q - 1``, Sec. IV-D). Works on floats and arrays."""
    return 4.0 / (4.0 + x2 * x2)


def landing_barrier(x2, q):
    """The paper's safe set ``h(x, q) = q - 4 / (4 + x2^2) >= 0`` (:func:`required_clarity`), i.e.
    ``x2 >= 2 sigma`` with ``sigma^2 = 1/q - 1`` (Sec. IV-D). Works on floats and arrays."""
    return q - required_clarity(x2)


def action_to_thrusts(action, max_rotor_thrust):
    """Normalised action in ``[-1, 1]^2`` (clipped) to rotor thrusts ``T_i = (a_i + 1)/2 * max_rotor_thrust``."""
    a = np.minimum(np.maximum(action, -1.0), 1.0)
    return (a + 1.0) * (0.5 * max_rotor_thrust)


def thrusts_to_action(thrusts, max_rotor_thrust):
    """Inverse of :func:`action_to_thrusts` on ``[0, max_rotor_thrust]^2``: ``a = 2 T / T_max - 1``."""
    return np.asarray(thrusts) * (2.0 / max_rotor_thrust) - 1.0


def kalman_site_update(estimate, q, q_next, site_next, Q, dt, noise):
    """Mean update of the scalar site filter over one step, consistent with the exact clarity step.

    ``P = 1/q - 1`` is predicted to ``P- = P + Q dt`` (the site's random walk) and updated with the step's
    averaged measurement ``y = m + v``, ``Var v = R_eff = P- P+ / (P- - P+)`` (``~ R / dt``), the one
    measurement variance for which the discrete update lands exactly on ``P+ = 1/q_next - 1``. The gain is
    ``K = 1 - P+ / P-``; ``estimate + K (y - estimate)`` is written as
    ``estimate + K (m - estimate) + sqrt(K P+) noise`` (same law, no division by ``P- - P+``), so an error of
    variance ``P`` becomes one of variance ``P+``. ``noise`` is a standard normal sample.
    """
    P_pred = variance_from_clarity(q) + Q * dt
    P_next = variance_from_clarity(q_next)
    K = np.clip(1.0 - P_next / P_pred, 0.0, 1.0)
    return estimate + K * (site_next - estimate) + np.sqrt(K * P_next) * noise


@dataclass
class LandingState(BatchState):
    """Batched env state: vehicle ``x (B, 6)``; ``estimate``, clarity ``q``, true ``site``, ``step``,
    ``min_h`` (lowest ``h`` so far), ``h`` (current) and ``h0`` (at the start), all ``(B,)``."""

    x: np.ndarray
    estimate: np.ndarray
    q: np.ndarray
    site: np.ndarray
    step: np.ndarray
    h: np.ndarray
    min_h: np.ndarray
    h0: np.ndarray


class LandingModel:
    """Pure functions of the landing task for a config; every array has a leading batch axis ``B``."""

    def __init__(self, config: LandingConfig, device=None, dtype=None):
        self.device, self.dtype = numpy_backend(device, dtype, "ClarityLanding-v0")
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
    def reset(self, rng: np.random.Generator, batch: int = 1, config: LandingConfig | None = None) -> LandingState:
        """``batch`` initial states under ``config`` (default: the model's); a random site draws from ``rng``."""
        cfg = config or self.config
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
        return LandingState(x, np.full(batch, float(cfg.site_prior)), q, site, np.zeros(batch, np.int64), h, h.copy(), h.copy())

    def reset_many(self, rngs, configs=None) -> LandingState:
        """One initial state per generator; row ``i`` equals ``reset(rngs[i], 1, configs[i])``."""
        return reset_each(self.reset, rngs, configs or [self.config] * len(rngs))

    def rotor_thrusts(self, action: np.ndarray) -> np.ndarray:
        """Normalised action to rotor thrusts (:func:`action_to_thrusts`)."""
        return action_to_thrusts(action, self.dynamics.max_rotor_thrust)

    def control(self, action: np.ndarray) -> np.ndarray:
        """Normalised action to ``(u1, u2)`` = (total thrust, torque)."""
        return self.dynamics.from_rotor_thrusts(self.rotor_thrusts(action))

    def step(self, state: LandingState, action: np.ndarray, rngs):
        """Advance every env by ``dt``; returns ``(state, reward, terminated, truncated, metrics)``.

        The sensor samples at the start of the step and its information rate is held for ``dt`` (exact
        clarity step); the filter mean follows :func:`kalman_site_update`; the vehicle moves by RK4 with
        the rotor thrusts held. Row ``i`` draws its noise (site drift, then measurement) from ``rngs[i]``
        (or every row from ``rngs``, one generator).
        """
        cfg = self.config
        B = len(state.q)
        gamma = self.information_rate(state.x)
        q = clarity_step(state.q, gamma, cfg.Q, cfg.dt)
        site = state.site
        drift = cfg.site_drift and cfg.Q > 0
        z = row_normals(rngs, 2 if drift else 1, B)
        if drift:
            site = site + math.sqrt(cfg.Q * cfg.dt) * z[:, 0]
        estimate = kalman_site_update(state.estimate, state.q, q, site, cfg.Q, cfg.dt, z[:, -1])
        x = self.dynamics.step(state.x, self.control(action), cfg.dt)
        x[:, 2] = wrap_angle(x[:, 2])
        h = landing_barrier(x[:, 1], q)
        step = state.step + 1
        new = LandingState(x, estimate, q, site, step, h, np.minimum(state.min_h, h), state.h0)
        metrics = self.metrics(new)
        landed, crashed = metrics["landed"], metrics["crashed"]
        r_time = np.full(B, -cfg.time_cost * cfg.dt)
        r_safety = -cfg.safety_cost * np.maximum(-h, 0.0) * cfg.dt
        r_landing = np.where(
            landed,
            cfg.landing_bonus * np.exp(-0.5 * (metrics["landing_error"] / cfg.error_scale) ** 2)
            - cfg.speed_cost * metrics["speed"],
            0.0,
        )
        r_crash = np.where(crashed, -cfg.crash_cost, 0.0)
        if cfg.tracking_cost:
            low = x[:, 1] <= cfg.tracking_altitude
            r_tracking = np.where(low, -cfg.tracking_cost * np.abs(x[:, 0] - estimate) * cfg.dt, 0.0)
        else:
            r_tracking = np.zeros(B)
        rewards = {"time": r_time, "safety": r_safety, "landing": r_landing, "crash": r_crash, "tracking": r_tracking}
        reward = sum(rewards.values())
        metrics.update({f"reward_{k}": v for k, v in rewards.items()})
        terminated = landed | crashed
        truncated = (step >= cfg.n_steps) & ~terminated
        return new, reward, terminated, truncated, metrics

    def metrics(self, state: LandingState) -> dict:
        """Per-env ``h``, ``min_h``, ``h_violated`` (``min_h < 0``: ever violated), ``clarity``,
        ``sigma`` (``sqrt(1/q - 1)``), ``site``, ``site_estimate``, ``landing_error`` (``|x1 - site|``),
        ``speed`` (``|(dx1, dx2)|``), ``landed`` (down at ``x2 <= landing_altitude`` no faster than
        ``max_touchdown_speed``), ``hard_landing`` (down faster), ``crashed`` (out of bounds, flipped or a
        hard landing), ``start_safe`` (``h >= 0`` at the start: a start below about 6 m is outside the safe
        set), ``t``."""
        cfg = self.config
        x = state.x
        out = ((x < self._oob_low) | (x > self._oob_high)).any(1)
        speed = np.hypot(x[:, 3], x[:, 4])
        down = (x[:, 1] <= cfg.landing_altitude) & ~out
        hard = down & (speed > cfg.max_touchdown_speed)
        return {
            "h": state.h,
            "min_h": state.min_h,
            "h_violated": state.min_h < 0.0,
            "clarity": state.q,
            "sigma": np.sqrt(variance_from_clarity(state.q)),
            "site": state.site,
            "site_estimate": state.estimate,
            "landing_error": np.abs(x[:, 0] - state.site),
            "speed": speed,
            "landed": down & ~hard,
            "hard_landing": hard,
            "crashed": out | hard,
            "start_safe": state.h0 >= 0.0,
            "t": state.step * cfg.dt,
        }

    def observe(self, state: LandingState):
        return OBS_TYPES[self.config.obs_type].observe(self, state)

    def flat_layout(self) -> list[tuple[str, slice]]:
        """``[(key, slice)]`` of the flat observation (``obs_type="flat"``): ``state`` 0:6,
        ``site_estimate`` 6:7, ``clarity`` 7:8."""
        return OBS_TYPES["flat"].layout(self)

    def clipped_state(self, state: LandingState) -> np.ndarray:
        x = state.x.astype(np.float32)
        # float32 rounding (and the last step below the ground) can leave the bounds: clip to them.
        return np.minimum(np.maximum(x, self._obs_low, out=x), self._obs_high, out=x)

    def clipped_estimate(self, state: LandingState) -> np.ndarray:
        lim = np.float32(self.config.x_limit)
        return np.clip(state.estimate.astype(np.float32), -lim, lim)[:, None]
