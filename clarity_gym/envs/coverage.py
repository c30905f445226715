"""``ClarityCoverage-v0``: cover a map to a target clarity (paper Sec. IV-B, Fig. 2).

The functional core (:class:`CoverageModel`: ``reset`` / ``step`` / ``observe`` over a leading batch axis)
is shared by the single env below and by any batched env; :class:`ClarityCoverageEnv` is a thin shell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from gymnasium import spaces

from ..config import check_choice, check_number, check_pair
from ..dynamics import DubinsBoat, SingleIntegrator
from ..grid import Grid, update_clarity_map
from ..sensing import ConstantNoise, DiskFootprint, GaussianFootprint
from ..targets import TARGETS, make_target
from .base import ModelEnv, row_info

__all__ = ["CoverageConfig", "CoverageModel", "CoverageState", "ClarityCoverageEnv", "obs_maps", "coverage_metrics"]

#: Keys that change the observation or action space; they cannot change at ``reset(options=...)``.
SPACE_KEYS = frozenset({"grid_shape", "bounds", "dynamics", "obs_type", "ego_pool"})
#: Keys used only by ``reset`` (the initial state and the target map): they may differ between the envs
#: of one batch (:meth:`CoverageModel.reset_many`); every other key is shared by the batch.
RESET_KEYS = frozenset({"start", "heading", "target", "target_kwargs", "q0"})


@dataclass(frozen=True)
class CoverageConfig:
    """Every parameter of the coverage task. Defaults: the paper's Fig. 2 setup (SPEC section 3)."""

    grid_shape: tuple[int, int] = (50, 50)
    bounds: tuple[tuple[float, float], tuple[float, float]] = ((0.0, 1.0), (0.0, 1.0))
    dynamics: str = "single_integrator"  #: or "dubins" (constant speed ``max_speed``, turn rate control)
    max_speed: float = 0.5  #: m/s
    max_turn_rate: float = 2.0  #: rad/s, Dubins only
    sensor: str = "disk"  #: or "gaussian" (std = footprint_radius / 2)
    footprint_radius: float = 0.1  #: m
    C: float = 1.0
    R: float = 0.5
    Q: float = 0.001
    q0: float = 0.1  #: prior clarity of every cell
    start: Any = (0.2, 0.2)  #: (x1, x2) or "random" (uniform over the domain)
    heading: float = 0.0  #: initial heading, Dubins only
    target: Any = "strips"  #: a name in clarity_gym.targets.TARGETS or an (nx, ny) array
    target_kwargs: dict = field(default_factory=dict)  #: passed to the target generator
    horizon: float = 50.0  #: s
    dt: float = 0.1  #: s
    obs_type: str = "dict"
    ego_pool: tuple[int, int] = (16, 16)  #: ``obs_type="ego"``: blocks of the pooled global maps (at most the grid)
    terminate_at_target: bool = True
    trail_length: int = 500  #: rendered trail, in steps
    render_size: int = 400  #: rgb_array frames are (render_size, render_size, 3)

    def __post_init__(self):
        try:
            g = Grid(self.grid_shape, self.bounds)
        except ValueError as e:
            raise ValueError(f"config key 'grid_shape'/'bounds': {e}") from None
        object.__setattr__(self, "grid_shape", g.shape)
        object.__setattr__(self, "bounds", g.bounds)
        check_choice("dynamics", self.dynamics, {"single_integrator", "dubins"})
        check_choice("sensor", self.sensor, {"disk", "gaussian"})
        check_choice("obs_type", self.obs_type, set(OBS_TYPES))
        pool = check_pair("ego_pool", self.ego_pool, low=1)
        for v in pool:
            check_number("ego_pool", v, low=1, integer=True)
        object.__setattr__(self, "ego_pool", tuple(int(v) for v in pool))
        check_number("max_speed", self.max_speed, low=0, low_open=True)
        check_number("max_turn_rate", self.max_turn_rate, low=0, low_open=True)
        check_number("footprint_radius", self.footprint_radius, low=0, low_open=True)
        check_number("C", self.C, low=0)
        check_number("R", self.R, low=0, low_open=True)
        check_number("Q", self.Q, low=0)
        check_number("q0", self.q0, low=0, high=1)
        check_number("heading", self.heading)
        check_number("horizon", self.horizon, low=0, low_open=True)
        check_number("dt", self.dt, low=0, low_open=True)
        check_number("trail_length", self.trail_length, low=0, integer=True)
        check_number("render_size", self.render_size, low=16, integer=True)
        if self.start != "random":
            (x_lo, x_hi), (y_lo, y_hi) = g.bounds
            s = check_pair("start", self.start)
            if not (x_lo <= s[0] <= x_hi and y_lo <= s[1] <= y_hi):
                raise ValueError(f"config key 'start' must lie inside bounds {g.bounds}, got {self.start!r}")
            object.__setattr__(self, "start", s)
        if not isinstance(self.target_kwargs, dict):
            raise ValueError(f"config key 'target_kwargs' must be a dict, got {self.target_kwargs!r}")
        if isinstance(self.target, str):
            check_choice("target", self.target, set(TARGETS))
        # Build the target once now so a bad array or bad generator kwargs fail at construction.
        try:
            make_target(self.target, g, np.random.default_rng(0), **self.target_kwargs)
        except TypeError as e:
            raise ValueError(f"config key 'target_kwargs' does not fit target {self.target!r}: {e}") from None
        if not isinstance(self.terminate_at_target, bool):
            raise ValueError(f"config key 'terminate_at_target' must be a bool, got {self.terminate_at_target!r}")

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


