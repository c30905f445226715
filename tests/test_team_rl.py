"""One policy shared by the robots: trained on the robot rows of the team env, evaluated as a team policy."""

import gymnasium as gym
import numpy as np
import pytest

import clarity_gym  # noqa: F401
from agents import make_policy
from clarity_gym.evaluation import rollout

DECAY = "ClarityCoverageTeamDecay-v0"


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    from clarity_gym.training import train

    out = tmp_path_factory.mktemp("team_ppo")
    result = train(DECAY, "ppo", steps=512, seed=0, out_dir=out, progress=False, checkpoint_every=0,
                   hyperparams={"n_envs": 8, "n_steps": 64, "batch_size": 128, "n_epochs": 1,
                                "policy_kwargs": {"net_arch": [32, 32]}},
                   env_kwargs={"horizon": 1.0})
    return result


def test_train_uses_the_robot_rows_with_the_team_reward(trained):
    assert trained.steps == 512
    assert trained.model.observation_space["others"].shape == (6,)
    assert trained.model.action_space.shape == (2,)
    assert trained.policy_path.suffix == ".safetensors"


@pytest.mark.parametrize("obs_type", ["dict", "ego"])
def test_the_shared_policy_acts_for_every_robot(trained, obs_type):
    env = gym.make(DECAY, horizon=1.0, obs_type=obs_type)
    pol = make_policy(f"team-ppo:{trained.policy_path}", env)
    ref = gym.make(DECAY, horizon=1.0, obs_type="ego").unwrapped
    obs, _ = env.reset(seed=4)
    ref.reset(seed=4)
    for _ in range(5):
        a, _ = pol.predict(obs)
        per = ref.observe_robots()
        expect, _ = trained.model.predict(per, deterministic=True)
        assert a.shape == (4, 2)
        np.testing.assert_allclose(a, expect, atol=1e-5)
        obs, *_ = env.step(a)
        ref.step(a)
    ep = rollout(pol, env, seed=0)
    assert ep.steps == 10


def test_the_shared_policy_refuses_another_task(trained):
    with pytest.raises(ValueError, match="n_robots"):
        make_policy(f"team-ppo:{trained.policy_path}", gym.make(DECAY, horizon=1.0, n_robots=3))
    with pytest.raises(ValueError, match="horizon"):
        make_policy(f"team-ppo:{trained.policy_path}", gym.make(DECAY))
    with pytest.raises(ValueError, match="needs a team env"):
        make_policy(f"team-ppo:{trained.policy_path}", gym.make("ClarityCoverageDecay-v0"))


def test_a_shared_policy_observing_decay_and_estimate_maps_runs_from_the_dict_observation(tmp_path):
    """A model trained with ``obs_keys`` (a random hotspot decay map and a field's estimate) acts from the
    team env's dict observation exactly as from the robots' own ego views; an env whose dict observation
    lacks those maps is refused, naming them."""
    from clarity_gym.training import train

    kw = {"horizon": 1.0, "Q": "hotspots", "field": "brownian", "obs_keys": ("decay", "estimate")}
    r = train(DECAY, "ppo", steps=256, seed=0, out_dir=tmp_path / "run", progress=False, checkpoint_every=0,
              hyperparams={"n_envs": 8, "n_steps": 32, "batch_size": 128, "n_epochs": 1,
                           "policy_kwargs": {"net_arch": [16]}}, env_kwargs=kw)
    assert {"global_decay", "global_estimate"} <= set(r.model.observation_space.spaces)
    env = gym.make(DECAY, obs_type="dict", **kw)
    pol = make_policy(f"team-ppo:{r.policy_path}", env)
    ref = gym.make(DECAY, obs_type="ego", **kw).unwrapped
    obs, _ = env.reset(seed=3)
    ref.reset(seed=3)
    for _ in range(4):
        a, _ = pol.predict(obs)
        expect, _ = r.model.predict(ref.observe_robots(), deterministic=True)
        np.testing.assert_allclose(a, expect, atol=1e-5)
        obs, *_ = env.step(a)
        ref.step(a)
    with pytest.raises(ValueError, match="decay"):
        make_policy(f"team-ppo:{r.policy_path}", gym.make(DECAY, obs_type="dict", **{**kw, "obs_keys": ("estimate",)}))


def test_the_parallel_state_carries_the_obs_keys_maps():
    from clarity_gym.envs.team.parallel import parallel_env

    kw = {"horizon": 1.0, "Q": "hotspots", "field": "brownian", "obs_keys": ("decay", "estimate")}
    pz = parallel_env(DECAY, **kw)
    pz.reset(seed=1)
    team = gym.make(DECAY, **kw)
    obs, _ = team.reset(seed=1)
    s = pz.state()
    assert s.shape == pz.state_space.shape and pz.state_space.contains(s)
    cells = obs["target"].size
    np.testing.assert_array_equal(s[-2 * cells:-cells], obs["decay"])
    np.testing.assert_array_equal(s[-cells:], obs["estimate"])
