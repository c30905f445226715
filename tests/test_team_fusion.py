"""The fused map update of several robots (``clarity_gym.grid.fuse_clarity_map``): one robot per map is
``update_clarity_map`` bitwise; rates of robots seeing the same cell add inside one exact step."""

import numpy as np
import pytest

from clarity_gym.clarity import clarity_decay, clarity_step
from clarity_gym.grid import Grid, fuse_clarity_map, update_clarity_map
from clarity_gym.sensing import ConstantNoise, DiskFootprint, GaussianFootprint


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("sensor", [DiskFootprint(0.1, 1.0, ConstantNoise(0.5)), GaussianFootprint(0.05, 1.0, 4.0, ConstantNoise(0.5))])
def test_one_robot_per_map_is_update_clarity_map(dtype, sensor):
    """Bitwise in float64. In float32 a window cell the sensor does not see decays in float32 here and by
    the float64 step at gamma = 0 there (the same number before rounding): one rounding apart."""
    grid = Grid((40, 30))
    rng = np.random.default_rng(0)
    q = rng.uniform(0, 1, (5, 40, 30)).astype(dtype)
    x = rng.uniform(-0.05, 1.05, (5, 2))
    ref = update_clarity_map(q, 0.01, x, sensor, grid, 0.1)
    out = fuse_clarity_map(q, 0.01, [(x, sensor, np.arange(5))], grid, 0.1)
    assert out.dtype == q.dtype
    if dtype == np.float64:
        np.testing.assert_array_equal(out, ref)
    else:
        np.testing.assert_allclose(out, ref, rtol=2 ** -23, atol=0)


def test_non_local_sensor_steps_every_seen_cell():
    grid = Grid((10, 10))
    sensor = GaussianFootprint(0.2, 1.0, 100.0, ConstantNoise(1.0))  # its window is the whole grid
    q = np.full((2, 10, 10), 0.3)
    x = np.array([[0.5, 0.5], [0.1, 0.9]])
    np.testing.assert_array_equal(fuse_clarity_map(q, 0.1, [(x, sensor, np.arange(2))], grid, 0.1),
                                  update_clarity_map(q, 0.1, x, sensor, grid, 0.1))


def test_rates_add_and_unseen_cells_decay():
    grid = Grid((20, 20))
    a, b = DiskFootprint(0.1, 1.0, ConstantNoise(0.5)), DiskFootprint(0.15, 2.0, ConstantNoise(1.0))
    q = np.full((1, 20, 20), 0.2)
    xa, xb = np.array([[0.45, 0.5]]), np.array([[0.55, 0.5]])
    rows = np.zeros(1, np.int64)
    out, seen = fuse_clarity_map(q, 0.05, [(xa, a, rows), (xb, b, rows)], grid, 0.1, return_seen=True)
    c = grid.centers()
    ga, gb = a.information_rate(xa[0], c), b.information_rate(xb[0], c)
    expect = np.where(ga + gb > 0, clarity_step(q[0], ga + gb, 0.05, 0.1), clarity_decay(q[0], 0.05, 0.1))
    np.testing.assert_allclose(out[0], expect, rtol=0, atol=1e-15)
    (k, idx, g, total), _ = seen
    np.testing.assert_array_equal(k, 0)
    np.testing.assert_array_equal(np.sort(idx), np.flatnonzero(ga))  # every cell robot a sees, once
    np.testing.assert_allclose(total, (ga + gb).ravel()[idx], rtol=1e-15)
    np.testing.assert_array_equal(g, ga.ravel()[idx])


def test_maps_are_measured_only_by_their_own_robots():
    grid = Grid((16, 16))
    s = DiskFootprint(0.2, 1.0, ConstantNoise(0.5))
    q = np.full((3, 16, 16), 0.1)
    x = np.array([[0.5, 0.5], [0.5, 0.5], [0.2, 0.2]])
    out = fuse_clarity_map(q, 0.0, [(x, s, np.array([0, 0, 2]))], grid, 0.1)  # map 0 twice, map 1 never
    np.testing.assert_array_equal(out[1], q[1])
    single = fuse_clarity_map(q[:1], 0.0, [(x[:1], DiskFootprint(0.2, 1.0, ConstantNoise(0.25)), np.zeros(1, int))], grid, 0.1)
    np.testing.assert_array_equal(out[0], single[0])  # two equal robots = one at twice the rate


