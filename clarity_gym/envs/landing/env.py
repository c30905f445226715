"""``ClarityLanding-v0``: precision landing of a planar quadrotor on an uncertain site (paper Sec. IV-D,
Fig. 4); the single env and its native vector env, both shells over
:class:`~clarity_gym.envs.landing.model.LandingModel`."""

from __future__ import annotations

import numpy as np

from ..base import ModelEnv
from ..vector import ModelVectorEnv
from .config import RESET_KEYS, SPACE_KEYS, LandingConfig
from .model import REWARD_TERMS, LandingModel
from .viewer import LandingViewer

__all__ = ["ClarityLandingEnv", "ClarityLandingVectorEnv"]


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

    ## Observation space (``obs_type="dict"``; ``"flat"``: the same 8 numbers in one ``Box``, in the order ``state``, ``site_estimate``, ``clarity``: ``model.flat_layout()``)
    | key             | space                                    | meaning                            |
    |-----------------|------------------------------------------|------------------------------------|
    | `state`         | `Box((6,))`: x1 in [-x_limit, x_limit], x2 in [0, ceiling], x3 in [-pi, pi], velocities | vehicle state |
    | `site_estimate` | `Box(-x_limit, x_limit, (1,))`           | filter mean of the site's x1       |
    | `clarity`       | `Box(0, 1, (1,))`                        | clarity q of the estimate          |

    ## Reward
    Per step ``time = -time_cost dt`` and ``safety = -safety_cost max(-h, 0) dt``; on landing
    ``landing = landing_bonus exp(-e^2 / (2 error_scale^2)) - speed_cost |v|`` with ``e = |x1 - site|``
    and the touchdown speed ``|v|``; ``crash = -crash_cost`` for leaving the bounds or flipping.
    ``info["reward_time"]``, ``info["reward_safety"]``, ... hold the terms (``reward_<term>``).

    ## Episode end
    Clarity never reaches 1 when Q > 0, so the constraint cannot hold at x2 = 0: the vehicle has
    *landed* once ``x2 <= landing_altitude`` (0.2 m, where ``h >= 0`` needs q >= 0.990, below the
    steady-state clarity ``q_inf`` = 0.996 there). Terminates on landing or leaving the bounds (``|x1| > x_limit``,
    ``x2 > ceiling``, a speed over ``max_speed``, ``|x3| > max_pitch``, ``|dx3| > max_pitch_rate``);
    truncates after ``round(horizon / dt)`` steps (30 s at 0.01 s).

    ## Info
    ``h``, ``min_h``, ``h_violated`` (h < 0 at some step so far), ``clarity``, ``sigma``, ``site``,
    ``site_estimate``, ``landing_error``, ``landed``, ``crashed``, ``t``, ``reward_time``, ``reward_safety``,
    ``reward_landing``, ``reward_crash``, ``reward_tracking`` (the terms; 0 at reset). Every value is a
    number (no nested dicts), reset and step infos have the same keys.

    ## Arguments
    ``gym.make("ClarityLanding-v0", render_mode=None, **config)`` with any field of
    :class:`LandingConfig`; ``reset(options={...})`` changes fields from that reset on (except those in
    ``SPACE_KEYS``, which fix the spaces). Unknown keys and invalid values raise ``ValueError`` naming them.

    ## Vector env
    ``gym.make_vec("ClarityLanding-v0", num_envs=N, **config)`` gives :class:`ClarityLandingVectorEnv`,
    bitwise equal to ``N`` single envs (each row draws its noise from its own generator); ``env_configs``
    may give each env its own ``start``, ``start_velocity``, ``start_pitch``, ``site``, ``site_prior``,
    ``q0``.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 50}
    env_id = "ClarityLanding-v0"
    config_cls = LandingConfig
    model_cls = LandingModel
    space_keys = SPACE_KEYS
    reset_keys = RESET_KEYS

    @staticmethod
    def batch_info(config, metrics, reward, done):
        if "reward_time" in metrics:  # a step's metrics carry the terms; a reset's are zero
            return metrics
        return {**metrics, **{f"reward_{k}": np.zeros_like(reward) for k in REWARD_TERMS}}

    @classmethod
    def make_viewer(cls, config, render_mode):
        return LandingViewer(config, render_mode, cls.metadata["render_fps"])


class ClarityLandingVectorEnv(ModelVectorEnv):
    """``num_envs`` landing tasks (:class:`ClarityLandingEnv`) on one leading batch axis (numpy, float64).

    Arguments, seeding, autoreset and info layout: :class:`~clarity_gym.envs.vector.ModelVectorEnv`.
    """

    env_cls = ClarityLandingEnv
