"""Coverage baselines with a spatially varying decay ``Q(p)``: a constant map acts as the number, caps and
the ergodic target follow the map cell by cell, and a per-episode map is read from ``observation["decay"]``."""

from __future__ import annotations

import functools

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

import clarity_gym  # noqa: F401
from agents import make_policy
from agents.ergodic import clarity_time_density
from agents.sb3_agent import SB3Policy, config_differences
from clarity_gym.clarity import steady_state_clarity
from clarity_gym.envs.coverage import CoverageConfig, obs_maps

GRID = (12, 10)
KW = {"grid_shape": GRID, "horizon": 6.0, "target": "random"}
TEAM_KW = {"grid_shape": GRID, "horizon": 4.0, "n_robots": 3, "R": (0.5, 0.3, 0.8)}


def two_valued(lo=0.05, hi=0.3):
    """A decay map with ``hi`` on a random half of the cells (mask returned too)."""
    mask = np.random.default_rng(7).random(GRID) < 0.5
    return np.where(mask, hi, lo), mask


def lockstep(env, policies, seed, steps):
    """Drive ``policies`` on the same observations of ``env`` (the first policy's actions step it);
    returns each policy's actions and recurrent states."""
    obs, _ = env.reset(seed=seed)
    for p in policies:
        p.reset()
    out = [([], []) for _ in policies]
    for _ in range(steps):
        acts = []
        for p, (a_list, s_list) in zip(policies, out):
            a, st = p.predict(obs, deterministic=True)
            a_list.append(np.array(a))
            s_list.append({k: np.array(v) for k, v in st.items()})
            acts.append(a)
        obs, _, terminated, truncated, _ = env.step(acts[0])
        if terminated or truncated:
            break
    return out


def assert_same_runs(a, b):
    (acts_a, st_a), (acts_b, st_b) = a, b
    assert len(acts_a) == len(acts_b) > 10
    np.testing.assert_array_equal(np.array(acts_a), np.array(acts_b))
    for x, y in zip(st_a, st_b):
        assert x.keys() == y.keys()
        for k in x:
            np.testing.assert_array_equal(x[k], y[k])


# ------------------------------------------------------------------------ a constant map is the number
@pytest.mark.parametrize("name", ["greedy", "ergodic-uniform", "ergodic-clarity", "ergodic-clarity:refresh=1"])
def test_constant_map_acts_bitwise_as_scalar_Q(name):
    env = gym.make("ClarityCoverage-v0", Q=0.15, **KW)
    env_map = gym.make("ClarityCoverage-v0", Q=np.full(GRID, 0.15), **KW)
    scalar, mapped = make_policy(name, env), make_policy(name, env_map)
    assert isinstance(mapped.setup.Q, np.ndarray) and mapped.setup.Q.shape == GRID
    assert_same_runs(*lockstep(env, [scalar, mapped], seed=3, steps=60))


@pytest.mark.parametrize("name", ["team-greedy", "team-lloyd", "team-ergodic-clarity"])
def test_team_constant_map_acts_bitwise_as_scalar_Q(name):
    env = gym.make("ClarityCoverageTeam-v0", Q=0.15, **TEAM_KW)
    env_map = gym.make("ClarityCoverageTeam-v0", Q=np.full(GRID, 0.15), **TEAM_KW)
    scalar, mapped = make_policy(name, env), make_policy(name, env_map)
    assert all(isinstance(s.Q, np.ndarray) for s in mapped.setups)
    assert_same_runs(*lockstep(env, [scalar, mapped], seed=1, steps=30))


# ------------------------------------------------------------------------- caps follow the map per cell
def test_greedy_caps_with_a_two_valued_map_are_the_scalar_caps_cell_by_cell():
    Q, mask = two_valued()
    pol = make_policy("greedy:cap=0.95", gym.make("ClarityCoverage-v0", Q=Q, **KW))
    lo = make_policy("greedy:cap=0.95", gym.make("ClarityCoverage-v0", Q=0.05, **KW)).q_cap
    hi = make_policy("greedy:cap=0.95", gym.make("ClarityCoverage-v0", Q=0.3, **KW)).q_cap
    assert lo > hi
    np.testing.assert_array_equal(pol.caps().reshape(GRID), np.where(mask, hi, lo))
    qt = np.ones((2, Q.size))  # unreachable targets: every cell is driven to its own cap
    np.testing.assert_array_equal(pol.goal_clarity(qt), np.broadcast_to(np.where(mask, hi, lo).reshape(1, -1), qt.shape))


