"""Landing policies for ``ClarityLanding-v0`` (paper Sec. IV-D, Fig. 4): a nominal landing controller
(``landing-nominal``) and the clarity HOCBF-QP safety filter on top of it (``cbf-qp``).

The filter is :mod:`clarity_gym.envs.landing.cbf` (the safe set ``h = q - 4 / (4 + x2^2) >= 0`` and its
second-order CBF condition on the rotor thrusts); its names are re-exported here. ``cbf-qp`` filters the
nominal controller by default, or any policy of the contract (``cbf-qp:nominal=ppo:PATH``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from clarity_gym.config import check_number
from clarity_gym.envs.landing import LandingConfig, split_observation, thrusts_to_action
from clarity_gym.envs.landing.cbf import (
    ACTIVE,
    BOUNDS,
    INACTIVE,
    INFEASIBLE,
    QP_STATUS,
    ActionShield,
    LandingCBF,
    solve_cbf_qp,
)

from .base import Policy, reset_nominal, wrong_env
from .options import parse_options

__all__ = [
    "ActionShield",
    "LandingCBF",
    "NominalLandingPolicy",
    "NominalGains",
    "CBFQPPolicy",
    "solve_cbf_qp",
    "make_nominal",
    "make_cbf_qp",
    "QP_STATUS",
    "INACTIVE",
    "ACTIVE",
    "BOUNDS",
    "INFEASIBLE",
]


@dataclass(frozen=True)
class NominalGains:
    """Gains of the nominal landing controller (cascaded PD), validated."""

    kp_x: float = 1.0  #: 1/s^2, horizontal position gain towards the site estimate
    kd_x: float = 1.6  #: 1/s, horizontal velocity damping
    max_accel_x: float = 3.0  #: m/s^2, horizontal acceleration command limit
    descent_speed: float = 3.0  #: m/s, cruise descent speed
    touchdown_speed: float = 0.5  #: m/s, descent speed near the ground
    flare_gain: float = 2.0  #: 1/s; descent speed = clip(flare_gain * (x2 - landing_altitude), touchdown, descent)
    kv_z: float = 3.0  #: 1/s, vertical velocity gain
    max_tilt: float = 0.5  #: rad
    kp_pitch: float = 400.0  #: 1/s^2
    kd_pitch: float = 36.0  #: 1/s

    def __post_init__(self):
        for key in ("kp_x", "kd_x", "max_accel_x", "descent_speed", "touchdown_speed", "flare_gain", "kv_z", "kp_pitch", "kd_pitch"):
            check_number(key, getattr(self, key), low=0, low_open=True)
        check_number("max_tilt", self.max_tilt, low=0, low_open=True, high=math.pi / 2, high_open=True)


class NominalLandingPolicy(Policy):
    """Descend and track the current site estimate (Fig. 4a): ignores clarity.

    Horizontal: ``a_x = clip(kp_x (site_estimate - x1) - kd_x dx1, +-max_accel_x)``. Vertical: track the
    descent speed ``clip(flare_gain (x2 - landing_altitude), touchdown_speed, descent_speed)`` with gain
    ``kv_z``. The force ``m (a_x, a_z + g)`` sets the pitch command (limited to ``max_tilt``) and the thrust
    ``u1 = m (a_z + g) / cos x3``; a PD loop gives the torque ``u2``; the rotor thrusts are clipped to
    their bounds. Stateless; acts on batches row by row (plain-float arithmetic, fast for one env).
    """

    name = "landing-nominal"

    def __init__(self, observation_space, action_space, config: LandingConfig | None = None, gains: NominalGains | dict | None = None):
        super().__init__(observation_space, action_space, config if config is not None else LandingConfig())
        if not isinstance(self.config, LandingConfig):
            raise wrong_env(self.name, "a ClarityLanding env (a LandingConfig)", self.config)
        self.gains = gains if isinstance(gains, NominalGains) else NominalGains(**(gains or {}))
        self.dynamics = self.config.make_dynamics()
        G = np.asarray(self.dynamics.from_rotor_thrusts(np.eye(2))).T
        self._G_inv = np.linalg.inv(G).tolist()
        self._T_max = float(self.dynamics.max_rotor_thrust)

    def nominal_thrusts(self, x, estimate):
        """Rotor thrusts ``(T1, T2)`` (N) of the nominal controller at state ``x`` (6,)."""
        g, d, cfg = self.gains, self.dynamics, self.config
        x1, x2, th, v1, v2, w = np.asarray(x, np.float64).tolist()
        ax = min(max(g.kp_x * (float(estimate) - x1) - g.kd_x * v1, -g.max_accel_x), g.max_accel_x)
        v_des = -min(max(g.flare_gain * (x2 - cfg.landing_altitude), g.touchdown_speed), g.descent_speed)
        az = g.kv_z * (v_des - v2)
        fz = max(d.mass * (az + d.gravity), 0.0)
        th_des = min(max(math.atan2(d.mass * ax, fz), -g.max_tilt), g.max_tilt)
        u1 = fz / max(math.cos(th), 0.2)
        u2 = d.inertia * (g.kp_pitch * (th_des - th) - g.kd_pitch * w)
        Gi, T_max = self._G_inv, self._T_max
        T1 = min(max(Gi[0][0] * u1 + Gi[0][1] * u2, 0.0), T_max)
        T2 = min(max(Gi[1][0] * u1 + Gi[1][1] * u2, 0.0), T_max)
        return np.array([T1, T2])

    def normalise(self, T):
        """Rotor thrusts to the env's action (:func:`clarity_gym.envs.landing.thrusts_to_action`)."""
        return thrusts_to_action(T, self._T_max)

    def _rows(self, observation):
        x, est, q = split_observation(observation)
        # One reduction: a sum of finite, bounded observations is finite; NaN and inf propagate.
        if not math.isfinite(float(x.sum() + est.sum() + q.sum())):
            raise ValueError(f"observation must be finite, got {observation!r}")
        return x, est, q

    def act(self, observation, state, deterministic: bool = True):
        x, est, _ = self._rows(observation)
        T = np.empty((len(x), 2))
        for i in range(len(x)):
            T[i] = self.nominal_thrusts(x[i], est[i])
        return self.normalise(T), state



