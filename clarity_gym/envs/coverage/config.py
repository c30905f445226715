"""The coverage task's configuration (paper Sec. IV-B, Fig. 2; docs/envs.md)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...config import (
    MAGNITUDE, MAX_CELLS, MAX_RENDER_SIZE, MAX_SCALE, MAX_STEPS, MIN_SCALE, SCALE, SPLITS, check_bool, check_choice,
    check_number, check_pair, is_name, set_number, set_time_steps,
)
from ...dynamics import DubinsBoat, SingleIntegrator
from ...grid import Grid
from ...sensing import ConstantNoise, DiskFootprint, GaussianFootprint
from .generator import DECAYS, TARGETS, make_decay, make_target
from .observations import OBS_KEYS, OBS_TYPES
from .truths import FIELDS, make_truth

__all__ = ["FIELDS", "RENAMED_KEYS", "RESET_KEYS", "SPACE_KEYS", "CoverageConfig"]

#: Keys that change the observation or action space; they cannot change at ``reset(options=...)``.
SPACE_KEYS = frozenset({"grid_shape", "bounds", "dynamics", "obs_type", "ego_pool", "obs_keys"})
#: Keys used only by ``reset`` (the initial state and the target map): they may differ between the envs
#: of one batch (:meth:`CoverageModel.reset_many`); every other key is shared by the batch.
RESET_KEYS = frozenset({"start", "heading", "target", "target_kwargs", "q0", "split"})
#: Former config keys and the keys that replaced them: the correlated filter's kernel is
#: ``correlation_length_scale`` / ``correlation_nu``, apart from a truth's ``field_kwargs`` options.
RENAMED_KEYS = {"length_scale": "correlation_length_scale", "nu": "correlation_nu"}
#: The most cells a correlated (``correlation="gp"``) filter keeps a dense joint covariance over.
MAX_CORRELATED_CELLS = 64 * 64
#: The smallest prior clarity with a field: its prior variance ``1 / q0 - 1`` is at most ``MAX_SCALE``.
MIN_Q0_FIELD = 1.0 / (1.0 + MAX_SCALE)


def check_grid(g: Grid, maps: int = 1) -> None:
    """``ValueError`` naming ``grid_shape`` / ``bounds`` unless ``maps`` maps of ``g`` hold at most
    :data:`~clarity_gym.config.MAX_CELLS` cells, the bounds lie within ``MAX_SCALE`` and a cell is at least
    ``MIN_SCALE`` wide."""
    n = g.shape[0] * g.shape[1] * maps
    if n > MAX_CELLS:
        what = f"{maps} maps of {g.shape} cells" if maps > 1 else f"grid_shape {g.shape}"
        raise ValueError(f"config key 'grid_shape': {what} hold {n} cells; at most {MAX_CELLS} are allowed")
    if any(abs(v) > MAX_SCALE for b in g.bounds for v in b) or min(g.cell_size) < MIN_SCALE:
        raise ValueError(
            f"config key 'bounds' must lie within [-{MAX_SCALE:g}, {MAX_SCALE:g}] with cells at least {MIN_SCALE:g} "
            f"wide, got {g.bounds!r} over grid_shape {g.shape}")


@dataclass(frozen=True)
class CoverageConfig:
    """Every parameter of the coverage task. Defaults: the paper's Fig. 2 setup."""

    grid_shape: tuple[int, int] = (50, 50)
    bounds: tuple[tuple[float, float], tuple[float, float]] = ((0.0, 1.0), (0.0, 1.0))
    dynamics: str = "single_integrator"  #: or "dubins" (constant speed ``max_speed``, turn rate control)
    max_speed: float = 0.5  #: m/s
    max_turn_rate: float = 2.0  #: rad/s, Dubins only
    sensor: str = "disk"  #: or "gaussian" (std = footprint_radius / 2)
    footprint_radius: float = 0.1  #: m
    C: float = 1.0
    R: float = 0.5
    #: Decay of every cell (eq. clarity_dynamics): a number, an ``(nx, ny)`` map, or a name in
    #: ``generator.DECAYS`` (``"hotspots"``), drawn per episode with ``Q_kwargs``.
    Q: Any = 0.001
    Q_kwargs: dict = dataclasses.field(default_factory=dict)
    q0: float = 0.1  #: prior clarity of every cell (prior variance of the field ``1 / q0 - 1``)
    #: The true quantity the robot measures: None (clarity only) or a name in
    #: :data:`~clarity_gym.envs.coverage.truths.FIELDS`; its options in ``field_kwargs`` (see
    #: :mod:`clarity_gym.envs.coverage.truths`).
    field: str | None = None
    field_kwargs: dict = dataclasses.field(default_factory=dict)
    #: None (independent cells) or ``"gp"``: the filter keeps the joint covariance over the cells, with
    #: Matérn correlation of ``correlation_length_scale`` (m) and smoothness ``correlation_nu``; needs a
    #: ``field``.
    correlation: str | None = None
    correlation_length_scale: float = 0.0
    correlation_nu: float = 1.5
    #: None, or ``"train" | "val" | "test"``: every random draw of a reset (start, target, decay map, truth)
    #: comes from a generator seeded with an episode seed in the split's range of ``SPLITS``.
    split: str | None = None
    start: Any = (0.2, 0.2)  #: (x1, x2) or "random" (uniform over the domain)
    heading: float = 0.0  #: initial heading, Dubins only
    target: Any = "strips"  #: a name in generator.TARGETS or an (nx, ny) array
    target_kwargs: dict = dataclasses.field(default_factory=dict)  #: passed to the target generator
    horizon: float = 50.0  #: s
    dt: float = 0.1  #: s
    obs_type: str = "dict"
    #: ``obs_type="ego"``: blocks of the pooled global maps, at most ``grid_shape``; ``None``: 16 x 16, or
    #: fewer on an axis with fewer cells.
    ego_pool: tuple[int, int] | None = None
    #: Extra observation maps: ``"estimate"`` (the filter's mean, needs a ``field``), ``"decay"`` (``Q``).
    obs_keys: tuple = ()
    terminate_at_target: bool = True
    trail_length: int = 500  #: rendered trail, in steps
    render_size: int = 400  #: rgb_array frames are (render_size, render_size, 3)

    def __post_init__(self):
        try:
            g = Grid(self.grid_shape, self.bounds)
        except ValueError as e:
            raise ValueError(f"config key 'grid_shape'/'bounds': {e}") from None
        check_grid(g)
        object.__setattr__(self, "grid_shape", g.shape)
        object.__setattr__(self, "bounds", g.bounds)
        check_choice("dynamics", self.dynamics, {"single_integrator", "dubins"})
        check_choice("sensor", self.sensor, {"disk", "gaussian"})
        check_choice("obs_type", self.obs_type, set(OBS_TYPES))
        if self.ego_pool is not None:
            pool = check_pair("ego_pool", self.ego_pool, low=1)
            for v in pool:
                check_number("ego_pool", v, low=1, integer=True)
            pool = tuple(int(v) for v in pool)
            if any(p > n for p, n in zip(pool, g.shape)):
                raise ValueError(f"config key 'ego_pool' must not exceed grid_shape {g.shape}, got {self.ego_pool!r}")
            object.__setattr__(self, "ego_pool", pool)
        set_number(self, "max_speed", **SCALE)
        set_number(self, "max_turn_rate", **SCALE)
        set_number(self, "footprint_radius", **SCALE)
        set_number(self, "C", low=0, high=MAX_SCALE)
        set_number(self, "R", **SCALE)
        self._check_decay(g)
        set_number(self, "q0", low=0, high=1)
        set_number(self, "heading", **MAGNITUDE)
        set_time_steps(self)
        set_number(self, "trail_length", low=0, high=MAX_STEPS, integer=True)
        set_number(self, "render_size", low=16, high=MAX_RENDER_SIZE, integer=True)
        if not is_name(self.start, "random"):
            (x_lo, x_hi), (y_lo, y_hi) = g.bounds
            s = check_pair("start", self.start)
            if not (x_lo <= s[0] <= x_hi and y_lo <= s[1] <= y_hi):
                raise ValueError(f"config key 'start' must lie inside bounds {g.bounds}, got {self.start!r}")
            object.__setattr__(self, "start", s)
        if not isinstance(self.target_kwargs, dict):
            raise ValueError(f"config key 'target_kwargs' must be a dict, got {self.target_kwargs!r}")
        if isinstance(self.target, str):
            check_choice("target", self.target, set(TARGETS))
            # Draw the target once now so bad generator kwargs fail at construction.
            try:
                make_target(self.target, g, np.random.default_rng(0), **self.target_kwargs)
            except (TypeError, ValueError) as e:
                raise ValueError(f"config key 'target_kwargs' does not fit target {self.target!r}: {e}") from None
        else:
            make_target(self.target, g)
        self._check_field(g)
        object.__setattr__(self, "terminate_at_target", check_bool("terminate_at_target", self.terminate_at_target))

    def _check_decay(self, g: Grid) -> None:
        if not isinstance(self.Q_kwargs, dict):
            raise ValueError(f"config key 'Q_kwargs' must be a dict, got {self.Q_kwargs!r}")
        if isinstance(self.Q, str):
            check_choice("Q", self.Q, set(DECAYS))
            try:
                make_decay(self.Q, g, np.random.default_rng(0), **self.Q_kwargs)
            except (TypeError, ValueError) as e:
                raise ValueError(f"config key 'Q_kwargs' does not fit Q {self.Q!r}: {e}") from None
        elif np.ndim(self.Q) == 0 and not isinstance(self.Q, np.ndarray):
            set_number(self, "Q", low=0, high=MAX_SCALE)
        else:
            Q = make_decay(self.Q, g)
            Q.setflags(write=False)
            object.__setattr__(self, "Q", Q)

    def _check_field(self, g: Grid) -> None:
        if self.field is not None:
            check_choice("field", self.field, set(FIELDS))  # the registry: every registered truth
            if not self.q0 >= MIN_Q0_FIELD:
                raise ValueError(
                    f"config key 'q0' must be >= {MIN_Q0_FIELD:.3g} with a field (prior variance 1/q0 - 1 at most "
                    f"{MAX_SCALE:g}), got {self.q0!r}")
        if not isinstance(self.field_kwargs, dict):
            raise ValueError(f"config key 'field_kwargs' must be a dict, got {self.field_kwargs!r}")
        if self.correlation is not None:
            check_choice("correlation", self.correlation, {"gp"})
            if self.field is None:
                raise ValueError("config key 'correlation' needs a 'field' (the filter's measurements are of a field)")
            n = g.shape[0] * g.shape[1]
            if n > MAX_CORRELATED_CELLS:
                raise ValueError(
                    f"config key 'grid_shape' {g.shape} has {n} cells; correlation='gp' keeps a dense covariance over "
                    f"at most {MAX_CORRELATED_CELLS} cells"
                )
        from ...field.kernels import check_kernel

        ell, nu = check_kernel(
            self.correlation_length_scale, self.correlation_nu, names=("correlation_length_scale", "correlation_nu")
        )
        object.__setattr__(self, "correlation_length_scale", ell)
        object.__setattr__(self, "correlation_nu", nu)
        if self.split is not None:
            check_choice("split", self.split, set(SPLITS))
        keys = tuple(self.obs_keys) if isinstance(self.obs_keys, (tuple, list)) else None
        if keys is None or any(k not in OBS_KEYS for k in keys) or len(set(keys)) != len(keys):
            raise ValueError(f"config key 'obs_keys' must be distinct names in {sorted(OBS_KEYS)}, got {self.obs_keys!r}")
        if "estimate" in keys and self.field is None:
            raise ValueError("config key 'obs_keys' has 'estimate', which needs a 'field'")
        object.__setattr__(self, "obs_keys", keys)
        if self.field is not None:
            make_truth(self)  # a bad field_kwargs or data array fails here, at construction

    #: Former keys and their replacements, named by the unknown-key error.
    RENAMED_KEYS = RENAMED_KEYS
    #: The task's headline metrics, in table order: the ``info`` keys ``clarity-gym evaluate`` summarises and
    #: plots by default, those the env records (``rmse``: with a ``field``, whose estimate it scores).
    METRICS = ("rmse", "mean_error", "mean_deficit")
    #: Keys that only change the distribution of episodes (starts, target maps, prior, split), not what the
    #: observations and actions mean: a model trained on other values runs, with a warning.
    DISTRIBUTION_KEYS = RESET_KEYS

    # -- the robot axis: one robot (a team config overrides these with its own keys) ---------------
    #: Robots on the map; their map sharing rule, link radius and separation (a team's keys).
    n_robots = 1
    sharing = "global"
    comm_radius = 0.0
    min_separation = None
    terminate_on_collision = False
    #: Whether the env reports the robots' own terms (``sensing_gain``, ``collisions``): a team's do.
    ROBOT_INFO = False

    def robot_values(self, key: str) -> tuple:
        """The per-robot value of ``key`` (``max_speed``, ``footprint_radius``, ``R``): one robot's."""
        return (getattr(self, key),)

    @property
    def robot_starts(self):
        """``"random"`` or the robots' start positions (one here)."""
        return self.start if isinstance(self.start, str) else (self.start,)

    def robot_groups(self) -> list:
        """``[(config, robots), ...]``: robots with equal settings and the config that drives them."""
        return [(self, (0,))]

    @property
    def varying_decay(self) -> bool:
        """Whether ``Q`` is a map or a generator (not one number)."""
        return isinstance(self.Q, (str, np.ndarray))

    @property
    def grid(self) -> Grid:
        return Grid(self.grid_shape, self.bounds)

    @property
    def n_steps(self) -> int:
        """Steps per episode: ``round(horizon / dt)``."""
        return max(1, int(round(self.horizon / self.dt)))

    def make_dynamics(self):
        if self.dynamics == "dubins":
            return DubinsBoat(speed=self.max_speed, max_turn_rate=self.max_turn_rate)
        return SingleIntegrator(max_speed=self.max_speed, norm="ball")

    def make_sensor(self):
        noise = ConstantNoise(self.R)
        if self.sensor == "gaussian":
            return GaussianFootprint(sigma=self.footprint_radius / 2, gain=self.C, noise=noise)
        return DiskFootprint(radius=self.footprint_radius, gain=self.C, noise=noise)
