"""Baselines of persistent monitoring on a battery (``ClarityPersistent-v0``, docs/persistent.md), one robot.

- ``periodic-return:period=S,full=F,nominal=SPEC``: fly the nominal (default ``ergodic-clarity``) for ``S``
  seconds, then fly straight to the nearest station at full speed, charge to ``F``, repeat.
- ``station-scheduler:margin=M,full=F,nominal=SPEC`` (a team, ``ClarityPersistentTeam-v0``): who charges when.
  The nominal (default ``team-ergodic-clarity``) behind the team ``energy-return`` filter, plus a schedule
  that sends the robot with the least slack home early, so that it arrives as the station frees up and no
  two robots need the station at once (:class:`StationSchedulerPolicy`).
- ``dwell-and-move:margin=M,full=F``: the paper's Fig. 1 as a rule. Pick the cell of largest clarity
  deficit ``q_T - q``, fly there, hover for ``T* = argmax_T q(T) / (p0 + p1 T)``
  (:func:`clarity_gym.clarity.optimal_dwell_time`) with ``q0`` the cell's clarity, its rate ``gamma`` and
  decay ``Q``, ``p0`` the energy to fly there at full speed and ``p1 = p_idle``; then move on. Always behind
  the ``energy-return`` filter (margin ``M``, hand back at ``F``).
"""

from __future__ import annotations

import numpy as np

from clarity_gym.clarity import optimal_dwell_time

from ._coverage import CoverageSetup, require_coverage_dict
from .base import Policy, act_nominal, initial_nominal_state, reset_nominal, split_nominal, wrong_env
from .energy import EnergyReturnPolicy, default_nominal
from .options import option_number, parse_options

__all__ = ["PeriodicReturnPolicy", "DwellAndMovePolicy", "StationSchedulerPolicy", "make_periodic_return",
           "make_dwell_and_move", "make_station_scheduler"]


def _battery_model(config, where: str):
    from clarity_gym.envs.coverage.battery import has_battery
    from clarity_gym.envs.coverage.model import CoverageModel

    if not has_battery(config):
        raise wrong_env(where, "an env with a battery (ClarityPersistent-v0)", config)
    if getattr(config, "n_robots", 1) != 1:
        raise wrong_env(where, "a one-robot env with a battery (ClarityPersistent-v0)", config)
    return CoverageModel(config)


class PeriodicReturnPolicy(Policy):
    """Fixed-period return schedule: the nominal for ``period`` seconds, then the energy filter's fallback
    (straight to the nearest station at ``max_speed``) until at a station with ``soc >= full``, repeat.

    State: ``clock (B,)`` seconds flown since the last hand-back, ``returning (B,)``, and the nominal's own
    (keys ``nominal.<key>``). ``episode_counts["returns"]`` counts the scheduled returns since :meth:`reset`.
    """

    name = "periodic-return"

    def __init__(self, observation_space, action_space, config=None, *, nominal: Policy, period: float = 60.0,
                 full: float = 1.0):
        super().__init__(observation_space, action_space, config)
        from clarity_gym.envs.coverage.energy import EnergyFilter

        self.model = _battery_model(config, self.name)
        keys = set(getattr(observation_space, "spaces", {}))
        if not {"soc", "state"} <= keys:
            raise ValueError(f"{self.name} needs the dict observation (with 'soc' and 'state'), got {sorted(keys)}")
        self.period = float(option_number(self.name, "period", period, low=0, low_open=True))
        self.filter = EnergyFilter(self.model, full=full)
        self.full = self.filter.full
        cfg = self.model.config
        v = float(cfg.max_speed)
        diag = float(np.hypot(*(self.model.grid.high - self.model.grid.low)))
        need = (self.period + diag / v) * (cfg.p_idle + cfg.p_move * v * v) / cfg.battery_capacity
        if need > min(self.full, cfg.soc0):
            raise ValueError(f"{self.name} option period={period!r}: {self.period:g} s at full speed plus a return from "
                             f"the farthest point needs {need:.3f} of the charge, over min(full, soc0) = "
                             f"{min(self.full, cfg.soc0):g}")
        self.nominal = nominal
        self.episode_counts = {"returns": 0}

    def reset(self) -> None:
        super().reset()
        self.episode_counts = {"returns": 0}
        reset_nominal(self.nominal)

    def initial_state(self, batch_size: int):
        return {"clock": np.zeros(batch_size), "returning": np.zeros(batch_size, bool),
                **initial_nominal_state(self.nominal, batch_size)}

    def act(self, observation, state, deterministic: bool = True):
        x = np.asarray(observation["state"], np.float64)
        B = len(x)
        soc = np.asarray(observation["soc"], np.float64).reshape(B)
        a_nom, nom = act_nominal(self.nominal, observation, state, deterministic)
        clock, back = state["clock"].copy(), state["returning"].copy()
        start = ~back & (clock >= self.period - 1e-9)
        self.episode_counts["returns"] += int(start.sum())
        back |= start
        done = back & self.model.battery.at_station(x) & (soc >= self.full - 1e-6)
        back &= ~done
        clock = np.where(done, 0.0, clock)
        a_nom = np.asarray(a_nom, np.float64).reshape(B, -1)
        home = self.filter.fallback(x[:, None]).reshape(B, -1)
        action = np.where(back[:, None], home, a_nom)
        clock = np.where(back, clock, clock + self.model.config.dt)
        return action.reshape(B, *self.action_space.shape), {"clock": clock, "returning": back, **nom}


