"""Models that travel: a committed model runs in an env that draws its episodes otherwise (a config's
``DISTRIBUTION_KEYS``: start, site, target map, prior), with one warning naming the keys; an env whose
observations or actions mean something else (dynamics, dt, spaces) is refused naming the key."""

from __future__ import annotations

import warnings

import gymnasium as gym
import pytest

import clarity_gym  # noqa: F401
from agents import make_policy
from agents.sb3_agent import ModelTaskWarning
from clarity_gym.envs.coverage.config import SPACE_KEYS as COVERAGE_SPACE
from clarity_gym.envs.coverage.config import CoverageConfig
from clarity_gym.envs.landing.config import SPACE_KEYS as LANDING_SPACE
from clarity_gym.envs.landing.config import LandingConfig
from clarity_gym.envs.perceive.config import SPACE_KEYS as PERCEIVE_SPACE
from clarity_gym.envs.perceive.config import PerceiveConfig
from clarity_gym.envs.team.config import TeamConfig
from clarity_gym.evaluation import rollout

SHIELD = "ppo:agents/models/ppo_landing_shield.safetensors"  # trained with site="random", error_scale=0.2


def _make(spec, env):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        policy = make_policy(spec, env)
    return policy, [w for w in caught if issubclass(w.category, ModelTaskWarning)]


def test_the_landing_model_flies_from_another_start_with_one_warning():
    env = gym.make("ClarityLanding-v0", start=(-6.0, 7.0), site="random", site_prior=1.0)
    policy, caught = _make(SHIELD, env)
    assert len(caught) == 1
    message = str(caught[0].message)
    assert "start: env (-6.0, 7.0) vs model (0.0, 10.0)" in message and "site_prior" in message
    ep = rollout(policy, env, 0, max_steps=50)
    assert ep.steps == 50 and ep.info["h"].size == 51


def test_a_model_on_another_dt_or_vehicle_is_refused():
    for kwargs, key in (({"dt": 0.02}, "dt"), ({"mass": 0.6}, "mass"), ({"start": (-6.0, 7.0), "R1": 0.3}, "R1")):
        with pytest.raises(ValueError, match=f"{key}: env"):
            _make(SHIELD, gym.make("ClarityLanding-v0", site="random", **kwargs))


def test_the_training_env_itself_warns_nothing():
    _, caught = _make(SHIELD, gym.make("ClarityLanding-v0", site="random"))
    assert caught == []


def test_a_coverage_and_a_perceive_model_take_other_starts():
    _, caught = _make("ppo:agents/models/ppo_coverage_decay.safetensors",
                      gym.make("ClarityCoverageDecay-v0", start=(0.5, 0.5), target="strips"))
    assert len(caught) == 1 and "start" in str(caught[0].message) and "target:" in str(caught[0].message)
    _, caught = _make("ppo:agents/models/ppo_perceive_random.safetensors",
                      gym.make("ClarityPerceiveRandom-v0", q0_range=(0.1, 0.3)))
    assert len(caught) == 1 and "q0_range" in str(caught[0].message)
    with pytest.raises(ValueError, match="horizon"):
        _make("ppo:agents/models/ppo_perceive_random.safetensors", gym.make("ClarityPerceiveRandom-v0", horizon=5.0))


@pytest.mark.parametrize("cls, space", [(CoverageConfig, COVERAGE_SPACE), (TeamConfig, COVERAGE_SPACE),
                                        (LandingConfig, LANDING_SPACE), (PerceiveConfig, PERCEIVE_SPACE)])
def test_each_config_declares_its_distribution_keys(cls, space):
    keys = cls.DISTRIBUTION_KEYS
    assert keys and "start" in keys and not keys & space and not keys & set(getattr(cls, "REWARD_KEYS", ()))
    assert {"dt", "horizon"}.isdisjoint(keys)
