"""``ClarityPerceive-v0`` / ``ClarityPerceiveDubins-v0``: gather clarity in a current-swept sensing
region within a fixed time (paper Sec. IV-C, Fig. 3).

The functional core (:class:`PerceiveModel`: ``reset`` / ``step`` / ``observe`` over a leading batch
axis) is shared by the env and any batched use; :class:`ClarityPerceiveEnv` is a thin shell. The config
also builds the matching :class:`~clarity_gym.oracle.PerceivabilityProblem`, so the HJB oracle solves
exactly the task the env simulates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

from ..clarity import clarity_along_path
from ..config import check_choice, check_number, check_pair
from ..dynamics import DubinsBoat, OceanCurrent, SingleIntegrator
from ..sensing import ConstantNoise, RegionSensor, rates_along_step
from .base import ModelEnv, row_info
from .rendering import PygameCanvas

__all__ = ["ClarityPerceiveEnv", "PerceiveConfig", "PerceiveModel", "PerceiveState"]

#: Keys that change the observation or action space; they cannot change at ``reset(options=...)``.
SPACE_KEYS = frozenset({"bounds", "dynamics", "horizon"})

#: Default oracle grids (state nodes, clarity nodes) per vehicle: 100 (40) nodes over [-3, 3] put the
#: sensing square's edges on nodes (spacing 6/99, 6/39), see README "Perceivability".
DEFAULT_ORACLE_GRIDS = {"single_integrator": ((100, 100), 51), "dubins": ((40, 40, 48), 21)}


@dataclass(frozen=True)
class PerceiveConfig:
    """Every parameter of the perceivability task. Defaults: the paper's Fig. 3 (SPEC section 3)."""

    bounds: tuple[tuple[float, float], tuple[float, float]] = ((-3.0, 3.0), (-3.0, 3.0))
    dynamics: str = "single_integrator"  #: or "dubins"
    max_speed: float = 2.0  #: single integrator: |u_i| <= max_speed; Dubins: forward speed v (m/s)
    max_turn_rate: float = 1.0  #: rad/s, Dubins only
    heading: float = 0.0  #: initial heading (rad), Dubins only
    region_low: tuple[float, float] = (-1.0, 1.0)  #: sensing square, lower corner
    region_high: tuple[float, float] = (1.0, 3.0)  #: sensing square, upper corner
    C: float = 1.0  #: measurement gain inside the square (0 outside)
    R: float = 1.0  #: measurement noise variance
    Q: float = 0.001  #: process noise of the measured quantity
    current_shear: float = 3.0  #: w_x = max(0, shear * x2)
    current_wy: float = -0.5  #: w_y
    start: Any = (-2.0, -2.0)  #: (x1, x2) or "random" (uniform over the domain)
    q0: float = 0.0  #: initial clarity
    horizon: float = 10.0  #: T (s)
    dt: float = 0.05  #: s
    rate_samples: int = 8  #: sub-steps per step at which the sensor is sampled (as the oracle does)
    q_star: float = 0.7  #: target clarity
    reward: str = "gain"  #: "gain" (per-step clarity increase) or "terminal" (q(T) at the last step)
    render_size: int = 400

    def __post_init__(self):
        b = tuple(check_pair(f"bounds[{i}]", p) for i, p in enumerate(_pairs("bounds", self.bounds)))
        if any(hi <= lo for lo, hi in b):
            raise ValueError(f"config key 'bounds' needs low < high on both axes, got {self.bounds!r}")
        object.__setattr__(self, "bounds", b)
        check_choice("dynamics", self.dynamics, {"single_integrator", "dubins"})
        check_choice("reward", self.reward, {"gain", "terminal"})
        check_number("max_speed", self.max_speed, low=0, low_open=True)
        check_number("max_turn_rate", self.max_turn_rate, low=0, low_open=True)
        check_number("heading", self.heading)
        lo, hi = check_pair("region_low", self.region_low), check_pair("region_high", self.region_high)
        if not all(h > l for l, h in zip(lo, hi)):
            raise ValueError(f"config keys 'region_low'/'region_high' need low < high, got {self.region_low!r}, {self.region_high!r}")
        object.__setattr__(self, "region_low", lo)
        object.__setattr__(self, "region_high", hi)
        check_number("C", self.C, low=0)
        check_number("R", self.R, low=0, low_open=True)
        check_number("Q", self.Q, low=0)
        check_number("current_shear", self.current_shear)
        check_number("current_wy", self.current_wy)
        check_number("q0", self.q0, low=0, high=1)
        check_number("horizon", self.horizon, low=0, low_open=True)
        check_number("dt", self.dt, low=0, low_open=True)
        check_number("rate_samples", self.rate_samples, low=1, integer=True)
        check_number("q_star", self.q_star, low=0, high=1)
        check_number("render_size", self.render_size, low=16, integer=True)
        if self.start != "random":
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

    def make_problem(self, controls_per_axis: int = 3):
        """The oracle's :class:`~clarity_gym.oracle.PerceivabilityProblem` for this task."""
        from ..oracle import PerceivabilityProblem

        return PerceivabilityProblem(self.make_dynamics(), self.make_sensor(), float(self.Q), controls_per_axis=controls_per_axis)

    def oracle_dt(self, grid=None, turn_steps: int = 1) -> float:
        """The oracle's default time step for ``grid`` (default: :meth:`oracle_grid`): the env's ``dt``
        for the single integrator; for the Dubins boat the heading spacing over ``turn_steps`` times the
        maximum turn rate, so that a full turn held ``turn_steps`` steps moves the characteristic's foot
        exactly one heading node (no interpolation, so no numerical diffusion, in heading; see
        ``SolverSettings.turn_steps``)."""
        if self.dynamics != "dubins":
            return float(self.dt)
        grid = grid if grid is not None else self.oracle_grid()
        return grid.spacing(2) / (self.max_turn_rate * turn_steps)

    def oracle_settings(self, grid=None, settings=None):
        """``settings`` (default :class:`~clarity_gym.oracle.SolverSettings`) with ``dt = None`` replaced by
        :meth:`oracle_dt` for ``grid`` and the settings' ``turn_steps``."""
        import dataclasses

        from ..oracle import SolverSettings

        settings = settings if settings is not None else SolverSettings(dt=None)
        if settings.dt is None:
            settings = dataclasses.replace(settings, dt=self.oracle_dt(grid, settings.turn_steps))
        return settings

    def oracle_grid(self, state_shape=None, q_points: int | None = None):
        """An :class:`~clarity_gym.oracle.OracleGrid` over this task's state space (heading periodic)."""
        from ..oracle import OracleGrid

        shape0, nq0 = DEFAULT_ORACLE_GRIDS[self.dynamics]
        shape = tuple(state_shape) if state_shape is not None else shape0
        bounds = list(self.bounds)
        periodic = ()
        if self.dynamics == "dubins":
            bounds.append((-math.pi, math.pi))
            periodic = (2,)
        return OracleGrid(shape, tuple(bounds), q_points if q_points is not None else nq0, periodic)


