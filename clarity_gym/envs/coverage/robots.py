"""The robot axis of the coverage model: the robots with their own speed, footprint and noise
(:class:`Robots`: control, motion, separation, links) and how their measurements reach the maps
(:class:`Sensing`). States are ``x (B, N, n)``: ``B`` envs of ``N`` robots (``N = 1`` for one robot).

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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..._backend import OnDevice, to_numpy
from ...clarity import clarity_decay
from ...grid import _take, fuse_clarity_map, update_clarity_map, window_axes

__all__ = ["Robots", "Sensed", "Sensing", "robot_names"]


def robot_names(n: int) -> list[str]:
    """``["robot_0", ..., "robot_{n-1}"]``: the robots' names in infos and in the PettingZoo env."""
    return [f"robot_{i}" for i in range(n)]


class Robots(OnDevice):
    """The robots of a config, grouped by equal settings (:meth:`~CoverageConfig.robot_groups`): per group
    its dynamics, its sensor and its robots. Every method takes batched arrays ``(B, N, ...)``, numpy or
    torch (the model's backend)."""

    def __init__(self, model):
        config, self.device = model.config, model.device
        self.n = config.n_robots
        self.groups = []  #: ``(dynamics, sensor, idx, robots)``: idx a slice or an index array into the robot axis
        for cfg, robots in config.robot_groups():
            contiguous = robots == tuple(range(robots[0], robots[-1] + 1))
            idx = slice(robots[0], robots[-1] + 1) if contiguous else np.array(robots)
            self.groups.append((cfg.make_dynamics(), cfg.make_sensor(), idx, np.array(robots)))
        dyn = self.groups[0][0]
        self.state_dim, self.control_dim = dyn.state_dim, dyn.control_dim
        self.sensors = [g[1] for g in self.groups]
        grid = config.grid
        self._pos_low, self._pos_high = grid.low, grid.high
        self.min_separation, self.comm_radius = config.min_separation, config.comm_radius
        if self.device is not None:
            as_t = self.xp.as_tensor
            f64 = self.xp.float64
            self._u_high = [as_t(g[0].u_high, dtype=f64, device=self.device) for g in self.groups]
            self._pos_low_t = as_t(self._pos_low, dtype=f64, device=self.device)
            self._pos_high_t = as_t(self._pos_high, dtype=f64, device=self.device)

    def _at(self, idx):
        if self.device is None or isinstance(idx, slice):
            return idx
        return self.xp.as_tensor(idx, device=self.device)

    def control(self, action):
        """Normalised actions ``(B, N, m)`` (clipped to ``[-1, 1]``) to physical controls, group by group.

        Single integrator: velocity ``max_speed * a``, then limited to speed ``max_speed``. Dubins: turn
        rate ``max_turn_rate * a``.
        """
        if len(self.groups) == 1:
            return self._control(0, action)
        u = self.xp.empty(action.shape, dtype=self.xp.float64, **({} if self.device is None else {"device": self.device}))
        for k, (_, _, idx, _) in enumerate(self.groups):
            u[:, self._at(idx)] = self._control(k, action[:, self._at(idx)])
        return u

    def _control(self, k: int, action):
        dyn = self.groups[k][0]
        if self.device is not None:
            a = self.xp.as_tensor(action, dtype=self.xp.float64, device=self.device).clamp(-1.0, 1.0)
            return dyn.clip_control(a * self._u_high[k])
        a = np.minimum(np.maximum(action, -1.0), 1.0)  # np.clip is slow on tiny arrays
        return dyn.clip_control(a * dyn.u_high)

    def move(self, x, action, dt):
        """The robots' states after ``dt`` under ``action (B, N, m)``, positions kept inside the domain."""
        if len(self.groups) == 1:
            return self._move(0, x, action, dt)
        out = self.xp.empty_like(x)
        for k, (_, _, idx, _) in enumerate(self.groups):
            at = self._at(idx)
            out[:, at] = self._move(k, x[:, at], action[:, at], dt)
        return out

    def _move(self, k: int, x, action, dt):
        xi = self.groups[k][0].step(x, self._control(k, action), dt)
        if self.device is None:
            xi[..., :2] = np.minimum(np.maximum(xi[..., :2], self._pos_low), self._pos_high)
        else:
            xi[..., :2] = xi[..., :2].clamp(self._pos_low_t, self._pos_high_t)
        return xi

    def zeros(self, n: int, dtype: str = "int64"):
        """``n`` zeros of ``dtype`` on the robots' backend."""
        xp = self.xp
        return xp.zeros(n, dtype=getattr(xp, dtype), **({} if self.device is None else {"device": self.device}))

    def collisions(self, x):
        """Per env, the robot pairs closer than ``min_separation`` (0 without a separation)."""
        s = self.min_separation
        B, N = x.shape[:2]
        if s is None or N < 2:
            return self.zeros(B)
        d = x[:, :, None, :2] - x[:, None, :, :2]
        close = (d * d).sum(-1) < s * s
        if self.device is not None:
            return self.xp.triu(close.long(), 1).sum((1, 2))
        return np.triu(close, 1).sum((1, 2)).astype(np.int64)

    def links(self, x):
        """``(B, N, N)`` bools: robots ``i`` and ``j`` share a group (connected within ``comm_radius``)."""
        N = self.n
        d = x[:, :, None, :2] - x[:, None, :, :2]
        A = (d * d).sum(-1) <= self.comm_radius**2
        f32 = self.xp.float32
        for _ in range(max(0, math.ceil(math.log2(N)))):  # transitive closure: paths of length <= 2^k
            A = (A.to(f32) @ A.to(f32) > 0) if self.device is not None else np.matmul(A.astype(f32), A.astype(f32)) > 0
        return A