class DwellAndMovePolicy(Policy):
    """Fig. 1 as a rule (the nominal of ``dwell-and-move``; no energy check of its own).

    State ``goal (B,)`` (flat cell index, -1 = none) and ``dwell (B,)`` (hover steps left at the goal). A new
    goal is the cell of largest deficit ``max(q_T - q, 0)`` other than the last goal (ties: nearest); at
    the pick its dwell is ``ceil(T* / dt)`` hover steps (at least one) with ``T* = optimal_dwell_time(q, gamma, Q,
    p0, p_idle)``, ``p0 = (d / v)(p_idle + p_move v^2)`` the energy to fly the distance ``d`` there at
    ``v = max_speed``. The robot flies straight there at full speed (landing on the centre) and counts the
    dwell down only while on it, so a return to charge resumes the dwell.
    """

    name = "dwell-and-move"

    def __init__(self, observation_space, action_space, config=None, tie_tol: float = 1e-6):
        super().__init__(observation_space, action_space, config)
        self.model = _battery_model(config, self.name)
        require_coverage_dict(observation_space, self.name)
        self.setup = CoverageSetup.from_config(config, self.name)
        self.setup.require_decay(observation_space, self.name)
        self.tie_tol = float(option_number(self.name, "tie_tol", tie_tol, low=0))
        self._centres = self.setup.grid.centers().reshape(-1, 2)
        #: how close to a centre counts as on it (the observation's float32 rounding of a landing)
        self.tol = 1e-6 * float(np.max(self.setup.grid.high - self.setup.grid.low))
        cfg = self.model.config
        v = self.setup.max_speed
        self.p_fly = (cfg.p_idle + cfg.p_move * v * v) / v  # kJ per metre at full speed
        self.p1 = float(cfg.p_idle)
        self.last_dwell = None  #: T* (s) of the last pick per row, NaN where none was picked

    def initial_state(self, batch_size: int):
        return {"goal": np.full(batch_size, -1, np.int64), "dwell": np.zeros(batch_size, np.int64)}

    def act(self, observation, state, deterministic: bool = True):
        s = np.asarray(observation["state"], np.float64)
        B = len(s)
        pos = s[:, :2]
        q = np.asarray(observation["clarity"], np.float64).reshape(B, -1)
        deficit = np.maximum(np.asarray(observation["target"], np.float64).reshape(B, -1) - q, 0.0)
        goal, dwell = state["goal"].copy(), state["dwell"].copy()
        rows = np.arange(B)
        delta = self._centres[np.maximum(goal, 0)] - pos
        on = (goal >= 0) & (np.sqrt((delta**2).sum(1)) <= self.tol)
        repick = (goal < 0) | (on & (dwell <= 0))
        dwell = np.where(on & ~repick, dwell - 1, dwell)  # one hover step spent
        self.last_dwell = np.full(B, np.nan)
        if np.any(repick):
            r = rows[repick]
            d = deficit[r].copy()
            old = goal[r]
            d[old >= 0, old[old >= 0]] = -np.inf  # move on
            dist = np.sqrt(((self._centres[None] - pos[r, None, :]) ** 2).sum(-1))
            best = d >= d.max(1, keepdims=True) - self.tie_tol
            new = np.where(best, dist, np.inf).argmin(1)
            Q = np.broadcast_to(np.asarray(self.setup.decay(observation), np.float64), q.shape)[r, new]
            t_star = optimal_dwell_time(q[r, new], self.setup.gamma, Q, self.p_fly * dist[np.arange(len(r)), new],
                                        self.p1)
            goal[r] = new
            dwell[r] = np.maximum(np.ceil(t_star / self.setup.dt - 1e-9), 1).astype(np.int64)
            self.last_dwell[r] = t_star
        delta = self._centres[goal] - pos
        dist = np.sqrt((delta**2).sum(1, keepdims=True))
        speed = np.minimum(self.setup.max_speed, dist / self.setup.dt)
        v = np.where(dist > 0, delta / np.where(dist > 0, dist, 1.0) * speed, 0.0)
        return self.setup.velocity_to_action(v, s), {"goal": goal, "dwell": dwell}