@dataclass
class CoverageState:
    """Batched env state: robot states ``x (B, n)``, maps ``(B, nx, ny)``, step counters ``(B,)``.

    numpy arrays, or torch tensors on one device for a model built with ``device=``; ``x`` and
    ``deficit`` are float64, the maps have the model's ``dtype``.
    """

    x: np.ndarray
    q: np.ndarray
    q_target: np.ndarray
    step: np.ndarray
    deficit: np.ndarray  #: mean clarity deficit of each map, cached for the reward

    def index(self, i):
        return CoverageState(*(getattr(self, f)[i] for f in ("x", "q", "q_target", "step", "deficit")))


class CoverageModel:
    """Pure functions of the coverage task for a config; every array has a leading batch axis ``B``.

    ``device=None`` (default): numpy arrays. ``device="cpu"``, ``"cuda"``, ... (or a ``torch.device``):
    torch tensors on that device, the same equations through the numpy/torch-agnostic core.
    ``dtype`` is the float type of the clarity and target maps (default float64; float32 halves the
    memory traffic of large batches); robot states and the cached deficit stay float64.
    """

    def __init__(self, config: CoverageConfig, device=None, dtype=None):
        self.config = config
        self.device, self.dtype = _backend_of(device, dtype)
        self._np_dtype = np.dtype(str(self.dtype).split(".")[-1])  #: numpy twin of ``dtype``
        self.grid = config.grid
        self.dynamics = config.make_dynamics()
        self.sensor = config.make_sensor()
        self.state_low, self.state_high = self._state_bounds()
        self._pos_low, self._pos_high = self.grid.low, self.grid.high
        self._obs_low = self.state_low.astype(np.float32)
        self._obs_high = self.state_high.astype(np.float32)
        if self.xp is not np:
            def t(a, dtype):
                return self.xp.as_tensor(a, dtype=dtype, device=self.device)

            f64, f32 = self.xp.float64, self.xp.float32
            self._u_high_t = t(self.dynamics.u_high, f64)
            self._pos_low_t, self._pos_high_t = t(self._pos_low, f64), t(self._pos_high, f64)
            self._obs_low_t, self._obs_high_t = t(self._obs_low, f32), t(self._obs_high, f32)

    @property
    def xp(self):
        """The array namespace of this model's states: ``numpy`` or ``torch``."""
        if self.device is None:
            return np
        import torch

        return torch

    def _state_bounds(self):
        lo, hi = self.grid.low, self.grid.high
        if self.config.dynamics == "dubins":
            return np.append(lo, -math.pi), np.append(hi, math.pi)
        return lo, hi

    # -- spaces ---------------------------------------------------------------------------------
    def action_space(self) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, (self.dynamics.control_dim,), np.float32)

    def observation_space(self) -> spaces.Space:
        return OBS_TYPES[self.config.obs_type].space(self)

    # -- core -----------------------------------------------------------------------------------
    def reset(self, rng: np.random.Generator, batch: int = 1) -> CoverageState:
        """``batch`` initial states, every random draw from ``rng``."""
        return self._on_backend(self._reset_numpy(rng, batch, self.config))

    def _reset_numpy(self, rng, batch, cfg) -> CoverageState:
        n = self.dynamics.state_dim
        x = np.zeros((batch, n))
        if cfg.start == "random":
            x[:, :2] = rng.uniform(self.grid.low, self.grid.high, size=(batch, 2))
        else:
            x[:, :2] = cfg.start
        if cfg.dynamics == "dubins":
            x[:, 2] = cfg.heading
        q_target = np.stack([make_target(cfg.target, self.grid, rng, **cfg.target_kwargs) for _ in range(batch)])
        q = np.full((batch, *self.grid.shape), float(cfg.q0))
        deficit = _mean_deficit(q, q_target)
        return CoverageState(x, q, q_target, np.zeros(batch, dtype=np.int64), deficit)

    def reset_many(self, rngs, configs=None) -> CoverageState:
        """One initial state per generator in ``rngs``; row ``i`` equals ``reset(rngs[i], 1)``.

        ``rngs`` is any sequence of generators; ``rngs[i]`` is only read for rows that draw (a random
        start or target), so a lazy sequence never builds the others.

        ``configs`` (optional, one per row) are configs that differ from :attr:`config` only in
        :data:`RESET_KEYS` (start, heading, target map, q0). Only random starts and random targets
        are drawn row by row (each from its row's generator, start first, as in :meth:`reset`); targets
        that need no generator (named ``strips``/``uniform``, or arrays) are built once per config.
        """
        B = len(rngs)
        configs = [self.config] * B if configs is None else list(configs)
        if len(configs) != B:
            raise ValueError(f"reset_many needs one config per generator, got {len(configs)} for {B}")
        groups: dict[int, tuple[CoverageConfig, list[int]]] = {}
        for i, cfg in enumerate(configs):
            groups.setdefault(id(cfg), (cfg, []))[1].append(i)
        x = np.zeros((B, self.dynamics.state_dim))
        shape = (B, *self.grid.shape)
        if self.device is None:
            q, q_target = np.empty(shape, self._np_dtype), np.empty(shape, self._np_dtype)
        else:  # built on the device: only random targets cross from the host
            q = self.xp.empty(shape, dtype=self.dtype, device=self.device)
            q_target = self.xp.empty(shape, dtype=self.dtype, device=self.device)
        for cfg, rows in groups.values():
            if cfg is not self.config and _differs_outside_reset_keys(cfg, self.config):
                raise ValueError(f"reset_many configs may differ only in {sorted(RESET_KEYS)}")
            if cfg.start == "random":
                for i in rows:
                    x[i, :2] = rngs[i].uniform(self.grid.low, self.grid.high, size=(1, 2))[0]
            else:
                x[rows, :2] = cfg.start
            if cfg.dynamics == "dubins":
                x[rows, 2] = cfg.heading
            if isinstance(cfg.target, str) and cfg.target not in _RNG_FREE_TARGETS:
                target = np.stack([make_target(cfg.target, self.grid, rngs[i], **cfg.target_kwargs) for i in rows])
            else:
                target = make_target(cfg.target, self.grid, None, **cfg.target_kwargs)
            at = np.asarray(rows) if self.device is None else self.xp.as_tensor(rows, device=self.device)
            q_target[at] = target if self.device is None else self.xp.as_tensor(target, dtype=self.dtype, device=self.device)
            q[at] = float(cfg.q0)
        steps = np.zeros(B, dtype=np.int64)
        if self.device is not None:
            x = self.xp.as_tensor(x, device=self.device)
            steps = self.xp.as_tensor(steps, device=self.device)
        deficit = _mean_deficit(q, q_target)
        return CoverageState(x, q, q_target, steps, deficit if self.device is None else deficit.double())

    def _on_backend(self, state: CoverageState) -> CoverageState:
        """A float64 numpy state (from :meth:`reset`) moved to this model's backend and map dtype."""
        if self.device is None:
            if state.q.dtype == self.dtype and state.q_target.dtype == self.dtype:
                return state
            q, qt = state.q.astype(self.dtype), state.q_target.astype(self.dtype)
            return CoverageState(state.x, q, qt, state.step, _mean_deficit(q, qt).astype(np.float64))
        torch, dev = self.xp, self.device
        q = torch.as_tensor(state.q, device=dev).to(self.dtype)
        qt = torch.as_tensor(state.q_target, device=dev).to(self.dtype)
        return CoverageState(
            torch.as_tensor(state.x, dtype=torch.float64, device=dev),
            q,
            qt,
            torch.as_tensor(state.step, device=dev),
            _mean_deficit(q, qt).double(),
        )

    def control(self, action: np.ndarray) -> np.ndarray:
        """Normalised action in ``[-1, 1]^m`` (clipped) to physical control.

        Single integrator: velocity ``max_speed * a``, then limited to speed ``max_speed``. Dubins: turn
        rate ``max_turn_rate * a``.
        """
        if self.device is not None:
            a = self.xp.as_tensor(action, dtype=self.xp.float64, device=self.device).clamp(-1.0, 1.0)
            return self.dynamics.clip_control(a * self._u_high_t)
        a = np.minimum(np.maximum(action, -1.0), 1.0)  # np.clip is slow on tiny arrays
        return self.dynamics.clip_control(a * self.dynamics.u_high)

    def step(self, state: CoverageState, action: np.ndarray):
        """Advance every env by one ``dt``; returns ``(state, reward, terminated, truncated, metrics)``.

        Reward (eq. clarity_dynamics, summed over cells): ``D_t - D_{t+1}`` with the mean clarity deficit
        ``D = mean_p max(q_T(p) - q(p), 0)``. The sensor samples at the start of the step and its
        information rate is held for ``dt`` (exact clarity step); the robot's position is then kept
        inside the domain.
        """
        cfg = self.config
        x = state.x
        q = update_clarity_map(state.q, cfg.Q, x, self.sensor, self.grid, cfg.dt)
        x = self.dynamics.step(x, self.control(action), cfg.dt)
        step = state.step + 1
        if self.device is None:
            x[:, :2] = np.minimum(np.maximum(x[:, :2], self._pos_low), self._pos_high)
            t = step * cfg.dt
        else:
            x[:, :2] = x[:, :2].clamp(self._pos_low_t, self._pos_high_t)
            t = step.double() * cfg.dt
        metrics = coverage_metrics(q, state.q_target, t)
        deficit = metrics["mean_deficit"]
        reward = state.deficit - deficit
        if cfg.terminate_at_target:
            terminated = metrics["fraction_at_target"] >= 1.0
        else:
            terminated = step < 0  # all False, in the state's namespace
        truncated = step >= cfg.n_steps
        return CoverageState(x, q, state.q_target, step, deficit), reward, terminated, truncated, metrics

    def observe(self, state: CoverageState) -> dict:
        return OBS_TYPES[self.config.obs_type].observe(self, state)

    def metrics(self, state: CoverageState) -> dict:
        return coverage_metrics(state.q, state.q_target, self._time(state.step))

    def _time(self, step):
        """Elapsed time ``step * dt`` (float64)."""
        return step * self.config.dt if self.device is None else step.double() * self.config.dt


