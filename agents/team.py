"""Team coverage baselines on the team env's ``dict`` observation (``ClarityCoverageTeam-v0`` and
``ClarityCoverageTeamDecay-v0``), each a policy of the usual contract answering joint actions
``(B, n_robots, 2)``:

* ``team-ergodic-uniform`` / ``team-ergodic-clarity``: multi-agent spectral multiscale coverage (Mathew &
  Mezic, Physica D 240, 2011): the coverage integral summed over the team, ``c_k = 1/(N t) sum_j
  int_0^t f_k(x_j(s)) ds``, ``S_k = N t (c_k - mu_k)``, and every robot descends ``sum_k Lambda_k S_k^2``
  along ``B_j = sum_k Lambda_k S_k grad f_k(x_j)`` at full speed; targets as the paper's controllers B and C.
* ``team-greedy``: greedy with assignment: robots that need a new goal pick distinct, separated cells of
  large clarity deficit by ``scipy.optimize.linear_sum_assignment`` on deficit and travel time, and hover
  there until the cell reaches its target (the paper's controller A per robot).
* ``team-lloyd``: Lloyd / Voronoi coverage (Cortes et al., 2004) on the deficit-weighted density
  ``phi(p) = max(q_T - q, 0)``: every robot flies to the centroid of its Voronoi cell under ``phi``.

With ``sharing="range"`` each robot plans on the map it holds (greedy and Lloyd; the ergodic target
comes from the robots' cell-wise maximum map); the assignment itself is centralised.

Goal clarities are capped at ``cap * q_inf(p)``, ``q_inf = sqrt(gamma_i) / (sqrt(gamma_i) + sqrt(Q(p)))``
(the steady state of eq. clarity_dynamics) with robot ``i``'s peak rate ``gamma_i`` and the cell's decay
``Q(p)``: the config's number or map, or, drawn per episode, ``observation["decay"]``.
"""

from __future__ import annotations

import numpy as np

from clarity_gym.clarity import steady_state_clarity

from ._coverage import CoverageSetup, require_coverage_dict
from .base import Policy, wrong_env
from .ergodic import ErgodicPolicy
from .options import option_number, parse_options

__all__ = [
    "TeamErgodicPolicy",
    "TeamGreedyPolicy",
    "TeamLloydPolicy",
    "TeamPolicy",
    "make_team_ergodic_clarity",
    "make_team_ergodic_uniform",
    "make_team_greedy",
    "make_team_lloyd",
]


class TeamPolicy(Policy):
    """Base of the team baselines: the team config's robots (:meth:`TeamConfig.robot_config`), the
    joint ``dict`` observation split robot by robot, and velocities -> joint actions."""

    where = "team policy"
    #: Whether the policy reads the decay ``Q`` (then a per-episode ``Q`` needs ``"decay"`` in the observation).
    needs_decay = True

    def __init__(self, observation_space, action_space, config=None):
        super().__init__(observation_space, action_space, config)
        if config is None or not hasattr(config, "robot_config"):
            raise wrong_env(self.where, "a team env (ClarityCoverageTeam-v0 or ClarityCoverageTeamDecay-v0)", config)
        require_coverage_dict(observation_space, self.where)
        self.n_robots = N = config.n_robots
        self.setups = [CoverageSetup.from_config(config.robot_config(i), self.where) for i in range(N)]
        if self.needs_decay:
            self.setups[0].require_decay(observation_space, self.where)
        self.grid = self.setups[0].grid
        self.cells = self.grid.shape[0] * self.grid.shape[1]
        self.state_dim = observation_space["state"].shape[0] // N
        self.max_speed = np.array([s.max_speed for s in self.setups])
        self._centres = self.grid.centers().reshape(-1, 2)

    def split(self, observation):
        """``(x (B, N, n), q (B, N, cells), q_T (B, cells))`` from a batched joint observation; ``q[:, i]``
        is the map robot ``i`` holds (the shared map repeated under global sharing)."""
        x = np.asarray(observation["state"], dtype=np.float64)
        B = len(x)
        x = x.reshape(B, self.n_robots, self.state_dim)
        q = np.asarray(observation["clarity"], dtype=np.float64).reshape(B, -1, self.cells)
        q = np.broadcast_to(q, (B, self.n_robots, self.cells))
        qt = np.asarray(observation["target"], dtype=np.float64).reshape(B, self.cells)
        return x, q, qt

    def init_caps(self, cap: float) -> None:
        """Precompute ``q_cap = cap * q_inf`` per robot: ``(N,)`` for a scalar ``Q``, ``(N, cells)`` for a map;
        ``None`` when ``Q`` is drawn per episode (:meth:`caps` then reads the observation)."""
        self.cap = float(cap)
        setup = self.setups[0]
        if setup.decay_per_episode:
            self.q_cap = None
        elif isinstance(setup.Q, np.ndarray):
            self.q_cap = np.stack([self.cap * steady_state_clarity(s.gamma, s.decay(None)[0]) for s in self.setups])
        else:
            self.q_cap = np.array([cap * steady_state_clarity(s.gamma, s.Q) for s in self.setups])

    def caps(self, observation):
        """``cap * q_inf`` of every robot and cell, broadcasting against ``(B, N, cells)``."""
        if self.q_cap is None:
            gamma = np.array([s.gamma for s in self.setups])
            Q = self.setups[0].decay(observation)  # (B, cells)
            return self.cap * steady_state_clarity(gamma[None, :, None], Q[:, None, :])
        return self.q_cap[None, :, None] if self.q_cap.ndim == 1 else self.q_cap[None]

    def actions(self, v, x):
        """Planar velocities ``(B, N, 2)`` (m/s) -> joint actions ``(B, N, m)``, robot by robot."""
        return np.stack([s.velocity_to_action(v[:, i], x[:, i]) for i, s in enumerate(self.setups)], 1)

    def fly_to(self, goal_xy, x):
        """Velocities that fly each robot straight to ``goal_xy (B, N, 2)`` at its full speed, slowing to
        land on it within one step (as :class:`agents.greedy.GreedyPolicy`)."""
        delta = goal_xy - x[..., :2]
        dist = np.sqrt((delta**2).sum(-1, keepdims=True))
        speed = np.minimum(self.max_speed[None, :, None], dist / self.setups[0].dt)
        return np.where(dist > 0, delta / np.where(dist > 0, dist, 1.0) * speed, 0.0)


