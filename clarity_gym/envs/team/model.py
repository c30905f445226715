"""The team coverage task's functional core: :class:`TeamModel` (``reset`` / ``step`` / ``observe`` over a
leading batch axis of teams), shared by the single env, the native vector env, the robot-rows vector env
and the PettingZoo env.

Fusion. Robots' measurements are independent (their noises are), so in every cell the information rates
of the robots that see it add: ``gamma(p) = sum_i C_i(x_i, p)^2 / R_i`` in eq. clarity_dynamics, still one
exact clarity step per cell (:func:`clarity_gym.grid.fuse_clarity_map`).

Sharing. ``"global"``: one map, every robot's rate enters it. ``"range"``: each robot keeps its own map.
At the start of each step the robots within ``comm_radius`` of each other form groups (connected
components of the communication graph); a group first merges its maps cell by cell by the **maximum**
clarity, then every member's map takes one exact step with the group's summed rate (its members' fresh,
independent measurements, shared over the link). The maximum never over-counts: the merged clarity is one
that a member actually holds (for a scalar Gaussian it is covariance intersection's optimum, which is
consistent whatever the unknown correlation between the maps), whereas adding the maps' information would
count twice what they share from earlier merges. As the exact step is increasing in ``q`` and in
``gamma``, every robot's map stays at or below the global (centralised) map, which it equals when the team
stays connected. Robots out of range keep independent maps. The team's metrics and reward are those of
the cell-wise maximum over the robots' maps (what a station collecting them would hold by the same rule).

Decay. ``Q`` is a number, an ``(nx, ny)`` map or ``"hotspots"`` (a map drawn per episode at reset, after
the target, kept in :attr:`TeamState.Q`); every map of a team (each robot's, with ``"range"``) decays by
the team's ``Q(p)`` in eq. clarity_dynamics.

Field (``field=``, ``sharing="global"`` only). The shared map carries the coverage task's truth ``m`` and
per-cell Kalman estimate ``mu`` (:mod:`clarity_gym.envs.coverage.field`). Independent measurements with
information rates ``gamma_i`` are, for the estimate, one measurement of rate ``sum_i gamma_i``; so every
cell of the robots' sensing windows takes one measurement per step with the fused rate ``gamma(p)`` (eq.
clarity_dynamics), its information ``g`` from the exact split of the step
(:func:`~clarity_gym.field.kalman.split_parameters`), and the filter's variance stays ``1/q - 1``. The
noise is drawn from the team's generator, one normal per window cell in cell order (a cell of no
robot's footprint keeps its mean): one robot draws exactly what ``ClarityCoverage-v0`` draws.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
from gymnasium import spaces

from ..._backend import OnDevice
from ...clarity import clarity_decay
from ...config import split_seed
from ...grid import fuse_clarity_map, sensor_windows
from ..base import BatchState
from ..coverage.field import FieldPart, rmse
from ..coverage.generator import make_decay
from ..coverage.model import CoverageModel, config_groups, coverage_metrics, reset_targets
from ..coverage.observations import OBS_KEYS, EgoObservation
from .config import TeamConfig

__all__ = ["TeamModel", "TeamState", "robot_names"]


def robot_names(n: int) -> list[str]:
    """``["robot_0", ..., "robot_{n-1}"]``: the robots' names in infos and in the PettingZoo env."""
    return [f"robot_{i}" for i in range(n)]


@dataclass
class TeamState(BatchState):
    """Batched team state: robot states ``x (B, N, n)``, the map ``q (B, nx, ny)`` (``sharing="range"``:
    one per robot, ``(B, N, nx, ny)``), target ``(B, nx, ny)``, step counters, the team's mean deficit and
    collision count ``(B,)``; the optional parts as in
    :class:`~clarity_gym.envs.coverage.model.CoverageState`."""

    x: np.ndarray
    q: np.ndarray
    q_target: np.ndarray
    step: np.ndarray
    deficit: np.ndarray
    collisions: np.ndarray
    Q: np.ndarray | None = None  #: per-team decay maps ``(B, nx, ny)`` when ``Q`` is a generator, else None
    m: np.ndarray | None = None  #: the true field ``(B, nx, ny)`` (float64), with a ``field``
    mu: np.ndarray | None = None  #: the filter's estimate of it ``(B, nx, ny)`` (float64)
    t0: np.ndarray | None = None  #: the episode's start time in the field's record ``(B,)`` (``"data"``)
    m_scale: np.ndarray | None = None  #: the field's standard deviation per team ``(B,)``
    streams: np.ndarray | None = None  #: each team's noise stream for the truth, with a ``field``