def coverage_metrics(q, q_target, t) -> dict:
    """Per-env metrics of maps ``(B, nx, ny)``: ``mean_deficit`` (mean of ``max(q_T - q, 0)``),
    ``mean_error`` (mean of ``q - q_T``), ``fraction_at_target`` (share of cells with ``q >= q_T``), ``t``.

    One fused pass over the flattened maps (the env's hot path); agrees with
    :func:`clarity_gym.grid.mean_deficit`, :func:`~clarity_gym.grid.mean_error` and
    :func:`~clarity_gym.grid.fraction_at_target`. numpy arrays or torch tensors; the metrics are float64
    whatever the maps' dtype.
    """
    B = q.shape[0]
    d = (q_target - q).reshape(B, -1)
    n = d.shape[1]
    if type(d).__module__.startswith("torch"):  # in place on the temporary d; torch sums bools slowly
        error = d.sum(1).double() / -n
        deficit = d.clamp_(min=0.0).sum(1).double() / n
        below = d.sign_().sum(1).double()  # count of d > 0 (exact: integers in float)
        return {"mean_deficit": deficit, "mean_error": error, "fraction_at_target": 1.0 - below / n, "t": t}
    below = (d > 0).sum(1)
    error = d.sum(1) / -n
    deficit = np.maximum(d, 0.0, out=d).sum(1) / n  # d is a temporary: clamp it in place
    if d.dtype != np.float64:
        error, deficit = error.astype(np.float64), deficit.astype(np.float64)
    return {"mean_deficit": deficit, "mean_error": error, "fraction_at_target": 1.0 - below / n, "t": t}


