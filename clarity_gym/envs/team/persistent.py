"""``ClarityPersistentTeam-v0``: a team on one map on batteries, sharing charging stations that charge one
robot at a time (the mEclares setting; docs/persistent.md). The team model with the battery part
(:mod:`~clarity_gym.envs.coverage.battery`, its queue): config, joint env, native vector env; the PettingZoo
form is :func:`clarity_gym.envs.team.parallel.parallel_env` of this id."""

from __future__ import annotations

from dataclasses import dataclass

from ..coverage.battery import BatteryKeys
from ..coverage.persistent import ClarityPersistentEnv, PersistentDefaults
from .config import TeamConfig
from .env import ClarityCoverageTeamEnv, ClarityCoverageTeamVectorEnv

__all__ = ["ClarityPersistentTeamEnv", "ClarityPersistentTeamVectorEnv", "PersistentTeamConfig", "make_vector_env"]


@dataclass(frozen=True)
class PersistentTeamConfig(PersistentDefaults, TeamConfig, BatteryKeys):
    """The team task's keys plus the battery's (:class:`~clarity_gym.envs.coverage.battery.BatteryKeys`),
    every robot with its own battery of the same keys.

    Defaults: ``ClarityPersistent-v0``'s map, sensor and battery over 600 s (32 x 32 cells, ``R = 0.05``,
    ``Q = 0.15``, a random target map, 0.5 m/s, 36 kJ, one station at the origin) with 3 robots at random
    starts sharing the station: it charges one robot at a time (the first to arrive; ties by index).
    """

    n_robots: int = 3

    METRICS = ("depleted", "mean_deficit", "time_charging", "time_waiting")

    def __post_init__(self):
        super().__post_init__()
        self.check_battery()


class ClarityPersistentTeamEnv(ClarityCoverageTeamEnv):
    """``n_robots`` robots (default 3) on ``ClarityPersistent-v0``'s map, each on a battery, sharing the
    charging stations, which charge one robot per step (the queue, :mod:`~clarity_gym.envs.coverage.battery`).

    Spaces, reward and per-robot views are the team env's (:class:`ClarityCoverageTeamEnv`) plus the
    battery's entries: ``soc (N,)`` and ``station (2 N,)`` (every robot's offset to its nearest station)
    in the joint observation, ``soc (1,)`` and ``station (2,)`` in a robot's own. The reward loses
    ``depletion_penalty`` when a robot depletes; the episode then terminates (any robot). ``info`` adds
    ``soc_min`` (the lowest robot's), ``depleted``, ``time_charging`` and ``time_waiting`` (team totals, s) and per
    robot ``soc_robot_i``, ``depleted_robot_i``, ``time_charging_robot_i``, ``time_waiting_robot_i``.
    With one robot the env is ``ClarityPersistent-v0`` step for step (same config keys).
    """

    env_id = "ClarityPersistentTeam-v0"
    config_cls = PersistentTeamConfig
    batch_info = staticmethod(ClarityPersistentEnv.batch_info)


class ClarityPersistentTeamVectorEnv(ClarityCoverageTeamVectorEnv):
    """``num_envs`` :class:`ClarityPersistentTeamEnv` teams on one leading batch axis (numpy, or torch with
    ``device=``)."""

    env_cls = ClarityPersistentTeamEnv


def make_vector_env(num_envs: int = 1, config=None, **kwargs):
    """The vector entry point of ``ClarityPersistentTeam-v0``: :class:`ClarityPersistentTeamVectorEnv`
    (robot rows, ``robot_rows=True``, are not offered for this id yet)."""
    if kwargs.get("robot_rows"):
        raise ValueError("robot_rows=True is not supported for ClarityPersistentTeam-v0 (use the joint or PettingZoo env)")
    kwargs.pop("robot_rows", None)
    return ClarityPersistentTeamVectorEnv(num_envs, config, **kwargs)
