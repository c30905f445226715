"""The one rollout loop (clarity_gym.evaluation.runner): any object with SB3's ``predict``, a single env
or a vector env, per-step records as asked."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import clarity_gym  # noqa: F401
from clarity_gym.evaluation import iter_episodes, rollout, run_episodes

SMALL = {"grid_shape": (16, 16), "start": "random"}


class Constant:
    """Not an ``agents`` policy: an SB3-style ``predict`` that logs what it is handed."""

    def __init__(self, action):
        self.action = np.asarray(action, dtype=np.float32)
        self.calls = []

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        self.calls.append((state, np.array(episode_start), deterministic))
        batch = observation["state"].ndim == 2
        a = np.broadcast_to(self.action, (len(observation["state"]), *self.action.shape)) if batch else self.action
        return a, (0 if state is None else state) + 1


def test_single_env_records_what_is_asked():
    env = gym.make("ClarityCoverage-v0", **SMALL)
    pol, seen = Constant([0.5, -0.25]), []
    ep = rollout(pol, env, 3, max_steps=7, states=True, observations=True, callback=lambda o, a: seen.append(a))
    assert (ep.seed, ep.steps, ep.terminated, ep.truncated) == (3, 7, False, False)
    assert {"mean_error", "mean_deficit", "fraction_at_target", "t"} <= set(ep.info)
    assert all(len(v) == 8 for v in ep.info.values()) and ep.info["t"][0] == 0.0
    assert ep.states.shape == (8, 1, 2) and len(ep.observations) == 8 and len(seen) == 7  # (steps, robots, n)
    np.testing.assert_array_equal(ep.states[-1], env.unwrapped.state.x[0])
    np.testing.assert_array_equal(ep.observations[-1]["state"], ep.states[-1, 0].astype(np.float32))
    assert ep.rewards.shape == (7,) and ep.predict_ns.shape == (7,) and ep.returns[0] == 0.0
    assert ep.episode_return == pytest.approx(ep.info["mean_deficit"][0] - ep.info["mean_deficit"][-1])
    # the recurrent state is passed back; episode_start marks the first step only
    assert [c[0] for c in pol.calls] == [None, 1, 2, 3, 4, 5, 6]
    assert [bool(c[1][0]) for c in pol.calls] == [True] + [False] * 6 and all(c[2] for c in pol.calls)
    again = rollout(Constant([0.5, -0.25]), env, 3, max_steps=7, info=("t", "mean_error"))
    assert list(again.info) == ["t", "mean_error"]
    np.testing.assert_array_equal(again.info["mean_error"], ep.info["mean_error"])


def test_seeds_run_one_after_another_and_errors_name_the_problem():
    env = gym.make("ClarityCoverage-v0", **SMALL)
    eps = run_episodes(Constant([1.0, 0.0]), env, [0, 1, 0], max_steps=3)
    assert [e.seed for e in eps] == [0, 1, 0]
    np.testing.assert_array_equal(eps[0].info["mean_error"], eps[2].info["mean_error"])
    assert not np.array_equal(eps[0].info["mean_error"], eps[1].info["mean_error"])
    with pytest.raises(ValueError, match="max_steps"):
        rollout(Constant([0, 0]), env, 0, max_steps=0)
    with pytest.raises(ValueError, match="nosuch"):
        rollout(Constant([0, 0]), env, 0, max_steps=1, info=("t", "nosuch"))


def test_vector_env_matches_single_envs():
    venv = gym.make_vec("ClarityCoverage-v0", num_envs=3, vectorization_mode="vector_entry_point", **SMALL)
    env = gym.make("ClarityCoverage-v0", **SMALL)
    pol = Constant([0.3, 0.7])
    batch = run_episodes(pol, venv, [5, 6, 7], max_steps=9)
    assert [e.seed for e in batch] == [5, 6, 7] and all(e.steps == 9 for e in batch)
    assert [bool(s[1].all()) for s in pol.calls] == [True] + [False] * 8
    for e in batch:
        one = rollout(Constant([0.3, 0.7]), env, e.seed, max_steps=9)
        for k in ("mean_error", "mean_deficit", "t"):
            np.testing.assert_allclose(e.info[k], one.info[k], atol=1e-5)
        np.testing.assert_allclose(e.returns, one.returns, atol=1e-5)
    with pytest.raises(ValueError, match="3 episodes"):
        next(iter_episodes(pol, venv, [0, 1]))
    with pytest.raises(ValueError, match="state"):
        next(iter_episodes(pol, venv, [0, 1, 2], states=True))
    with pytest.raises(ValueError, match="single env"):
        rollout(pol, venv, 0)
    venv.close()


def test_an_sb3_model_runs_as_it_is():
    from clarity_gym.sb3 import load_policy

    loaded = load_policy(Path(__file__).resolve().parents[1] / "agents" / "models" / "ppo_coverage_decay.safetensors")
    model = loaded.policy  # SB3's own policy object, with its predict
    env = gym.make(loaded.env_id, **loaded.env_kwargs)
    ep = rollout(model, env, 0, max_steps=5, states=True)
    obs, _ = env.reset(seed=0)
    for x in ep.states[1:]:
        obs, *_ = env.step(model.predict(obs, deterministic=True)[0])
        np.testing.assert_array_equal(env.unwrapped.state.x[0], x)
