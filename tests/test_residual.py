"""Residual policies: a learned correction to a base policy of the contract (``residual = SPEC`` in
training with the base passed as ``residual_base``, :func:`clarity_gym.residual.VecResidualAction`); the
policy file records the base, so ``ppo:PATH`` / ``team-ppo:PATH`` act as ``clip(base + scale * model)``."""

import functools
import json

import gymnasium as gym
import numpy as np
import pytest
import torch

import clarity_gym  # noqa: F401
from agents import make_policy
from agents.base import residual_action
from clarity_gym.evaluation import rollout
from clarity_gym.sb3 import load_policy, save_policy
from clarity_gym.training import train

LANDING_HP = {"n_envs": 2, "n_steps": 64, "batch_size": 64, "n_epochs": 1, "residual": "landing-nominal",
              "residual_scale": 0.3}
NOMINAL = functools.partial(make_policy, "landing-nominal")  # the base, made by train on one env of the task


@pytest.fixture(scope="module")
def landing_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("residual") / "run"
    return train("ClarityLanding-v0", "ppo", 128, out_dir=out, hyperparams=LANDING_HP, checkpoint_every=0,
                 progress=False, env_kwargs={"site": "random"}, residual_base=NOMINAL)


def test_residual_action_adds_the_scaled_correction_and_clips():
    space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    out = residual_action(np.array([[0.5, -0.9]]), np.array([[1.0, -1.0]]), 0.3, space)
    np.testing.assert_allclose(out, [[0.8, -1.0]], atol=1e-7)
    assert out.dtype == np.float32


def test_a_residual_model_acts_as_its_base_plus_the_scaled_correction(landing_run):
    info = json.loads((landing_run.out_dir / "train.json").read_text())
    assert info["residual"] == {"policy": "landing-nominal", "scale": 0.3}
    assert load_policy(landing_run.policy_path).residual == {"policy": "landing-nominal", "scale": 0.3}
    env = gym.make("ClarityLanding-v0", site="random")
    policy, base = make_policy(f"ppo:{landing_run.policy_path}", env), make_policy("landing-nominal", env)
    obs, _ = env.reset(seed=4)
    for _ in range(20):
        model, _ = policy.model.predict(obs, deterministic=True)
        a = policy.predict(obs)[0]
        expected = np.clip(base.predict(obs)[0] + 0.3 * model, -1, 1)
        np.testing.assert_allclose(a, expected, atol=1e-6)
        assert np.abs(a - base.predict(obs)[0]).max() > 0  # the correction is not zero
        obs, *_ = env.step(a)


