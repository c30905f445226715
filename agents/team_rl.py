"""A learned policy shared by the robots of a team (specs ``team-ppo:PATH`` and ``team-sac:PATH``).

The model is an SB3 policy trained on the team env's robot rows (``robot_rows=True``: every robot a batch
row, observing its own observation; ``clarity-gym train --env ClarityCoverageTeamDecay-v0``). As a
policy of the usual contract it answers the joint action: every robot's own observation is computed from
the team env's observation (the baselines' ``dict`` one, or the concatenated robot observations), the
model acts for each robot, and the actions are stacked ``(B, n_robots, 2)``. ``PATH`` is a policy file
(``.safetensors``; a pickled SB3 zip only with ``trust=1``), as for ``ppo:PATH``. The env must be the task
the model was trained on (every config field equal except ``obs_type``, ``ego_pool`` and ``obs_keys``;
the start, target map and prior, ``DISTRIBUTION_KEYS``, with a warning), else ``ValueError`` naming the
differing fields; the ``dict`` observation must carry the maps of the model's
``obs_keys`` (``decay``, ``estimate``), from which the robots' pooled ones are computed. A residual model
(trained with ``residual = "team-lloyd"``) corrects a team policy: the joint action is
``clip(base + scale * model)`` (:func:`clarity_gym.residual.residual_action`); it needs the env's ``dict``
observation, which the base reads.
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np

from clarity_gym.residual import VECTOR_KEYS, TeamRowsBase

from .base import Policy, wrong_env
from .options import parse_options
from .sb3_agent import OBS_FIELDS, ResidualModel, _same_space, check_task

__all__ = ["TeamRowsBase", "TeamSB3Policy", "make_team_ppo", "make_team_sac"]


class TeamSB3Policy(ResidualModel):
    """A loaded SB3 policy acting for every robot of a team (see the module docstring)."""

    def __init__(self, observation_space, action_space, config=None, path=None, algo: str = "ppo", device: str = "cpu",
                 trust: bool = False):
        super().__init__(observation_space, action_space, config)
        where = f"team-{algo}"
        if not path:
            raise ValueError(f"{where} policy needs a model path: '{where}:PATH/TO/model.safetensors'")
        if trust not in (True, False):
            raise ValueError(f"{where} option 'trust' must be 0 or 1, got {trust!r}")
        if config is None or not hasattr(config, "robot_config"):
            raise wrong_env(where, "a team env (ClarityCoverageTeam-v0 or ClarityCoverageTeamDecay-v0)", config)
        from clarity_gym.envs.team import TeamModel
        from clarity_gym.sb3 import load_policy

        loaded = load_policy(path, algo, trust=bool(trust), device=device)
        self.model, self.path, self.algo = loaded.policy, loaded.path, algo
        self.env_id = loaded.env_id
        self.env_kwargs = {k: v for k, v in (loaded.env_kwargs or {}).items() if k not in VECTOR_KEYS}
        self.residual, self.base = loaded.residual, None
        trained = self._check_task(config)
        obs_type = self.env_kwargs.get("obs_type", config.obs_type if trained is None else trained.obs_type)
        pool = trained.ego_pool if trained is not None else self.env_kwargs.get("ego_pool", config.ego_pool)
        keys = trained.obs_keys if trained is not None else tuple(self.env_kwargs.get("obs_keys", config.obs_keys))
        self.team_model = TeamModel(dataclasses.replace(config, obs_type=obs_type, ego_pool=pool, obs_keys=keys))
        if not _same_space(self.team_model.robot_observation_space(), self.model.observation_space):
            raise ValueError(f"{self.path}: the model's observation space {self.model.observation_space} is not a "
                             f"robot's observation of this team env ({self.team_model.robot_observation_space()})")
        if self.model.action_space.shape != action_space.shape[1:]:
            raise ValueError(f"{self.path}: model action shape {self.model.action_space.shape} is not a robot's "
                             f"action of this team env {action_space.shape[1:]}")
        same = _same_space(self.team_model.concat_observation_space(), observation_space)
        self._from_dict = not same
        if not same and not {"state", "clarity", "target"} <= set(getattr(observation_space, "spaces", {})):
            raise ValueError(f"{self.path}: the env observes {observation_space}, neither the dict observation "
                             f"nor the robots' {obs_type!r} observations the model was trained on")
        missing = sorted(set(keys) - set(getattr(observation_space, "spaces", {})))
        if self._from_dict and missing:
            raise ValueError(f"{self.path}: the model observes the maps {missing}, which this env's dict observation "
                             f"lacks: make the env with obs_keys={tuple(keys)!r}")
        if self.residual is not None and not self._from_dict:
            raise ValueError(f"{self.path} corrects {self.residual['policy']!r}, which reads the team's dict "
                             f"observation: run it in an env with obs_type='dict'")

    def _check_task(self, config):
        """The training env's config (``None`` when the model does not say); ``ValueError`` when this env
        is another task, a warning when it draws other episodes (:func:`agents.sb3_agent.check_task`)."""
        if self.env_id is None:
            return None
        import gymnasium as gym

        import clarity_gym  # noqa: F401

        env = gym.make(self.env_id, **self.env_kwargs)
        trained = env.unwrapped.config
        env.close()
        if type(trained) is not type(config):
            raise ValueError(f"{self.path}: trained on {self.env_id}, whose config type differs from this env's")
        check_task(self.path, self.env_id, config, trained, ignore=OBS_FIELDS)
        return trained

    def robot_observations(self, observation) -> dict:
        """Every robot's own observation ``{key: (B * N, k)}`` (row ``b * N + i``: robot ``i`` of team ``b``)."""
        m = self.team_model
        N = m.n_robots
        if self._from_dict:
            x = np.asarray(observation["state"], dtype=np.float64)
            B = len(x)
            grid = m.grid.shape
            maps = (B, N, *grid) if m.config.sharing == "range" else (B, *grid)
            extra = {k: np.asarray(observation[k], dtype=np.float64).reshape(B, *grid) for k in m.config.obs_keys}
            st = SimpleNamespace(
                x=x.reshape(B, N, m.state_dim),
                q=np.asarray(observation["clarity"], dtype=m.dtype).reshape(maps),
                q_target=np.asarray(observation["target"], dtype=m.dtype).reshape(B, *grid),
                Q=extra.get("decay"), mu=extra.get("estimate"),
            )
            per = m.observe_robots(st)
        else:
            per = {k: np.asarray(v) for k, v in observation.items()}
            B = len(next(iter(per.values())))
        return {k: v.reshape(B * N, -1) for k, v in per.items()}

    def act(self, observation, state, deterministic: bool = True):
        obs = self.robot_observations(observation)
        actions, _ = self.model.predict(obs, deterministic=deterministic)
        B = len(next(iter(obs.values()))) // self.team_model.n_robots
        return self.add_base(observation, np.asarray(actions).reshape(B, self.team_model.n_robots, -1), state)


def _make(algo):
    def factory(env, arg=None, **kwargs) -> TeamSB3Policy:
        path, _, rest = (arg or "").partition(",")
        opts = {**parse_options(rest, {"trust": False}, f"team-{algo}"), **kwargs}
        return TeamSB3Policy.from_env(env, path=path.strip() or None, algo=algo, **opts)

    factory.__doc__ = f"Registry factory: ``'team-{algo}:PATH'`` loads a {algo.upper()} policy file shared by the robots."
    return factory


make_team_ppo = _make("ppo")
make_team_sac = _make("sac")
