"""Coverage observation types: exact spaces, env checkers, agreement with the maps they summarise,
numpy/torch and single/vector agreement, and the dict -> ego conversion used by loaded RL policies."""

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env

import clarity_gym  # noqa: F401
from clarity_gym.envs.coverage import OBS_TYPES, CoverageConfig, CoverageModel, CoverageState, obs_maps
from clarity_gym.envs.coverage import ego_from_dict, ego_layout


def test_ego_is_registered_and_bad_obs_type_is_named():
    assert {"dict", "ego"} <= set(OBS_TYPES)
    with pytest.raises(ValueError, match="obs_type.*'egg'"):
        gym.make("ClarityCoverage-v0", obs_type="egg")


@pytest.mark.parametrize(
    "kwargs, w, pool, n_pos",
    [
        ({}, 2 * 10 + 1, 256, 2),  # 50 x 50 cells of 0.02 m: r = ceil(0.2 / 0.02) = 10; 16 x 16 blocks
        ({"grid_shape": (32, 32)}, 2 * 7 + 1, 256, 2),  # 0.03125 m cells: r = ceil(6.4) = 7
        ({"grid_shape": (6, 5)}, 2 * 2 + 1, 6 * 5, 2),  # r = ceil(0.2 / (1/6)) = 2; pooling never exceeds the grid
        ({"dynamics": "dubins"}, 21, 256, 4),  # + cos, sin of the heading
    ],
)
def test_ego_space_is_exact(kwargs, w, pool, n_pos):
    env = gym.make("ClarityCoverage-v0", obs_type="ego", **kwargs)
    space = env.observation_space
    assert isinstance(space, spaces.Dict)
    expect = {"position": (n_pos,), "local_deficit": (w * w,), "global_deficit": (pool,), "global_target": (pool,)}
    assert {k: s.shape for k, s in space.spaces.items()} == expect
    for k, s in space.spaces.items():
        assert s.dtype == np.float32
        assert np.all(s.low == (-1.0 if k == "position" else 0.0)) and np.all(s.high == 1.0)
    obs, _ = env.reset(seed=1)
    assert space.contains(obs)
    for _ in range(20):
        obs, *_ = env.step(env.action_space.sample())
        assert space.contains(obs)


@pytest.mark.parametrize("env_id", ["ClarityCoverage-v0", "ClarityCoverageDecay-v0"])
def test_ego_passes_both_env_checkers_without_warnings(env_id):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(gym.make(env_id, obs_type="ego").unwrapped, skip_render_check=True)
        sb3_check_env(gym.make(env_id, obs_type="ego"), warn=True)
    assert [str(w.message) for w in caught] == []


def _state(model, x, q, qt):
    B = len(x)
    return CoverageState(np.asarray(x, float)[:, None], q, qt, np.zeros(B, np.int64), np.zeros(B))  # one robot


