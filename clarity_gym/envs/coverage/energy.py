"""The energy filter of persistent monitoring (docs/persistent.md): keep a return to a charging station
possible, whatever the nominal action; with a team, keep the wait in the station's queue affordable too.

The return inequality. With ``d(x)`` the distance to the nearest station, ``v`` the robot's
``max_speed`` and ``P_v = p_idle + p_move v^2`` the draw at full speed,

    s >= sigma(x) = (d(x) / v) P_v / E_cap + p_idle dt / E_cap + margin + W.

The first term is what a straight return at full speed costs; the second the idle drain of its last,
partial step (the discretisation margin); ``margin >= 0`` is the stated margin (default the config's
``return_margin``); ``W`` the queue reserve, zero for one robot (below).

The filter (:class:`EnergyFilter`). Each step it predicts, with the model's own move and battery step,
the state ``(x', s')`` the nominal action leads to; if ``s' >= sigma(x')`` it keeps the nominal action,
otherwise it switches to the fallback: fly to the nearest station at full speed (the last step lands on
it), then hover there until the charge reaches ``full``, then hand back to the nominal.

Why it never depletes, from any start with ``s >= sigma(x)``: a kept nominal action satisfies the
inequality at the next step by the check. A fallback step from ``d >= v dt`` moves ``v dt`` straight
toward the station (inside the convex domain, so never clipped): ``d`` drops by ``v dt``, ``sigma`` by
``P_v dt / E_cap``, exactly what the step drains (charging only adds), so ``s - sigma`` does not
decrease. The last step (``d < v dt``, speed ``d / dt``) costs ``(p_idle dt + p_move d^2 / dt) / E_cap
<= (d / v) P_v / E_cap + p_idle dt / E_cap``, so the robot lands with ``s >= margin + W``, at the
station, where an empty battery is no depletion and the charge grows (``charge_rate > p_idle / E_cap``).
Hence ``s > 0`` at every step away from a station.

A team (``N > 1`` robots; the station charges one robot per step, first come). Two more rules bound how
long a robot that lands can be kept waiting:

- the pad rule: a robot flying its nominal never ends a step within ``charge_radius`` of a station (that
  action becomes a hover), and one that is within it (it has just handed back, or started there) flies
  out along the station's leave direction (from the station toward the domain's centre) at full speed,
  in at most ``L = floor(2 charge_radius / (v dt)) + 1`` steps;
- so a robot is first in a queue only during one stay it began by returning (or started in): at most
  ``S = ceil(full / g) + 3 L + 1`` steps (``g = (charge_rate - p_idle / E_cap) dt``, the net gain of a
  hovering, charging step; ``L`` steps of a failed leave from a start in the radius, ``L`` to reach the
  station, the charge to ``full`` plus one step of rounding, ``L`` to leave).

A robot that lands has at most ``N - 1`` robots ahead of it, each first for at most ``S`` steps, and
nobody arriving later gets ahead; it hovers meanwhile, so the queue reserve

    W = (N - 1) S p_idle dt / E_cap            (S and L with the slowest robot's speed)

leaves it ``s >= margin`` when its turn comes. ``full`` must let a robot that handed back at a station
leave: ``full >= sigma(station) + 2 L P_v dt / E_cap`` (each leave step drains ``P_v dt / E_cap`` and
raises ``sigma`` by as much), checked at construction.
"""

from __future__ import annotations

import numpy as np
from gymnasium.vector import AutoresetMode, VectorWrapper

from ..._backend import to_numpy

__all__ = ["EnergyFilter", "VectorEnergyReturn"]


