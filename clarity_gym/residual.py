"""Residual RL (Johannink et al. 2019): a learned correction to a base policy of the contract.

The env steps with ``clip(base(obs) + scale * action)`` (:func:`residual_action`): in training through
:func:`VecResidualAction`, an SB3 ``VecEnv`` wrapper, and in acting by the policy file's model, which
records the base's spec. On the robot rows of a team env (``robot_rows=True``) the base is a team policy:
:class:`TeamRowsBase` lets it act for the rows from the teams' joint ``dict`` observation.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

__all__ = ["VECTOR_KEYS", "TeamRowsBase", "VecResidualAction", "base_env_kwargs", "make_base", "residual_action"]

#: Vector-env keywords of a team env's robot rows that are no config fields.
VECTOR_KEYS = ("robot_rows", "row_reward")


def residual_action(base, delta, scale: float, action_space: spaces.Box) -> np.ndarray:
    """A residual policy's action: the base policy's action plus ``scale`` times the learned correction,
    clipped to the action space, ``clip(base + scale * delta, low, high)``."""
    a = np.asarray(base, np.float64) + scale * np.asarray(delta, np.float64)
    return np.clip(a, action_space.low, action_space.high).astype(action_space.dtype)


def base_env_kwargs(env_kwargs: dict) -> dict:
    """The env keywords of the env a base policy acts in: the training env's, except that on a team's
    robot rows the base is a team policy acting on the team's ``dict`` observation."""
    if not env_kwargs.get("robot_rows"):
        return dict(env_kwargs)
    return {**{k: v for k, v in env_kwargs.items() if k not in VECTOR_KEYS}, "obs_type": "dict"}


def make_base(base, env_id: str, env_kwargs: dict):
    """The base policy: ``base`` itself if it has ``predict``, else ``base(env)`` for one env of the task
    (:func:`base_env_kwargs`), closed afterwards. ``ValueError`` when neither gives a policy."""
    if callable(getattr(base, "predict", None)):
        return base
    if not callable(base):
        raise ValueError(f"residual_base must be a policy (with predict) or a factory env -> policy, got {base!r}")
    import gymnasium as gym

    env = gym.make(env_id, **base_env_kwargs(env_kwargs))
    try:
        made = base(env)
    finally:
        env.close()
    if not callable(getattr(made, "predict", None)):
        raise ValueError(f"residual_base factory {base!r} returned {made!r}, not a policy with predict")
    return made


class TeamRowsBase:
    """A team policy acting for the robot rows of :class:`clarity_gym.envs.team.ClarityCoverageTeamRobotsVectorEnv`
    (the base of a residual robot policy in training): ``predict`` reads the teams' joint ``dict``
    observation from ``rows_env`` (the rows' own observations are not enough for it) and returns one
    action per row ``(T * N, 2)``; a team starts an episode where any of its rows does."""

    def __init__(self, team_policy, rows_env):
        self.team_policy, self.rows_env = team_policy, rows_env

    def predict(self, observation=None, state=None, episode_start=None, deterministic: bool = True):
        N = self.rows_env.n_robots
        starts = None if episode_start is None else np.asarray(episode_start, bool).reshape(-1, N).any(1)
        actions, state = self.team_policy.predict(self.rows_env.team_observation(), state, starts, deterministic)
        actions = np.asarray(actions)
        return actions.reshape(-1, actions.shape[-1]), state


def VecResidualAction(venv, base, scale: float):
    """An SB3 ``VecEnv`` wrapper for residual RL: the policy's action ``a`` is a correction to ``base``'s
    (a policy of the contract, acting on the same observations with its own recurrent state, reset at
    each episode's start), and the wrapped env steps with :func:`residual_action`
    ``clip(base(obs) + scale * a)``. The rollout buffer keeps ``a``."""
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class _VecResidualAction(VecEnvWrapper):
        def __init__(self, venv):
            super().__init__(venv)
            self.base, self.scale = base, float(scale)
            self._obs = self._state = None
            self._starts = np.ones(self.num_envs, bool)

        def reset(self):
            self._obs = self.venv.reset()
            self._state, self._starts = None, np.ones(self.num_envs, bool)
            return self._obs

        def step_async(self, actions):
            a_base, self._state = self.base.predict(self._obs, self._state, self._starts, deterministic=True)
            self.venv.step_async(residual_action(a_base, actions, self.scale, self.action_space))

        def step_wait(self):
            obs, rewards, dones, infos = self.venv.step_wait()
            self._obs, self._starts = obs, np.asarray(dones, bool)
            return obs, rewards, dones, infos

    return _VecResidualAction(venv)