def test_ego_values_match_the_maps():
    """Window = the deficit around the robot's cell (0 outside the domain); pooled = block means."""
    cfg = CoverageConfig(grid_shape=(32, 32), obs_type="ego")
    model = CoverageModel(cfg)
    rng = np.random.default_rng(0)
    q = rng.uniform(0, 1, (2, 32, 32))
    qt = rng.uniform(0, 1, (2, 32, 32))
    x = np.array([[0.5, 0.5], [0.01, 0.99]])  # interior cell (16, 16); corner cell (0, 31)
    obs = model.observe(_state(model, x, q, qt))
    r, (px, py) = ego_layout(cfg)
    w = 2 * r + 1
    deficit = np.maximum(qt - q, 0)
    local = obs["local_deficit"].reshape(2, w, w)
    np.testing.assert_allclose(local[0], deficit[0, 16 - r : 16 + r + 1, 16 - r : 16 + r + 1], rtol=1e-6)
    # corner: rows ix - r .. -1 and columns past ny - 1 are outside the domain
    np.testing.assert_array_equal(local[1, :r], 0.0)
    np.testing.assert_array_equal(local[1, :, r + 1 :], 0.0)
    np.testing.assert_allclose(local[1, r:, : r + 1], deficit[1, : r + 1, 31 - r :], rtol=1e-6)
    pooled = deficit.reshape(2, px, 32 // px, py, 32 // py).mean((2, 4))
    np.testing.assert_allclose(obs["global_deficit"].reshape(2, px, py), pooled, rtol=1e-5)
    np.testing.assert_allclose(
        obs["global_target"].reshape(2, px, py), qt.reshape(2, px, 32 // px, py, 32 // py).mean((2, 4)), rtol=1e-5
    )
    np.testing.assert_allclose(obs["position"], [[0.0, 0.0], [-0.98, 0.98]], atol=1e-6)
    # the mean of the pooled deficit is the env's mean deficit (blocks of equal size)
    np.testing.assert_allclose(obs["global_deficit"].mean(1), deficit.reshape(2, -1).mean(1), rtol=1e-5)


def test_uneven_pooling_blocks_are_cell_means():
    cfg = CoverageConfig(grid_shape=(10, 9), obs_type="ego")
    model = CoverageModel(cfg)
    qt = np.arange(90, dtype=float).reshape(1, 10, 9) / 90
    obs = model.observe(_state(model, [[0.3, 0.3]], np.zeros((1, 10, 9)), qt))
    # the grid (10 x 9) is smaller than the pooled shape: one block per cell, the map itself
    np.testing.assert_allclose(obs["global_target"].reshape(10, 9), qt[0], rtol=1e-6)
    cfg = CoverageConfig(grid_shape=(40, 37), obs_type="ego")
    model = CoverageModel(cfg)
    qt = np.arange(40 * 37, dtype=float).reshape(1, 40, 37) / (40 * 37)
    obs = model.observe(_state(model, [[0.3, 0.3]], np.zeros((1, 40, 37)), qt))
    ex = np.round(np.linspace(0, 40, 17)).astype(int)
    ey = np.round(np.linspace(0, 37, 17)).astype(int)
    assert len(set(np.diff(ey))) == 2  # uneven blocks of 2 and 3 cells
    expect = np.array([[qt[0, ex[i] : ex[i + 1], ey[j] : ey[j + 1]].mean() for j in range(16)] for i in range(16)])
    np.testing.assert_allclose(obs["global_target"].reshape(16, 16), expect, rtol=1e-6)


def test_ego_from_dict_equals_the_env_ego_observation():
    """A policy trained on ego can run in a dict env: converting the dict observation gives the ego one."""
    kw = dict(grid_shape=(32, 32), target="random", start="random", R=0.05, Q=0.15)
    ego_env = gym.make("ClarityCoverage-v0", obs_type="ego", **kw)
    dict_env = gym.make("ClarityCoverage-v0", **kw)
    model = CoverageModel(ego_env.unwrapped.config)
    a_rng = np.random.default_rng(3)
    oe, _ = ego_env.reset(seed=7)
    od, _ = dict_env.reset(seed=7)
    for _ in range(30):
        conv = ego_from_dict(model, {k: v[None] for k, v in od.items()})
        for k in oe:
            np.testing.assert_allclose(conv[k][0], oe[k], atol=1e-6)
        a = a_rng.uniform(-1, 1, 2).astype(np.float32)
        oe, *_ = ego_env.step(a)
        od, *_ = dict_env.step(a)


def test_vector_env_numpy_and_torch_ego_match_single_envs():
    torch = pytest.importorskip("torch")
    kw = dict(grid_shape=(32, 32), target="random", start="random", obs_type="ego")
    singles = [gym.make("ClarityCoverage-v0", **kw) for _ in range(3)]
    venv = gym.make_vec("ClarityCoverage-v0", num_envs=3, vectorization_mode="vector_entry_point", dtype="float64", **kw)
    tenv = gym.make_vec(
        "ClarityCoverage-v0", num_envs=3, vectorization_mode="vector_entry_point", dtype="float64", device="cpu", **kw
    )
    obs_s = [e.reset(seed=10 + i)[0] for i, e in enumerate(singles)]
    obs_v, _ = venv.reset(seed=10)
    obs_t, _ = tenv.reset(seed=10)
    rng = np.random.default_rng(0)
    for step in range(15):
        for k in obs_v:
            want = np.stack([o[k] for o in obs_s])
            np.testing.assert_array_equal(obs_v[k], want)
            assert isinstance(obs_t[k], torch.Tensor) and obs_t[k].dtype == torch.float32
            np.testing.assert_allclose(obs_t[k].numpy(), want, atol=1e-6)
        a = rng.uniform(-1, 1, (3, 2)).astype(np.float32)
        obs_s = [e.step(a[i])[0] for i, e in enumerate(singles)]
        obs_v = venv.step(a)[0]
        obs_t = tenv.step(torch.as_tensor(a))[0]


def test_dict_maps_round_trip_for_the_benchmark_variant():
    env = gym.make("ClarityCoverageDecay-v0")
    cfg = env.unwrapped.config
    assert cfg.grid_shape == (32, 32) and cfg.target == "random" and cfg.start == "random"
    # planning regime: sensing rate gamma = C^2 / R = 20 against a decay Q = 0.15
    assert math.isclose(cfg.C**2 / cfg.R, 20.0) and cfg.Q == 0.15
    obs, _ = env.reset(seed=0)
    q, qt = obs_maps(obs, cfg.grid_shape)
    assert q.shape == qt.shape == (32, 32)
    obs2, _ = env.reset(seed=1)
    assert not np.array_equal(obs["target"], obs2["target"])  # a new random target map per episode


def test_ego_pool_sets_the_pooled_blocks_and_rejects_bad_values():
    """``ego_pool`` picks the pooled maps' blocks (the full map at the grid's shape); bad values name the key."""
    env = gym.make("ClarityCoverageDecay-v0", obs_type="ego", ego_pool=(32, 32))
    assert env.observation_space["global_deficit"].shape == (32 * 32,)
    obs, _ = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    u = env.unwrapped
    deficit = np.maximum(u._state.q_target - u._state.q, 0.0).reshape(-1)
    np.testing.assert_allclose(obs["global_deficit"], deficit, rtol=1e-5, atol=1e-7)
    assert gym.make("ClarityCoverageDecay-v0", obs_type="ego", ego_pool=(8, 4)).observation_space["global_target"].shape == (32,)
    for bad in [(0, 4), (2.5, 4), (4,), "big"]:
        with pytest.raises(ValueError, match="ego_pool"):
            CoverageConfig(obs_type="ego", ego_pool=bad)
    with pytest.raises(ValueError, match="ego_pool"):
        env.reset(options={"ego_pool": (8, 8)})  # fixes the spaces
