"""A centralised team planner (``team-rollout``): multi-agent rollout on a base team policy.

The planner sees what a centralised station sees, the whole (fused) clarity map, the target and every
robot, and plans for the whole team with the task's own model (:class:`~clarity_gym.envs.coverage.model.
CoverageModel`, rebuilt each step from the observation). It is one step of policy improvement by rollout
(Bertsekas, *Multiagent rollout algorithms and reinforcement learning*, 2020) on a base policy (``team-lloyd``
by default): robot by robot, every candidate first move of robot ``i`` is scored by simulating ``horizon``
steps in which robots ``< i`` make the moves already chosen for them, robots ``> i`` the base policy's
move, and every robot then follows the base policy; robot ``i`` keeps the candidate of least summed mean
deficit ``sum_{h=1..H} D_{t+h}``. The robot's current move (at first the base policy's) is the first
candidate, so it wins ties and, under the model, every choice scores no worse over the horizon than the
base policy's joint move; ``passes > 1`` sweeps over the robots again from the moves chosen so far.

Candidates of a robot: the base policy's move, ``headings`` directions at full speed, and hovering.
Single-integrator robots only. With ``sharing="range"`` the planner uses the robots' cell-wise maximum
map (the team's map); the moves it returns are those of a centralised planner.

After each ``act`` the planner's scores are ``candidate_costs``, ``(B, N, headings + 2)``: robot ``i``'s summed
mean deficit of each candidate, in the order above (the last pass's), which an imitation learner may weigh
its choices by (``regret_weight`` of :mod:`clarity_gym.imitation`).

Options (``"team-rollout:horizon=10,headings=8,base=team-lloyd"``): ``horizon`` (steps, 1..100),
``headings`` (4..32), ``passes`` (1..4), ``base`` (``team-lloyd`` or ``team-greedy``).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from clarity_gym.team_net import heading_moves

from .base import Policy, wrong_env
from .options import option_number, parse_options
from .team import TeamGreedyPolicy, TeamLloydPolicy

__all__ = ["TeamRolloutPolicy", "make_team_rollout"]

#: The base policies a rollout may follow.
BASES = {"team-lloyd": TeamLloydPolicy, "team-greedy": TeamGreedyPolicy}


class TeamRolloutPolicy(Policy):
    """Multi-agent rollout on a base team policy (see the module docstring)."""

    OPTIONS = {"horizon": 10, "headings": 8, "base": "team-lloyd", "passes": 1}
    where = "team-rollout"

    def __init__(self, observation_space, action_space, config=None, horizon: int = 10, headings: int = 8,
                 base: str = "team-lloyd", passes: int = 1):
        super().__init__(observation_space, action_space, config)
        if config is None or not hasattr(config, "robot_config"):
            raise wrong_env(self.where, "a team env (ClarityCoverageTeam-v0 or ClarityCoverageTeamDecay-v0)", config)
        self.horizon = int(option_number(self.where, "horizon", horizon, low=1, high=100, integer=True))
        self.headings = int(option_number(self.where, "headings", headings, low=4, high=32, integer=True))
        self.passes = int(option_number(self.where, "passes", passes, low=1, high=4, integer=True))
        if base not in BASES:
            raise ValueError(f"{self.where} option 'base' must be one of {sorted(BASES)}, got {base!r}")
        if config.dynamics != "single_integrator":
            raise ValueError(f"{self.where} plans for single-integrator robots, got dynamics={config.dynamics!r}")
        from clarity_gym.envs.coverage.battery import has_battery
        from clarity_gym.envs.coverage.model import CoverageModel

        if config.field is not None or has_battery(config):
            raise wrong_env(self.where, "a team coverage env without a field or battery", config)

        self.base = BASES[base](observation_space, action_space, config)
        self.base_name = base
        plan_cfg = dataclasses.replace(config, sharing="global", obs_type="dict", terminate_at_target=False,
                                       min_separation=None)
        self.model = CoverageModel(plan_cfg, dtype=np.float32)
        self.n_robots = config.n_robots
        self.cells = config.grid.shape[0] * config.grid.shape[1]
        self._per_episode_Q = isinstance(config.Q, str)
        if self._per_episode_Q and "decay" not in getattr(observation_space, "spaces", {}):
            raise ValueError(f"{self.where} needs the decay map in the observation: make the env with obs_keys=('decay',)")
        self._moves = heading_moves(self.headings)  # (K + 1, 2): the headings at full speed, hovering
        self.candidate_costs = None  #: (B, N, C) after ``act``: each robot's candidates' summed mean deficit

    def initial_state(self, batch_size: int):
        return self.base.initial_state(batch_size)

    def plan_state(self, observation):
        """The model state of a batched ``dict`` observation (the team's map; float32 as observed)."""
        from clarity_gym.envs.coverage.model import CoverageState, _mean_deficit

        m, N = self.model, self.n_robots
        x = np.asarray(observation["state"], dtype=np.float64)
        B = len(x)
        x = x.reshape(B, N, -1)
        grid = m.grid.shape
        q = np.asarray(observation["clarity"], dtype=np.float32).reshape(B, -1, *grid).max(1)
        qt = np.asarray(observation["target"], dtype=np.float32).reshape(B, *grid)
        Q = np.asarray(observation["decay"], dtype=np.float32).reshape(B, *grid) if self._per_episode_Q else None
        return CoverageState(x=x, q=q, q_target=qt, step=np.zeros(B, dtype=np.int64), deficit=_mean_deficit(q, qt),
                             collisions=m.robots.zeros(B), Q=Q)

    def act(self, observation, state, deterministic: bool = True):
        base_action, base_next = self.base.act(observation, state)
        base_action = np.asarray(base_action, dtype=np.float64)
        s0 = self.plan_state(observation)
        B, N = base_action.shape[:2]
        C = len(self._moves) + 1  # candidates: the base move, the headings, hover
        chosen = base_action.copy()
        costs = np.zeros((B, N, C))
        rep = np.repeat(np.arange(B), C)
        s_rep = s0.index(rep)
        st_rep = {k: np.repeat(v, C, axis=0) for k, v in (state or {}).items()}
        for i in list(range(N)) * self.passes:
            first = np.repeat(chosen[:, None], C, 1)  # (B, C, N, 2)
            first[:, 0, i] = chosen[:, i]
            first[:, 1:, i] = self._moves[None]
            cost = self._rollout(s_rep, st_rep, first.reshape(B * C, N, -1)).reshape(B, C)
            best = cost.argmin(1)
            chosen[:, i] = first[np.arange(B), best, i]
            costs[:, i] = cost
        self.candidate_costs = costs
        return chosen.astype(np.float32), base_next

    def _rollout(self, s, base_state, first):
        """Summed mean deficit of ``horizon`` steps: ``first`` joint actions, then the base policy."""
        m = self.model
        s, _, _, _, metrics = m.step(s, first)
        cost = metrics["mean_deficit"].copy()
        st = {k: v.copy() for k, v in base_state.items()}
        for _ in range(self.horizon - 1):
            a, st = self.base.act(self._observe(s), st)
            s, _, _, _, metrics = m.step(s, np.asarray(a, dtype=np.float64))
            cost += metrics["mean_deficit"]
        return cost

    def _observe(self, s):
        obs = self.model.observe_dict(s)
        if self._per_episode_Q:
            obs["decay"] = s.Q.reshape(len(s.x), -1)
        return obs


def make_team_rollout(env, arg=None, **kwargs) -> TeamRolloutPolicy:
    """Registry factory: ``"team-rollout"`` or ``"team-rollout:horizon=15,headings=12,base=team-greedy"``."""
    opts = {**parse_options(arg, TeamRolloutPolicy.OPTIONS, "team-rollout"), **kwargs}
    return TeamRolloutPolicy.from_env(env, **opts)
