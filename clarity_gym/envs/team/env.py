"""``ClarityCoverageTeam-v0`` and ``ClarityCoverageTeamDecay-v0``: robot teams on a shared clarity map; the
single env (joint action), its native vector env, and the robot-rows vector env (one row per robot, for
a policy shared by the robots), all shells over :class:`~clarity_gym.envs.team.model.TeamModel`."""

from __future__ import annotations

import dataclasses

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ..base import ModelEnv, check_action
from ..vector import ModelVectorEnv
from ..coverage.env import ClarityCoverageEnv
from .config import RESET_KEYS, SPACE_KEYS, TeamConfig
from .model import TeamModel, robot_names
from .viewer import TeamViewer

__all__ = ["ClarityCoverageTeamEnv", "ClarityCoverageTeamRobotsVectorEnv", "ClarityCoverageTeamVectorEnv", "make_team_vector_env"]


class ClarityCoverageTeamEnv(ModelEnv):
    """A team of robots covers a region to a target clarity on a shared map (docs/teams.md).

    ## Description
    ``n_robots`` robots (default 4; single integrators at up to ``max_speed`` = 0.5 m/s, or Dubins boats),
    each with a disk sensor (radius 0.1 m, ``C = 1``, ``R = 0.5``), on the coverage task's map (the unit
    square in 50 x 50 cells, ``q0 = 0.1``, the Fig. 2 strips as targets). Measurements of different robots
    are independent, so the information rates of all robots covering a cell add,
    ``gamma(p) = sum_i C_i(x_i, p)^2 / R_i``, in ``dq/dt = gamma (1 - q)^2 - Q q^2`` (eq.
    clarity_dynamics), integrated exactly. ``max_speed``, ``footprint_radius`` and ``R`` may be given per
    robot (heterogeneous teams). ``sharing="global"`` (default): one fused map; ``"range"``: each robot its
    own map, merged with those within ``comm_radius`` by the cell-wise maximum (see
    :mod:`clarity_gym.envs.team.model`). Default starts: spread along ``y = 0.2`` (x = 0.2, 0.4, 0.6, 0.8).
    With one robot the env is ``ClarityCoverage-v0`` step for step.

    The coverage task's decay maps (``Q`` a number, an ``(nx, ny)`` map or ``"hotspots"``, drawn per
    episode), ``split`` and, with ``sharing="global"``, its ``field`` (the true quantity and the per-cell
    Kalman estimate beside the shared map; each cell the robots' windows cover takes one measurement per
    step with the fused rate, ``info["rmse"]``) apply to the team's map. ``sharing="range"`` with a
    ``field``, and ``correlation``, raise ``ValueError``. With one robot and a field, the truth, estimate
    and rmse are also ``ClarityCoverage-v0``'s.

    ## Action space
    ``Box(-1, 1, (n_robots, 2), float32)``: every robot's velocity as a fraction of its ``max_speed``
    (limited to it; Dubins: ``(n_robots, 1)`` turn rates). Out-of-box actions are clipped; an action of
    another shape or with NaN or inf raises ``ValueError``.

    ## Observation space (``obs_type="dict"``), float32
    | key       | space                                | meaning                                        |
    |-----------|--------------------------------------|------------------------------------------------|
    | `state`   | `Box((n_robots * n,))`               | robot states, robot by robot (`n = 2`; Dubins 3) |
    | `clarity` | `Box(0, 1, (nx * ny,))`; `"range"`: `(n_robots * nx * ny,)` | the map (each robot's map) flattened |
    | `target`  | `Box(0, 1, (nx * ny,))`              | target clarity q_T                             |
    | `decay`, `estimate` | `Box((nx * ny,))`          | with ``obs_keys``: the team's ``Q`` map, the field's estimate |

    ``obs_type="ego"``: every robot's own observation (below), concatenated robot by robot.
    ``obs_type="flat"``: the ``dict`` content as one float32 ``Box`` (``state``, ``clarity``, ``target``, the
    ``obs_keys`` maps, each flattened); ``"ego_flat"``: the ``ego`` content likewise (key by key, every
    robot's part of a key one after the other). ``env.unwrapped.model.flat_layout()`` gives
    ``[(key, slice)]``.

    ## Per-robot observation (PettingZoo env, robot-rows vector env)
    ``"ego"``: the coverage task's ego view of the robot on the map it holds (``position``,
    ``local_deficit``, ``global_deficit``, ``global_target``, with ``obs_keys`` ``global_decay`` and
    ``global_estimate``) and ``others``: the other robots' offsets ``2 (p_j - p_i) / (high - low)``,
    nearest first. ``"dict"``: ``state`` (own), ``others`` (the other robots' states, in robot order),
    ``clarity`` (the map it holds), ``target`` and the ``obs_keys`` maps (the team's). ``"flat"``: that
    ``dict`` view as one float32 ``Box``, in that key order; ``"ego_flat"``: the ego view likewise
    (``position``, ``local_deficit``, ``global_deficit``, ``global_target``, ``global_<obs_key>``,
    ``others``). ``env.unwrapped.model.robot_flat_layout()`` gives ``[(key, slice)]``.

    ## Reward
    Cooperative: the per-step decrease of the team's mean clarity deficit ``D = mean_p max(q_T - q, 0)``
    (``"range"``: of the robots' cell-wise maximum map). ``info`` holds the coverage metrics
    (``mean_deficit``, ``mean_error``, ``fraction_at_target``, ``t``), ``reward_deficit_decrease`` (the
    reward's term), ``sensing_gain_robot_0`` ... ``sensing_gain_robot_{N-1}`` (the deficit each robot's
    sensing removed this step, cells seen by several robots shared by their rates), ``collisions`` (pairs
    closer than ``min_separation`` this step), ``collisions_total`` and, with a field, ``rmse`` (the
    estimate's root-mean-square error over the cells). Every value is a number (no nested dicts), reset
    and step infos have the same keys.

    ## Episode end
    Terminates when every cell meets its target (``terminate_at_target``) or, with ``min_separation`` set
    and ``terminate_on_collision``, at a collision; truncates after ``round(horizon / dt)`` steps.

    ## Arguments
    ``gym.make("ClarityCoverageTeam-v0", render_mode=None, **config)`` with any field of
    :class:`~clarity_gym.envs.team.config.TeamConfig`; ``reset(options={...})`` changes fields from that
    reset on (except the space keys: ``n_robots``, ``sharing``, ``grid_shape``, ``bounds``, ``dynamics``,
    ``obs_type``, ``ego_pool``, ``obs_keys``). Unknown keys and invalid values raise ``ValueError`` naming them.

    ## Vector envs
    ``gym.make_vec(id, num_envs=N, **config)``: :class:`ClarityCoverageTeamVectorEnv`, ``N`` teams in one
    batch (float32 maps by default, ``dtype="float64"`` for bitwise parity with ``N`` single envs).
    ``robot_rows=True``: :class:`ClarityCoverageTeamRobotsVectorEnv`, one row per robot (for one policy
    shared by the robots).
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 30}
    env_id = "ClarityCoverageTeam-v0"
    config_cls = TeamConfig
    model_cls = TeamModel
    space_keys = SPACE_KEYS
    reset_keys = RESET_KEYS

    batch_info = staticmethod(ClarityCoverageEnv.batch_info)  # the coverage task's info and reward terms

    @staticmethod
    def trail_points(state) -> np.ndarray:
        return state.x[..., :2]

    @classmethod
    def make_viewer(cls, config, render_mode):
        return TeamViewer(config.render_size, render_mode, cls.metadata["render_fps"])

    @staticmethod
    def draw(viewer, model, state, trail):
        q = state.q.max(0) if model.config.sharing == "range" else state.q  # one row: no batch axis
        return viewer.draw(model.grid, q, state.q_target, state.x, model.config.robot_values("footprint_radius"), trail)

    def observe_robots(self):
        """Every robot's own observation: ``{key: (n_robots, ...)}`` (the PettingZoo env's); a flat
        ``obs_type``: one array ``(n_robots, n)``."""
        if self._state is None:
            raise RuntimeError("call reset() before observe_robots()")
        per = self.model.observe_robots(self._state)
        return {k: v[0] for k, v in per.items()} if isinstance(per, dict) else per[0]


class ClarityCoverageTeamVectorEnv(ModelVectorEnv):
    """``num_envs`` teams (:class:`ClarityCoverageTeamEnv`) on one leading batch axis.

    Arguments, seeding, autoreset and info layout: :class:`~clarity_gym.envs.vector.ModelVectorEnv`.
    ``dtype``: the maps' float type, ``"float32"`` (default) or ``"float64"`` (bitwise parity with single
    envs). ``device=``: torch tensors on that device (the same model; a ``field`` stays on numpy).
    ``env_configs``: per-env ``start``, ``heading``, ``target``, ``target_kwargs``, ``q0``,
    ``split``.
    """

    env_cls = ClarityCoverageTeamEnv
    default_dtype = "float32"

    def _init_render(self):
        super()._init_render()
        if self.render_mode is not None:  # every robot's trail
            self._trail = np.zeros((*self._trail.shape[:2], self.config.n_robots, 2))


class _RobotsModel(TeamModel):
    """The team model observing every robot's own observation, concatenated robot by robot."""

    observation_space = TeamModel.concat_observation_space
    observe = TeamModel.observe_concat