def _pairs(key, value):
    try:
        pairs = tuple(value)
    except TypeError:
        raise ValueError(f"config key {key!r} must be two (low, high) pairs, got {value!r}") from None
    if len(pairs) != 2:
        raise ValueError(f"config key {key!r} must be two (low, high) pairs, got {value!r}")
    return pairs


@dataclass
class PerceiveState:
    """Batched env state: robot states ``x (B, n)``, clarities ``q (B,)``, step counters ``(B,)``."""

    x: np.ndarray
    q: np.ndarray
    step: np.ndarray

    def index(self, i):
        return PerceiveState(self.x[i], self.q[i], self.step[i])


class PerceiveModel:
    """Pure functions of the perceivability task for a config; arrays have a leading batch axis ``B``."""

    def __init__(self, config: PerceiveConfig):
        self.config = config
        self.dynamics = config.make_dynamics()
        self.sensor = config.make_sensor()
        lo = np.array([b[0] for b in config.bounds])
        hi = np.array([b[1] for b in config.bounds])
        self._pos_low, self._pos_high = lo, hi
        if config.dynamics == "dubins":
            lo, hi = np.append(lo, -math.pi), np.append(hi, math.pi)
        self.state_low, self.state_high = lo, hi

    def action_space(self) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, (self.dynamics.control_dim,), np.float32)

    def observation_space(self) -> spaces.Dict:
        return spaces.Dict(
            {
                "state": spaces.Box(self.state_low.astype(np.float32), self.state_high.astype(np.float32), dtype=np.float32),
                "clarity": spaces.Box(0.0, 1.0, (1,), np.float32),
                "time_to_go": spaces.Box(0.0, np.float32(self.config.horizon), (1,), np.float32),
            }
        )

    def reset(self, rng: np.random.Generator, batch: int = 1) -> PerceiveState:
        cfg = self.config
        x = np.zeros((batch, self.dynamics.state_dim))
        x[:, :2] = rng.uniform(self._pos_low, self._pos_high, (batch, 2)) if cfg.start == "random" else cfg.start
        if cfg.dynamics == "dubins":
            x[:, 2] = cfg.heading
        return PerceiveState(x, np.full(batch, float(cfg.q0)), np.zeros(batch, dtype=np.int64))

    def _keep_inside(self, x):
        x[:, :2] = np.minimum(np.maximum(x[:, :2], self._pos_low), self._pos_high)
        return x

    def control(self, action: np.ndarray) -> np.ndarray:
        """Normalised action in ``[-1, 1]^m`` (clipped) to physical control: velocity ``max_speed * a``
        per axis (single integrator) or turn rate ``max_turn_rate * a`` (Dubins)."""
        a = np.minimum(np.maximum(action, -1.0), 1.0)
        return self.dynamics.clip_control(a * self.dynamics.u_high)

    def step(self, state: PerceiveState, action: np.ndarray):
        """Advance every env by ``dt``; returns ``(state, reward, terminated, truncated, metrics)``.

        The information rate ``gamma = C^2 / R`` is sampled at the midpoints of ``rate_samples`` equal
        sub-steps of the robot's motion (``dynamics.step``, RK4 through the current, kept inside the
        domain) and the clarity advanced exactly sub-step by sub-step (``clarity_along_path``): the same
        model of a step as the oracle's, so the env's clarity and the oracle's value agree.
        """
        cfg = self.config
        u = self.control(action)
        rates = rates_along_step(self.sensor.information_rate, self.dynamics, state.x, u, cfg.dt, int(cfg.rate_samples), self._keep_inside)
        q = clarity_along_path(state.q, rates, cfg.Q, cfg.dt)
        x = self._keep_inside(self.dynamics.step(state.x.copy(), u, cfg.dt))
        step = state.step + 1
        terminated = step >= cfg.n_steps
        if cfg.reward == "gain":
            reward = q - state.q
        else:
            reward = np.where(terminated, q, 0.0)
        truncated = np.zeros_like(terminated)
        return PerceiveState(x, q, step), reward, terminated, truncated, self.metrics(PerceiveState(x, q, step))

    def observe(self, state: PerceiveState) -> dict:
        x = state.x.astype(np.float32)
        np.minimum(np.maximum(x, self.state_low.astype(np.float32)), self.state_high.astype(np.float32), out=x)
        ttg = np.maximum(self.config.horizon - state.step * self.config.dt, 0.0)
        return {
            "state": x,
            "clarity": np.clip(state.q, 0.0, 1.0).astype(np.float32)[:, None],
            "time_to_go": np.minimum(ttg, self.config.horizon).astype(np.float32)[:, None],
        }

    def metrics(self, state: PerceiveState) -> dict:
        cfg = self.config
        return {
            "q": state.q.copy(),
            "t": state.step * cfg.dt,
            "in_region": np.asarray(self.sensor.inside(state.x), dtype=bool),
            "reached": state.q >= cfg.q_star,
        }


