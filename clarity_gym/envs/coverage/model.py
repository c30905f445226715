"""The coverage task's functional core, one robot or a team: :class:`CoverageModel` (``reset`` / ``step`` /
``observe`` over a leading batch axis and a robot axis), shared by the single-robot and team envs, their
native vector envs, the robot-rows vector env, the PettingZoo env and the baselines' set-up."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields

import numpy as np
from gymnasium import spaces

from ..._backend import OnDevice, to_numpy
from ...config import split_seed
from ...grid import update_clarity_map
from ..base import BatchState
from .battery import Battery, has_battery
from .config import RESET_KEYS, CoverageConfig
from .field import FieldPart, rmse
from .generator import make_decay, make_target
from .observations import (EGO_TYPES, OBS_TYPES, DictObservation, _extra_maps, concat_observation_space, flat_type,
                           observe_robots, robot_flat_layout, robot_observation_space)
from .robots import Robots, Sensing, robot_names

__all__ = ["CoverageModel", "CoverageState", "config_groups", "coverage_metrics", "reset_targets"]


@dataclass
class CoverageState(BatchState):
    """Batched env state: robot states ``x (B, N, n)`` (``N`` robots, one for the single-robot ids), maps
    ``(B, nx, ny)`` (``sharing="range"``: one per robot, ``q (B, N, nx, ny)``), step counters ``(B,)``.

    numpy arrays, or torch tensors on one device for a model built with ``device=``; ``x`` and
    ``deficit`` are float64, the maps have the model's ``dtype``.
    """

    x: np.ndarray
    q: np.ndarray
    q_target: np.ndarray
    step: np.ndarray
    deficit: np.ndarray  #: mean clarity deficit of each env's (team's) map, cached for the reward
    collisions: np.ndarray | None = None  #: robot pairs that came too close so far ``(B,)``, with ``ROBOT_INFO``
    Q: np.ndarray | None = None  #: per-env decay maps ``(B, nx, ny)`` when ``Q`` is a generator, else None
    m: np.ndarray | None = None  #: the true field ``(B, nx, ny)`` (the maps' dtype), with a ``field``
    mu: np.ndarray | None = None  #: the filter's estimate of it ``(B, nx, ny)`` (the maps' dtype)
    t0: np.ndarray | None = None  #: the episode's start time in the field's record ``(B,)`` (``"data"``)
    m_scale: np.ndarray | None = None  #: the field's standard deviation per env ``(B,)``
    S: np.ndarray | None = None  #: the joint covariance ``(B, n, n)`` of ``correlation="gp"``
    streams: np.ndarray | None = None  #: each env's noise stream for the truth (``field.noise``), with a ``field``
    soc: np.ndarray | None = None  #: every robot's state of charge ``(B, N)`` float64, with a battery
    time_charging: np.ndarray | None = None  #: every robot's seconds at a station so far ``(B, N)``, with a battery
    time_waiting: np.ndarray | None = None  #: every robot's seconds queued at a station so far ``(B, N)``, with a battery
    arrival: np.ndarray | None = None  #: the step each robot's stay at a station began ``(B, N)`` (-1: away), with a battery


class CoverageModel(OnDevice):
    """Pure functions of the coverage task for a config, one robot or a team; every array has a leading
    batch axis ``B`` and robot states a robot axis ``N`` (``config.n_robots``).

    Its parts: the robots (:class:`~clarity_gym.envs.coverage.robots.Robots`: per-robot dynamics, control
    limits, separation), their sensing (:class:`~clarity_gym.envs.coverage.robots.Sensing`: one robot's
    window, fused rates, range-limited sharing), the field (:class:`~clarity_gym.envs.coverage.field.FieldPart`)
    and, for a config with the battery keys, the battery (:class:`~clarity_gym.envs.coverage.battery.Battery`).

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
        self.n_robots = N = config.n_robots
        self.robots = Robots(self)
        self.sensing = Sensing(self)
        self.state_dim, self.control_dim = self.robots.state_dim, self.robots.control_dim
        self.state_low, self.state_high = self._state_bounds()
        self._pos_low, self._pos_high = self.grid.low, self.grid.high
        self._cells = self.grid.shape[0] * self.grid.shape[1]
        self.field = None if config.field is None else FieldPart(self)
        self.battery = Battery(self) if has_battery(config) else None
        #: The config's decay: a float, a (1, nx, ny) map on the model's backend, or None (drawn per episode).
        self._Q = None
        if isinstance(config.Q, np.ndarray):
            self._Q = config.Q[None] if self.device is None else self.xp.as_tensor(config.Q[None], dtype=self.dtype, device=self.device)
        elif not isinstance(config.Q, str):
            self._Q = float(config.Q)
        self._obs_low = np.tile(self.state_low.astype(np.float32), N)
        self._obs_high = np.tile(self.state_high.astype(np.float32), N)
        if self.xp is not np:
            def t(a, dtype):
                return self.xp.as_tensor(a, dtype=dtype, device=self.device)

            f32 = self.xp.float32
            self._obs_low_t, self._obs_high_t = t(self._obs_low, f32), t(self._obs_high, f32)
        self._ego_model = None

    @property
    def dynamics(self):
        """The robots' dynamics (of robot 0's group: all of them for one robot or a homogeneous team)."""
        return self.robots.groups[0][0]

    @property
    def sensor(self):
        """Robot 0's sensor (every robot's in a homogeneous team)."""
        return self.robots.groups[0][1]

    @property
    def ego_model(self):
        """The model whose ego layout every robot's ego view uses: this one for one robot, else that of
        robot 0 with the team's widest footprint."""
        if self._ego_model is None:
            cfg = self.config
            if cfg.n_robots == 1 and not cfg.ROBOT_INFO and cfg.obs_type in EGO_TYPES:
                self._ego_model = self
            else:
                radius = max(cfg.robot_values("footprint_radius"))
                ego = dataclasses.replace(cfg.robot_groups()[0][0], obs_type="ego", footprint_radius=radius)
                self._ego_model = CoverageModel(ego, device=self.device, dtype=self.dtype)
        return self._ego_model

    def _state_bounds(self):
        lo, hi = self.grid.low, self.grid.high
        if self.config.dynamics == "dubins":
            return np.append(lo, -math.pi), np.append(hi, math.pi)
        return lo, hi

    # -- spaces ---------------------------------------------------------------------------------
    def action_space(self) -> spaces.Box:
        """One robot: ``Box(-1, 1, (m,))``; a team (``ROBOT_INFO``): ``Box(-1, 1, (N, m))``."""
        shape = (self.n_robots, self.control_dim) if self.config.ROBOT_INFO else (self.control_dim,)
        return spaces.Box(-1.0, 1.0, shape, np.float32)

    def robot_action_space(self) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, (self.control_dim,), np.float32)

    def observation_space(self) -> spaces.Space:
        return OBS_TYPES[self.config.obs_type].space(self)

    def flat_layout(self) -> list[tuple[str, slice]]:
        """``[(key, slice)]`` of the flat observation with this ``obs_type``'s content (``"flat"`` for
        ``"dict"``, ``"ego_flat"`` for ``"ego"``): where each key lies in the ``Box`` vector."""
        return OBS_TYPES[flat_type(self.config.obs_type)].layout(self)

    # -- core -----------------------------------------------------------------------------------
    def reset(self, rng: np.random.Generator, batch: int = 1) -> CoverageState:
        """``batch`` initial states, every random draw from ``rng`` (all rows' starts, then their targets,
        decay maps and truths)."""
        return self.reset_many([rng] * batch)

    def reset_many(self, rngs, configs=None) -> CoverageState:
        """One initial state per generator in ``rngs``; row ``i`` equals ``reset(rngs[i], 1)``.

        ``rngs`` is any sequence of generators; ``rngs[i]`` is only read for rows that draw (a random
        start or target), so a lazy sequence never builds the others.

        ``configs`` (optional, one per row) are configs that differ from :attr:`config` only in
        :data:`RESET_KEYS` (start, heading, target map, q0). Each row draws, from its generator, a random
        start's ``(N, 2)`` positions, a random target, a drawn decay map, the field's truth and noise
        stream, in that order; with a ``split``, all of them from a generator seeded by an episode seed
        of the split's range (:func:`clarity_gym.config.split_seed`). Targets that need no generator
        (named ``strips``/``uniform``, or arrays) are built once per config.
        """
        B, N = len(rngs), self.n_robots
        configs = [self.config] * B if configs is None else list(configs)
        if len(configs) != B:
            raise ValueError(f"reset_many needs one config per generator, got {len(configs)} for {B}")
        if any(cfg.split is not None for cfg in configs):  # a split row draws its instance from an episode seed
            rngs = [np.random.default_rng(int(split_seed(rngs[i], c.split)[0])) if c.split else rngs[i] for i, c in enumerate(configs)]
        x = np.zeros((B, N, self.state_dim))
        shape = (B, *self.grid.shape)
        maps = (B, N, *self.grid.shape) if self.sensing.mode == "range" else shape
        if self.device is None:
            q, q_target = np.empty(maps, self._np_dtype), np.empty(shape, self._np_dtype)
        else:  # built on the device: only random targets cross from the host
            q = self.xp.empty(maps, dtype=self.dtype, device=self.device)
            q_target = self.xp.empty(shape, dtype=self.dtype, device=self.device)
        cfg0 = self.config
        Q = np.empty(shape) if isinstance(cfg0.Q, str) else None
        field = self.field is not None
        fd = self._np_dtype  # the truth and estimate in the maps' dtype
        m, mu, t0, scale = (np.empty(shape, fd), np.empty(shape, fd), np.zeros(B), np.zeros(B)) if field else (None,) * 4
        streams = self.field.empty_streams(B) if field else None
        S = self.field.empty_covariance(B) if field and cfg0.correlation else None
        for cfg, rows in config_groups(configs, self.config):
            starts = cfg.robot_starts
            if starts == "random":
                for i in rows:
                    x[i, :, :2] = rngs[i].uniform(self.grid.low, self.grid.high, size=(N, 2))
            else:
                x[rows, :, :2] = np.asarray(starts)
            if cfg.dynamics == "dubins":
                x[rows, :, 2] = cfg.heading
            target = reset_targets(cfg, self.grid, rngs, rows)
            at = np.asarray(rows) if self.device is None else self.xp.as_tensor(rows, device=self.device)
            q_target[at] = target if self.device is None else self.xp.as_tensor(target, dtype=self.dtype, device=self.device)
            q[at] = float(cfg.q0)
            if Q is not None:
                for i in rows:
                    Q[i] = make_decay(cfg.Q, self.grid, rngs[i], **cfg.Q_kwargs)
            if field:
                self.field.reset_rows(cfg, rngs, rows, m, mu, t0, scale, S, streams)
        steps = np.zeros(B, dtype=np.int64)
        if self.device is not None:
            x = self.xp.as_tensor(x, device=self.device)
            steps = self.xp.as_tensor(steps, device=self.device)
            if Q is not None:
                Q = self.xp.as_tensor(Q, dtype=self.dtype, device=self.device)
        collisions = self.robots.zeros(B) if cfg0.ROBOT_INFO else None
        deficit = _mean_deficit(self.sensing.team_map(q), q_target)
        deficit = deficit if self.device is None else deficit.double()
        if S is not None:
            clarity = self.field.filter.clarity(S)
            q[...] = clarity if self.device is None else self.xp.as_tensor(clarity, dtype=self.dtype, device=self.device)
        if field and self.device is not None:  # the field's arrays on the device, as every other part's
            m, mu, t0, scale, S, streams = self.field.on_device(dict(m=m, mu=mu, t0=t0, scale=scale, S=S, streams=streams)).values()
        battery = self.battery.reset(B) if self.battery is not None else (None,) * 4
        return CoverageState(x, q, q_target, steps, deficit, collisions, Q, m, mu, t0, scale, S, streams, *battery)

    def decay(self, state: CoverageState):
        """The decay ``Q`` of every cell: ``state.Q`` (drawn maps), the config's map (broadcast to the batch)
        or its number."""
        if getattr(state, "Q", None) is not None:
            return state.Q
        if isinstance(self._Q, float):
            return self._Q
        shape = (len(state.x), *self.grid.shape)
        return self._Q.expand(shape) if self.device is not None else np.broadcast_to(self._Q, shape)

    def control(self, action):
        """Normalised actions ``(B, *action_space.shape)`` (clipped to ``[-1, 1]``) to physical controls
        ``(B, N, m)``, robot by robot (:meth:`Robots.control`)."""
        return self.robots.control(action.reshape(len(action), self.n_robots, self.control_dim))

    def step(self, state: CoverageState, action: np.ndarray, rngs=None):
        """Advance every env by one ``dt``; returns ``(state, reward, terminated, truncated, metrics)``.

        Reward (eq. clarity_dynamics, summed over cells): ``D_t - D_{t+1}`` with the mean clarity deficit
        ``D = mean_p max(q_T(p) - q(p), 0)`` of the (team's) map. The robots sense at the start of the step
        and their information rates are held for ``dt`` (exact clarity step, fused over robots); they then
        move and are kept inside the domain. With ``ROBOT_INFO`` (a team) ``metrics["sensing_gain_robot_i"]``
        is the part of the deficit robot ``i``'s sensing removed this step (beyond pure decay;
        a cell seen by several robots is shared by their rates) and ``collisions`` the robot pairs closer
        than ``min_separation`` after the move. Without a ``field`` the step draws no noise (``rngs`` is
        not read); with one, env ``i``'s measurement noise comes from ``rngs[i]`` and ``metrics["rmse"]``
        is the estimate's error. With a battery (:mod:`~clarity_gym.envs.coverage.battery`) every robot's
        charge drains by ``(p_idle + p_move ||u||^2) dt / E_cap`` under its control ``u`` (plus the charge
        at a station); a depletion terminates the env's episode and subtracts ``depletion_penalty`` from its
        reward; ``metrics`` add ``soc``, ``depleted`` and ``time_charging``.
        """
        cfg = self.config
        Q = self.decay(state)
        sensed = self.sensing.sense(state, Q)
        q, changes = sensed.q, {}
        if self.field is not None:
            changes = self.field.step(state, sensed, Q, rngs)
            q = changes.pop("q")
        B = len(state.x)
        x = self.robots.move(state.x, action.reshape(B, self.n_robots, self.control_dim), cfg.dt)
        step = state.step + 1
        metrics = coverage_metrics(self.sensing.team_map(q), state.q_target, self._time(step))
        if self.field is not None and not cfg.ROBOT_INFO:
            metrics["rmse"] = rmse(changes["m"], changes["mu"])
        deficit = metrics["mean_deficit"]
        reward = state.deficit - deficit
        if cfg.terminate_at_target:
            terminated = metrics["fraction_at_target"] >= 1.0
        else:
            terminated = step < 0  # all False, in the state's namespace
        collisions = state.collisions
        if cfg.ROBOT_INFO:
            hits = self.robots.collisions(x)
            collisions = collisions + hits
            if cfg.min_separation is not None and cfg.terminate_on_collision:
                terminated = terminated | (hits > 0)
            metrics["collisions"] = hits
            metrics["collisions_total"] = collisions
            metrics.update({f"sensing_gain_{name}": sensed.gain[:, i] for i, name in enumerate(robot_names(self.n_robots))})
            if self.field is not None:
                metrics["rmse"] = rmse(changes["m"], changes["mu"])
        if self.battery is not None:  # drain and charge; a robot empty away from a station ends the episode
            battery, empty = self.battery.step(state, x, self.control(action))
            changes.update(battery)
            depleted = empty.any(1)
            terminated = terminated | depleted
            reward = reward - cfg.depletion_penalty * depleted
            metrics.update(self.battery.metrics(battery["soc"], battery["time_charging"], empty, battery["time_waiting"]))
        truncated = step >= cfg.n_steps
        new = dataclasses.replace(state, x=x, q=q, step=step, deficit=deficit, collisions=collisions, **changes)
        return new, reward, terminated, truncated, metrics

    def observe(self, state: CoverageState) -> dict:
        return OBS_TYPES[self.config.obs_type].observe(self, state)

    def metrics(self, state: CoverageState) -> dict:
        """The metrics of ``state`` as :meth:`step` reports them (per-step terms zero)."""
        out = coverage_metrics(self.sensing.team_map(state.q), state.q_target, self._time(state.step))
        if self.config.ROBOT_INFO:
            B = len(state.x)
            out["collisions"] = self.robots.zeros(B)
            out["collisions_total"] = state.collisions
            out.update({f"sensing_gain_{name}": self.robots.zeros(B, "float64") for name in robot_names(self.n_robots)})
        if state.m is not None:
            out["rmse"] = rmse(state.m, state.mu)
        if self.battery is not None:
            out.update(self.battery.metrics(state.soc, state.time_charging, self.battery.depleted(state.soc, state.x),
                                            state.time_waiting))
        return out

    def team_map(self, q):
        """The (team's) clarity map of ``q``: ``q`` itself, or with ``sharing="range"`` the robots' maximum."""
        return self.sensing.team_map(q)

    def links(self, x):
        """``(B, N, N)``: robots connected within ``comm_radius`` (:meth:`Robots.links`)."""
        return self.robots.links(x)

    # -- per-robot views (the PettingZoo env's and the robot-rows vector env's) --------------------
    def robot_observation_space(self) -> spaces.Space:
        return robot_observation_space(self)

    def robot_flat_layout(self) -> list[tuple[str, slice]]:
        """``[(key, slice)]`` of one robot's flat view (:func:`~clarity_gym.envs.coverage.observations.robot_flat_layout`)."""
        return robot_flat_layout(self)

    def observe_robots(self, state):
        return observe_robots(self, state)

    def concat_observation_space(self) -> spaces.Space:
        return concat_observation_space(self)

    def observe_concat(self, state):
        B = len(state.x)
        per = observe_robots(self, state)
        if isinstance(per, dict):
            return {k: v.reshape(B, -1) for k, v in per.items()}
        return per.reshape(B, -1)

    def extra_maps(self, state) -> dict:
        """The ``obs_keys`` maps of every env, ``{key: (B, nx * ny)}`` float32 (C order)."""
        B = len(state.x)
        return {k: np.broadcast_to(to_numpy(v), (B, *self.grid.shape)).reshape(B, -1).astype(np.float32)
                for k, v in _extra_maps(self, state).items()}

    def observe_dict(self, state) -> dict:
        """The joint ``dict`` observation (the baselines'), whatever ``obs_type`` says."""
        return DictObservation.observe(self, state)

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
    below = (d > 0).view(np.uint8).sum(1, dtype=np.int32)  # the count of d > 0 (cheaper than summing bools)
    error = d.sum(1) / -n
    deficit = np.maximum(d, d.dtype.type(0), out=d).sum(1) / n  # d is a temporary: clamp it in place (a zero of its dtype is the faster loop)
    if d.dtype != np.float64:
        error, deficit = error.astype(np.float64), deficit.astype(np.float64)
    return {"mean_deficit": deficit, "mean_error": error, "fraction_at_target": 1.0 - below / n, "t": t}


