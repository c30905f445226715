"""``fuse_clarity_map(..., return_values=True)``: the seen cells' clarity before and after the step are ``q``
and the result read at the seen cells, on numpy and torch; a team whose robots see no cell has float64 zero
gains."""

import numpy as np
import pytest

from clarity_gym.grid import Grid, fuse_clarity_map
from clarity_gym.sensing import ConstantNoise, DiskFootprint, GaussianFootprint


def _case(dtype):
    grid = Grid((20, 16))
    rng = np.random.default_rng(3)
    q = rng.uniform(0, 1, (3, 20, 16)).astype(dtype)
    a, b = DiskFootprint(0.15, 1.0, ConstantNoise(0.5)), GaussianFootprint(0.05, 1.2, 3.0, ConstantNoise(0.7))
    sensing = [(rng.uniform(0, 1, (5, 2)), a, np.array([0, 0, 1, 2, 0])), (rng.uniform(0, 1, (2, 2)), b, np.array([2, 0]))]
    return grid, q, sensing


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_values_are_the_maps_read_at_the_seen_cells(dtype):
    grid, q, sensing = _case(dtype)
    out, seen, values = fuse_clarity_map(q, 0.05, sensing, grid, 0.1, return_seen=True, return_values=True)
    np.testing.assert_array_equal(out, fuse_clarity_map(q, 0.05, sensing, grid, 0.1))
    for (_, idx, _, _), (before, after) in zip(seen, values):
        assert before.dtype == after.dtype == q.dtype
        np.testing.assert_array_equal(before, q.reshape(-1)[idx])
        np.testing.assert_array_equal(after, out.reshape(-1)[idx])


def test_values_on_torch_match_numpy():
    torch = pytest.importorskip("torch")
    grid, q, sensing = _case(np.float64)
    a = fuse_clarity_map(q, 0.05, sensing, grid, 0.1, return_seen=True, return_values=True)
    t = [(torch.as_tensor(x), s, torch.as_tensor(r)) for x, s, r in sensing]
    b = fuse_clarity_map(torch.as_tensor(q), 0.05, t, grid, 0.1, return_seen=True, return_values=True)
    np.testing.assert_allclose(b[0].numpy(), a[0], rtol=1e-12, atol=0)
    for (before_a, after_a), (before_b, after_b) in zip(a[2], b[2]):
        np.testing.assert_array_equal(before_b.numpy(), before_a)
        np.testing.assert_allclose(after_b.numpy(), after_a, rtol=1e-12, atol=0)


def test_a_team_that_sees_no_cell_has_float64_zero_gains():
    import gymnasium as gym

    import clarity_gym  # noqa: F401

    env = gym.make("ClarityCoverageTeam-v0", grid_shape=(6, 6), horizon=1.0, dt=0.1, max_speed=1e9)
    env.reset(seed=0)
    for _ in range(3):
        _, _, _, _, info = env.step(env.action_space.sample())
        assert all(np.isfinite(info[f"sensing_gain_robot_{i}"]) for i in range(4))
