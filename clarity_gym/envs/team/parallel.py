"""The team task as a PettingZoo ``ParallelEnv``: agents ``robot_0 .. robot_{N-1}``, each with its own
observation and action, a cooperative reward, per-robot terms in the infos.

>>> from clarity_gym.envs.team.parallel import parallel_env
>>> env = parallel_env("ClarityCoverageTeamDecay-v0", obs_type="ego")          # doctest: +SKIP
>>> obs, infos = env.reset(seed=0)                                              # doctest: +SKIP
>>> obs, rewards, terms, truncs, infos = env.step({a: env.action_space(a).sample() for a in env.agents})  # doctest: +SKIP

A shell over the single team env (:class:`~clarity_gym.envs.team.env.ClarityCoverageTeamEnv`), so both
run the same batched model and give the same episodes for the same seed and actions.
"""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from ..base import check_action
from ..coverage.observations import OBS_KEYS
from .model import robot_names

__all__ = ["ClarityCoverageTeamParallelEnv", "parallel_env"]


class ClarityCoverageTeamParallelEnv(ParallelEnv):
    """``parallel_env(env_id="ClarityCoverageTeam-v0", render_mode=None, **config)``: a registered team id
    (its registered settings) with config overrides, as in ``gym.make``.

    - ``observation_space(agent)``: the robot's own observation (``obs_type="ego"``: its ego view of the
      map it holds and the others' offsets; ``"dict"``: its state, the others' states, its map, the
      target; ``"flat"`` / ``"ego_flat"``: that dict / ego view as one float32 ``Box``, for SuperSuit's
      ``flatten_v0`` / ``pad_observations_v0`` and RLlib, layout ``env.env.model.robot_flat_layout()``);
      see :class:`~clarity_gym.envs.team.env.ClarityCoverageTeamEnv`.
    - ``action_space(agent)``: ``Box(-1, 1, (2,))``, the robot's velocity over its ``max_speed``.
    - ``step(actions)``: one action per live agent (a missing or unknown agent, or an action the
      Gymnasium envs refuse: of another shape, complex, non-numeric, NaN or inf, raises ``ValueError``
      naming it). Every agent gets the team's reward (the decrease of the
      mean deficit), termination and truncation; all agents leave together when the episode ends.
    - infos: the team's metrics (``mean_deficit``, ``fraction_at_target``, ``collisions``,
      ``reward_deficit_decrease``, ...) and the agent's own ``sensing_gain`` (the deficit its sensing
      removed this step), all numbers.
    - ``reset(seed, options)``: config keys in ``options`` change the config from that reset on (as the
      Gymnasium env's); other keys are ignored with a warning.
    - ``state()``: the global state for centralised critics: the robot states, the team's map, the
      target and the ``obs_keys`` maps (``decay``, ``estimate``), flat (``state_space``).
    """

    metadata = {"name": "clarity_coverage_team_v0", "render_modes": ["human", "rgb_array"], "render_fps": 30, "is_parallelizable": True}

    def __init__(self, env_id: str = "ClarityCoverageTeam-v0", render_mode: str | None = None, **config):
        import clarity_gym  # noqa: F401  (registers the ids)

        self.env = gym.make(env_id, render_mode=render_mode, **config).unwrapped
        if not hasattr(self.env, "observe_robots"):
            raise ValueError(f"{env_id} is not a team env id; use ClarityCoverageTeam-v0 or ClarityCoverageTeamDecay-v0")
        self.env_id = env_id
        self.render_mode = render_mode
        self.possible_agents = robot_names(self.env.config.n_robots)
        self.agents: list[str] = []
        model = self.env.model
        self._obs_spaces = {a: model.robot_observation_space() for a in self.possible_agents}
        self._act_spaces = {a: model.robot_action_space() for a in self.possible_agents}
        N, maps = len(self.possible_agents), np.zeros(2 * model._cells, np.float32)
        extra = [tuple(np.full(model._cells, b, np.float32) for b in OBS_KEYS[k]) for k in self.env.config.obs_keys]
        low = np.concatenate([np.tile(model.state_low, N).astype(np.float32), maps, *(e[0] for e in extra)])
        high = np.concatenate([np.tile(model.state_high, N).astype(np.float32), maps + 1, *(e[1] for e in extra)])
        self.state_space = spaces.Box(low, high, dtype=np.float32)
        self._config_keys = {f.name for f in dataclasses.fields(self.env.config)}

    @property
    def config(self):
        return self.env.config

    def observation_space(self, agent):
        """The agent's observation space (the same object at every call)."""
        return self._obs_spaces[agent]

    def action_space(self, agent):
        """The agent's action space (the same object at every call)."""
        return self._act_spaces[agent]

    def reset(self, seed: int | None = None, options: dict | None = None):
        if options is not None and not isinstance(options, dict):
            raise ValueError(f"reset options must be a dict, got {options!r}")
        options = dict(options or {})
        ignored = sorted(set(options) - self._config_keys)
        if ignored:
            gym.logger.warn(f"{self.env_id} parallel env: reset options {ignored} are not config keys; ignored")
        config = {k: v for k, v in options.items() if k in self._config_keys}
        _, info = self.env.reset(seed=seed, options=config or None)
        self.agents = list(self.possible_agents)
        return self._observations(), self._infos(info)

    def step(self, actions: dict):
        if not self.agents:
            raise RuntimeError("step() after the episode ended: call reset()")
        if not isinstance(actions, dict):
            raise ValueError(f"actions must be a dict of agent -> action, got {type(actions).__name__}")
        missing = [a for a in self.agents if a not in actions]
        unknown = [a for a in actions if a not in self.agents]
        if missing or unknown:
            raise ValueError(f"actions must hold one action per live agent; missing {missing}, unknown {unknown}")
        shape = self._act_spaces[self.agents[0]].shape
        joint = np.zeros((len(self.possible_agents), *shape))
        for i, a in enumerate(self.possible_agents):
            joint[i] = check_action(f"action of {a}", actions[a], shape)
        _, reward, term, trunc, info = self.env.step(joint)
        obs, infos = self._observations(), self._infos(info)
        agents = self.agents
        rewards = {a: reward for a in agents}
        terms = {a: term for a in agents}
        truncs = {a: trunc for a in agents}
        if term or trunc:
            self.agents = []
        return obs, rewards, terms, truncs, infos

    def render(self):
        return self.env.render()

    def close(self):
        self.env.close()

    def state(self) -> np.ndarray:
        """Robot states, the team's map and the target, concatenated (float32)."""
        st = self.env.state
        if st is None:
            raise RuntimeError("call reset() before state()")
        q = self.env.model.team_map(st.q)
        extra = self.env.model.extra_maps(st).values()
        s = np.concatenate([st.x[0].ravel(), q[0].ravel(), st.q_target[0].ravel(), *(v[0] for v in extra)]).astype(np.float32)
        return np.clip(s, self.state_space.low, self.state_space.high)

    # -- helpers --------------------------------------------------------------------------------
    def _observations(self) -> dict:
        per = self.env.observe_robots()
        if not isinstance(per, dict):  # a flat obs_type: one row per robot
            return {a: per[i] for i, a in enumerate(self.possible_agents)}
        return {a: {k: v[i] for k, v in per.items()} for i, a in enumerate(self.possible_agents)}

    def _infos(self, info: dict) -> dict:
        gains = {f"sensing_gain_{a}": a for a in self.possible_agents}
        team = {k: v for k, v in info.items() if k not in gains}
        return {a: {**team, "sensing_gain": info.get(f"sensing_gain_{a}", 0.0)} for a in self.possible_agents}


def parallel_env(env_id: str = "ClarityCoverageTeam-v0", render_mode: str | None = None, **config) -> ClarityCoverageTeamParallelEnv:
    """:class:`ClarityCoverageTeamParallelEnv` of a registered team id, with config overrides."""
    return ClarityCoverageTeamParallelEnv(env_id, render_mode=render_mode, **config)