class StationSchedulerPolicy(EnergyReturnPolicy):
    """A station schedule on top of the (team) energy filter: least slack goes home first.

    Per robot flying its nominal: the slack ``tau = (s - sigma(x)) E_cap / P_v`` (seconds of full-speed
    flight before the filter would send it home), its latest arrival ``A = tau + d / v`` and its stay
    ``C = (full - sigma(station)) / (charge_rate - p_idle / E_cap) + L dt`` (a charge from the filter's
    reserve to ``full``, then leaving). The robots already returning fix when the station is free (``F``,
    in arrival order, each staying ``C`` from its charge on arrival). Ordered by ``A``, every robot's
    latest arrival that leaves the later ones their turn is ``B_k = min(A_k, B_{k+1} - C_k)``; the first robot
    is sent home now when ``B_1 - d_1 / v <= dt`` (it must leave now) and ``F <= d_1 / v + dt`` (the station
    is free when it lands), at most one robot a step. The filter does the rest (flies it home, charges it
    to ``full``, keeps every robot's return and queue reserve), so the guarantee is the filter's.

    ``episode_counts["scheduled"]`` counts the robots sent home by the schedule since :meth:`reset`.
    """

    name = "station-scheduler"

    def __init__(self, observation_space, action_space, config=None, *, nominal: Policy, margin=None, full=1.0):
        super().__init__(observation_space, action_space, config, nominal=nominal, margin=margin, full=full)
        if len(self.filter.battery.stations) != 1:
            raise ValueError(f"{self.name} schedules one station: config key 'station' must be one (x1, x2) pair, got "
                             f"{self.filter.config.station!r}")
        f, cfg = self.filter, self.filter.config
        self._P = (cfg.p_idle + cfg.p_move * f.speed**2)  # (N,) kW at full speed
        self._rate = cfg.charge_rate - cfg.p_idle / cfg.battery_capacity  # net charge per second
        self._sigma0 = cfg.required_soc(0.0, f.margin + f.wait, f.speed)  # (N,)
        self._leave_s = max(f.leave_steps, 1) * cfg.dt
        self.episode_counts = {"interventions": 0, "scheduled": 0}

    def reset(self) -> None:
        super().reset()
        self.episode_counts = {"interventions": 0, "scheduled": 0}

    def schedule(self, x, soc, returning) -> np.ndarray:
        """``returning (B, N)`` with the robot the schedule sends home this step (if any) added."""
        f, cfg = self.filter, self.filter.config
        B, N = soc.shape
        rows = np.arange(B)
        _, d = f.battery.nearest(x)
        sigma = f.required(x)
        back = returning & ~((soc >= f.full) & (soc >= sigma))
        fly = d / f.speed
        s_arrive = soc - (sigma - self._sigma0)  # the fallback keeps s - sigma
        stay_back = np.maximum(f.full - s_arrive, 0.0) / self._rate + self._leave_s
        stay = np.broadcast_to((f.full - self._sigma0) / self._rate + self._leave_s, (B, N))
        arrive = np.where(back, fly, np.inf)
        order = np.argsort(arrive, 1)
        free = np.zeros(B)
        for k in range(N):
            j = order[:, k]
            a = arrive[rows, j]
            free = np.where(np.isfinite(a), np.maximum(free, a) + stay_back[rows, j], free)
        slack = (soc - sigma) * cfg.battery_capacity / self._P
        latest = np.where(back, np.inf, slack + fly)
        order = np.argsort(latest, 1)
        nxt = np.full(B, np.inf)
        for k in reversed(range(N)):
            j = order[:, k]
            a = latest[rows, j]
            b = np.minimum(a, nxt - stay[rows, j])
            nxt = np.where(np.isfinite(a), b, nxt)
        first = order[:, 0]
        go = (np.isfinite(latest[rows, first]) & (nxt - fly[rows, first] <= cfg.dt)
              & (free <= fly[rows, first] + cfg.dt) & (soc[rows, first] < f.full))
        out = back.copy()
        out[rows[go], first[go]] = True
        self.episode_counts["scheduled"] += int(go.sum())
        return out

    def act(self, observation, state, deterministic: bool = True):
        B = len(np.asarray(observation["soc"]))
        x = self.positions(observation)
        soc = np.asarray(observation["soc"], np.float64).reshape(B, self.filter.N)
        state = {**state, "returning": self.schedule(x, soc, np.asarray(state["returning"], bool))}
        return super().act(observation, state, deterministic)


