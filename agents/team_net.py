"""The learned team policy ``team-net:PATH``: one :class:`clarity_gym.team_net.TeamNet` flown by every robot of a
team on its own view and its neighbours (any team size, any grid, either sharing), trained by imitation of a
centralised expert (``clarity-gym train --algo dagger``; :mod:`clarity_gym.imitation`).

``PATH`` is a team-net file (``.safetensors``; :func:`clarity_gym.team_net.load_team_net`). The policy reads
the team env's ``dict`` observation. Flown in an env whose config differs from its training env's, it warns
once (:class:`~agents.sb3_agent.ModelTaskWarning`) naming the keys; it refuses a robot model other than the
training one (dynamics), which changes what its actions mean. A residual net (trained with ``base =
"team-lloyd"``) corrects its base team policy, named in the file and made here in the env.
"""

from __future__ import annotations

import warnings
from types import SimpleNamespace

import numpy as np

from clarity_gym.policy_file import check_env_id

from .base import Policy, wrong_env
from .options import parse_options
from .sb3_agent import ModelTaskWarning, config_differences

__all__ = ["TeamNetPolicy", "make_team_net"]


class TeamNetPolicy(Policy):
    """A loaded team net acting for every robot of a team (see the module docstring)."""

    where = "team-net"

    def __init__(self, observation_space, action_space, config=None, path=None):
        super().__init__(observation_space, action_space, config)
        if not path:
            raise ValueError("team-net policy needs a model path: 'team-net:PATH/TO/model.safetensors'")
        if config is None or not hasattr(config, "robot_config"):
            raise wrong_env(self.where, "a team env (ClarityCoverageTeam-v0 or ClarityCoverageTeamDecay-v0)", config)
        if not {"state", "clarity", "target"} <= set(getattr(observation_space, "spaces", {})):
            raise ValueError(f"{self.where} reads the team's dict observation: make the env with obs_type='dict'")
        from pathlib import Path

        from clarity_gym.team_net import TeamFeatures, load_team_net

        self.net, header = load_team_net(path)
        self.path = Path(path)
        env_id = check_env_id(header["env_id"], self.path)
        self.features = TeamFeatures(config, header["sizes"]["neighbours"])
        if self.features.n_position != header["sizes"]["n_position"]:
            raise ValueError(f"{self.path}: trained for robots with {header['sizes']['n_position']} position inputs, "
                             f"this env's robots ({config.dynamics}) have {self.features.n_position}")
        self._warn_if_other_task(env_id, header["env_kwargs"], config)
        self.base = None
        if header["base"] is not None:  # a residual net: its base is a team baseline, made in this env
            from .base import make_policy
            from .team_plan import BASES

            if header["base"].partition(":")[0] not in BASES:
                raise ValueError(f"{self.path}: a residual team net's base must be one of {sorted(BASES)}, "
                                 f"got {header['base']!r}")
            self.base = make_policy(header["base"], SimpleNamespace(observation_space=observation_space,
                                                                    action_space=action_space, config=config))

    def initial_state(self, batch_size: int):
        return None if self.base is None else self.base.initial_state(batch_size)

    def _warn_if_other_task(self, env_id, env_kwargs, config):
        import gymnasium as gym

        import clarity_gym  # noqa: F401

        env = gym.make(env_id, **env_kwargs)
        trained = env.unwrapped.config
        env.close()
        if trained.dynamics != config.dynamics:
            raise ValueError(f"{self.path}: trained with dynamics {trained.dynamics!r}, this env's robots are {config.dynamics!r}")
        if type(trained) is type(config):
            diff = config_differences(config, trained, ("obs_type",))
            if diff:
                warnings.warn(f"{self.path}: flown outside its training env ({env_id}), which differs in "
                              f"{', '.join(diff)}", ModelTaskWarning, stacklevel=4)

    def act(self, observation, state, deterministic: bool = True):
        from clarity_gym.team_net import net_actions, net_inputs

        f, state = net_inputs(self.features, self.base, observation, state)
        B = len(f["position"]) // self.features.n_robots
        return net_actions(self.net, f).reshape(B, self.features.n_robots, -1).astype(np.float32), state


def make_team_net(env, arg=None, **kwargs) -> TeamNetPolicy:
    """Registry factory: ``'team-net:PATH'`` loads a team-net file."""
    path, _, rest = (arg or "").partition(",")
    opts = {**parse_options(rest, {}, "team-net"), **kwargs}
    return TeamNetPolicy.from_env(env, path=path.strip() or None, **opts)
