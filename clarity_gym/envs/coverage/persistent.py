"""``ClarityPersistent-v0``: persistent monitoring on a battery (docs/persistent.md). The coverage task
(:class:`~clarity_gym.envs.coverage.model.CoverageModel`, the same exact clarity step) with the battery
part (:mod:`~clarity_gym.envs.coverage.battery`): its config, single env and native vector env."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from ..._backend import indicator
from .battery import BatteryKeys
from .config import RESET_KEYS, SPACE_KEYS, CoverageConfig
from .env import ClarityCoverageEnv, ClarityCoverageVectorEnv

__all__ = ["ClarityPersistentEnv", "ClarityPersistentVectorEnv", "PersistentConfig", "PersistentDefaults"]


@dataclass(frozen=True)
class PersistentDefaults:
    """The map and horizon defaults of the battery ids (one robot or a team): the decaying benchmark's map
    and robot over 600 s; placed first among a config's bases, they replace the task's defaults."""

    grid_shape: tuple[int, int] = (32, 32)
    R: Any = 0.05
    Q: Any = 0.15
    target: Any = "random"
    start: Any = "random"
    horizon: float = 600.0
    terminate_at_target: bool = False


@dataclass(frozen=True)
class PersistentConfig(PersistentDefaults, CoverageConfig, BatteryKeys):
    """The coverage task's keys plus the battery's (:class:`~clarity_gym.envs.coverage.battery.BatteryKeys`).

    Defaults: the decaying benchmark's robot and map (``ClarityCoverageDecay-v0``: 32 x 32 cells,
    ``R = 0.05``, ``Q = 0.15``, a random target map and start, 0.5 m/s) over ``horizon = 600`` s, and a
    battery from the paper's Fig. 1 figures: ``p_idle = 0.2`` kW (its ``p1``, the power to stay aloft),
    ``battery_capacity = 36`` kJ (its ``p0``: ``E_cap / p_idle = 180`` s of hover), and Eclares' quadratic
    motion term ``p_move = 0.8`` kW/(m/s)^2, which doubles the draw at full speed (``p_idle + p_move v^2 =
    0.4`` kW at 0.5 m/s: 90 s of flight per charge). One station at the origin, as in Eclares, charging
    ``charge_rate = 0.05`` per second within ``charge_radius = 0.05`` m (from empty to full in
    ``1 / (charge_rate - p_idle / E_cap) = 22.5`` s at hover); ``depletion_penalty = 1``; the energy filter's
    ``return_margin = 0.02`` of the charge. Measured cycles and depletion times: docs/persistent.md.
    """

    #: The headline metrics: the share of depleted episodes, the mean clarity deficit, the time charging.
    METRICS = ("depleted", "mean_deficit", "time_charging")

    def __post_init__(self):
        super().__post_init__()
        self.check_battery()


class ClarityPersistentEnv(ClarityCoverageEnv):
    """Persistent coverage on a battery: :class:`~clarity_gym.envs.coverage.env.ClarityCoverageEnv` (the same
    map, robot, sensing and reward) whose robot drains a battery and recharges at a station.

    ## Battery
    ``ds/dt = -(p_idle + p_move ||u||^2) / E_cap`` under the commanded velocity ``u`` (m/s); within
    ``charge_radius`` of a station (at the start of a step) the charge grows by ``charge_rate`` per second
    on top; ``s`` stays in ``[0, 1]``. Keys and defaults: :class:`PersistentConfig`.

    ## Observation space
    The coverage observation (``obs_type`` ``"dict"``, ``"ego"``, ``"flat"``, ``"ego_flat"``) plus ``soc``
    (``Box(0, 1, (1,))``) and ``station`` (``(2,)``, the offset to the nearest station: metres in ``dict``,
    scaled to ``[-2, 2]`` in ``ego``), the flat forms with them last.

    ## Reward
    The coverage reward (decrease of the mean clarity deficit), minus ``depletion_penalty`` on the step
    that depletes the battery; ``info["reward_deficit_decrease"]`` and ``info["reward_depletion"]`` are
    the two terms. ``info`` adds ``soc``, ``depleted`` and ``time_charging`` (seconds at a station).

    ## Episode end
    Terminates when the battery is empty (``soc <= 0``) away from a station; truncates after
    ``round(horizon / dt)`` steps (600 s at 0.1 s: 6000 steps).

    ## Energy filter
    :class:`clarity_gym.wrappers.EnergyReturn` (in training) or the ``energy-return:nominal=SPEC`` policy
    keep a return to a station possible (:mod:`clarity_gym.envs.coverage.energy`).
    """

    env_id = "ClarityPersistent-v0"
    config_cls = PersistentConfig
    space_keys = SPACE_KEYS
    reset_keys = RESET_KEYS

    @staticmethod
    def batch_info(config, metrics, reward, done):
        penalty = indicator(metrics["depleted"], -config.depletion_penalty, reward)
        return {**metrics, "reward_deficit_decrease": reward - penalty, "reward_depletion": penalty}


class ClarityPersistentVectorEnv(ClarityCoverageVectorEnv):
    """``num_envs`` :class:`ClarityPersistentEnv` tasks on one leading batch axis (numpy, or torch with
    ``device=``)."""

    env_cls = ClarityPersistentEnv
