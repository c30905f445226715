"""ClarityCoverage-v0 end to end, and every registered id against the env checkers."""

import math
import pickle
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import clarity_gym
from clarity_gym.clarity import clarity_decay, clarity_step, information_rate, time_to_clarity
from clarity_gym.envs.coverage import CoverageConfig, obs_maps
from clarity_gym.grid import Grid


def rollout(env, seed, n=60, action_seed=0):
    rng = np.random.default_rng(action_seed)
    obs, info = env.reset(seed=seed)
    out = [(obs, 0.0, False, False, info)]
    for _ in range(n):
        a = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
        step = env.step(a)
        out.append(step)
        if step[2] or step[3]:
            break
    return out


def assert_same(r1, r2):
    assert len(r1) == len(r2)
    for s1, s2 in zip(r1, r2):
        for o1, o2 in zip(s1, s2):
            if isinstance(o1, dict):
                assert o1.keys() == o2.keys()
                for k in o1:
                    np.testing.assert_array_equal(np.asarray(o1[k], dtype=object) if isinstance(o1[k], dict) else o1[k], np.asarray(o2[k], dtype=object) if isinstance(o2[k], dict) else o2[k])
            else:
                np.testing.assert_array_equal(o1, o2)


@pytest.mark.parametrize("env_id", clarity_gym.ENV_IDS)
def test_gymnasium_env_checker_is_clean(env_id):
    env = gym.make(env_id).unwrapped
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=False)
    assert [str(w.message) for w in caught] == []


@pytest.mark.parametrize("env_id", clarity_gym.ENV_IDS)
def test_sb3_env_checker_is_clean(env_id):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(env_id)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(env, warn=True)
    assert [str(w.message) for w in caught] == []


@pytest.mark.parametrize("env_id", clarity_gym.ENV_IDS)
def test_rgb_array_frames_without_display(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    env.step(env.action_space.sample())
    frame = env.render()
    assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.shape[0] > 16
    env.close()


def test_coverage_frame_shape_and_content():
    env = gym.make("ClarityCoverage-v0", render_mode="rgb_array", render_size=128)
    env.reset(seed=0)
    for _ in range(30):
        env.step(np.array([1.0, 0.0], dtype=np.float32))
    frame = env.render()
    assert frame.shape == (128, 128, 3)
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 5  # heat-map, outlines, robot, trail
    human = gym.make("ClarityCoverage-v0", render_mode="human", render_size=64)
    human.reset(seed=0)
    human.step(np.zeros(2, dtype=np.float32))
    assert human.render() is None
    human.close()


def test_default_spaces_match_the_paper_setup():
    env = gym.make("ClarityCoverage-v0")
    obs, info = env.reset(seed=0)
    space = env.observation_space
    assert set(space.spaces) == {"state", "clarity", "target"}
    assert space["clarity"].shape == (2500,) and space["target"].shape == (2500,)
    np.testing.assert_array_equal(space["state"].low, [0, 0])
    np.testing.assert_array_equal(space["state"].high, [1, 1])
    assert env.action_space == gym.spaces.Box(-1, 1, (2,), np.float32)
    np.testing.assert_allclose(obs["state"], [0.2, 0.2])
    np.testing.assert_allclose(obs["clarity"], 0.1)
    xs = Grid().axes()[0]
    expected = np.where(xs < 0.3, 0.8, np.where(xs < 0.7, 0.5, 0.2))
    q, q_target = obs_maps(obs, (50, 50))
    np.testing.assert_allclose(q_target, np.repeat(expected[:, None], 50, 1).astype(np.float32))
    np.testing.assert_array_equal(q_target.ravel(), obs["target"])
    assert info["mean_deficit"] == pytest.approx(np.mean(np.maximum(expected - 0.1, 0)))
    assert env.unwrapped.config.n_steps == 500


def test_step_is_the_exact_clarity_update_and_reward_is_deficit_decrease():
    env = gym.make("ClarityCoverage-v0")
    obs, info = env.reset(seed=0)
    grid = Grid()
    q = np.full(grid.shape, 0.1)
    pos = np.array([0.2, 0.2])
    deficit = info["mean_deficit"]
    total = 0.0
    for k in range(40):
        a = np.array([np.cos(k / 5), np.sin(k / 7)], dtype=np.float32)
        inside = ((grid.centers() - pos) ** 2).sum(-1) <= 0.1**2
        q = np.where(inside, clarity_step(q, information_rate(1.0, 0.5), 0.001, 0.1), clarity_decay(q, 0.001, 0.1))
        u = 0.5 * a.astype(np.float64)
        u = u * min(1.0, 0.5 / np.linalg.norm(u))
        pos = np.clip(pos + 0.1 * u, 0, 1)
        obs, r, term, trunc, info = env.step(a)
        np.testing.assert_allclose(obs_maps(obs, grid.shape)[0], q.astype(np.float32), rtol=1e-6)
        np.testing.assert_allclose(obs["state"], pos, rtol=1e-6)
        new_deficit = np.maximum(obs_maps(obs, grid.shape)[1] - q, 0).mean()
        assert r == pytest.approx(deficit - new_deficit, abs=1e-7)
        assert info["reward_deficit_decrease"] == r
        assert info["mean_error"] == pytest.approx((q - obs_maps(obs, grid.shape)[1]).mean(), abs=1e-7)
        assert info["t"] == pytest.approx(0.1 * (k + 1))
        deficit = new_deficit
        total += r
    d0 = env.reset(seed=0)[1]["mean_deficit"]
    assert total == pytest.approx(d0 - info["mean_deficit"], abs=1e-12)  # the return telescopes to D_0 - D_T


def test_clarity_stays_in_unit_interval_under_random_play():
    env = gym.make("ClarityCoverage-v0", Q=0.5, R=0.01, dt=0.5, start="random")
    for s1 in rollout(env, seed=3, n=200):
        c = s1[0]["clarity"]
        assert np.all((c >= 0) & (c <= 1))


def test_actions_are_clipped_and_nan_rejected():
    env = gym.make("ClarityCoverage-v0")
    env.reset(seed=0)
    o1, *_ = env.step(np.array([5.0, 0.0], dtype=np.float32))
    env.reset(seed=0)
    o2, *_ = env.step(np.array([1.0, 0.0], dtype=np.float32))
    np.testing.assert_array_equal(o1["state"], o2["state"])
    np.testing.assert_allclose(o1["state"], [0.25, 0.2])
    for bad in (np.array([np.nan, 0.0]), np.array([0.0, np.inf])):
        with pytest.raises(ValueError, match="finite"):
            env.step(bad)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3))
    obs, *_ = env.step(np.zeros(2, dtype=np.float32))  # the env still works after a rejected action
    np.testing.assert_allclose(obs["state"], [0.25, 0.2])