class _RobotsEnv(ClarityCoverageTeamEnv):
    model_cls = _RobotsModel


class _TeamsOfRobots(ClarityCoverageTeamVectorEnv):
    env_cls = _RobotsEnv


class ClarityCoverageTeamRobotsVectorEnv(VectorEnv):
    """Team envs seen robot by robot: ``num_envs`` rows, one per robot, ``num_envs / n_robots`` teams.

    For one policy shared by all robots (parameter sharing): row ``t * n_robots + i`` is robot ``i`` of
    team ``t``, observing its own observation (:meth:`TeamModel.robot_observation_space`) and acting with
    ``Box(-1, 1, (2,))``; every row of a team gets the team's (cooperative) reward, termination and
    truncation. Infos are the team's, repeated per row, except the per-robot ``sensing_gain_robot_i``:
    a row has ``sensing_gain``, its robot's own.

    ``row_reward="own"`` gives each row its robot's part of the team reward instead: its sensing gain
    plus an equal share of the decay, ``gain_i + (r - sum_j gain_j) / N`` (the rows of a team still add
    up to the team's reward; a robot is credited with what its own sensing removed).

    ``gym.make_vec(id, num_envs=N, robot_rows=True, **kwargs)``; the other arguments are those of
    :class:`ClarityCoverageTeamVectorEnv` (for the teams). ``reset(seed=s)`` seeds team ``t`` with
    ``s + t``; a list of seeds gives one per row, of which each team's first robot's is used.
    ``render()`` returns one frame per team.
    """

    def __init__(self, num_envs: int = 1, config=None, *, autoreset_mode=AutoresetMode.NEXT_STEP, row_reward: str = "team",
                 **kwargs):
        if row_reward not in ("team", "own"):
            raise ValueError(f"row_reward must be 'team' or 'own', got {row_reward!r}")
        self.row_reward = row_reward
        names = {f.name for f in dataclasses.fields(TeamConfig)}
        overrides = {k: v for k, v in kwargs.items() if k in names}
        N = ClarityCoverageTeamEnv.make_config(config, overrides).n_robots
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1 or num_envs % N:
            raise ValueError(f"num_envs must be a positive multiple of n_robots ({N}) with robot_rows=True, got {num_envs!r}")
        self.teams = _TeamsOfRobots(num_envs // N, config, autoreset_mode=autoreset_mode, **kwargs)
        self.n_robots = N
        self.num_envs = int(num_envs)
        self.config = self.teams.config
        self.env_id = self.teams.env_id
        self.metadata = dict(self.teams.metadata)
        self.render_mode = self.teams.render_mode
        self.autoreset_mode = self.teams.autoreset_mode
        model = self.teams.model
        self.single_observation_space = model.robot_observation_space()
        self.single_action_space = model.robot_action_space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)

    def reset(self, *, seed=None, options=None):
        if seed is not None and not isinstance(seed, (int, np.integer)):
            seed = list(seed)
            if len(seed) != self.num_envs:
                raise ValueError(f"seed list must have one seed per row ({self.num_envs}), got {len(seed)}")
            seed = seed[:: self.n_robots]
        if options and "reset_mask" in options:
            options = {**options, "reset_mask": self._team_mask(options["reset_mask"])}
        obs, infos = self.teams.reset(seed=seed, options=options)
        return self._rows(obs), self._row_infos(infos)

    def step(self, actions):
        a = check_action("actions", actions, self.action_space.shape, batched=True)
        obs, reward, term, trunc, infos = self.teams.step(a.reshape(-1, self.n_robots, *a.shape[1:]))
        N = self.n_robots
        rows = self._row_infos(infos)
        rewards = np.repeat(reward, N)
        if self.row_reward == "own":
            gain = rows["sensing_gain"]
            if "final_info" in rows:  # an ending team's step terms are in its final info
                gain = np.where(rows["_final_info"], rows["final_info"]["sensing_gain"], gain)
            team_gain = gain.reshape(-1, N).sum(1)
            rewards = gain + np.repeat((reward - team_gain) / N, N)
        return self._rows(obs), rewards, np.repeat(term, N), np.repeat(trunc, N), rows

    def team_observation(self) -> dict:
        """The teams' joint ``dict`` observation now (``T`` rows, the team baselines'), e.g. for a team
        policy that a residual robot policy corrects."""
        return self.teams._observe(self.teams.model.observe_dict)

    def render(self):
        return self.teams.render()

    def close_extras(self, **kwargs):
        self.teams.close()

    # -- rows -----------------------------------------------------------------------------------
    def _team_mask(self, mask):
        mask = np.asarray(mask)
        if mask.shape != (self.num_envs,) or mask.dtype != np.bool_:
            raise ValueError(f"options['reset_mask'] must be a bool array of shape ({self.num_envs},), got {mask!r}")
        return mask.reshape(-1, self.n_robots).any(1)

    def _rows(self, obs):
        """Teams' concatenated robot observations ``(T, N * k)`` -> rows ``(T * N, k)``."""
        if not isinstance(obs, dict):
            return obs.reshape(self.num_envs, -1)
        return {k: v.reshape(self.num_envs, -1) for k, v in obs.items()}

    def _row_infos(self, infos: dict) -> dict:
        N = self.n_robots
        gains = [f"sensing_gain_{name}" for name in robot_names(N)]
        masks = [f"_{g}" for g in gains]
        out = {}
        for k, v in infos.items():
            if k == "final_obs":
                rows = np.full(self.num_envs, None, dtype=object)
                for t in np.flatnonzero([o is not None for o in v]):
                    for i in range(N):
                        o = v[t]
                        rows[t * N + i] = ({key: a.reshape(N, -1)[i] for key, a in o.items()} if isinstance(o, dict)
                                           else o.reshape(N, -1)[i])
                out[k] = rows
            elif k in gains:
                if k == gains[0]:
                    out["sensing_gain"] = np.stack([infos[g] for g in gains], 1).reshape(-1)
            elif k in masks:
                if k == masks[0]:
                    out["_sensing_gain"] = np.repeat(v, N)
            elif isinstance(v, dict):
                out[k] = self._row_infos(v)
            else:
                out[k] = np.repeat(v, N)
        return out


def make_team_vector_env(num_envs: int = 1, config=None, *, robot_rows: bool = False, **kwargs):
    """The vector entry point of the team ids: :class:`ClarityCoverageTeamVectorEnv` (``num_envs``
    teams) or, with ``robot_rows=True``, :class:`ClarityCoverageTeamRobotsVectorEnv` (``num_envs`` rows,
    one per robot; ``row_reward``)."""
    if not isinstance(robot_rows, bool):
        raise ValueError(f"robot_rows must be a bool, got {robot_rows!r}")
    if robot_rows:
        return ClarityCoverageTeamRobotsVectorEnv(num_envs, config, **kwargs)
    if "row_reward" in kwargs:
        raise ValueError("row_reward is an option of the robot rows: pass robot_rows=True")
    return ClarityCoverageTeamVectorEnv(num_envs, config, **kwargs)