def _mean_deficit(q, q_target):
    return coverage_metrics(q, q_target, None)["mean_deficit"]


#: Target generators that never draw from the random generator (built once per config by reset_many).
_RNG_FREE_TARGETS = frozenset({"strips", "uniform"})


def _differs_outside_reset_keys(a: CoverageConfig, b: CoverageConfig) -> bool:
    from dataclasses import fields

    return any(getattr(a, f.name) != getattr(b, f.name) for f in fields(a) if f.name not in RESET_KEYS)


def _backend_of(device, dtype):
    """``(device, dtype)``: numpy (device None) or a torch device, and the validated map dtype."""
    if device is None:
        dt = np.dtype(np.float64 if dtype is None else dtype if not hasattr(dtype, "is_floating_point") else str(dtype).split(".")[-1])
        if dt not in (np.float32, np.float64):
            raise ValueError(f"dtype must be float32 or float64, got {dtype!r}")
        return None, dt
    import torch

    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as e:
        raise ValueError(f"device must be None or a torch device, got {device!r}: {e}") from None
    name = "float64" if dtype is None else str(np.dtype(dtype)) if not isinstance(dtype, torch.dtype) else str(dtype).split(".")[-1]
    if name not in ("float32", "float64"):
        raise ValueError(f"dtype must be float32 or float64, got {dtype!r}")
    return dev, getattr(torch, name)