def test_team_caps_with_a_two_valued_map_are_each_robots_scalar_caps():
    Q, mask = two_valued()
    pol = make_policy("team-greedy", gym.make("ClarityCoverageTeam-v0", Q=Q, **TEAM_KW))
    lo = make_policy("team-greedy", gym.make("ClarityCoverageTeam-v0", Q=0.05, **TEAM_KW)).q_cap
    hi = make_policy("team-greedy", gym.make("ClarityCoverageTeam-v0", Q=0.3, **TEAM_KW)).q_cap
    assert len(set(lo)) == 3  # robots' noise differs, so do their caps
    want = np.where(mask.reshape(1, -1), hi[:, None], lo[:, None])
    np.testing.assert_array_equal(pol.caps(None)[0], want)
    lloyd = make_policy("team-lloyd", gym.make("ClarityCoverageTeam-v0", Q=Q, **TEAM_KW))
    np.testing.assert_array_equal(lloyd.caps(None)[0], want)


def test_ergodic_clarity_target_uses_each_cells_decay():
    Q, mask = two_valued()
    pol, lo, hi = (make_policy("ergodic-clarity", gym.make("ClarityCoverage-v0", Q=q, **KW)) for q in (Q, 0.05, 0.3))
    rng = np.random.default_rng(0)
    q = rng.uniform(0.0, 0.5, (2, *GRID))
    qt = rng.uniform(0.3, 1.0, (2, *GRID))
    d = pol.target_density(q, qt)
    np.testing.assert_array_equal(d, np.where(mask, hi.target_density(q, qt), lo.target_density(q, qt)))
    assert not np.allclose(pol.target_coefficients(q, qt), lo.target_coefficients(q, qt))


# ------------------------------------------------------------------ per-episode maps from the observation
def hotspots_env(**kw):
    return gym.make("ClarityCoverage-v0", Q="hotspots", obs_keys=("decay",), **{**KW, **kw})


@pytest.mark.parametrize("name", ["greedy", "ergodic-uniform", "ergodic-clarity:refresh=2"])
def test_hotspots_baselines_run_through_evaluation(name):
    from clarity_gym.evaluation import evaluate

    kw = {**KW, "Q": "hotspots", "obs_keys": ("decay",), "horizon": 3.0}
    factory = functools.partial(make_policy, name)
    result = evaluate("ClarityCoverage-v0", {name: factory}, seeds=[0, 1, 2], env_kwargs=kw, progress=False, vector=True)
    deficit = result.stacked(name, "mean_deficit")
    assert deficit.shape[0] == 3 and np.isfinite(deficit).all()
    assert (deficit[:, -1] < deficit[:, 0]).all()  # the robot covered something


def test_greedy_caps_follow_the_observed_decay():
    env = hotspots_env()
    pol = make_policy("greedy", env)
    assert pol.q_cap is None
    caps = []
    for seed in (0, 1):
        obs, _ = env.reset(seed=seed)
        pol.reset()
        for _ in range(5):
            a, _ = pol.predict(obs)
            b = {k: v[None] for k, v in obs.items()}
            want = pol.cap * steady_state_clarity(pol.setup.gamma, obs["decay"].astype(np.float64))
            np.testing.assert_array_equal(pol.caps(b)[0], want)
            obs, *_ = env.step(a)
        caps.append(pol.caps(b)[0])
    assert not np.allclose(caps[0], caps[1])  # a new map each episode
    # A cell made to decay fast gets a lower goal than the same cell decaying slowly.
    b["decay"] = np.full_like(b["decay"], 0.01)
    b["decay"][0, 5] = 5.0
    g = pol.goal_clarity(np.ones((1, b["decay"].shape[1])), b)[0]
    assert g[5] < g[4] and g[4] == g[6]


