"""The battery part of the coverage model (persistent monitoring, docs/persistent.md): every robot's state
of charge, its drain, the charging stations and depletion.

State of charge ``s in [0, 1]`` per robot, ``(B, N)``. Over one step of ``dt`` with the physical control
``u`` held (the robot's velocity, m/s) it drains by

    ds/dt = -(p_idle + p_move ||u||^2) / E_cap

(``p_idle`` kW to stay aloft, ``p_move`` kW per (m/s)^2, ``E_cap`` kJ), exact for constant ``u``; a robot
whose position at the start of the step lies within ``charge_radius`` of a station gains ``charge_rate``
per second on top (the queue: a station charges one robot at a time, below). ``s`` is kept in ``[0, 1]``. A robot with ``s <= 0`` after the step, farther than
``charge_radius`` from every station, is depleted: the episode terminates.

Queue (several robots, ``ClarityPersistentTeam-v0``). A station charges one robot per step: of the robots
within ``charge_radius`` of it at the start of the step, the one that arrived first (has been within the
radius for the most consecutive steps), ties by robot index; the others wait (they drain as hovering
robots do, and an empty robot at a station is not depleted). One robot alone is always charged, so a
single robot's battery is the same as without the queue.

:class:`BatteryKeys` is the config mixin holding the keys (validated, each error naming its key);
:class:`Battery` is the model part (numpy arrays or torch tensors, as the model's) that
:class:`~clarity_gym.envs.coverage.model.CoverageModel` uses when its config has the keys.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

from ..._backend import clamp_max, clamp_min, indicator, namespace
from ...config import MAX_SCALE, SCALE, check_pair, set_number

__all__ = ["Battery", "BatteryKeys", "has_battery", "return_soc", "stations_of"]


def has_battery(config) -> bool:
    """Whether ``config`` carries the battery keys (:class:`BatteryKeys`)."""
    return isinstance(config, BatteryKeys)


def stations_of(value, grid) -> tuple:
    """The config key ``station`` as a tuple of ``(x1, x2)`` pairs inside ``grid``'s bounds: one pair, or a
    non-empty sequence of pairs; ``ValueError`` naming ``station`` otherwise."""
    items = None
    if not isinstance(value, (str, bytes)):
        try:
            items = tuple(value)
        except TypeError:
            items = None
    if not items:
        raise ValueError(f"config key 'station' must be an (x1, x2) pair or a list of pairs, got {value!r}")
    one = len(items) == 2 and all(np.ndim(v) == 0 and not isinstance(v, (str, bytes)) for v in items)
    pairs = (check_pair("station", items),) if one else tuple(check_pair("station", p) for p in items)
    (x_lo, x_hi), (y_lo, y_hi) = grid.bounds
    for p in pairs:
        if not (x_lo <= p[0] <= x_hi and y_lo <= p[1] <= y_hi):
            raise ValueError(f"config key 'station' must lie inside bounds {grid.bounds}, got {p!r}")
    return pairs


def return_soc(d, config, v=None):
    """The state of charge a straight return over distance ``d`` (m) at speed ``v`` (default the config's
    ``max_speed``) costs: ``(d / v) (p_idle + p_move v^2) / E_cap``."""
    v = np.asarray(config.max_speed if v is None else v, np.float64)
    return np.asarray(d, np.float64) / v * (config.p_idle + config.p_move * v * v) / config.battery_capacity


def _farthest_distance(stations: np.ndarray, grid, start) -> float:
    """The distance to the nearest station from ``start``, or (``"random"``) its largest value over the
    domain: the corners with one station, else the largest over the corners and a 129 x 129 lattice."""
    if not isinstance(start, str):
        return float(np.sqrt(((stations - np.asarray(start)) ** 2).sum(1)).min())
    (x_lo, x_hi), (y_lo, y_hi) = grid.bounds
    n = 2 if len(stations) == 1 else 129
    gx, gy = np.meshgrid(np.linspace(x_lo, x_hi, n), np.linspace(y_lo, y_hi, n), indexing="ij")
    p = np.stack([gx.ravel(), gy.ravel()], 1)
    return float(np.sqrt(((p[:, None] - stations[None]) ** 2).sum(-1)).min(1).max())


@dataclass(frozen=True)
class BatteryKeys:
    """The battery's config keys (mixed into a coverage or team config; docs/persistent.md).

    - ``battery_capacity``: ``E_cap``, kJ (> 0).
    - ``p_idle``: kW drawn whatever the motion (to stay aloft), ``>= 0``.
    - ``p_move``: kW per (m/s)^2 of commanded speed, ``>= 0`` (the quadratic motion term of Eclares).
    - ``station``: one ``(x1, x2)`` or a list of them, inside the bounds.
    - ``charge_rate``: state of charge gained per second within ``charge_radius`` (m) of a station; it
      must exceed the hover drain ``p_idle / E_cap``.
    - ``soc0``: state of charge at reset, in ``(0, 1]``.
    - ``depletion_penalty``: subtracted from the reward of the step that depletes a robot, ``>= 0``.
    - ``return_margin``: the energy filter's margin (state of charge, ``[0, 1)``) on top of the return's
      cost; the start must allow a return with it: ``soc0 >= return_soc(d(start)) + p_idle dt / E_cap +
      return_margin`` (with ``start="random"``, for the farthest point of the domain).
    """

    battery_capacity: float = 36.0
    p_idle: float = 0.2
    p_move: float = 0.8
    station: Any = (0.0, 0.0)
    charge_rate: float = 0.05
    charge_radius: float = 0.05
    soc0: float = 1.0
    depletion_penalty: float = 1.0
    return_margin: float = 0.02

    def check_battery(self) -> None:
        """Validate and normalise the battery keys (after the task's own checks)."""
        if self.dynamics != "single_integrator":
            raise ValueError(f"config key 'dynamics' must be 'single_integrator' with a battery (the energy filter "
                             f"flies straight home and hovers), got {self.dynamics!r}")
        set_number(self, "battery_capacity", **SCALE)
        set_number(self, "p_idle", low=0, high=MAX_SCALE)
        set_number(self, "p_move", low=0, high=MAX_SCALE)
        object.__setattr__(self, "station", stations_of(self.station, self.grid))
        set_number(self, "charge_rate", **SCALE)
        hover = self.p_idle / self.battery_capacity
        if not self.charge_rate > hover:
            raise ValueError(f"config key 'charge_rate' must exceed the hover drain p_idle / battery_capacity = "
                             f"{hover:.6g} per second (a robot at a station could not charge), got {self.charge_rate!r}")
        set_number(self, "charge_radius", **SCALE)
        set_number(self, "soc0", low=0, low_open=True, high=1)
        set_number(self, "depletion_penalty", low=0, high=MAX_SCALE)
        set_number(self, "return_margin", low=0, high=1, high_open=True)
        starts = self.robot_starts
        for i, v in enumerate(self.robot_values("max_speed")):
            random = isinstance(starts, str)
            d = _farthest_distance(self.stations, self.grid, "random" if random else starts[i])
            need = float(self.required_soc(d, v=v))
            if not self.soc0 >= need:
                where = "the farthest point of the domain" if random else "the start"
                raise ValueError(
                    f"config key 'battery_capacity' ({self.battery_capacity:g} kJ) cannot reach the nearest station "
                    f"from {where} ({d:.4g} m at max_speed {v:g} m/s, p_idle {self.p_idle:g} kW, p_move "
                    f"{self.p_move:g} kW s^2/m^2): the return needs a state of charge of {need:.4g} with "
                    f"return_margin {self.return_margin:g}, soc0 is {self.soc0:g} (config keys 'battery_capacity', "
                    f"'p_idle', 'p_move', 'max_speed', 'soc0', 'return_margin', 'station', 'start')")

    @property
    def stations(self) -> np.ndarray:
        """The stations ``(K, 2)``."""
        return np.array(self.station, dtype=np.float64).reshape(-1, 2)

    def required_soc(self, d, margin=None, v=None):
        """The state of charge the energy filter keeps at distance ``d`` from the nearest station:
        ``return_soc(d) + p_idle dt / E_cap + margin`` (default ``return_margin``; the middle term is the idle
        drain of the return's last, partial step)."""
        m = self.return_margin if margin is None else margin
        return return_soc(d, self, v) + self.p_idle * self.dt / self.battery_capacity + m


class Battery:
    """The battery part of a coverage model: reset, one step, metrics and observation parts. Its methods
    take numpy arrays or torch tensors (the model's backend; a policy's numpy arrays on a torch model too)
    and return the same kind."""

    def __init__(self, model):
        cfg = model.config
        self.model, self.config, self.device = model, cfg, model.device
        self.stations = cfg.stations
        self.n = cfg.n_robots
        self._extent = (model.grid.high - model.grid.low).astype(np.float64)
        self._tensors: dict = {}  # per torch device: (stations, extent)

    def _consts(self, like):
        """``(xp, stations (K, 2), extent (2,))`` in the namespace (and on the device) of ``like``."""
        xp = namespace(like)
        if xp is np:
            return np, self.stations, self._extent
        key = str(like.device)
        if key not in self._tensors:
            self._tensors[key] = tuple(xp.as_tensor(a, device=like.device) for a in (self.stations, self._extent))
        return (xp, *self._tensors[key])

    # -- geometry ---------------------------------------------------------------------------------
    def nearest(self, x):
        """``(offset, distance)`` to the nearest station of positions ``x (..., >=2)``: ``(..., 2)`` metres
        (station minus position) and ``(...)``."""
        xp, stations, _ = self._consts(x)
        x = np.asarray(x) if xp is np else x
        d = stations - x[..., None, :2]  # (..., K, 2)
        dist = xp.sqrt((d * d).sum(-1))
        if len(self.stations) == 1:
            return d[..., 0, :], dist[..., 0]
        k = dist.argmin(-1)
        take = np.take_along_axis if xp is np else xp.take_along_dim
        return take(d, k[..., None, None], -2)[..., 0, :], take(dist, k[..., None], -1)[..., 0]

    def at_station(self, x):
        """``(...)`` bools: positions within ``charge_radius`` of a station."""
        return self.nearest(x)[1] <= self.config.charge_radius

    # -- dynamics ---------------------------------------------------------------------------------
    def reset(self, B: int) -> tuple:
        """``(soc, time_charging, time_waiting, arrival)`` at reset, each ``(B, N)`` (``arrival`` -1: the
        step each robot's stay at a station began, none yet), on the model's backend."""
        if self.device is None:
            z = np.zeros((B, self.n))
            return np.full((B, self.n), self.config.soc0), z, z.copy(), np.full((B, self.n), -1, np.int64)
        import torch

        kw = dict(device=self.device)
        z = torch.zeros((B, self.n), dtype=torch.float64, **kw)
        return (torch.full((B, self.n), self.config.soc0, dtype=torch.float64, **kw), z, z.clone(),
                torch.full((B, self.n), -1, dtype=torch.int64, **kw))

    def queue(self, x, arrival, step):
        """``(charging, waiting, arrival')``, each ``(B, N)``, for positions ``x (B, N, >=2)``: the robot of
        each station that charges this step (the earliest ``arrival'``, ties by index), the others at a
        station, and each robot's arrival step (``arrival`` kept through a stay, else ``step``; -1 away)."""
        xp, stations, _ = self._consts(x)
        d = xp.sqrt(((stations - x[..., None, :2]) ** 2).sum(-1))  # (B, N, K)
        at = xp.amin(d, -1) <= self.config.charge_radius
        arr = xp.where(at, xp.where(arrival >= 0, arrival, step[:, None]), -1)
        if self.n == 1:
            return at, xp.zeros_like(at), arr
        order = np.arange(self.n) if xp is np else xp.arange(self.n, device=x.device)
        key = arr * self.n + order  # arrival first, then index
        big = np.iinfo(np.int64).max
        charging = xp.zeros_like(at)
        k = d.argmin(-1) if len(self.stations) > 1 else None
        for s in range(len(self.stations)):
            mask = at if k is None else at & (k == s)
            win = xp.where(mask, key, big).argmin(1)  # a robot at the station, when one is
            charging |= (order == win[:, None]) & mask
        return charging, at & ~charging, arr

    def drain(self, u):
        """The state of charge one step of physical controls ``u (..., m)`` costs: ``(p_idle + p_move
        ||u||^2) dt / E_cap``."""
        cfg = self.config
        u = u if namespace(u) is not np else np.asarray(u)
        return (cfg.p_idle + cfg.p_move * (u**2).sum(-1)) * (cfg.dt / cfg.battery_capacity)

    def next_soc(self, soc, x, u, charging=None):
        """``(soc', charging)``: the state of charge after one step from positions ``x`` under controls
        ``u`` (drain, plus ``charge_rate dt`` where ``charging``, default: where ``x`` is at a station),
        kept in ``[0, 1]``."""
        charging = self.at_station(x) if charging is None else charging
        s = soc - self.drain(u) + indicator(charging, self.config.charge_rate * self.config.dt, soc)
        return clamp_max(clamp_min(s, 0.0), 1.0), charging

    def depleted(self, soc, x):
        """``(...)`` bools: empty (``soc <= 0``) away from every station."""
        return (soc <= 0.0) & ~self.at_station(x)

    def step(self, state, x_new, u) -> tuple[dict, np.ndarray]:
        """One step of every robot's battery: ``(changes, depleted)`` with the state's new ``soc``,
        ``time_charging``, ``time_waiting`` and ``arrival`` ``(B, N)`` (the queue, :meth:`queue`) and, per
        robot, depletion ``(B, N)``."""
        charging, waiting, arrival = self.queue(state.x, state.arrival, state.step)
        soc, _ = self.next_soc(state.soc, state.x, u, charging)
        dt = self.config.dt
        changes = {"soc": soc, "time_charging": state.time_charging + indicator(charging, dt, state.time_charging),
                   "time_waiting": state.time_waiting + indicator(waiting, dt, state.time_waiting), "arrival": arrival}
        return changes, self.depleted(soc, x_new)

    def metrics(self, soc, time_charging, depleted, time_waiting=None) -> dict:
        """``soc`` (one robot's; a team: ``soc_min``, the lowest robot's, so that no info key is also the name
        of the ``soc`` observation of another shape), ``depleted`` (any robot), ``time_charging`` (s, robot 0
        or the team's total) per env; a team also ``time_waiting`` (the team's total, s in the queue),
        ``soc_robot_i``, ``depleted_robot_i``, ``time_charging_robot_i``, ``time_waiting_robot_i``."""
        low = "soc_min" if self.config.ROBOT_INFO else "soc"
        out = {low: namespace(soc).amin(soc, 1), "depleted": depleted.any(1), "time_charging": time_charging.sum(1)}
        if self.config.ROBOT_INFO:
            from .robots import robot_names

            out["time_waiting"] = time_waiting.sum(1)
            for i, name in enumerate(robot_names(self.n)):
                out[f"soc_{name}"] = soc[:, i]
                out[f"depleted_{name}"] = depleted[:, i]
                out[f"time_charging_{name}"] = time_charging[:, i]
                out[f"time_waiting_{name}"] = time_waiting[:, i]
        return out

    # -- observations -------------------------------------------------------------------------------
    def parts(self, robots: int, scaled: bool) -> dict:
        """The observation boxes: ``soc`` ``(robots,)`` and ``station`` ``(2 robots,)``, the offset to the
        nearest station (metres, or ``scaled``: ``2 offset / (high - low)`` in ``[-2, 2]``)."""
        ext = np.full(2, 2.0) if scaled else self._extent
        return {"soc": spaces.Box(0.0, 1.0, (robots,), np.float32),
                "station": spaces.Box(np.tile(-ext, robots).astype(np.float32), np.tile(ext, robots).astype(np.float32),
                                      dtype=np.float32)}

    def views(self, state, scaled: bool) -> dict:
        """Every robot's ``soc (B, N, 1)`` and ``station`` offset ``(B, N, 2)``, float32 within their boxes."""
        offset, _ = self.nearest(state.x)
        xp, _, extent = self._consts(offset)
        ext = 2.0 if scaled else extent
        if scaled:
            offset = offset * (2.0 / extent)
        if xp is np:
            return {"soc": np.asarray(state.soc, np.float32)[..., None], "station": np.clip(offset, -ext, ext).astype(np.float32)}
        return {"soc": state.soc.to(xp.float32)[..., None], "station": offset.clamp(-ext, ext).to(xp.float32)}

    def observe(self, state, scaled: bool) -> dict:
        """The joint observation entries ``soc (B, N)`` and ``station (B, 2 N)``."""
        B = len(state.x)
        return {k: v.reshape(B, -1) for k, v in self.views(state, scaled).items()}
