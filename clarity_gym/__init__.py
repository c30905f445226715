"""clarity_gym: Gymnasium environments, baselines and a perceivability oracle built on *clarity*
(Agrawal & Panagou, "Sensor-based Planning and Control for Robotic Systems: Introducing Clarity and
Perceivability"). ``import clarity_gym`` registers every env id.
"""

from gymnasium.envs.registration import register, registry

from . import clarity, dynamics, grid, sensing
from .clarity import (
    clarity_decay,
    clarity_from_covariance,
    clarity_from_entropy,
    clarity_of_uniform,
    clarity_rate,
    clarity_step,
    closed_form_clarity,
    error_lower_bound,
    information_rate,
    steady_state_clarity,
    time_to_clarity,
)
from .config import ConfigError
from .grid import ClarityMap, Grid

__version__ = "0.1.0"

#: The decaying benchmark (RL results in docs/rl.md), where planning matters: 32 x 32 cells, a sensing rate
#: gamma = C^2/R = 20 against a decay Q = 0.15 (cells fade within seconds), a random target map and start per
#: episode, 10 s (five domain crossings at 0.5 m/s), no early termination.
_DECAY_BENCHMARK = dict(
    grid_shape=(32, 32), R=0.05, Q=0.15, target="random", start="random", horizon=10.0, terminate_at_target=False
)

#: The field benchmark (docs/fields.md): the decaying benchmark's grid and sensor over a spatiotemporal-GP
#: truth whose speed follows a random decay map (fast-changing hot spots on a slow background, Q 0.02 to
#: about 1.5), a uniform target 0.8, 20 s per episode on the training split; the dict observation carries
#: the filter's estimate and the decay map. Scored by the estimate's RMSE and the mean clarity deficit.
_FIELD_BENCHMARK = dict(
    grid_shape=(32, 32), R=0.05, Q="hotspots", Q_kwargs={"base": 0.02, "peak": (0.5, 1.5)}, field="stgp",
    field_kwargs={"length_scale": 0.15}, target="uniform", target_kwargs={"level": 0.8}, start="random",
    horizon=20.0, terminate_at_target=False, split="train", obs_keys=("estimate", "decay"),
)

#: The env classes behind each family of ids: ``(entry_point, vector_entry_point)``.
_ENTRY_POINTS = {
    "coverage": ("clarity_gym.envs.coverage.env:ClarityCoverageEnv",
                 "clarity_gym.envs.coverage.env:ClarityCoverageVectorEnv"),
    "team": ("clarity_gym.envs.team.env:ClarityCoverageTeamEnv", "clarity_gym.envs.team.env:make_team_vector_env"),
    "landing": ("clarity_gym.envs.landing.env:ClarityLandingEnv",
                "clarity_gym.envs.landing.env:ClarityLandingVectorEnv"),
    "perceive": ("clarity_gym.envs.perceive.env:ClarityPerceiveEnv",
                 "clarity_gym.envs.perceive.env:ClarityPerceiveVectorEnv"),
    "persistent": ("clarity_gym.envs.coverage.persistent:ClarityPersistentEnv",
                   "clarity_gym.envs.coverage.persistent:ClarityPersistentVectorEnv"),
    "persistent_team": ("clarity_gym.envs.team.persistent:ClarityPersistentTeamEnv",
                        "clarity_gym.envs.team.persistent:make_vector_env"),
}


def _spec(family: str, **kwargs) -> dict:
    """The keyword arguments of ``gymnasium.register`` for one id of ``family`` with env ``kwargs``."""
    entry_point, vector_entry_point = _ENTRY_POINTS[family]
    spec = dict(entry_point=entry_point, vector_entry_point=vector_entry_point)
    if kwargs:
        spec["kwargs"] = kwargs
    return spec


#: Every env id this package registers, with the keyword arguments of ``gymnasium.register``.
ENV_SPECS = {
    "ClarityCoverage-v0": _spec("coverage"),
    "ClarityCoverageDecay-v0": _spec("coverage", **_DECAY_BENCHMARK),
    "ClarityFieldDecay-v0": _spec("coverage", **_FIELD_BENCHMARK),
    # Persistent monitoring on a battery (docs/persistent.md): the decaying benchmark's robot and map over 600 s
    # with a battery and a charging station; its defaults are PersistentConfig's.
    "ClarityPersistent-v0": _spec("persistent"),
    # Its team (the mEclares setting): 3 robots sharing the station, which charges one at a time.
    "ClarityPersistentTeam-v0": _spec("persistent_team"),
    # Robot teams on one clarity map (docs/teams.md): the Fig. 2 map with 4 robots spread along y = 0.2, and
    # the decaying benchmark above with 4 robots at random starts.
    "ClarityCoverageTeam-v0": _spec("team"),
    "ClarityCoverageTeamDecay-v0": _spec("team", **_DECAY_BENCHMARK),
    "ClarityLanding-v0": _spec("landing"),
    "ClarityPerceive-v0": _spec("perceive"),
    "ClarityPerceiveDubins-v0": _spec("perceive", dynamics="dubins"),
    # Random-start variants (docs/certificates.md): start, heading and q0 drawn over the domain on the
    # training split of episode seeds; evaluate with split="test" (clarity_gym.wrappers.OracleGap: gap to V*).
    "ClarityPerceiveRandom-v0": _spec("perceive", start="random", q0="random", split="train"),
    "ClarityPerceiveDubinsRandom-v0": _spec(
        "perceive", dynamics="dubins", start="random", heading="random", q0="random", split="train"
    ),
}
ENV_IDS = tuple(ENV_SPECS)


def _register_all() -> None:
    """Register every id of ``ENV_SPECS`` not yet in gymnasium's registry."""
    for env_id, spec in ENV_SPECS.items():
        if env_id not in registry:
            register(id=env_id, **spec)


_register_all()

__all__ = [
    "ENV_IDS",
    "ENV_SPECS",
    "ClarityMap",
    "ConfigError",
    "Grid",
    "clarity",
    "clarity_decay",
    "clarity_from_covariance",
    "clarity_from_entropy",
    "clarity_of_uniform",
    "clarity_rate",
    "clarity_step",
    "closed_form_clarity",
    "dynamics",
    "error_lower_bound",
    "grid",
    "information_rate",
    "sensing",
    "steady_state_clarity",
    "time_to_clarity",
]