# --------------------------------------------------------------------------------------- ergodic
class TeamErgodicPolicy(TeamPolicy):
    """Multi-agent SMC (see the module docstring), one :class:`~agents.ergodic.ErgodicPolicy` per robot
    stepping the team's shared coverage integrals.

    Recurrent state per team: ``C`` (``sum_j int f_k(x_j) dt``), ``t`` (robot-time, ``N`` times the
    elapsed time), ``mu``, ``since`` and every robot's ``last`` velocity. Robot ``j``'s feedback is
    :meth:`ErgodicPolicy.smc_step` on ``C`` with the other robots' terms of this step already added, so
    every robot sees the same ``S_k``; with one robot this is ``ergodic-uniform`` / ``ergodic-clarity``
    exactly. Options: those of the single-robot policy (``modes``, ``s``, ``wall``, ``refresh``, ``cap``,
    ``twist``); the clarity target uses robot 0's sensing rate.
    """

    OPTIONS = ErgodicPolicy.OPTIONS

    def __init__(self, observation_space, action_space, config=None, target: str = "clarity", **options):
        self.where = f"team-ergodic-{target}"
        self.needs_decay = target == "clarity"
        super().__init__(observation_space, action_space, config)
        self.robots = [ErgodicPolicy(observation_space, action_space, config.robot_config(i), target=target, **options)
                       for i in range(self.n_robots)]
        self.basis = self.robots[0].basis
        self.refresh = self.robots[0].refresh

    def initial_state(self, batch_size: int):
        st = self.robots[0].initial_state(batch_size)
        st["last"] = np.zeros((batch_size, self.n_robots, 2))
        return st

    def act(self, observation, state, deterministic: bool = True):
        x, q, qt = self.split(observation)
        st = {k: v.copy() for k, v in state.items()}
        new = (st["t"] == 0) | (st["since"] >= self.refresh if self.refresh else st["t"] == 0)
        if np.any(new):
            grid = self.grid.shape
            team_map = q[new].max(1).reshape(-1, *grid)
            Q = self.robots[0].decay_maps(observation, new)
            st["mu"][new] = self.robots[0].target_coefficients(team_map, qt[new].reshape(-1, *grid), Q)
            st["C"][new] = 0.0
            st["t"][new] = 0.0
            st["since"][new] = 0.0
        dt, N = self.setups[0].dt, self.n_robots
        terms = [dt * self.basis(x[:, j, :2]) for j in range(N)] if N > 1 else []
        v = np.zeros((len(x), N, 2))
        C = t = None
        for i, pol in enumerate(self.robots):
            Ci = st["C"].copy()
            for j in range(N):
                if j != i:
                    Ci += terms[j]
            si = {"C": Ci, "t": st["t"] + (N - 1) * dt, "mu": st["mu"], "last": st["last"][:, i], "since": st["since"].copy()}
            v[:, i] = pol.smc_step(x[:, i, :2], si)
            st["last"][:, i] = si["last"]
            if i == 0:
                C, t = si["C"], si["t"]
        st["C"], st["t"] = C, t
        st["since"] += dt
        return self.actions(v, x), st


