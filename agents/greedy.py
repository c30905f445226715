"""Greedy coverage (paper Fig. 2, controller A): fly to the cell with the largest clarity deficit
``q_T(p) - q(p)``, hover there until that cell reaches ``q_T``, then pick again."""

from __future__ import annotations

import numpy as np

from clarity_gym.clarity import steady_state_clarity

from ._coverage import CoverageSetup, require_coverage_dict
from .base import Policy
from .options import option_number, parse_options

__all__ = ["GreedyPolicy", "make_greedy"]


class GreedyPolicy(Policy):
    """Controller A of the paper's Fig. 2, on the coverage env's Dict observation.

    Each episode row keeps one goal cell (``state["goal"]``, a flat cell index, -1 = none). A new goal is
    picked when there is none or the goal cell has reached its target clarity: the cell with the largest
    ``q_T - q`` (ties within ``tie_tol``: the one nearest the robot). The robot flies straight to the cell
    centre at full speed, slowing so as to land on it, and hovers there. Targets the sensor can never reach
    (``q_T >= q_inf``) are capped at ``cap * q_inf`` so the robot does not hover forever, with ``q_inf(p) =
    sqrt(gamma) / (sqrt(gamma) + sqrt(Q(p)))`` the steady state of eq. clarity_dynamics under the robot and
    ``Q(p)`` the cell's decay (:meth:`CoverageSetup.decay`: the config's number or map, precomputed into
    ``q_cap``; a map drawn per episode is read from ``observation["decay"]`` at every step).

    Options (spec ``"greedy:tie_tol=1e-6,cap=0.99"``): ``tie_tol``, ``cap``.
    """

    OPTIONS = {"tie_tol": 1e-6, "cap": 0.99}

    def __init__(self, observation_space, action_space, config=None, tie_tol: float = 1e-6, cap: float = 0.99):
        super().__init__(observation_space, action_space, config)
        self.setup = CoverageSetup.from_config(config, "greedy")
        require_coverage_dict(observation_space, "greedy")
        self.setup.require_decay(observation_space, "greedy")
        self.cap = float(option_number("greedy", "cap", cap, low=0, low_open=True, high=1))
        self.tie_tol = float(option_number("greedy", "tie_tol", tie_tol, low=0))
        #: ``cap * q_inf``: a float for a scalar ``Q``, ``(1, cells)`` for a fixed map, None when drawn per episode.
        self.q_cap = None
        if not self.setup.decay_per_episode:
            q_cap = self.cap * steady_state_clarity(self.setup.gamma, self.setup.decay(None))
            self.q_cap = float(q_cap) if np.ndim(q_cap) == 0 else np.asarray(q_cap, dtype=np.float64)
        self._centres = self.setup.grid.centers().reshape(-1, 2)

    def initial_state(self, batch_size: int):
        return {"goal": np.full(batch_size, -1, dtype=np.int64)}

    def caps(self, observation=None):
        """``cap * q_inf(p)`` per cell (float, ``(1, cells)`` or ``(B, cells)``): :attr:`q_cap`, or from the
        observation's decay map when ``Q`` is drawn per episode."""
        if self.q_cap is not None:
            return self.q_cap
        return self.cap * steady_state_clarity(self.setup.gamma, self.setup.decay(observation))

    def goal_clarity(self, q_target: np.ndarray, observation=None) -> np.ndarray:
        """The clarity each cell is driven to: ``min(q_T, cap * q_inf)`` (``observation`` for a per-episode ``Q``)."""
        return np.minimum(q_target, self.caps(observation))

    def act(self, observation, state, deterministic: bool = True):
        B = len(observation["state"])
        q = np.asarray(observation["clarity"], dtype=np.float64).reshape(B, -1)
        goal_q = self.goal_clarity(np.asarray(observation["target"], dtype=np.float64).reshape(B, -1), observation)
        pos = np.asarray(observation["state"], dtype=np.float64)[:, :2]
        goal = state["goal"].copy()
        rows = np.arange(B)
        safe = np.maximum(goal, 0)
        repick = (goal < 0) | (q[rows, safe] >= goal_q[rows, safe])
        if np.any(repick):
            d = goal_q[repick] - q[repick]
            best = d >= d.max(1, keepdims=True) - self.tie_tol
            dist2 = ((self._centres[None] - pos[repick, None, :]) ** 2).sum(-1)
            goal[repick] = np.where(best, dist2, np.inf).argmin(1)
        delta = self._centres[goal] - pos
        dist = np.sqrt((delta**2).sum(1, keepdims=True))
        speed = np.minimum(self.setup.max_speed, dist / self.setup.dt)
        v = np.where(dist > 0, delta / np.where(dist > 0, dist, 1.0) * speed, 0.0)
        return self.setup.velocity_to_action(v, np.asarray(observation["state"], dtype=np.float64)), {"goal": goal}


def make_greedy(env, arg=None, **kwargs) -> GreedyPolicy:
    """Registry factory: ``"greedy"`` or ``"greedy:tie_tol=0,cap=0.95"``."""
    opts = {**parse_options(arg, GreedyPolicy.OPTIONS, "greedy"), **kwargs}
    return GreedyPolicy.from_env(env, **opts)