@pytest.mark.parametrize(
    "overrides, key",
    [
        ({"R": -0.5}, "'R'"),
        ({"R": 0.0}, "'R'"),
        ({"Q": -0.001}, "'Q'"),
        ({"q0": 1.5}, "'q0'"),
        ({"q0": -0.1}, "'q0'"),
        ({"grid_shape": (0, 50)}, "grid_shape"),
        ({"grid_shape": ()}, "grid_shape"),
        ({"bounds": ((1, 0), (0, 1))}, "bounds"),
        ({"max_speed": 0}, "'max_speed'"),
        ({"horizon": -1.0}, "'horizon'"),
        ({"dt": float("nan")}, "'dt'"),
        ({"start": (2.0, 0.5)}, "'start'"),
        ({"target": "checkerboard"}, "'target'"),
        ({"target": np.ones((3, 3))}, "'target'"),
        ({"target": np.full((50, 50), 1.2)}, "'target'"),
        ({"dynamics": "car"}, "'dynamics'"),
        ({"obs_type": "pixels"}, "'obs_type'"),
        ({"target_kwargs": {"colour": 1}}, "'target_kwargs'"),
        ({"speed_limit": 1.0}, "speed_limit"),
    ],
)
def test_bad_config_raises_value_error_naming_the_key(overrides, key):
    with pytest.raises(ValueError, match=key):
        gym.make("ClarityCoverage-v0", **overrides)


