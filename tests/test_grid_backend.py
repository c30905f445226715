"""Grid validation and the clarity-map update on every backend and map dtype."""

import math

import gymnasium as gym
import numpy as np
import pytest

import clarity_gym  # noqa: F401 - registers the env ids
from clarity_gym.grid import Grid, update_clarity_map
from clarity_gym.sensing import ConstantNoise, DiskFootprint, GaussianFootprint

torch = pytest.importorskip("torch")


@pytest.mark.parametrize(
    "shape", [5, (5,), (5, 5, 5), (0, 5), (5, -1), (5.5, 5), ("5", 5), (True, 5), None, "55", (math.inf, 5), (math.nan, 5),
              (10**400, 5)],
)
def test_bad_grid_shape_is_a_value_error(shape):
    with pytest.raises(ValueError, match=r"grid shape must be a pair \(nx, ny\) of integers >= 1"):
        Grid(shape)


@pytest.mark.parametrize(
    "bounds", [(0, 1), ((0, 1),), ((0, 1), (0, 1), (0, 1)), ((0, 1), (1, 0)), ((0, 1), (1, 1)), ((0, math.inf), (0, 1)),
               ((math.nan, 1), (0, 1)), ((0, 1), (0, 1, 2)), ((0, "1"), (0, 1)), ((False, True), (0, 1)), "ab", None],
)
def test_bad_grid_bounds_are_a_value_error(bounds):
    with pytest.raises(ValueError, match="grid bounds must be"):
        Grid((5, 5), bounds)


def test_grid_accepts_numpy_and_integral_values():
    g = Grid(np.array([4, 6]), np.array([[0, 2], [1, 3]]))
    assert g.shape == (4, 6) and type(g.shape[0]) is int and g.bounds == ((0.0, 2.0), (1.0, 3.0))
    assert Grid((np.int64(3), 4.0)).shape == (3, 4)


@pytest.mark.parametrize("shape", [5, (5,), (0, 5), (2.5, 4)])
def test_env_rejects_a_bad_grid_shape_naming_the_key(shape):
    with pytest.raises(ValueError, match="grid_shape"):
        gym.make("ClarityCoverage-v0", grid_shape=shape)


SENSORS = {
    "disk": DiskFootprint(radius=0.1, noise=ConstantNoise(0.5)),
    "gaussian": GaussianFootprint(sigma=0.05, noise=ConstantNoise(0.5)),
    "disk-every-cell": DiskFootprint(radius=0.9, noise=ConstantNoise(0.5)),  # window = the grid: non-local path
}


@pytest.mark.parametrize("B", [1, 8, 64])
@pytest.mark.parametrize("sensor", SENSORS)
def test_update_clarity_map_agrees_across_backends_and_dtypes(sensor, B):
    """B = 64 takes the flat-index windows on torch too (over 4,096 window cells)."""
    grid, sensor = Grid((30, 30)), SENSORS[sensor]
    rng = np.random.default_rng(B)
    q, x = rng.uniform(size=(B, 30, 30)), rng.uniform(size=(B, 2))
    ref = update_clarity_map(q, 0.01, x, sensor, grid, 0.1)
    assert ref.dtype == np.float64
    for b in range(B):  # a batch row is bitwise the single-robot update
        np.testing.assert_array_equal(update_clarity_map(q[b : b + 1], 0.01, x[b : b + 1], sensor, grid, 0.1), ref[b : b + 1])
    for dtype, tol in [("float64", 0.0), ("float32", 1e-6)]:
        q_np = q.astype(dtype)
        out_np = update_clarity_map(q_np, 0.01, x, sensor, grid, 0.1)
        out_t = update_clarity_map(torch.from_numpy(q_np), 0.01, torch.from_numpy(x), sensor, grid, 0.1)
        assert out_np.dtype == np.dtype(dtype) and out_t.dtype == getattr(torch, dtype)
        np.testing.assert_allclose(out_np, ref, rtol=0, atol=tol)
        # torch's float64 exp can differ from numpy's in the last bit (the Gaussian footprint's rate)
        np.testing.assert_allclose(out_t.numpy(), ref, rtol=0, atol=tol or (0.0 if sensor is not SENSORS["gaussian"] else 1e-15))
        np.testing.assert_allclose(out_t.numpy(), out_np, rtol=0, atol=1e-15 if dtype == "float64" else 6e-8)


@pytest.mark.parametrize("N", [1, 8])
@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_torch_vector_env_steps_with_either_map_dtype(dtype, N):
    env = gym.make_vec("ClarityCoverage-v0", num_envs=N, device="cpu", dtype=dtype)
    env.reset(seed=0)
    env.action_space.seed(0)
    for _ in range(20):
        obs, reward, *_ = env.step(env.action_space.sample())
        q = np.asarray(torch.as_tensor(obs["clarity"]).cpu())
        assert np.all((q >= 0) & (q <= 1)) and np.all(np.isfinite(np.asarray(torch.as_tensor(reward).cpu())))
    env.close()


@pytest.mark.parametrize("overrides", [{"R": 1e-310}, {"C": 1e160}, {"C": 1e160, "R": 1e100}])
def test_a_config_whose_rate_would_overflow_is_refused_naming_the_key(overrides):
    # gamma = C^2 / R would overflow to inf: the config's limits refuse it before any step, naming the key
    key = "R" if overrides.get("R", 1) < 1e-9 else "C"
    with pytest.raises(ValueError, match=f"config key '{key}'"):
        gym.make("ClarityCoverage-v0", **overrides)


def test_an_infinite_rate_senses_to_full_clarity():
    # the exact step at gamma = inf (a sensor's rate that overflows) reaches q = 1, never NaN
    from clarity_gym.clarity import clarity_step

    q = np.array([0.0, 0.3, 1.0])
    with np.errstate(over="ignore", invalid="ignore"):
        out = clarity_step(q, np.full(3, np.inf), 0.1, 0.1)
    np.testing.assert_array_equal(out, 1.0)


@pytest.mark.parametrize("B", [1, 3])
def test_a_window_of_over_4096_cells_steps_on_both_backends(B):
    # one robot's window alone exceeds the torch flat-index threshold: one env slices, several gather
    grid, sensor = Grid((200, 200)), DiskFootprint(0.3, 1.0, ConstantNoise(0.5))
    assert grid.window(0.3)[0] ** 2 > 4096
    rng = np.random.default_rng(B)
    q, x = rng.uniform(size=(B, 200, 200)), rng.uniform(size=(B, 2))
    ref = update_clarity_map(q, 0.01, x, sensor, grid, 0.1)
    np.testing.assert_array_equal(update_clarity_map(torch.from_numpy(q), 0.01, torch.from_numpy(x), sensor, grid, 0.1).numpy(), ref)
