"""Baselines of persistent monitoring on a battery (``ClarityPersistent-v0``, docs/persistent.md), one robot.

- ``periodic-return:period=S,full=F,nominal=SPEC``: fly the nominal (default ``ergodic-clarity``) for ``S``
  seconds, then fly straight to the nearest station at full speed, charge to ``F``, repeat.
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
from .base import Policy, act_nominal, nominal_state, split_nominal, wrong_env
from .options import option_number, parse_options

__all__ = ["PeriodicReturnPolicy", "DwellAndMovePolicy", "make_periodic_return", "make_dwell_and_move"]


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
        if callable(getattr(self.nominal, "reset", None)):
            self.nominal.reset()

    def initial_state(self, batch_size: int):
        nom = self.nominal.initial_state(batch_size) if isinstance(self.nominal, Policy) else None
        return {"clock": np.zeros(batch_size), "returning": np.zeros(batch_size, bool), **nominal_state(nom)}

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