def test_bad_reset_options_do_not_break_the_env():
    env = gym.make("ClarityCoverage-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="'R'"):
        env.reset(options={"R": -1.0})
    with pytest.raises(ValueError, match="grid_shape"):
        env.reset(options={"grid_shape": (10, 10)})
    with pytest.raises(ValueError, match="nonsense"):
        env.reset(options={"nonsense": 1})
    assert env.unwrapped.config == CoverageConfig()
    obs, info = env.reset(options={"q0": 0.3, "target": "uniform", "target_kwargs": {"level": 0.6}})
    np.testing.assert_allclose(obs["clarity"], 0.3)
    np.testing.assert_allclose(obs["target"], 0.6)
    assert info["mean_deficit"] == pytest.approx(0.3)


def test_terminates_when_every_cell_meets_its_target_and_truncates_at_horizon():
    env = gym.make(
        "ClarityCoverage-v0", grid_shape=(5, 5), footprint_radius=2.0, target="uniform", target_kwargs={"level": 0.5}, dt=0.05
    )
    env.reset(seed=0)
    # gamma = 2 on every cell: from 0.1 to 0.5 takes time_to_clarity(...) = 0.4446 s, i.e. 9 steps of 0.05 s
    for k in range(1, 100):
        obs, r, term, trunc, info = env.step(np.zeros(2, dtype=np.float32))
        if term:
            break
    assert term and not trunc and info["fraction_at_target"] == 1.0
    assert k == math.ceil(time_to_clarity(0.1, 0.5, 2.0, 0.001) / 0.05) == 9
    env = gym.make("ClarityCoverage-v0", horizon=1.0, dt=0.1)
    steps = rollout(env, seed=0, n=100)
    assert len(steps) == 11 and steps[-1][3] and not steps[-1][2]


def test_same_seed_same_rollout_and_different_seed_different_instance():
    kw = dict(target="random", start="random")
    a = rollout(gym.make("ClarityCoverage-v0", **kw), seed=7)
    b = rollout(gym.make("ClarityCoverage-v0", **kw), seed=7)
    assert_same(a, b)
    c = rollout(gym.make("ClarityCoverage-v0", **kw), seed=8)
    assert not np.array_equal(a[0][0]["target"], c[0][0]["target"])


def test_env_pickles_mid_episode():
    env = gym.make("ClarityCoverage-v0", render_mode="rgb_array", target="random")
    env.reset(seed=1)
    for _ in range(5):
        env.step(np.array([0.5, 0.5], dtype=np.float32))
    env.render()
    clone = pickle.loads(pickle.dumps(env))
    for _ in range(5):
        a = np.array([-0.3, 0.9], dtype=np.float32)
        o1, r1, *_ = env.step(a)
        o2, r2, *_ = clone.step(a)
        np.testing.assert_array_equal(o1["clarity"], o2["clarity"])
        assert r1 == r2
    assert clone.render().shape == (400, 400, 3)


def test_dubins_variant():
    env = gym.make("ClarityCoverage-v0", dynamics="dubins", heading=0.5)
    obs, _ = env.reset(seed=0)
    assert env.action_space.shape == (1,) and obs["state"].shape == (3,)
    assert obs["state"][2] == pytest.approx(0.5)
    for _ in range(100):
        obs, *_ = env.step(np.array([1.0], dtype=np.float32))
        assert env.observation_space.contains(obs)


def test_make_in_a_fresh_process_without_import():
    code = (
        "import gymnasium as gym; env = gym.make('clarity_gym:ClarityCoverage-v0'); "
        "obs, info = env.reset(seed=0); print(obs['clarity'].shape)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "(2500,)"


@pytest.mark.parametrize("shape,bounds", [((32, 32), ((0.0, 1.0), (0.0, 1.0))), ((17, 40), ((-3.0, 2.0), (1.0, 9.0)))])
def test_random_maps_are_the_bumps_formula_cell_by_cell(shape, bounds):
    """random_blobs and hotspots: the largest of the drawn Gaussian bumps at every cell centre, bitwise the
    per-cell formula with the draws in order (centre, width, peak per bump)."""
    from clarity_gym.envs.coverage.generator import hotspots, random_blobs
    from clarity_gym.grid import Grid

    grid = Grid(shape, bounds)
    c, lo, hi = grid.centers(), grid.low, grid.high
    for seed in range(20):
        rng = np.random.default_rng(seed)
        k = int(rng.integers(2, 6))
        q = np.full(shape, 0.05)
        for _ in range(k):
            mu, sd = rng.uniform(lo, hi), rng.uniform(0.08, 0.25) * (hi[0] - lo[0])
            q = np.maximum(q, rng.uniform(0.0, 0.8) * np.exp(-0.5 * ((c - mu) ** 2).sum(-1) / sd**2))
        np.testing.assert_array_equal(random_blobs(grid, seed), np.clip(q, 0.0, 1.0))
        rng = np.random.default_rng(seed)
        k = int(rng.integers(1, 4))
        Q = np.zeros(shape)
        for _ in range(k):
            mu, sd = rng.uniform(lo, hi), rng.uniform(0.08, 0.2) * (hi[0] - lo[0])
            Q = np.maximum(Q, rng.uniform(0.5, 1.5) * np.exp(-0.5 * ((c - mu) ** 2).sum(-1) / sd**2))
        np.testing.assert_array_equal(hotspots(grid, seed), 0.02 + Q)