_PERIODIC = {"period": 60.0, "full": 1.0}
_DWELL = {"margin": None, "full": 1.0, "tie_tol": 1e-6}


def make_periodic_return(env, arg=None, **kwargs) -> PeriodicReturnPolicy:
    """Registry factory: ``"periodic-return"``, ``"periodic-return:period=45,full=0.9,nominal=greedy"``
    (everything after ``nominal=`` is the nominal's spec; default ``ergodic-clarity``)."""
    arg, nominal = split_nominal(arg, kwargs, env, default="ergodic-clarity")
    opts = {**parse_options(arg, _PERIODIC, "periodic-return"), **kwargs}
    option_number("periodic-return", "period", opts["period"], low=0, low_open=True)
    option_number("periodic-return", "full", opts["full"], low=0, low_open=True, high=1)
    return PeriodicReturnPolicy.from_env(env, nominal=nominal, **opts)


def make_dwell_and_move(env, arg=None, **kwargs):
    """Registry factory: ``"dwell-and-move"``, ``"dwell-and-move:margin=0.05,full=0.9"``: a
    :class:`DwellAndMovePolicy` as the nominal of :class:`agents.energy.EnergyReturnPolicy`."""
    from .energy import make_energy_return

    opts = {**parse_options(arg, _DWELL, "dwell-and-move"), **kwargs}
    tie_tol = option_number("dwell-and-move", "tie_tol", opts.pop("tie_tol"), low=0)
    if opts["margin"] is not None:
        option_number("dwell-and-move", "margin", opts["margin"], low=0, high=1, high_open=True)
    option_number("dwell-and-move", "full", opts["full"], low=0, low_open=True, high=1)
    nominal = DwellAndMovePolicy.from_env(env, tie_tol=tie_tol)
    policy = make_energy_return(env, nominal=nominal, **opts)
    policy.name = "dwell-and-move"
    return policy


_SCHEDULER = {"margin": None, "full": 1.0}


def make_station_scheduler(env, arg=None, **kwargs) -> StationSchedulerPolicy:
    """Registry factory: ``"station-scheduler"``, ``"station-scheduler:margin=0.05,full=0.9,nominal=team-greedy"``
    (everything after ``nominal=`` is the nominal's spec; default ``team-ergodic-clarity`` on a team)."""
    arg, nominal = split_nominal(arg, kwargs, env, default=default_nominal(env))
    opts = {**parse_options(arg, _SCHEDULER, "station-scheduler"), **kwargs}
    if opts["margin"] is not None:
        option_number("station-scheduler", "margin", opts["margin"], low=0, high=1, high_open=True)
    option_number("station-scheduler", "full", opts["full"], low=0, low_open=True, high=1)
    return StationSchedulerPolicy.from_env(env, nominal=nominal, **opts)