class TeamModel(OnDevice):
    """Pure functions of the team task for a :class:`TeamConfig`; numpy, leading batch axis ``B`` (teams).

    Each robot is driven by its own coverage model (:meth:`TeamConfig.robot_config`): its dynamics, the
    action -> control map and its sensor; robots with equal settings are stepped together. ``dtype``: the
    maps' float type (float32 or float64, default float64); states and metrics are float64.
    """

    def __init__(self, config: TeamConfig, device=None, dtype=None):
        if device is not None:
            raise ValueError(f"the team task runs on numpy only: device must be None, got {device!r}")
        dt = np.dtype(np.float64 if dtype is None else str(dtype).split(".")[-1])
        if dt not in (np.float32, np.float64):
            raise ValueError(f"dtype must be float32 or float64, got {dtype!r}")
        self.config = config
        self.device, self.dtype = None, dt
        self.n_robots = N = config.n_robots
        self.groups = []
        for cfg, robots in config.robot_groups():
            idx = slice(robots[0], robots[-1] + 1) if robots == tuple(range(robots[0], robots[-1] + 1)) else np.array(robots)
            if cfg.field is not None:  # a robot's model only drives and senses: the team keeps the one field
                cfg = dataclasses.replace(cfg, field=None, field_kwargs={}, obs_keys=tuple(k for k in cfg.obs_keys if k != "estimate"))
            self.groups.append((CoverageModel(cfg, dtype=dt), idx, np.array(robots)))
        first = self.groups[0][0]
        self.grid = first.grid
        self.state_dim = first.dynamics.state_dim
        self.control_dim = first.dynamics.control_dim
        self.state_low, self.state_high = first.state_low, first.state_high
        self._pos_low, self._pos_high = self.grid.low, self.grid.high
        self._obs_low = np.tile(first._obs_low, N)
        self._obs_high = np.tile(first._obs_high, N)
        self._cells = self.grid.shape[0] * self.grid.shape[1]
        # Every robot's ego view has one layout: the window of the team's widest footprint.
        radius = max(config.robot_values("footprint_radius"))
        ego = dataclasses.replace(config.robot_config(0), obs_type="ego", footprint_radius=radius)
        self.ego_model = CoverageModel(ego, dtype=dt)
        self._Q = None if isinstance(config.Q, str) else config.Q  #: a number or an (nx, ny) map; None: drawn
        self.field = None if config.field is None else FieldPart(self)

    # -- spaces ---------------------------------------------------------------------------------
    def robot_action_space(self) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, (self.control_dim,), np.float32)

    def action_space(self) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, (self.n_robots, self.control_dim), np.float32)

    def robot_observation_space(self) -> spaces.Dict:
        """One robot's observation (the PettingZoo env's and the robot-rows vector env's)."""
        N = self.n_robots
        lo, hi = self.state_low.astype(np.float32), self.state_high.astype(np.float32)
        if self.config.obs_type == "ego":
            parts = dict(EgoObservation.space(self.ego_model).spaces)
            if N > 1:
                parts["others"] = spaces.Box(-2.0, 2.0, (2 * (N - 1),), np.float32)
            return spaces.Dict(parts)
        cells = (self._cells,)
        parts = {"state": spaces.Box(lo, hi, dtype=np.float32)}
        if N > 1:
            parts["others"] = spaces.Box(np.tile(lo, N - 1), np.tile(hi, N - 1), dtype=np.float32)
        parts["clarity"] = spaces.Box(0.0, 1.0, cells, np.float32)
        parts["target"] = spaces.Box(0.0, 1.0, cells, np.float32)
        parts.update({k: spaces.Box(*OBS_KEYS[k], cells, np.float32) for k in self.config.obs_keys})
        return spaces.Dict(parts)

    def observation_space(self) -> spaces.Dict:
        """The team's observation: ``"dict"``: the robot states, the map(s) and the target, flat;
        ``"ego"``: every robot's own observation, concatenated robot by robot."""
        N = self.n_robots
        if self.config.obs_type == "ego":
            return self.concat_observation_space()
        maps = N * self._cells if self.config.sharing == "range" else self._cells
        return spaces.Dict(
            {
                "state": spaces.Box(self._obs_low, self._obs_high, dtype=np.float32),
                "clarity": spaces.Box(0.0, 1.0, (maps,), np.float32),
                "target": spaces.Box(0.0, 1.0, (self._cells,), np.float32),
                **{k: spaces.Box(*OBS_KEYS[k], (self._cells,), np.float32) for k in self.config.obs_keys},
            }
        )

    # -- core -----------------------------------------------------------------------------------
    def reset(self, rng: np.random.Generator, batch: int = 1) -> TeamState:
        """``batch`` initial states, every random draw from ``rng``."""
        return self.reset_many([rng] * batch)

    def reset_many(self, rngs, configs=None) -> TeamState:
        """One initial state per generator; row ``i`` equals ``reset(rngs[i], 1)`` under ``configs[i]``
        (configs may differ from :attr:`config` only in the reset keys). Each row draws, from its
        generator, as the coverage task does (so one robot draws what ``ClarityCoverage-v0`` draws): a
        random start's ``(N, 2)`` positions, a random target, a drawn decay map, the field's truth and
        noise stream; with a ``split``, all of them from a generator seeded by an episode seed of the
        split's range (:func:`clarity_gym.config.split_seed`)."""
        B, N = len(rngs), self.n_robots
        configs = [self.config] * B if configs is None else list(configs)
        if len(configs) != B:
            raise ValueError(f"reset_many needs one config per generator, got {len(configs)} for {B}")
        if any(cfg.split is not None for cfg in configs):  # a split row draws its instance from an episode seed
            rngs = [np.random.default_rng(int(split_seed(rngs[i], c.split)[0])) if c.split else rngs[i] for i, c in enumerate(configs)]
        x = np.zeros((B, N, self.state_dim))
        shape = (B, *self.grid.shape)
        q_target = np.empty(shape, self.dtype)
        q0 = np.empty(B)
        Q = np.empty(shape) if isinstance(self.config.Q, str) else None
        field = self.field is not None
        m, mu, t0, scale = (np.empty(shape), np.empty(shape), np.zeros(B), np.zeros(B)) if field else (None,) * 4
        streams = self.field.empty_streams(B) if field else None
        for cfg, rows in config_groups(configs, self.config):
            starts = cfg.robot_starts
            if starts == "random":
                for i in rows:
                    x[i, :, :2] = rngs[i].uniform(self.grid.low, self.grid.high, size=(N, 2))
            else:
                x[rows, :, :2] = np.asarray(starts)
            if cfg.dynamics == "dubins":
                x[rows, :, 2] = cfg.heading
            q_target[rows] = reset_targets(cfg, self.grid, rngs, rows)
            q0[rows] = cfg.q0
            if Q is not None:
                for i in rows:
                    Q[i] = make_decay(cfg.Q, self.grid, rngs[i], **cfg.Q_kwargs)
            if field:
                self.field.reset_rows(cfg, rngs, rows, m, mu, t0, scale, None, streams)
        shape = (B, N, *self.grid.shape) if self.config.sharing == "range" else shape
        q = np.empty(shape, self.dtype)
        q[...] = q0.reshape(-1, *(1,) * (len(shape) - 1))
        deficit = coverage_metrics(self.team_map(q), q_target, None)["mean_deficit"]
        zeros = np.zeros(B, dtype=np.int64)
        return TeamState(x, q, q_target, zeros, deficit, zeros.copy(), Q, m, mu, t0, scale, streams)

    def decay(self, state: TeamState):
        """The decay ``Q`` of every cell of the teams' maps: ``state.Q`` (drawn maps ``(B, nx, ny)``), the
        config's map broadcast to the batch, or its number."""
        if getattr(state, "Q", None) is not None:
            return state.Q
        if isinstance(self._Q, np.ndarray):
            return np.broadcast_to(self._Q, (len(state.x), *self.grid.shape))
        return self._Q

    def control(self, action) -> np.ndarray:
        """Normalised joint action ``(B, N, m)`` to physical controls, robot by robot (each robot's
        coverage model: clip to ``[-1, 1]``, scale, limit its speed)."""
        u = np.empty(action.shape)
        for model, idx, _ in self.groups:
            u[:, idx] = model.control(action[:, idx])
        return u

    def step(self, state: TeamState, action: np.ndarray, rngs=None):
        """Advance every team by one ``dt``; returns ``(state, reward, terminated, truncated, metrics)``.

        The robots sense at the start of the step (rates held for ``dt``, fused exactly), then move;
        positions are kept inside the domain. Reward: ``D_t - D_{t+1}``, the decrease of the team's mean
        clarity deficit. ``metrics["sensing_gain"]["robot_i"]``: the part of the deficit robot ``i``'s
        sensing removed this step (beyond pure decay; a cell seen by several robots is shared by their
        rates); ``collisions``: robot pairs closer than ``min_separation`` after the move. Without a
        ``field`` the step draws no noise (``rngs`` is not read); with one, team ``i``'s measurement noise
        comes from ``rngs[i]`` (see the module) and ``metrics["rmse"]`` is the estimate's error.
        """
        cfg, N = self.config, self.n_robots
        x = state.x
        Q = self.decay(state)
        q, gain, cells = self._sense(state.q, state.q_target, x, Q)
        field = None
        if self.field is not None:
            if rngs is None:
                raise ValueError("a team with a field draws measurement noise: step(state, action, rngs) needs rngs")
            field = self.field.step_cells(state, q, *cells, Q, rngs)
        x_new = np.empty_like(x)
        for model, idx, _ in self.groups:
            xi = model.dynamics.step(x[:, idx], model.control(action[:, idx]), cfg.dt)
            xi[..., :2] = np.minimum(np.maximum(xi[..., :2], self._pos_low), self._pos_high)
            x_new[:, idx] = xi
        step = state.step + 1
        metrics = coverage_metrics(self.team_map(q), state.q_target, step * cfg.dt)
        deficit = metrics["mean_deficit"]
        reward = state.deficit - deficit
        hits = self._collisions(x_new)
        collisions = state.collisions + hits
        terminated = metrics["fraction_at_target"] >= 1.0 if cfg.terminate_at_target else np.zeros(len(x), bool)
        if cfg.min_separation is not None and cfg.terminate_on_collision:
            terminated = terminated | (hits > 0)
        truncated = step >= cfg.n_steps
        metrics["collisions"] = hits
        metrics["collisions_total"] = collisions
        metrics["sensing_gain"] = {name: gain[:, i] for i, name in enumerate(robot_names(N))}
        if field is None:
            new = TeamState(x_new, q, state.q_target, step, deficit, collisions, state.Q)
        else:
            metrics["rmse"] = rmse(field[0], field[1])
            new = TeamState(x_new, q, state.q_target, step, deficit, collisions, state.Q, field[0], field[1], state.t0, state.m_scale, field[4])
        return new, reward, terminated, truncated, metrics

    def metrics(self, state: TeamState) -> dict:
        """The metrics of ``state`` as :meth:`step` reports them (per-step terms zero)."""
        B = len(state.x)
        m = coverage_metrics(self.team_map(state.q), state.q_target, state.step * self.config.dt)
        m["collisions"] = np.zeros(B, dtype=np.int64)
        m["collisions_total"] = state.collisions
        m["sensing_gain"] = {name: np.zeros(B) for name in robot_names(self.n_robots)}
        if state.m is not None:
            m["rmse"] = rmse(state.m, state.mu)
        return m

    def team_map(self, q):
        """The team's clarity map: ``q`` itself, or (``sharing="range"``) the robots' cell-wise maximum."""
        return q.max(axis=1) if self.config.sharing == "range" else q

    # -- sensing --------------------------------------------------------------------------------
    def links(self, x) -> np.ndarray:
        """``(B, N, N)`` bools: robots ``i`` and ``j`` share a group (connected within ``comm_radius``)."""
        N = self.n_robots
        d = x[:, :, None, :2] - x[:, None, :, :2]
        A = (d * d).sum(-1) <= self.config.comm_radius**2
        for _ in range(max(0, math.ceil(math.log2(N)))):  # transitive closure: paths of length <= 2^k
            A = np.matmul(A.astype(np.float32), A.astype(np.float32)) > 0
        return A

    def _sense(self, q, q_target, x, Q):
        """One exact, fused clarity step of the map(s) from the robots at ``x`` with the teams' decay ``Q``
        (a number or ``(B, nx, ny)``); ``(B, N)`` gains; and, with a field, the measured cells
        ``(rows, idx, gamma)`` of :meth:`FieldPart.step_cells` (else None)."""
        cfg, N = self.config, self.n_robots
        B = len(x)
        sensing, bins = [], []  # per group: its sensing entry; its robots' gain bins (and, "range", own maps)
        maps_Q = Q  # the decay of every map: a number, or the team's map (repeated per robot for "range")
        if np.ndim(Q):
            Q = np.ascontiguousarray(Q)
            maps_Q = np.repeat(Q, N, axis=0) if cfg.sharing == "range" else Q
        if cfg.sharing == "range":
            A = self.links(x)
            q = _merge_by_max(q, A)
            maps = q.reshape(B * N, *self.grid.shape)
            b, i, j = np.nonzero(A)  # robot j measures robot i's map
            for model, _, robots in self.groups:
                sel = np.flatnonzero(np.isin(j, robots))
                b_, i_, j_ = b[sel], i[sel], j[sel]
                sensing.append((x[b_, j_], model.sensor, b_ * N + i_))
                mine = i_ == j_  # a robot's gain is counted on its own map, the same cells as the team's
                bins.append((b_ * N + j_, mine, (b_ * (N - 1) + i_) * self._cells))
        else:
            maps = q
            for (model, idx, _), (rows, bn) in zip(self.groups, self._global_rows(B)):
                sensing.append((x[:, idx].reshape(-1, self.state_dim), model.sensor, rows))
                bins.append((bn, None, None))
        out, seen = fuse_clarity_map(maps, maps_Q, sensing, self.grid, cfg.dt, return_seen=True)
        cells = None if self.field is None else self._measured_cells(sensing, seen)
        gain = np.zeros(B * N)
        flat_q, flat_out, flat_t = maps.reshape(-1), out.reshape(-1), q_target.reshape(-1)
        flat_Q = Q.reshape(-1) if np.ndim(Q) else None
        for (k, idx, g, total), (bn, mine, off) in zip(seen, bins):
            if mine is None:
                at = idx  # the same cell of the team's target and decay
            else:
                keep = np.flatnonzero(mine[k])
                k, idx, g, total = k[keep], idx[keep], g[keep], total[keep]
                at = idx - off[k]
            # before - after: the deficit the step removed beyond the decay; the robot's share of the cell's
            # rate of it (total >= g > 0)
            qt = flat_t[at]
            before = _sub_clip(qt, clarity_decay(flat_q[idx], Q if flat_Q is None else flat_Q[at], cfg.dt))
            after = _sub_clip(qt, flat_out[idx])
            share = g / total
            share *= before - after if before.dtype != after.dtype else np.subtract(before, after, out=before)
            gain += np.bincount(bn[k], weights=share, minlength=B * N)
        gain /= self._cells
        return out.reshape(q.shape), gain.reshape(B, N), cells

    def _global_rows(self, B):
        """Per group, for ``B`` teams sharing one map each: every robot's map (team) and gain bin
        ``team * N + robot``, robots in team then group order (kept per ``B``, read-only)."""
        cache = self.__dict__.setdefault("_rows_cache", {})
        if B not in cache:
            if len(cache) >= 8:
                cache.clear()
            out = []
            for _, _, robots in self.groups:
                rows = np.repeat(np.arange(B), len(robots))
                bn = rows * self.n_robots + np.tile(robots, B)
                rows.setflags(write=False)
                bn.setflags(write=False)
                out.append((rows, bn))
            cache[B] = out
        return cache[B]

    def _measured_cells(self, sensing, seen):
        """``(rows, idx, gamma)``: every cell of the robots' sensing windows on the shared maps, once, in
        row then cell order (team, flat cell index ``ix * ny + iy``), with its fused rate (0 where no
        footprint reaches). One robot's cells are its window in the order ``update_clarity_map`` reads it."""
        nx, ny = self.grid.shape
        windows = []
        for xk, sensor, rows in sensing:
            if len(xk):
                r, c, _ = sensor_windows(self.grid, sensor.reach, xk[:, :2])
                windows.append(((rows[:, None, None] * nx + r[:, :, None]) * ny + c[:, None, :]).ravel())
        flat = np.unique(np.concatenate(windows))
        gamma = np.zeros(len(flat))
        for _, idx, _, total in seen:  # every seen cell lies in its robot's window
            gamma[np.searchsorted(flat, idx)] = total
        return flat // self._cells, flat % self._cells, gamma

    def _collisions(self, x) -> np.ndarray:
        """Per team, the robot pairs closer than ``min_separation`` (0 without a separation)."""
        s = self.config.min_separation
        B, N = x.shape[:2]
        if s is None or N < 2:
            return np.zeros(B, dtype=np.int64)
        d = x[:, :, None, :2] - x[:, None, :, :2]
        close = (d * d).sum(-1) < s * s
        return np.triu(close, 1).sum((1, 2)).astype(np.int64)

    # -- observations ---------------------------------------------------------------------------
    def observe_robots(self, state) -> dict:
        """Every robot's own observation, arrays ``(B, N, ...)`` float32 (see :meth:`robot_observation_space`).

        ``"ego"``: the coverage task's ego view (:class:`~clarity_gym.envs.coverage.observations.EgoObservation`)
        of the robot on the map it holds, and ``others``: the other robots' positions relative to it
        (``2 (p_j - p_i) / (high - low)``), nearest first. ``"dict"``: its state, the others' states (in
        robot order), the map it holds and the target. With ``obs_keys``, the team's ``decay`` and
        ``estimate`` maps (the same for every robot): ``"dict"`` flat, ``"ego"`` pooled (``global_decay``,
        ``global_estimate``).
        """
        B, N, n = state.x.shape
        x = np.asarray(state.x)
        maps = state.q if self.config.sharing == "range" else np.broadcast_to(state.q[:, None], (B, N, *self.grid.shape))
        if self.config.obs_type == "ego":

            def per_robot(a):  # a team's map (B, nx, ny) as every robot's (B * N, nx, ny)
                return None if a is None else np.broadcast_to(a[:, None], maps.shape).reshape(B * N, *self.grid.shape)

            flat = SimpleNamespace(
                x=x.reshape(B * N, n),
                q=maps.reshape(B * N, *self.grid.shape),
                q_target=per_robot(state.q_target),
                Q=per_robot(getattr(state, "Q", None)),  # None: the ego model's own (the config's) Q
                mu=per_robot(getattr(state, "mu", None)),
            )
            out = {k: v.reshape(B, N, -1) for k, v in EgoObservation.observe(self.ego_model, flat).items()}
            if N > 1:
                out["others"] = self._relative_positions(x)
            return out
        s = x.astype(np.float32)
        np.minimum(np.maximum(s, self.state_low.astype(np.float32)), self.state_high.astype(np.float32), out=s)
        out = {"state": s}
        if N > 1:
            others = np.stack([np.delete(s, i, axis=1) for i in range(N)], 1)
            out["others"] = others.reshape(B, N, -1)
        out["clarity"] = maps.reshape(B, N, -1).astype(np.float32)
        out["target"] = np.broadcast_to(state.q_target.reshape(B, 1, -1), (B, N, self._cells)).astype(np.float32)
        for k, v in self._extra_maps(state).items():
            out[k] = np.repeat(v[:, None], N, axis=1)
        return out

    def _extra_maps(self, state) -> dict:
        """The ``obs_keys`` maps of the teams, ``{key: (B, nx * ny)}`` float32 (C order)."""
        B = len(state.x)
        out = {}
        for k in self.config.obs_keys:
            v = self.decay(state) if k == "decay" else getattr(state, "mu", None)
            if v is None:
                raise ValueError(f"observation key {k!r} needs the state's {'Q' if k == 'decay' else 'mu'}")
            out[k] = np.broadcast_to(v, (B, *self.grid.shape)).reshape(B, -1).astype(np.float32)
        return out

    def _relative_positions(self, x) -> np.ndarray:
        """``(B, N, 2 (N - 1))``: for each robot the others' scaled offsets, nearest first."""
        B, N = x.shape[:2]
        scale = 2.0 / (self._pos_high - self._pos_low)
        d = (x[:, None, :, :2] - x[:, :, None, :2]) * scale  # [b, i, j] = p_j - p_i
        dist = (d * d).sum(-1)
        dist[:, np.arange(N), np.arange(N)] = np.inf
        order = np.argsort(dist, axis=2, kind="stable")[:, :, : N - 1]
        near = np.take_along_axis(d, order[..., None], axis=2)
        return np.clip(near, -2.0, 2.0).reshape(B, N, -1).astype(np.float32)

    def concat_observation_space(self) -> spaces.Dict:
        """Every robot's own observation space (:meth:`robot_observation_space`), concatenated robot by robot."""
        N = self.n_robots
        return spaces.Dict(
            {k: spaces.Box(np.tile(s.low, N), np.tile(s.high, N), dtype=np.float32) for k, s in self.robot_observation_space().items()}
        )

    def observe_concat(self, state) -> dict:
        """:meth:`observe_robots` with each robot's arrays concatenated: ``{key: (B, N * k)}``."""
        B = len(state.x)
        return {k: v.reshape(B, -1) for k, v in self.observe_robots(state).items()}

    def observe(self, state: TeamState) -> dict:
        if self.config.obs_type == "ego":
            return self.observe_concat(state)
        return self.observe_dict(state)

    def observe_dict(self, state: TeamState) -> dict:
        """The joint ``dict`` observation (the baselines'), whatever ``obs_type`` says."""
        B = len(state.x)
        s = state.x.reshape(B, -1).astype(np.float32)
        np.minimum(np.maximum(s, self._obs_low, out=s), self._obs_high, out=s)
        return {
            "state": s,
            "clarity": state.q.reshape(B, -1).astype(np.float32),
            "target": state.q_target.reshape(B, -1).astype(np.float32),
            **self._extra_maps(state),
        }


def _sub_clip(qt, v):
    """``max(qt - v, 0)``, in ``v``'s buffer where the result has its dtype (``v`` is a temporary)."""
    if np.result_type(qt, v) != v.dtype:
        return np.maximum(qt - v, 0.0)
    np.subtract(qt, v, out=v)
    return np.maximum(v, 0.0, out=v)


def _merge_by_max(q, A):
    """Every robot's map ``q (B, N, nx, ny)`` replaced by the cell-wise maximum over its group (``A``)."""
    N = q.shape[1]
    linked = (A.sum(2) > 1).any(1)  # teams where some robot has a partner
    if not linked.any():
        return q
    out = q.copy()
    rows = np.flatnonzero(linked)
    sub, links = q[rows], A[rows]
    merged = sub.copy()
    for j in range(N):
        m = links[:, :, j, None, None]
        np.maximum(merged, np.where(m, sub[:, j : j + 1], merged), out=merged)
    out[rows] = merged
    return out