class EnergyFilter:
    """The return filter for a coverage model with a battery (numpy), on batches ``(B, N, ...)``.

    ``margin``: the stated margin (state of charge, ``>= 0``; default the config's ``return_margin``).
    ``full``: the charge at which a robot at a station hands back to the nominal (default 1).
    ``slack``: added to the check's margin where the state is read from float32 observations.

    With ``N > 1`` robots (``queue``) the check adds the queue reserve :attr:`wait` (``W``) and the pad rule
    applies (module docstring); ``leave_steps`` and ``stay_steps`` are ``L`` and ``S``.
    """

    def __init__(self, model, margin: float | None = None, full: float = 1.0, slack: float = 0.0):
        if getattr(model, "battery", None) is None:
            raise ValueError("the energy filter needs a coverage model with a battery (ClarityPersistent-v0)")
        from ...config import check_number

        cfg = model.config
        self.model, self.config, self.battery = model, cfg, model.battery
        self.margin = cfg.return_margin if margin is None else check_number("margin", margin, low=0, high=1, high_open=True)
        self.full = check_number("full", full, low=0, low_open=True, high=1)
        self.slack = check_number("slack", slack, low=0, high=1)
        self.N, self.m = model.n_robots, model.control_dim
        self.speed = np.array(cfg.robot_values("max_speed"), np.float64)  # (N,)
        self.queue = self.N > 1
        self.wait, self.leave_steps, self.stay_steps = 0.0, 0, 0
        if self.queue:
            self._queue_terms()

    # -- the queue (N > 1) -------------------------------------------------------------------------
    def _queue_terms(self) -> None:
        """``L``, ``S``, ``W``, the stations' leave directions; the checks on ``full``, ``soc0`` and the leave
        paths (module docstring)."""
        from .battery import _farthest_distance

        cfg, dt = self.config, self.config.dt
        hover = cfg.p_idle * dt / cfg.battery_capacity  # a hovering step's drain
        gain = cfg.charge_rate * dt - hover  # > 0 (config check)
        v = float(self.speed.min())
        self.leave_steps = int(np.floor(2 * cfg.charge_radius / (v * dt) + 1e-9)) + 1
        self.stay_steps = int(np.ceil(self.full / gain - 1e-9)) + 3 * self.leave_steps + 1
        self.wait = (self.N - 1) * self.stay_steps * hover
        st = self.battery.stations
        centre = 0.5 * (self.model.grid.low + self.model.grid.high)
        off = centre - st
        norm = np.sqrt((off**2).sum(1, keepdims=True))
        self._leave = np.where(norm > 1e-12, off / np.where(norm > 1e-12, norm, 1.0), np.array([1.0, 0.0]))  # (K, 2)
        fly = (cfg.p_idle + cfg.p_move * self.speed**2) * dt / cfg.battery_capacity  # (N,) a full-speed step
        at_station = self.config.required_soc(0.0, self.margin + self.wait, self.speed)  # (N,)
        need = at_station + 2 * self.leave_steps * fly
        if np.any(self.full < need):
            raise ValueError(
                f"energy filter option 'full' ({self.full:g}) must let a robot that handed back at a station fly out of "
                f"the queue: it needs at least {need.max():.4g} (the return margin {self.margin:g}, the queue reserve "
                f"W = {self.wait:.4g} for {self.N} robots, {self.leave_steps} leave steps); lower 'margin' or "
                f"n_robots, or raise 'battery_capacity' or 'charge_rate'")
        starts = cfg.robot_starts
        for i in range(self.N):
            d = _farthest_distance(st, self.model.grid, "random" if isinstance(starts, str) else starts[i])
            req = float(self.config.required_soc(d, self.margin + self.wait, self.speed[i]))
            if cfg.soc0 < req:
                raise ValueError(
                    f"config key 'soc0' ({cfg.soc0:g}) is below what the team energy filter keeps at the farthest start "
                    f"of robot {i} ({req:.4g}: the return from {d:.4g} m, margin {self.margin:g} and the queue reserve "
                    f"W = {self.wait:.4g} for n_robots = {self.N})")
        self._check_leave_paths()

    def _check_leave_paths(self) -> None:
        """Every start within ``charge_radius`` of a station (a 9 x 9 lattice of the disc and its centre) leaves
        it in ``L`` full-speed steps along the leave direction, inside the domain, entering no other station's
        radius; ``ValueError`` naming ``station`` and ``charge_radius`` otherwise."""
        cfg, r = self.config, self.config.charge_radius
        g = np.linspace(-r, r, 9)
        disc = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
        disc = np.concatenate([np.zeros((1, 2)), disc[(disc**2).sum(1) <= r * r]])
        lo, hi = self.model.grid.low, self.model.grid.high
        for k, p in enumerate(self.battery.stations):
            x = np.clip(p + disc, lo, hi)  # (M, 2)
            a = np.broadcast_to(self._leave[k], x.shape)
            for i in range(self.N):
                xi = np.zeros((len(x), self.N, self.model.state_dim))
                xi[:, :, :2] = x[:, None]
                ai = np.zeros((len(x), self.N, self.m))
                ai[:, i] = a
                for step in range(self.leave_steps):
                    xi = self.model.robots.move(xi, ai, cfg.dt)
                    d = np.sqrt(((xi[:, i, None, :2] - self.battery.stations[None]) ** 2).sum(-1))  # (M, K)
                    others = np.delete(d, k, axis=1)
                    if others.size and np.any(others <= r):
                        raise ValueError(f"config keys 'station' and 'charge_radius': leaving station {tuple(p)} toward "
                                         f"the domain's centre enters another station's charge radius")
                if np.any(d[:, k] <= r):
                    raise ValueError(f"config keys 'station' and 'charge_radius': a robot at station {tuple(p)} cannot "
                                     f"leave its charge radius ({r:g} m) in {self.leave_steps} steps toward the domain's "
                                     f"centre (the domain's edge is in the way)")

    def leave(self, x) -> np.ndarray:
        """Normalised actions ``(B, N, m)``: full speed along the nearest station's leave direction."""
        d = np.sqrt(((self.battery.stations - np.asarray(x)[..., None, :2]) ** 2).sum(-1))  # (B, N, K)
        return self._leave[d.argmin(-1)]

    def pad_rule(self, x, action):
        """``(action', changed)``: a team's nominal ``action (B, N, m)`` with the pad rule applied (a robot within a
        charge radius leaves; one whose action would end within one hovers); unchanged for one robot."""
        if not self.queue:
            return action, np.zeros(action.shape[:2], bool)
        inside = self.battery.at_station(x)
        ends = self.battery.at_station(self.model.robots.move(x.copy(), action, self.config.dt))
        out = np.where(inside[..., None], self.leave(x), np.where(ends[..., None], 0.0, action))
        return out, inside | ends

    # -- the return inequality ---------------------------------------------------------------------
    def required(self, x) -> np.ndarray:
        """``sigma(x)`` ``(B, N)``: the charge the filter keeps at positions ``x (B, N, n)``."""
        _, d = self.battery.nearest(x)
        return self.config.required_soc(d, self.margin + self.wait, self.speed)

    def keeps(self, x, soc, action) -> np.ndarray:
        """``(B, N)`` bools: the normalised ``action (B, N, m)`` leads to ``s' >= sigma(x')`` (the model's move
        and battery step, exactly)."""
        x = np.asarray(x, np.float64)
        action = np.asarray(action, np.float64).reshape(len(x), self.N, self.m)
        x_next = self.model.robots.move(x.copy(), action, self.config.dt)
        s_next, _ = self.battery.next_soc(np.asarray(soc, np.float64), x, self.model.control(action))
        return s_next >= self.required(x_next) + self.slack

    def fallback(self, x) -> np.ndarray:
        """Normalised actions ``(B, N, m)`` flying straight to the nearest station at ``max_speed``; the step
        that would pass it lands on it (speed ``d / dt``); zero on it."""
        offset, d = self.battery.nearest(np.asarray(x, np.float64))
        step = np.minimum(self.speed * self.config.dt, d)  # distance covered this step
        with np.errstate(invalid="ignore", divide="ignore"):
            u = np.where(d[..., None] > 0, offset * (step / (d * self.config.dt))[..., None], 0.0)
        return u / self.speed[:, None]

    def filter(self, x, soc, action, returning):
        """One step of the filter: ``(action', returning', intervened)`` for states ``x (B, N, n)``, charges
        ``soc (B, N)``, nominal normalised actions ``(B, N, m)`` and the mode ``returning (B, N)`` (flying
        home or charging). A returning robot hands back once ``soc >= full`` (and ``soc >= sigma(x)``); a team's
        nominal actions pass the pad rule (:meth:`pad_rule`); a robot whose action breaks the inequality at the
        next step starts returning; ``intervened``: the filter replaced the nominal action."""
        x = np.asarray(x, np.float64)
        soc = np.asarray(soc, np.float64)
        a = np.asarray(action, np.float64).reshape(len(x), self.N, self.m)
        back = np.asarray(returning, bool) & ~((soc >= self.full) & (soc >= self.required(x)))
        a, padded = self.pad_rule(x, a)
        back = back | ~self.keeps(x, soc, a)  # where already returning the check is moot
        out = np.where(back[..., None], self.fallback(x), a)
        return out, back, back | padded