def _make_ergodic(target):
    def factory(env, arg=None, **kwargs) -> TeamErgodicPolicy:
        name = f"team-ergodic-{target}"
        opts = {**parse_options(arg, TeamErgodicPolicy.OPTIONS, name), **kwargs}
        return TeamErgodicPolicy.from_env(env, target=target, **opts)

    factory.__doc__ = f"Registry factory: ``'team-ergodic-{target}'`` or ``'team-ergodic-{target}:modes=10'``."
    return factory


make_team_ergodic_uniform = _make_ergodic("uniform")
make_team_ergodic_clarity = _make_ergodic("clarity")


# --------------------------------------------------------------------------------------- greedy
class TeamGreedyPolicy(TeamPolicy):
    """Greedy coverage with assignment (``team-greedy``).

    Each robot keeps a goal cell (``state["goal"] (B, N)``, flat index, -1 none) and hovers on it until
    that cell reaches its goal clarity ``min(q_T, cap * q_inf)`` in the map the robot holds. Robots that
    need a goal share out candidates: the cells of largest deficit, taken greedily at least ``spacing``
    footprint radii from each other and from the goals the other robots keep (so footprints do not pile
    up), assigned by ``linear_sum_assignment`` minimising ``-deficit + time_weight * travel time``.

    Options (spec ``"team-greedy:spacing=2,time_weight=0.01,cap=0.99"``): ``spacing`` (footprint radii,
    default 2), ``time_weight`` (deficit per second of travel, default 0.01: distance breaks near-ties),
    ``cap``.
    """

    OPTIONS = {"spacing": 2.0, "time_weight": 0.01, "cap": 0.99}
    where = "team-greedy"

    def __init__(self, observation_space, action_space, config=None, spacing: float = 2.0, time_weight: float = 0.01,
                 cap: float = 0.99):
        super().__init__(observation_space, action_space, config)
        spacing = option_number(self.where, "spacing", spacing, low=0)
        self.time_weight = float(option_number(self.where, "time_weight", time_weight, low=0))
        cap = option_number(self.where, "cap", cap, low=0, low_open=True, high=1)
        radii = np.array(config.robot_values("footprint_radius"), dtype=np.float64)
        self.spacing = float(spacing) * float(radii.max())
        self.init_caps(cap)

    def initial_state(self, batch_size: int):
        return {"goal": np.full((batch_size, self.n_robots), -1, dtype=np.int64)}

    def act(self, observation, state, deterministic: bool = True):
        from scipy.optimize import linear_sum_assignment

        x, q, qt = self.split(observation)
        B, N = x.shape[:2]
        goal_q = np.minimum(qt[:, None, :], self.caps(observation))  # (B, N, cells)
        deficit = goal_q - q
        goal = state["goal"].copy()
        safe = np.maximum(goal, 0)
        reached = np.take_along_axis(deficit, safe[..., None], 2)[..., 0] <= 0
        repick = (goal < 0) | reached
        for b in np.flatnonzero(repick.any(1)):
            pick = np.flatnonzero(repick[b])
            keep = np.flatnonzero(~repick[b])
            cand = self._candidates(deficit[b, pick].max(0), goal[b, keep], 2 * len(pick) + N)
            if not len(cand):
                goal[b, pick] = np.argmax(deficit[b, pick], axis=1)
                continue
            d = deficit[b][np.ix_(pick, cand)]
            dist = np.sqrt(((self._centres[cand][None] - x[b, pick, None, :2]) ** 2).sum(-1))
            cost = -d + self.time_weight * dist / self.max_speed[pick, None]
            cost = np.where(d > 0, cost, np.inf)
            rows, cols = linear_sum_assignment(np.where(np.isfinite(cost), cost, 1e9))
            goal[b, pick] = np.argmax(deficit[b, pick], axis=1)  # a robot left without a candidate
            ok = np.isfinite(cost[rows, cols])
            goal[b, pick[rows[ok]]] = cand[cols[ok]]
        v = self.fly_to(self._centres[goal], x)
        return self.actions(v, x), {"goal": goal}

    def _candidates(self, deficit, held, k: int) -> np.ndarray:
        """Up to ``k`` cells of largest positive ``deficit``, each at least ``spacing`` from the others
        and from the cells ``held``."""
        d = deficit.copy()
        for c in held:
            d[self._near(c)] = -np.inf
        out = []
        for _ in range(k):
            c = int(np.argmax(d))
            if not d[c] > 0:
                break
            out.append(c)
            d[self._near(c)] = -np.inf
        return np.array(out, dtype=np.int64)

    def _near(self, c: int) -> np.ndarray:
        return ((self._centres - self._centres[c]) ** 2).sum(-1) < self.spacing**2


def make_team_greedy(env, arg=None, **kwargs) -> TeamGreedyPolicy:
    """Registry factory: ``"team-greedy"`` or ``"team-greedy:spacing=3,time_weight=0"``."""
    opts = {**parse_options(arg, TeamGreedyPolicy.OPTIONS, "team-greedy"), **kwargs}
    return TeamGreedyPolicy.from_env(env, **opts)