def _fused_by_bincount(q, Q, sensing, grid, dt):
    """The fused step summed over whole maps (every window cell of every robot, one ``bincount`` per entry
    of ``sensing``, the entries' sums added in order): the reference for ``fuse_clarity_map``."""
    nx, ny = grid.shape
    out = clarity_decay(q, Q, dt).astype(q.dtype)
    gamma, seen = np.zeros(q.size), []
    for x, sensor, rows in sensing:
        gamma_k = np.zeros(q.size)
        for k in range(len(x)):
            wx, wy = grid.window(sensor.reach)
            r, c = (min(max(int(np.floor((x[k, a] - sensor.reach - grid.bounds[a][0]) / grid.cell_size[a] - 0.5)), 0), n - w)
                    for a, (n, w) in enumerate(zip(grid.shape, (wx, wy))))
            win = np.zeros(grid.shape, bool)
            win[r : r + wx, c : c + wy] = True
            g = np.where(win, sensor.information_rate(x[k], grid.centers()), 0.0).ravel()
            gamma_k[rows[k] * nx * ny : (rows[k] + 1) * nx * ny] += g
            seen.append(rows[k] * nx * ny + np.flatnonzero(g > 0))
        gamma = gamma + gamma_k
    at = np.concatenate(seen)
    Q_at = Q.reshape(-1)[at] if np.ndim(Q) else Q
    out.reshape(-1)[at] = clarity_step(q.reshape(-1)[at], gamma[at], Q_at, dt)
    return out, gamma


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_overlapping_windows_of_several_sensors_sum_their_rates_in_order(dtype):
    """Robots bunched on a few maps, two sensors (three entries), some maps measured by one robot only and
    a decay map: the step and the fused rates of every seen cell are those of the whole-map sums."""
    grid = Grid((30, 25))
    rng = np.random.default_rng(4)
    a, b = DiskFootprint(0.1, 1.0, ConstantNoise(0.5)), GaussianFootprint(0.05, 1.3, 3.0, ConstantNoise(0.7))
    q = rng.uniform(0, 1, (4, 30, 25)).astype(dtype)
    Q = rng.uniform(0, 0.3, q.shape)
    spots = rng.uniform(0, 1, (4, 2))
    sensing = []
    for sensor, rows in ((a, np.array([0, 0, 1, 3, 0])), (b, np.array([3, 0, 0, 2])), (a, np.array([1, 0]))):
        x = spots[rows] + rng.uniform(-0.12, 0.12, (len(rows), 2))
        sensing.append((x, sensor, rows))
    out, seen = fuse_clarity_map(q, Q, sensing, grid, 0.1, return_seen=True)
    ref, gamma = _fused_by_bincount(q, Q, sensing, grid, 0.1)
    np.testing.assert_array_equal(out, ref)
    for (k, idx, g, total), (x, sensor, rows) in zip(seen, sensing):
        np.testing.assert_array_equal(total, gamma[idx])
        np.testing.assert_array_equal(idx // (30 * 25), rows[k])
    again = fuse_clarity_map(q, Q, sensing[::-1], grid, 0.1)  # the scratch sums start from zero again
    np.testing.assert_allclose(again, out, rtol=1e-6 if dtype == np.float32 else 1e-13, atol=0)


class _CellwiseDisk(DiskFootprint):
    """The disk with the base class's rate: its ``rate_level`` is None, so the step evaluates ``tau`` cell
    by cell (the reference of the rate-level path)."""

    def information_rate(self, x, p):
        return super().information_rate(x, p)


def test_rate_level_is_the_disks_one_rate_or_none():
    from clarity_gym.sensing import AltitudeNoise

    assert DiskFootprint(0.1, 1.5, ConstantNoise(0.5)).rate_level == 1.5 * 1.5 / 0.5
    assert DiskFootprint(0.1, 1.0, AltitudeNoise()).rate_level is None
    assert _CellwiseDisk(0.1, 1.0, ConstantNoise(0.5)).rate_level is None
    assert GaussianFootprint(0.05, 1.0, 4.0, ConstantNoise(0.5)).rate_level is None


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("B", [1, 7, 40])
@pytest.mark.parametrize("decay_map", [False, True])
def test_the_disks_rate_level_path_is_bitwise_the_cellwise_step(dtype, B, decay_map, monkeypatch):
    """One robot per map (update_clarity_map) and robots bunched on shared maps (fuse_clarity_map, up to 6
    robots on a cell): the same maps as with the rates' tau taken cell by cell (the level path for windows
    of every size here)."""
    import clarity_gym.grid as G

    monkeypatch.setattr(G, "_LEVELS_MIN", 1 if B < 40 else G._LEVELS_MIN)
    grid = Grid((30, 25))
    rng = np.random.default_rng(B)
    disk, plain = DiskFootprint(0.12, 1.3, ConstantNoise(0.7)), _CellwiseDisk(0.12, 1.3, ConstantNoise(0.7))
    q = rng.uniform(0, 1, (B, 30, 25)).astype(dtype)
    Q = rng.uniform(0, 0.3, q.shape) if decay_map else 0.02
    x = rng.uniform(-0.05, 1.05, (B, 2))
    np.testing.assert_array_equal(update_clarity_map(q, Q, x, disk, grid, 0.1), update_clarity_map(q, Q, x, plain, grid, 0.1))
    rows = rng.integers(0, B, 6 * B)
    xs = x[rows] + rng.uniform(-0.05, 0.05, (len(rows), 2))
    fused = fuse_clarity_map(q, Q, [(xs, disk, rows)], grid, 0.1)
    np.testing.assert_array_equal(fused, fuse_clarity_map(q, Q, [(xs, plain, rows)], grid, 0.1))
    one = np.arange(B)  # one robot per map: every seen cell's rate is the robot's
    np.testing.assert_array_equal(fuse_clarity_map(q, Q, [(x, disk, one)], grid, 0.1),
                                  fuse_clarity_map(q, Q, [(x, plain, one)], grid, 0.1))