def test_a_zero_correction_is_the_base_and_the_shield_composes(landing_run, tmp_path):
    """With the correction's output layer zeroed the residual model flies exactly the nominal controller,
    and ``cbf-qp:nominal=ppo:PATH`` exactly ``cbf-qp``."""
    model = landing_run.model
    with torch.no_grad():
        model.policy.action_net.weight.zero_()
        model.policy.action_net.bias.zero_()
    path = save_policy(model, tmp_path / "zero.safetensors")
    env = gym.make("ClarityLanding-v0", site="random")
    a = rollout(make_policy(f"cbf-qp:nominal=ppo:{path}", env), env, 7, max_steps=300, info=["h"])
    b = rollout(make_policy("cbf-qp", env), env, 7, max_steps=300, info=["h"])
    np.testing.assert_allclose(a.info["h"], b.info["h"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(a.rewards, b.rewards, rtol=0, atol=1e-5)


def test_training_with_the_shield_keeps_the_residual_outside_it(tmp_path):
    """The shield filters the composed action: h stays above the margin."""
    r = train("ClarityLanding-v0", "ppo", 128, out_dir=tmp_path / "run", hyperparams=LANDING_HP, shield={},
              checkpoint_every=0, progress=False, residual_base=NOMINAL)
    env = gym.make("ClarityLanding-v0", site="random")
    ep = rollout(make_policy(f"cbf-qp:nominal=ppo:{r.policy_path}", env), env, 0, max_steps=200, info=["h"])
    assert ep.info["h"].min() >= 1e-3


@pytest.mark.parametrize("hp, match", [
    ({"residual": "no-such-policy"}, "no-such-policy"),
    ({"residual": 3}, "residual"),
    ({"residual": "landing-nominal", "residual_scale": -1.0}, "residual"),
    ({"residual": "landing-nominal", "residual_scale": float("nan")}, "residual"),
    ({"residual_scale": 0.5}, "residual_scale"),
])
def test_bad_residual_settings_are_named_before_anything_is_written(tmp_path, hp, match):
    out = tmp_path / "run"
    spec = hp.get("residual")
    base = functools.partial(make_policy, spec) if isinstance(spec, str) else None
    with pytest.raises(ValueError, match=match):
        train("ClarityLanding-v0", "ppo", 128, out_dir=out, hyperparams={"n_envs": 2, "n_steps": 64, **hp},
              checkpoint_every=0, progress=False, residual_base=base)
    assert not out.exists()


@pytest.mark.parametrize("hp, base, match", [
    ({"residual": "landing-nominal"}, None, "residual_base"),  # the spec alone: the library makes no policy
    ({}, NOMINAL, "'residual'"),  # a base the policy file could not record
    ({"residual": "landing-nominal"}, "landing-nominal", "residual_base"),  # a spec is not a policy
    ({"residual": "landing-nominal"}, lambda env: None, "not a policy"),
])
def test_the_residual_base_is_a_policy_or_a_factory_that_train_checks(tmp_path, hp, base, match):
    out = tmp_path / "run"
    with pytest.raises(ValueError, match=match):
        train("ClarityLanding-v0", "ppo", 128, out_dir=out, hyperparams={"n_envs": 2, "n_steps": 64, **hp},
              checkpoint_every=0, progress=False, residual_base=base)
    assert not out.exists()


def test_a_ready_base_policy_object_trains_as_its_factory(tmp_path):
    env = gym.make("ClarityLanding-v0")
    hp = {**LANDING_HP, "n_steps": 32}
    a = train("ClarityLanding-v0", "ppo", 64, out_dir=tmp_path / "a", hyperparams=hp, checkpoint_every=0,
              progress=False, residual_base=make_policy("landing-nominal", env))
    b = train("ClarityLanding-v0", "ppo", 64, out_dir=tmp_path / "b", hyperparams=hp, checkpoint_every=0,
              progress=False, residual_base=NOMINAL)
    assert a.model.clarity_residual == b.model.clarity_residual == {"policy": "landing-nominal", "scale": 0.3}
    for pa, pb in zip(a.model.policy.parameters(), b.model.policy.parameters()):
        torch.testing.assert_close(pa, pb, rtol=0, atol=0)


def test_a_team_residual_corrects_the_team_baseline(tmp_path):
    """Robot rows corrected robot by robot; ``team-ppo:PATH`` acts as ``clip(team-lloyd + scale * model)``
    and refuses an env without the dict observation that Lloyd reads."""
    hp = {"n_envs": 8, "n_steps": 16, "batch_size": 64, "n_epochs": 1, "residual": "team-lloyd",
          "residual_scale": 0.5}
    r = train("ClarityCoverageTeamDecay-v0", "ppo", 128, out_dir=tmp_path / "run", hyperparams=hp,
              checkpoint_every=0, progress=False, residual_base=functools.partial(make_policy, "team-lloyd"))
    env = gym.make("ClarityCoverageTeamDecay-v0")
    policy = make_policy(f"team-ppo:{r.policy_path}", env)
    base = make_policy("team-lloyd", env)
    obs, _ = env.reset(seed=2)
    for _ in range(10):
        rows = policy.robot_observations({k: v[None] for k, v in obs.items()})
        model, _ = policy.model.predict(rows, deterministic=True)
        a = policy.predict(obs)[0]
        np.testing.assert_allclose(a, np.clip(base.predict(obs)[0] + 0.5 * model, -1, 1), atol=1e-6)
        obs, *_ = env.step(a)
    with pytest.raises(ValueError, match="obs_type='dict'"):
        make_policy(f"team-ppo:{r.policy_path}", gym.make("ClarityCoverageTeamDecay-v0", obs_type="ego"))


def test_the_rows_env_team_observation_is_the_team_envs():
    """``team_observation()`` of the robot rows is the joint dict observation of the same teams."""
    rows = gym.make_vec("ClarityCoverageTeamDecay-v0", num_envs=8, robot_rows=True, obs_type="ego")
    teams = gym.make_vec("ClarityCoverageTeamDecay-v0", num_envs=2)
    rows.reset(seed=5)
    obs, _ = teams.reset(seed=5)
    got = rows.unwrapped.team_observation()
    assert set(got) == set(obs)
    for k in obs:
        np.testing.assert_array_equal(got[k], obs[k])


def test_a_landing_model_trained_on_other_reward_weights_flies_the_same_task(tmp_path):
    """Reward weights (``LandingConfig.REWARD_KEYS``) may differ between a model and its env; a vehicle
    or sensor field may not."""
    r = train("ClarityLanding-v0", "ppo", 128, out_dir=tmp_path / "run", hyperparams=LANDING_HP, checkpoint_every=0,
              progress=False, env_kwargs={"error_scale": 0.1, "time_cost": 0.0}, residual_base=NOMINAL)
    policy = make_policy(f"ppo:{r.policy_path}", gym.make("ClarityLanding-v0", site="random"))
    assert policy.residual["policy"] == "landing-nominal"
    with pytest.raises(ValueError, match="R1"):
        make_policy(f"ppo:{r.policy_path}", gym.make("ClarityLanding-v0", site="random", R1=0.3))