class CBFQPPolicy(NominalLandingPolicy):
    """A nominal input filtered by the clarity HOCBF-QP (Fig. 4b): by default the nominal landing
    controller; ``nominal`` may be any policy of the contract (``cbf-qp:nominal=ppo:PATH``), whose actions
    :class:`ActionShield` filters at the same observation.

    After each call, ``last_info`` holds per-row arrays ``h``, ``psi1``, ``status`` (see
    :data:`QP_STATUS`), ``residual``, ``changed`` and ``infeasible``; ``status_counts`` counts the QP
    outcomes since construction (``infeasible`` steps used the maximum-upward-thrust fallback), and
    ``episode_counts`` the ``interventions`` (steps where the filter changed the input) and
    ``infeasible`` steps since the last :meth:`reset`.
    """

    name = "cbf-qp"

    def __init__(self, observation_space, action_space, config: LandingConfig | None = None, gains=None, *,
                 alpha1: float = 1.0, alpha2: float = 2.0, margin: float = 1e-3, tilt_limit: float | None = 0.5,
                 nominal: Policy | None = None):
        super().__init__(observation_space, action_space, config, gains)
        self.shield = ActionShield(self.config, alpha1=alpha1, alpha2=alpha2, margin=margin, tilt_limit=tilt_limit)
        self.cbf = self.shield.cbf
        self.nominal = nominal
        self.last_info: dict = {}
        self.status_counts = np.zeros(len(QP_STATUS), np.int64)
        self.episode_counts = {"interventions": 0, "infeasible": 0}

    def reset(self) -> None:
        super().reset()
        self.episode_counts = {"interventions": 0, "infeasible": 0}
        reset_nominal(self.nominal)

    def act(self, observation, state, deterministic: bool = True):
        x, est, q = self._rows(observation)
        if self.nominal is None:
            T_nom = np.array([self.nominal_thrusts(x[i], est[i]) for i in range(len(x))]).reshape(len(x), 2)
            T, info = self.shield.filter_thrusts(x, q, T_nom)
            actions = self.normalise(T)
        else:
            a_nom, _ = self.nominal.predict(observation, deterministic=deterministic)
            actions, info = self.shield.filter(observation, a_nom)
        np.add.at(self.status_counts, info["status"], 1)
        self.episode_counts["interventions"] += int(info["changed"].sum())
        self.episode_counts["infeasible"] += int(info["infeasible"].sum())
        self.last_info = info
        return actions, state


# ------------------------------------------------------------------------------------- registry
_GAIN_OPTIONS = {f: getattr(NominalGains(), f) for f in NominalGains.__dataclass_fields__}
_CBF_OPTIONS = {"alpha1": 1.0, "alpha2": 2.0, "margin": 1e-3, "tilt_limit": 0.5}


def _split_gains(opts: dict) -> tuple[dict, dict]:
    """Spec options and keyword arguments -> (NominalGains fields, the rest); ``gains={...}`` merges in."""
    extra = opts.pop("gains", None) or {}
    if isinstance(extra, NominalGains):
        extra = {f: getattr(extra, f) for f in _GAIN_OPTIONS}
    gains = {k: v for k, v in opts.items() if k in _GAIN_OPTIONS}
    return {**gains, **extra}, {k: v for k, v in opts.items() if k not in _GAIN_OPTIONS}


def make_nominal(env, arg=None, **kwargs) -> NominalLandingPolicy:
    """Registry factory: ``"landing-nominal"`` or ``"landing-nominal:descent_speed=2,kp_x=0.5"``
    (any :class:`NominalGains` field)."""
    opts = parse_options(arg, _GAIN_OPTIONS, "landing-nominal")
    gains, rest = _split_gains({**opts, **kwargs})
    return NominalLandingPolicy.from_env(env, gains=gains, **rest)


def make_cbf_qp(env, arg=None, **kwargs) -> CBFQPPolicy:
    """Registry factory: ``"cbf-qp"`` or ``"cbf-qp:alpha1=0.5,alpha2=1,margin=0"`` (plus any
    :class:`NominalGains` field for the nominal controller it filters). ``nominal=SPEC`` filters another
    policy instead, given last: ``"cbf-qp:margin=0.01,nominal=ppo:PATH"`` (everything after ``nominal=`` is
    the nominal's spec); in Python ``nominal=`` may also be a policy object."""
    from .base import split_nominal

    arg, nominal = split_nominal(arg, kwargs, env)
    opts = parse_options(arg, {**_GAIN_OPTIONS, **_CBF_OPTIONS}, "cbf-qp")
    gains, rest = _split_gains({**opts, **kwargs})
    if nominal is not None and not callable(getattr(nominal, "predict", None)):
        raise ValueError(f"cbf-qp: nominal must be a policy with predict() or a policy spec, got {nominal!r}")
    return CBFQPPolicy.from_env(env, gains=gains, nominal=nominal, **rest)
