"""The team coverage task (docs/teams.md): several robots on one clarity map. Config, model (fused exact
clarity step, map sharing), viewer, the single and vector envs (:mod:`.env`) and the PettingZoo
``ParallelEnv`` (:mod:`.parallel`). The env class docstring (:class:`ClarityCoverageTeamEnv`) is its
documentation."""

from .config import PER_ROBOT_KEYS, RESET_KEYS, SHARING, SPACE_KEYS, TeamConfig
from .env import ClarityCoverageTeamEnv, ClarityCoverageTeamRobotsVectorEnv, ClarityCoverageTeamVectorEnv, make_team_vector_env
from .model import TeamModel, TeamState, robot_names

__all__ = [
    "PER_ROBOT_KEYS",
    "RESET_KEYS",
    "SHARING",
    "SPACE_KEYS",
    "ClarityCoverageTeamEnv",
    "ClarityCoverageTeamRobotsVectorEnv",
    "ClarityCoverageTeamVectorEnv",
    "TeamConfig",
    "TeamModel",
    "TeamState",
    "make_team_vector_env",
    "robot_names",
]