def _mean_deficit(q, q_target):
    return coverage_metrics(q, q_target, None)["mean_deficit"]


#: Target generators that never draw from the random generator (built once per config by reset_many).
_RNG_FREE_TARGETS = frozenset({"strips", "uniform"})


def config_groups(configs, base, reset_keys=RESET_KEYS) -> list[tuple]:
    """``[(config, rows), ...]``: the rows of a ``reset_many`` batch grouped by config object, in first-seen
    order. A config other than ``base`` may differ from it only in ``reset_keys`` (else ``ValueError``)."""
    groups: dict[int, tuple] = {}
    for i, cfg in enumerate(configs):
        groups.setdefault(id(cfg), (cfg, []))[1].append(i)
    for cfg, _ in groups.values():
        if cfg is not base and any(getattr(cfg, f.name) != getattr(base, f.name) for f in fields(cfg) if f.name not in reset_keys):
            raise ValueError(f"reset_many configs may differ only in {sorted(reset_keys)}")
    return list(groups.values())


def reset_targets(cfg, grid, rngs, rows) -> np.ndarray:
    """Target maps of the batch rows ``rows`` under ``cfg``: ``(len(rows), nx, ny)``, each drawn from its
    row's generator ``rngs[i]``; or one ``(nx, ny)`` map for every row when the target needs no draw
    (``strips``, ``uniform``, an array)."""
    if isinstance(cfg.target, str) and cfg.target not in _RNG_FREE_TARGETS:
        return np.stack([make_target(cfg.target, grid, rngs[i], **cfg.target_kwargs) for i in rows])
    return make_target(cfg.target, grid, None, **cfg.target_kwargs)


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
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {device!r}: this torch has no CUDA device (torch.cuda.is_available() is False); "
                         "use device='cpu', or None for numpy")
    name = "float64" if dtype is None else str(np.dtype(dtype)) if not isinstance(dtype, torch.dtype) else str(dtype).split(".")[-1]
    if name not in ("float32", "float64"):
        raise ValueError(f"dtype must be float32 or float64, got {dtype!r}")
    return dev, getattr(torch, name)