@dataclass
class Sensed:
    """One step's sensing: the maps after it; per robot the deficit its sensing removed ``(B, N)`` (with
    ``ROBOT_INFO``); the measured cells for the field: ``win``/``gamma`` (one robot per map) or
    ``cells = (rows, idx, gamma)`` (fused rates)."""

    q: object
    gain: object = None
    win: object = None
    gamma: object = None
    cells: tuple | None = None


class Sensing:
    """How the robots' measurements reach the maps: ``"window"`` (one robot, one map: the exact step in
    its footprint's index window, :func:`~clarity_gym.grid.update_clarity_map`), ``"global"`` (every robot's
    rate fused into one map) or ``"range"`` (a map per robot, merged within ``comm_radius``)."""

    def __init__(self, model):
        cfg = model.config
        self.model, self.robots, self.grid = model, model.robots, model.grid
        self.dt, self.n = cfg.dt, cfg.n_robots
        self.mode = "window" if cfg.n_robots == 1 and not cfg.ROBOT_INFO else cfg.sharing
        self.torch = model.device is not None
        self._cells = self.grid.shape[0] * self.grid.shape[1]
        self.want_cells = cfg.field is not None

    def team_map(self, q):
        """The team's clarity map: ``q`` itself, or (``sharing="range"``) the robots' cell-wise maximum."""
        if self.mode != "range":
            return q
        return q.amax(dim=1) if self.torch else q.max(axis=1)

    def sense(self, state, Q) -> Sensed:
        """One exact clarity step of the map(s) from the robots at ``state.x`` with decay ``Q`` (a number
        or ``(B, nx, ny)``)."""
        if self.mode == "window":
            sensor = self.robots.sensors[0]
            x = state.x[:, 0]
            if not self.want_cells:
                return Sensed(update_clarity_map(state.q, Q, x, sensor, self.grid, self.dt))
            q, win, gamma = update_clarity_map(state.q, Q, x, sensor, self.grid, self.dt, return_rates=True)
            return Sensed(q, win=win, gamma=gamma)
        q, gain, cells = self._fuse(state.q, state.q_target, state.x, Q)
        return Sensed(q, gain=gain, cells=cells)

    def _fuse(self, q, q_target, x, Q):
        """Fused sensing (numpy): the maps after the step, ``(B, N)`` gains and the measured cells."""
        N, dt, torch = self.n, self.dt, self.torch
        xp = self.robots.xp
        B = len(x)
        sensing, bins = [], []  # per group: its sensing entry; its robots' gain bins (and, "range", own maps)
        maps_Q = Q  # the decay of every map: a number, or the team's map (repeated per robot for "range")
        is_map = getattr(Q, "ndim", 0) > 0
        if is_map:
            Q = Q.contiguous() if torch else np.ascontiguousarray(Q)
            if self.mode == "range":
                maps_Q = Q.repeat_interleave(N, 0) if torch else np.repeat(Q, N, axis=0)
        if self.mode == "range":
            A = self.robots.links(x)
            q = _merge_by_max(q, A)
            maps = q.reshape(B * N, *self.grid.shape)
            b, i, j = A.nonzero(as_tuple=True) if torch else np.nonzero(A)  # robot j measures robot i's map
            for _, sensor, _, robots in self.robots.groups:
                sel = _flatnonzero(xp.isin(j, self._on(robots)))
                b_, i_, j_ = b[sel], i[sel], j[sel]
                sensing.append((x[b_, j_], sensor, b_ * N + i_))
                mine = i_ == j_  # a robot's gain is counted on its own map, the same cells as the team's
                bins.append((b_ * N + j_, mine, (b_ * (N - 1) + i_) * self._cells))
        else:
            maps = q
            for (_, sensor, idx, _), (rows, bn) in zip(self.robots.groups, self._global_rows(B)):
                sensing.append((x[:, self.robots._at(idx)].reshape(-1, self.robots.state_dim), sensor, rows))
                bins.append((bn, None, None))
        out, seen, values = fuse_clarity_map(maps, maps_Q, sensing, self.grid, dt, return_seen=True, return_values=True)
        cells = self._measured_cells(sensing, seen) if self.want_cells else None
        gain = self.robots.zeros(B * N, "float64") if torch else None
        flat_t = q_target.reshape(-1)
        flat_Q = Q.reshape(-1) if is_map else None
        for (k, idx, g, total), (q_k, new_k), (bn, mine, off) in zip(seen, values, bins):
            if mine is None:
                at = idx  # the same cell of the team's target and decay
            else:
                keep = _flatnonzero(mine[k])
                k, idx, g, total, q_k, new_k = k[keep], idx[keep], g[keep], total[keep], q_k[keep], new_k[keep]
                at = idx - off[k]
            # before - after: the deficit the step removed beyond the decay; the robot's share of the cell's
            # rate of it (total >= g > 0)
            qt = _take(flat_t, at)
            decayed = clarity_decay(q_k, Q if flat_Q is None else _take(flat_Q, at), dt)
            if torch:
                share = g / total * ((qt - decayed).clamp_(min=0.0) - (qt - new_k).clamp_(min=0.0))
                gain.index_add_(0, _take(bn, k), share)
                continue
            before = _sub_clip(qt, decayed)
            after = _sub_clip(qt, new_k)  # new_k: part of the fused step's own temporary
            share = g / total
            share *= before - after if before.dtype != after.dtype else np.subtract(before, after, out=before)
            # every robot's bin is one group's: its sum is that group's bincount (which never gives -0.0;
            # int64 zeros when no cell is seen)
            part = np.bincount(k if bn is None else bn[k], weights=share, minlength=B * N).astype(np.float64, copy=False)
            gain = part if gain is None else np.add(gain, part, out=gain)
        gain = self.robots.zeros(B * N, "float64") if gain is None else gain
        gain /= self._cells
        return out.reshape(q.shape), gain.reshape(B, N), cells

    def _on(self, a):
        """An index array on the model's backend."""
        return a if not self.torch else self.robots.xp.as_tensor(np.array(a), device=self.robots.device)

    def _global_rows(self, B):
        """Per group, for ``B`` teams sharing one map each: every robot's map (team) and gain bin
        ``team * N + robot`` (None on numpy where that is every robot's row in ``x``: one group), robots in
        team then group order (kept per ``B``, read-only)."""
        cache = self.__dict__.setdefault("_rows_cache", {})
        if B not in cache:
            if len(cache) >= 8:
                cache.clear()
            out = []
            for *_, robots in self.robots.groups:
                rows = np.repeat(np.arange(B), len(robots))
                bn = rows * self.n + np.tile(robots, B)
                rows.setflags(write=False)
                bn.setflags(write=False)
                identity = not self.torch and np.array_equal(bn, np.arange(len(bn)))
                out.append((self._on(rows), None if identity else self._on(bn)))
            cache[B] = out
        return cache[B]

    def _measured_cells(self, sensing, seen):
        """``(rows, idx, gamma)``: every cell of the robots' sensing windows on the shared maps, once, in
        row then cell order (team, flat cell index ``ix * ny + iy``), with its fused rate (0 where no
        footprint reaches). One robot's cells are its window in the order ``update_clarity_map`` reads it.
        numpy arrays (from tensors too: the field's equations run in numpy)."""
        nx, ny = self.grid.shape
        windows = []
        for xk, sensor, rows in sensing:
            xk, rows = to_numpy(xk), to_numpy(rows)
            if len(xk):
                r, c, _ = window_axes(self.grid, sensor.reach, xk[:, :2])
                windows.append(((rows[:, None, None] * nx + r[:, :, None]) * ny + c[:, None, :]).ravel())
        flat = np.unique(np.concatenate(windows))
        gamma = np.zeros(len(flat))
        for _, idx, _, total in seen:  # every seen cell lies in its robot's window
            gamma[np.searchsorted(flat, to_numpy(idx))] = to_numpy(total)
        return flat // self._cells, flat % self._cells, gamma