def _battery_model(env, where: str):
    """The env's coverage model with a battery, on numpy (a torch model's numpy twin: the filter runs on
    the host)."""
    model = getattr(env.unwrapped, "model", None)
    if getattr(model, "battery", None) is None:
        raise ValueError(f"{where} needs an env with a battery (ClarityPersistent-v0), got {type(env.unwrapped).__name__}")
    return model if model.device is None else type(model)(model.config)


class VectorEnergyReturn(VectorWrapper):
    """:class:`clarity_gym.wrappers.EnergyReturn` for the native vector env (``gym.make_vec("ClarityPersistent-v0",
    num_envs=N)``, the team id too, numpy or torch): every row's action passes the same :class:`EnergyFilter`
    (keyword arguments ``margin``, ``full``) on the env's float64 state (on the host), each row as the
    single-env wrapper would filter it, in both autoreset modes.

    ``infos`` adds ``energy_intervened``, ``energy_returning`` and the episode's ``energy_interventions`` per
    row (with their ``_key`` masks; a row that restarts reports its new episode's zeros, and with
    ``SAME_STEP`` the ending step's values are in ``infos["final_info"]``).
    """

    def __init__(self, env, *, margin: float | None = None, full: float = 1.0):
        super().__init__(env)
        self._kw = dict(margin=margin, full=full)
        self.filter = EnergyFilter(_battery_model(env, "VectorEnergyReturn"), **self._kw)
        self._returning = None
        self.interventions = np.zeros(self.num_envs)
        self._pending = np.zeros(self.num_envs, bool)

    def _state(self):
        """Every row's positions ``(B, N, n)`` and charges ``(B, N)`` (float64, the env's own state)."""
        chunks = self.env.unwrapped._chunks
        return (np.concatenate([to_numpy(c.x) for c in chunks]).astype(np.float64, copy=False),
                np.concatenate([to_numpy(c.soc) for c in chunks]).astype(np.float64, copy=False))

    def _energy_info(self, infos, intervened, rows=None):
        every = np.ones(self.num_envs, bool) if rows is None else rows
        return {**infos, "energy_intervened": intervened, "_energy_intervened": every,
                "energy_returning": self._returning.any(1), "_energy_returning": every.copy(),
                "energy_interventions": self.interventions.copy(), "_energy_interventions": every.copy()}

    def reset(self, *, seed=None, options=None):
        obs, infos = self.env.reset(seed=seed, options=options)
        opts = dict(options or {})
        mask = opts.pop("reset_mask", None)
        if opts:  # the task may have changed: the filter follows its model
            self.filter = EnergyFilter(_battery_model(self.env, "VectorEnergyReturn"), **self._kw)
        rows = np.ones(self.num_envs, bool) if mask is None else np.asarray(mask, bool)
        if self._returning is None or self._returning.shape[1] != self.filter.N or mask is None:
            self._returning = np.zeros((self.num_envs, self.filter.N), bool)
        self._returning[rows] = False
        self.interventions[rows] = 0.0
        self._pending[rows] = False
        return obs, self._energy_info(infos, np.zeros(self.num_envs, bool))

    def step(self, actions):
        if self._returning is None:
            raise RuntimeError("call reset() before step()")
        from ..base import check_action

        a = np.asarray(check_action("actions", actions, self.action_space.shape, batched=True), np.float64)
        x, soc = self._state()
        B = self.num_envs
        safe, back, hit = self.filter.filter(x, soc, a.reshape(B, self.filter.N, self.filter.m), self._returning)
        obs, rewards, terminated, truncated, infos = self.env.step(safe.reshape(a.shape))
        done = to_numpy(terminated) | to_numpy(truncated)
        changed = hit.any(1)
        self.interventions += changed
        self._returning = back
        infos = dict(infos)
        if self.env.unwrapped.autoreset_mode == AutoresetMode.SAME_STEP:
            if done.any():
                infos["final_info"] = self._energy_info(dict(infos["final_info"]), changed & done, done.copy())
            restart = done
        else:
            restart, self._pending = self._pending, done
        if restart.any():  # rows whose new episode starts with this step's observation
            self._returning[restart] = False
            self.interventions[restart] = 0.0
            changed = changed & ~restart
        return obs, rewards, terminated, truncated, self._energy_info(infos, changed)