# ------------------------------------------------------------------------------- observation types
class DictObservation:
    """``{"state": robot state, "clarity": q map, "target": q_T map}``, float32.

    The maps are flattened to vectors of ``nx * ny`` (C order of ``[ix, iy]``) so that every SB3 policy
    and checker accepts them; :func:`obs_maps` reshapes them back to ``(..., nx, ny)``.
    """

    @staticmethod
    def space(model: CoverageModel) -> spaces.Dict:
        shape = (model.grid.shape[0] * model.grid.shape[1],)
        return spaces.Dict(
            {
                "state": spaces.Box(model.state_low.astype(np.float32), model.state_high.astype(np.float32), dtype=np.float32),
                "clarity": spaces.Box(0.0, 1.0, shape, np.float32),
                "target": spaces.Box(0.0, 1.0, shape, np.float32),
            }
        )

    @staticmethod
    def observe(model: CoverageModel, state: CoverageState) -> dict:
        B = len(state.x)
        if model.device is not None:
            f32 = model.xp.float32
            return {
                "state": state.x.to(f32).clamp_(model._obs_low_t, model._obs_high_t),
                "clarity": state.q.reshape(B, -1).to(f32, copy=True),
                "target": state.q_target.reshape(B, -1).to(f32, copy=True),
            }
        x = state.x.astype(np.float32)
        # float32 rounding of an in-range float64 can step outside the float32 bounds: clip to them.
        np.minimum(np.maximum(x, model._obs_low, out=x), model._obs_high, out=x)
        return {
            "state": x,
            "clarity": state.q.reshape(B, -1).astype(np.float32),
            "target": state.q_target.reshape(B, -1).astype(np.float32),
        }


def obs_maps(observation: dict, grid_shape) -> tuple[np.ndarray, np.ndarray]:
    """``(q, q_T)`` maps of shape ``(..., nx, ny)`` from a (possibly batched) dict observation."""
    q = np.asarray(observation["clarity"])
    t = np.asarray(observation["target"])
    return q.reshape(*q.shape[:-1], *grid_shape), t.reshape(*t.shape[:-1], *grid_shape)