# --------------------------------------------------------------------------------------- Lloyd
class TeamLloydPolicy(TeamPolicy):
    """Lloyd / Voronoi coverage on the deficit-weighted density (``team-lloyd``).

    Each step every robot's Voronoi cell (the grid cells nearer to it than to any other robot) is weighted
    by ``phi(p) = max(min(q_T, cap * q_inf) - q, 0)`` in the map it holds, and the robot flies to the
    cell's ``phi``-weighted centroid (at full speed, landing on it: one Lloyd step per control period).
    Sensing empties the density where the robot hovers, which need not move the centroid (a ring of
    deficit around the robot keeps it in the middle), so a robot at its centroid with no deficit left in
    its footprint flies instead to the largest deficit of its Voronoi cell and hovers there until that cell
    reaches its goal clarity (``state["goal"]``, -1: follow the centroid). A robot whose Voronoi cell has
    no deficit heads for the nearest cell that still has one. Options (``"team-lloyd:cap=0.99"``): ``cap``.
    """

    OPTIONS = {"cap": 0.99}
    where = "team-lloyd"

    def __init__(self, observation_space, action_space, config=None, cap: float = 0.99):
        super().__init__(observation_space, action_space, config)
        cap = option_number(self.where, "cap", cap, low=0, low_open=True, high=1)
        self.init_caps(cap)
        self.radius = np.array(config.robot_values("footprint_radius"), dtype=np.float64)
        grid = self._centres.reshape(*self.grid.shape, 2)
        self._axes = (grid[:, 0, 0], grid[0, :, 1])  # the cell centres' x (per row) and y (per column)

    def initial_state(self, batch_size: int):
        return {"goal": np.full((batch_size, self.n_robots), -1, dtype=np.int64)}

    def act(self, observation, state, deterministic: bool = True):
        x, q, qt = self.split(observation)
        B, N = x.shape[:2]
        caps = self.caps(observation)
        if q.strides[1] == 0 and (caps.shape[1] == 1 or (caps == caps[:, :1]).all()):  # one density for all
            q, caps = q[:, :1], caps[:, :1]
        phi = np.maximum(np.minimum(qt[:, None, :], caps) - q, 0.0)  # (B, N or 1, cells)
        dx = self._axes[0] - x[:, :, None, 0]
        dy = self._axes[1] - x[:, :, None, 1]
        d2 = ((dx * dx)[..., None] + (dy * dy)[..., None, :]).reshape(B, N, -1)  # (B, N, cells), C order
        mine = _argmin_robots(d2)[:, None, :] == np.arange(N)[None, :, None]  # the Voronoi cells
        w = phi * mine
        mass = w.sum(-1, keepdims=True)
        centroid = (w @ self._centres) / np.where(mass > 0, mass, 1.0)
        nearest = np.where(phi > 0, d2, np.inf).argmin(-1)  # the nearest cell with a deficit
        fallback = np.where((phi > 0).any(-1, keepdims=True), self._centres[nearest], x[..., :2])
        target = np.where(mass > 0, centroid, fallback)
        goal = state["goal"].copy()
        held = goal >= 0
        done = held & (np.take_along_axis(np.broadcast_to(phi, w.shape), np.maximum(goal, 0)[..., None], 2)[..., 0] <= 0)
        goal[done] = -1
        footprint = d2 <= self.radius[None, :, None] ** 2
        arrived = ((target - x[..., :2]) ** 2).sum(-1) <= (0.5 * self.radius[None]) ** 2
        idle = (goal < 0) & arrived & ~(footprint & (phi > 0)).any(-1) & (mass[..., 0] > 0)
        goal[idle] = w[idle].argmax(-1)
        target = np.where((goal >= 0)[..., None], self._centres[np.maximum(goal, 0)], target)
        return self.actions(self.fly_to(target, x), x), {"goal": goal}


def _argmin_robots(d2):
    """``d2.argmin(1)`` of ``(B, N, cells)`` (the first of equal minima), robot by robot over contiguous rows."""
    best, idx = d2[:, 0].copy(), np.zeros(d2.shape[::2], dtype=np.intp)
    for n in range(1, d2.shape[1]):
        closer = d2[:, n] < best
        idx[closer] = n
        np.minimum(best, d2[:, n], out=best)
    return idx


def make_team_lloyd(env, arg=None, **kwargs) -> TeamLloydPolicy:
    """Registry factory: ``"team-lloyd"`` or ``"team-lloyd:cap=0.95"``."""
    opts = {**parse_options(arg, TeamLloydPolicy.OPTIONS, "team-lloyd"), **kwargs}
    return TeamLloydPolicy.from_env(env, **opts)
