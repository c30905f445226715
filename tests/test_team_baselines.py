"""Team baselines (agents/team.py): the policy contract on the team envs, multi-agent SMC against the
single-robot SMC, distinct greedy goals, Lloyd's Voronoi cells, and the evaluate command."""

import gymnasium as gym
import numpy as np
import pytest

import clarity_gym  # noqa: F401
from agents import make_policy
from clarity_gym.evaluation import rollout

TEAM, DECAY = "ClarityCoverageTeam-v0", "ClarityCoverageTeamDecay-v0"
SPECS = ["team-ergodic-uniform", "team-ergodic-clarity", "team-greedy", "team-lloyd"]


@pytest.mark.parametrize("spec", SPECS)
@pytest.mark.parametrize(
    "env_id, kwargs",
    [(TEAM, {"horizon": 3.0}), (DECAY, {"horizon": 2.0}), (TEAM, {"horizon": 2.0, "sharing": "range", "n_robots": 3}),
     (TEAM, {"horizon": 2.0, "n_robots": 2, "max_speed": (0.5, 0.25), "footprint_radius": (0.1, 0.05)}),
     (DECAY, {"horizon": 1.0, "dynamics": "dubins"})],
)
def test_team_policies_act_in_every_team_env(spec, env_id, kwargs):
    env = gym.make(env_id, **kwargs)
    policy = make_policy(spec, env)
    seen = []
    ep = rollout(policy, env, seed=1, callback=lambda obs, a: seen.append(np.asarray(a)))
    assert ep.steps == env.unwrapped.config.n_steps or ep.terminated
    acts = np.stack(seen)
    assert acts.shape[1:] == env.action_space.shape
    assert np.all(np.isfinite(acts)) and np.all(np.abs(acts) <= 1 + 1e-9)
    assert ep.info["mean_deficit"][-1] < ep.info["mean_deficit"][0]


@pytest.mark.parametrize("target", ["uniform", "clarity"])
def test_team_ergodic_with_one_robot_is_the_single_robot_controller(target):
    team = gym.make(TEAM, n_robots=1, horizon=5.0, start=[(0.3, 0.6)])
    single = gym.make("ClarityCoverage-v0", horizon=5.0, start=(0.3, 0.6))
    a1, a2 = [], []
    rollout(make_policy(f"team-ergodic-{target}:refresh=2", team), team, 0, callback=lambda o, a: a1.append(a))
    rollout(make_policy(f"ergodic-{target}:refresh=2", single), single, 0, callback=lambda o, a: a2.append(a))
    np.testing.assert_array_equal(np.stack(a1)[:, 0], np.stack(a2))


def test_team_ergodic_robots_share_one_coverage_integral():
    env = gym.make(TEAM, horizon=2.0)
    pol = make_policy("team-ergodic-uniform", env)
    obs, _ = env.reset(seed=0)
    _, st = pol.predict(obs)
    x = obs["state"].reshape(4, 2).astype(np.float64)
    expect = sum(0.1 * pol.basis(x[j]) for j in range(4))
    np.testing.assert_allclose(st["C"][0], expect, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(st["t"], 4 * 0.1)


def test_team_greedy_goals_are_distinct_and_spread():
    env = gym.make(TEAM, n_robots=4, start="random")
    pol = make_policy("team-greedy:spacing=2", env)
    obs, _ = env.reset(seed=3)
    _, st = pol.predict(obs)
    centres = env.unwrapped.model.grid.centers().reshape(-1, 2)
    goals = centres[st["goal"][0]]
    d = np.sqrt(((goals[:, None] - goals[None]) ** 2).sum(-1))[np.triu_indices(4, 1)]
    assert len(set(st["goal"][0].tolist())) == 4 and d.min() >= 0.2 - 1e-9
    assert np.all(goals[:, 0] < 0.3)  # all in the 0.8 strip: the largest deficit


def test_team_lloyd_heads_into_each_robots_voronoi_cell():
    env = gym.make(TEAM, n_robots=3, start=[(0.1, 0.1), (0.5, 0.9), (0.9, 0.1)], target="uniform", target_kwargs={"level": 0.5})
    pol = make_policy("team-lloyd", env)
    obs, _ = env.reset(seed=0)
    a, _ = pol.predict(obs)
    step, *_ = env.step(a)
    before, after = obs["state"].reshape(3, 2), step["state"].reshape(3, 2)
    # uniform deficit: each centroid is its Voronoi cell's centre, away from the walls
    assert np.all(np.abs(after - 0.5) <= np.abs(before - 0.5) + 1e-6)


def test_single_robot_baselines_refuse_a_team_env():
    env = gym.make(TEAM)
    with pytest.raises(ValueError, match="team"):
        make_policy("greedy", env)
    with pytest.raises(ValueError, match="needs a team env"):
        make_policy("team-greedy", gym.make("ClarityCoverage-v0"))
    with pytest.raises(ValueError, match="spacing"):
        make_policy("team-greedy:spacing=-1", env)
    with pytest.raises(ValueError, match="team-lloyd"):
        make_policy("team-lloyd:bogus=1", env)


def test_evaluate_runs_the_team_baselines(tmp_path, capsys):
    from clarity_gym.cli import main

    rc = main(["evaluate", "--env", DECAY, "--policies", ",".join(SPECS), "--seeds", "2", "--vector", "--no-progress",
               "--env-kwargs", "horizon=1.0", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 0, out
    for spec in SPECS:
        assert spec in out
    assert (tmp_path / "metrics.csv").exists()