class ClarityPerceiveEnv(ModelEnv):
    """Reach a target clarity ``q*`` of a quantity only measurable inside a current-swept square
    (Agrawal & Panagou, Fig. 3).

    ## Description
    A robot in ``[-3, 3]^2`` is pushed by an ocean current ``w = (max(0, 3 x2), -0.5)`` m/s. Inside the
    green square ``[-1, 1] x [1, 3]`` it measures a scalar ``m`` (``C = 1``, ``R = 1``; ``C = 0`` outside);
    ``m`` drifts with ``Q = 0.001``. The clarity of its estimate obeys ``dq/dt = gamma (1 - q)^2 - Q q^2``
    (eq. clarity_dynamics), integrated exactly. Starting at ``(-2, -2)`` with ``q0 = 0``, the task is to
    have ``q(T) >= q* = 0.7`` at ``T = 10`` s. The current in the square (3 to 9 m/s) is stronger than the
    robot, so it has to loop back through the square.

    Two vehicles: ``ClarityPerceive-v0``, a single integrator ``dx = u + w``, ``|u_i| <= 2`` m/s; and
    ``ClarityPerceiveDubins-v0``, a Dubins boat at ``v = 2`` m/s, turn rate ``|u| <= 1`` rad/s, heading 0.

    ## Action space
    Single integrator: ``Box(-1, 1, (2,), float32)``, the velocity per axis as a fraction of ``max_speed``.
    Dubins: ``Box(-1, 1, (1,))``, the turn rate as a fraction of ``max_turn_rate``. Out-of-box actions are
    clipped; NaN or inf raise ``ValueError``.

    ## Observation space
    | key          | space                          | meaning                                      |
    |--------------|--------------------------------|----------------------------------------------|
    | `state`      | `Box(bounds, (2,))` (Dubins `(3,)`, heading in [-pi, pi]) | robot state      |
    | `clarity`    | `Box(0, 1, (1,))`              | clarity ``q`` of the estimate of ``m``       |
    | `time_to_go` | `Box(0, T, (1,))`              | ``T - t`` (s): the task is time-limited      |

    ## Reward
    ``reward="gain"`` (default): the per-step clarity increase, so the return is ``q(T) - q0``;
    ``"terminal"``: ``q(T)`` at the last step, 0 before. ``info`` has ``q``, ``t``, ``in_region``,
    ``reached`` (``q >= q*`` now), ``rewards`` (the terms) and, at the end, ``is_success``
    (``q(T) >= q*``: was ``q*`` perceived).

    ## Episode end
    Terminates after ``round(T / dt)`` steps (the time is part of the observation); never truncates.

    ## Arguments
    ``gym.make("ClarityPerceive-v0", render_mode=None, **config)`` with any field of
    :class:`PerceiveConfig`; ``reset(options={...})`` changes fields from that reset on (except
    ``bounds``, ``dynamics``, ``horizon``, which fix the spaces). Unknown keys and invalid values raise
    ``ValueError`` naming them. ``config.make_problem()`` gives the oracle's problem for this task.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 20}
    env_id = "ClarityPerceive-v0"
    config_cls = PerceiveConfig
    model_cls = PerceiveModel
    space_keys = SPACE_KEYS

    def _trail_point(self):
        return self._state.x[0].copy()

    def _info(self, metrics, reward: float, done: bool):
        info = row_info(metrics)
        info["rewards"] = {"clarity_gain" if self.config.reward == "gain" else "terminal_clarity": reward}
        if done:
            info["is_success"] = bool(metrics["reached"][0])
        return info

    def _make_viewer(self):
        return _PerceiveViewer(self.config, self.render_mode, self.metadata["render_fps"])


class _PerceiveViewer(PygameCanvas):
    """pygame drawing of the domain, the sensing square, the current, the trail and a clarity bar."""

    def __init__(self, config: PerceiveConfig, mode: str, fps: int):
        self.size = int(config.render_size)
        self.bar = max(12, self.size // 16)
        width = self.size + self.bar
        super().__init__((width, self.size), mode, fps, "ClarityPerceive")
        self.pg, self.cfg = self.pygame, config
        self.surface = self.pygame.Surface((width, self.size))

    def _px(self, p):
        (x0, x1), (y0, y1) = self.cfg.bounds
        return (int((p[0] - x0) / (x1 - x0) * (self.size - 1)), int((1.0 - (p[1] - y0) / (y1 - y0)) * (self.size - 1)))

    def draw(self, state: PerceiveState, trail: np.ndarray):
        pg, cfg, s = self.pg, self.cfg, self.surface
        s.fill((245, 247, 250))
        a, b = self._px(cfg.region_low), self._px(cfg.region_high)
        pg.draw.rect(s, (150, 220, 150), pg.Rect(a[0], b[1], b[0] - a[0], a[1] - b[1]))
        flow = OceanCurrent(cfg.current_shear, cfg.current_wy)
        (x0, x1), (y0, y1) = cfg.bounds
        for gx in np.linspace(x0, x1, 9)[1:-1]:
            for gy in np.linspace(y0, y1, 9)[1:-1]:
                w = np.asarray(flow(np.array([gx, gy])))
                tip = np.array([gx, gy]) + 0.04 * w * (x1 - x0) / 6.0
                pg.draw.line(s, (170, 190, 220), self._px((gx, gy)), self._px(tip), 1)
        if len(trail) > 1:
            pg.draw.lines(s, (230, 120, 30), False, [self._px(p) for p in trail], 2)
        c = self._px(state.x)
        pg.draw.circle(s, (30, 60, 160), c, max(3, self.size // 60))
        if cfg.dynamics == "dubins":
            th = state.x[2]
            tip = state.x[:2] + 0.3 * np.array([math.cos(th), math.sin(th)])
            pg.draw.line(s, (30, 60, 160), c, self._px(tip), 2)
        h = int(round(float(state.q) * self.size))
        pg.draw.rect(s, (220, 220, 220), pg.Rect(self.size, 0, self.bar, self.size))
        pg.draw.rect(s, (40, 140, 60), pg.Rect(self.size, self.size - h, self.bar, h))
        ys = self.size - int(round(cfg.q_star * self.size))
        pg.draw.line(s, (200, 30, 30), (self.size, ys), (self.size + self.bar, ys), 2)
        return self.present(s)