def _sub_clip(qt, v):
    """``max(qt - v, 0)`` of float arrays, in ``v``'s buffer where the result has its dtype (``v`` is a
    temporary)."""
    if qt.dtype.itemsize > v.dtype.itemsize:
        return np.maximum(qt - v, 0.0)
    np.subtract(qt, v, out=v)
    return np.maximum(v, 0.0, out=v)


def _flatnonzero(a):
    """Indices of the true entries of a 1-D bool array, numpy or torch."""
    return np.flatnonzero(a) if isinstance(a, np.ndarray) else a.nonzero()[:, 0]


def _merge_by_max(q, A):
    """Every robot's map ``q (B, N, nx, ny)`` replaced by the cell-wise maximum over its group (``A``)."""
    N = q.shape[1]
    linked = (A.sum(2) > 1).any(1)  # teams where some robot has a partner
    if not linked.any():
        return q
    torch = not isinstance(q, np.ndarray)
    out = q.clone() if torch else q.copy()
    rows = _flatnonzero(linked)
    sub, links = q[rows], A[rows]
    merged = sub.clone() if torch else sub.copy()
    for j in range(N):
        m = links[:, :, j, None, None]
        if torch:
            merged = merged.maximum(merged.where(~m, sub[:, j : j + 1]))
        else:
            np.maximum(merged, np.where(m, sub[:, j : j + 1], merged), out=merged)
    out[rows] = merged
    return out