def test_ergodic_clarity_target_follows_the_observed_decay():
    env = hotspots_env()
    pol = make_policy("ergodic-clarity", env)
    obs, _ = env.reset(seed=4)
    _, st = pol.predict(obs)
    q, qt = obs_maps({k: v[None] for k, v in obs.items()}, GRID)
    Q = obs["decay"].astype(np.float64).reshape(1, *GRID)
    want = pol.basis.coefficients(clarity_time_density(q.astype(np.float64), qt.astype(np.float64), pol.setup.gamma, Q, pol.cap))
    np.testing.assert_array_equal(st["mu"], want)
    flat = pol.basis.coefficients(clarity_time_density(q.astype(np.float64), qt.astype(np.float64), pol.setup.gamma,
                                                       float(Q.mean()), pol.cap))
    assert not np.allclose(st["mu"], flat)


def test_team_caps_follow_an_observed_decay():
    env = gym.make("ClarityCoverageTeam-v0", Q=0.15, **TEAM_KW)
    cfg = gym.make("ClarityCoverageTeam-v0", Q="hotspots", **TEAM_KW).unwrapped.config
    space = spaces.Dict({**env.observation_space.spaces, "decay": spaces.Box(0.0, np.inf, (GRID[0] * GRID[1],), np.float32)})
    from agents.team import TeamGreedyPolicy, TeamLloydPolicy

    obs, _ = env.reset(seed=0)
    decay = np.random.default_rng(1).uniform(0.01, 1.0, (1, GRID[0] * GRID[1])).astype(np.float32)
    b = {**{k: v[None] for k, v in obs.items()}, "decay": decay}
    for cls in (TeamGreedyPolicy, TeamLloydPolicy):
        pol = cls(space, env.action_space, cfg)
        gamma = np.array([s.gamma for s in pol.setups])
        want = pol.cap * steady_state_clarity(gamma[:, None], decay.astype(np.float64))
        np.testing.assert_array_equal(pol.caps(b)[0], want)
        a, _ = pol.predict(b)
        assert a.shape == (1, *env.action_space.shape) and np.isfinite(a).all()


@pytest.mark.parametrize("name", ["greedy", "ergodic-clarity", "team-greedy", "team-ergodic-clarity", "team-lloyd"])
def test_per_episode_decay_without_the_decay_key_fails_at_construction(name):
    env_id = "ClarityCoverageTeam-v0" if name.startswith("team") else "ClarityCoverage-v0"
    env = gym.make(env_id, Q="hotspots", **(TEAM_KW if name.startswith("team") else KW))
    with pytest.raises(ValueError, match=r"obs_keys=\('decay',\)"):
        make_policy(name, env)


def test_ergodic_uniform_does_not_need_the_decay():
    env = gym.make("ClarityCoverage-v0", Q="hotspots", **KW)
    pol = make_policy("ergodic-uniform", env)
    obs, _ = env.reset(seed=0)
    a, _ = pol.predict(obs)
    assert np.isfinite(a).all()


# ---------------------------------------------------------------------------------- saved-model config
def test_config_differences_ignores_split_and_obs_keys_only():
    trained = CoverageConfig(grid_shape=GRID, split="train", obs_type="ego", obs_keys=("decay",), Q="hotspots")
    assert config_differences(CoverageConfig(grid_shape=GRID, split="test", Q="hotspots"), trained) == []
    assert config_differences(CoverageConfig(grid_shape=(8, 8), split="test", Q="hotspots"), trained) == ["grid_shape"]
    Q, _ = two_valued()
    assert config_differences(CoverageConfig(grid_shape=GRID, Q=Q), CoverageConfig(grid_shape=GRID, Q=Q.copy())) == []
    assert config_differences(CoverageConfig(grid_shape=GRID, Q=Q), CoverageConfig(grid_shape=GRID, Q=0.05)) == ["Q"]


def test_saved_model_task_check_accepts_another_split_and_rejects_another_grid():
    pol = SB3Policy.__new__(SB3Policy)  # the task check alone, without a model file
    pol.path, pol.env_id = "model.safetensors", "ClarityCoverage-v0"
    pol.env_kwargs = {"grid_shape": GRID, "split": "train", "obs_type": "ego", "obs_keys": ("decay",), "Q": "hotspots"}
    trained = pol._check_task(CoverageConfig(grid_shape=GRID, split="test", Q="hotspots", obs_keys=("decay",)))
    assert trained.split == "train"
    with pytest.raises(ValueError, match="grid_shape"):
        pol._check_task(CoverageConfig(grid_shape=(8, 8), split="test", Q="hotspots"))