#: Observation types by name (``obs_type`` config key). Each has ``space(model)`` and ``observe(model, state)``
#: returning batched arrays.
OBS_TYPES: dict[str, Any] = {"dict": DictObservation}

from .coverage_obs import EgoObservation  # noqa: E402  (needs the classes above)

OBS_TYPES["ego"] = EgoObservation


class ClarityCoverageEnv(ModelEnv):
    """Cover a region to a target clarity with a mobile sensor (Agrawal & Panagou, Fig. 2).

    ## Description
    A robot (single integrator at up to ``max_speed`` = 0.5 m/s, or a Dubins boat) carries a disk sensor
    (radius 0.1 m, ``C = 1``, ``R = 0.5``) over the unit square split into 50 x 50 cells. Each cell holds an
    independent scalar whose clarity obeys ``dq/dt = gamma (1 - q)^2 - Q q^2`` with ``gamma = C^2 / R`` inside
    the footprint and 0 outside (eq. clarity_dynamics), integrated exactly. Cells start at ``q0 = 0.1`` and
    have target clarities ``q_T`` (default: 0.8 / 0.5 / 0.2 in vertical strips split at x = 0.3, 0.7).

    ## Action space
    ``Box(-1, 1, (2,), float32)``: velocity as a fraction of ``max_speed``; the commanded speed is limited
    to ``max_speed``. Out-of-box actions are clipped; NaN or inf raise ``ValueError``. Dubins:
    ``Box(-1, 1, (1,))``, the turn rate as a fraction of ``max_turn_rate``.

    ## Observation space (``obs_type="dict"``), float32
    | key       | space                                   | meaning                           |
    |-----------|-----------------------------------------|-----------------------------------|
    | `state`   | `Box(grid low, grid high, (2,))` (Dubins: `(3,)`, heading in [-pi, pi]) | robot state |
    | `clarity` | `Box(0, 1, (nx * ny,))`                 | current clarity q, the [ix, iy] map flattened (C order) |
    | `target`  | `Box(0, 1, (nx * ny,))`                 | target clarity q_T, flattened likewise |

    Maps are flat so SB3's policies and ``check_env`` take them as they are; ``obs_maps(obs, grid_shape)``
    reshapes them to ``(nx, ny)``.

    ``obs_type="ego"`` (for learning): the deficit in a window around the robot, the deficit and target
    maps pooled to ``ego_pool`` blocks (16 x 16) and the scaled position; see :mod:`clarity_gym.envs.coverage_obs`.

    ## Reward
    The per-step decrease of the mean clarity deficit ``D = mean_p max(q_T(p) - q(p), 0)``; an episode's
    return is ``D_0 - D_T``. ``info["rewards"]`` holds the terms; ``info`` also has ``mean_deficit``,
    ``mean_error`` (``mean(q - q_T)``, the paper's Fig. 2d), ``fraction_at_target`` and ``t``.

    ## Episode end
    Terminates when every cell meets its target (``terminate_at_target``); truncates after
    ``round(horizon / dt)`` steps (50 s at 0.1 s).

    ## Arguments
    ``gym.make("ClarityCoverage-v0", render_mode=None, **config)`` with any field of
    :class:`CoverageConfig`; ``reset(options={...})`` changes fields from that reset on (except
    ``grid_shape``, ``bounds``, ``dynamics``, ``obs_type``, which fix the spaces). Unknown keys and invalid
    values raise ``ValueError`` naming them.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 30}
    env_id = "ClarityCoverage-v0"
    config_cls = CoverageConfig
    model_cls = CoverageModel
    space_keys = SPACE_KEYS

    def _info(self, metrics, reward, terminated):
        info = row_info(metrics)
        info["rewards"] = {"deficit_decrease": reward}
        return info

    def _make_viewer(self):
        from .rendering import CoverageViewer

        return CoverageViewer(self.config.render_size, self.render_mode, self.metadata["render_fps"])

    def _draw(self, viewer, state, trail):
        return viewer.draw(self.model.grid, state.q, state.q_target, state.x, self.config.footprint_radius, trail)
