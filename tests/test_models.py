"""Dynamics, sensing models and the clarity map."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from clarity_gym.clarity import clarity_decay, clarity_step
from clarity_gym.dynamics import DubinsBoat, OceanCurrent, PlanarQuadrotor, SingleIntegrator, UniformFlow, wrap_angle
from clarity_gym.grid import ClarityMap, Grid, fraction_at_target, mean_deficit, mean_error, update_clarity_map
from clarity_gym.sensing import (
    AltitudeNoise,
    CameraCone,
    ConstantNoise,
    DiskFootprint,
    GaussianFootprint,
    RegionSensor,
)


def reference(dyn, x0, u, dt):
    sol = solve_ivp(lambda t, x: dyn.f(x[None], u[None])[0], (0, dt), x0, rtol=1e-11, atol=1e-12)
    return sol.y[:, -1]


@pytest.mark.parametrize(
    "dyn, x0, u",
    [
        (SingleIntegrator(2.0, flow=OceanCurrent()), np.array([-2.0, 1.5]), np.array([1.0, -2.0])),
        (DubinsBoat(2.0, 1.0, flow=OceanCurrent()), np.array([-2.0, -2.0, 0.3]), np.array([0.7])),
        (PlanarQuadrotor(), np.array([0.0, 10.0, 0.1, 0.5, -1.0, 0.2]), np.array([5.0, 0.01])),
    ],
)
def test_step_matches_ode(dyn, x0, u):
    x = x0
    for _ in range(10):
        x = dyn.step(x[None], u[None], 0.01)[0]
    ref = reference(dyn, x0, u, 0.1)
    if dyn.angle_dims:
        ref[2] = wrap_angle(ref[2])
    np.testing.assert_allclose(x, ref, atol=1e-8)


def test_models_are_batched_and_torch_capable():
    torch = pytest.importorskip("torch")
    dyn = DubinsBoat(2.0, 1.0, flow=OceanCurrent())
    x = np.random.default_rng(0).normal(size=(5, 3))
    u = np.random.default_rng(1).uniform(-1, 1, size=(5, 1))
    out = dyn.step(x, u, 0.05)
    assert out.shape == (5, 3)
    np.testing.assert_allclose(dyn.step(torch.tensor(x), torch.tensor(u), 0.05).numpy(), out, atol=1e-12)
    for i in range(5):
        np.testing.assert_allclose(dyn.step(x[i : i + 1], u[i : i + 1], 0.05)[0], out[i], atol=0)


def test_paper_ocean_current():
    w = OceanCurrent()(np.array([[0.0, 2.0], [0.0, -1.0]]))
    np.testing.assert_allclose(w, [[6.0, -0.5], [0.0, -0.5]])
    np.testing.assert_allclose(UniformFlow(1.0, -2.0)(np.zeros((3, 2))), [[1.0, -2.0]] * 3)


def test_single_integrator_is_exact_and_limits_speed():
    dyn = SingleIntegrator(0.5, norm="ball")
    u = dyn.clip_control(np.array([[3.0, 4.0], [0.1, 0.2]]))
    np.testing.assert_allclose(u, [[0.3, 0.4], [0.1, 0.2]])
    np.testing.assert_allclose(dyn.step(np.zeros((1, 2)), u[:1], 2.0), [[0.6, 0.8]])
    box = SingleIntegrator(2.0)
    np.testing.assert_allclose(box.clip_control(np.array([[3.0, -5.0]])), [[2.0, -2.0]])


def test_quadrotor_hover_and_rotor_mapping():
    quad = PlanarQuadrotor()
    hover = np.array([[quad.mass * quad.gravity, 0.0]])
    x = np.array([[0.0, 10.0, 0.0, 0.0, 0.0, 0.0]])
    np.testing.assert_allclose(quad.f(x, hover), 0.0, atol=1e-12)
    T = np.array([[1.0, 2.0]])
    np.testing.assert_allclose(quad.to_rotor_thrusts(quad.from_rotor_thrusts(T)), T)
    np.testing.assert_allclose(quad.u_high, [1.5 * quad.mass * quad.gravity, 0.25 * 0.75 * quad.mass * quad.gravity])


@pytest.mark.parametrize(
    "kwargs, key",
    [({"mass": -1.0}, "mass"), ({"inertia": 0.0}, "inertia"), ({"mass": float("nan")}, "mass"), ({"max_rotor_thrust": 1.0}, "max_rotor_thrust")],
)
def test_quadrotor_rejects_bad_parameters(kwargs, key):
    with pytest.raises(ValueError, match=key):
        PlanarQuadrotor(**kwargs)


def test_bad_dynamics_parameters():
    with pytest.raises(ValueError, match="max_speed"):
        SingleIntegrator(-1.0)
    with pytest.raises(ValueError, match="norm"):
        SingleIntegrator(1.0, norm="diamond")
    with pytest.raises(ValueError, match="max_turn_rate"):
        DubinsBoat(2.0, 0.0)


def test_sensors():
    x = np.array([0.5, 0.5, 2.0])
    p = np.array([[0.55, 0.5], [0.75, 0.5], [0.5, 1.7]])
    disk = DiskFootprint(0.1, noise=ConstantNoise(0.5))
    np.testing.assert_allclose(disk.information_rate(x, p), [2.0, 0.0, 0.0])
    cam = CameraCone(math.radians(30), altitude_index=2, noise=ConstantNoise(1.0))  # radius 2 tan 30 = 1.155
    np.testing.assert_allclose(cam.C(x, p), [1.0, 1.0, 0.0])
    assert cam.reach == math.inf
    gauss = GaussianFootprint(0.05, noise=ConstantNoise(0.5))
    g = gauss.information_rate(x, p)
    assert g[0] == pytest.approx(2.0 * math.exp(-(0.05**2) / 0.05**2))
    assert g[1] == 0.0  # beyond the 4-sigma cutoff
    region = RegionSensor((-1, 1), (1, 3), noise=ConstantNoise(1.0))
    np.testing.assert_allclose(region.information_rate(np.array([[0.0, 2.0], [0.0, 0.5], [1.0, 3.0]])), [1.0, 0.0, 1.0])
    alt = AltitudeNoise(R0=0.5, R1=0.2, index=1)
    np.testing.assert_allclose(alt(np.array([[0.0, 0.0], [0.0, 3.0]])), [0.5, 0.5 + 0.2 * 9])
    h = 1e-6
    xx = np.array([[0.0, 3.0]])
    fd = (alt(xx + [0, h]) - alt(xx - [0, h])) / (2 * h)
    np.testing.assert_allclose(alt.derivative(xx), fd, rtol=1e-6)


def test_bad_sensor_parameters():
    with pytest.raises(ValueError, match="radius"):
        DiskFootprint(-0.1)
    with pytest.raises(ValueError, match="R"):
        ConstantNoise(-0.5)
    with pytest.raises(ValueError, match="half_angle"):
        CameraCone(2.0)
    with pytest.raises(ValueError, match="low < high"):
        RegionSensor((1, 1), (0, 3))


def test_grid_geometry_and_validation():
    g = Grid((4, 2), ((0.0, 2.0), (-1.0, 1.0)))
    xs, ys = g.axes()
    np.testing.assert_allclose(xs, [0.25, 0.75, 1.25, 1.75])
    np.testing.assert_allclose(ys, [-0.5, 0.5])
    assert g.centers().shape == (4, 2, 2)
    np.testing.assert_array_equal(g.cell_of([[1.3, 0.2], [5.0, -9.0]]), [[2, 1], [3, 0]])
    for shape in [(0, 5), (5,), (2.5, 3)]:
        with pytest.raises(ValueError, match="shape"):
            Grid(shape)
    with pytest.raises(ValueError, match="bounds"):
        Grid((5, 5), ((1.0, 0.0), (0.0, 1.0)))


@pytest.mark.parametrize("sensor", [DiskFootprint(0.1, noise=ConstantNoise(0.5)), GaussianFootprint(0.04), CameraCone(0.5, altitude_index=2)])
def test_windowed_map_update_equals_full_exact_step(sensor):
    """The windowed update is exactly the per-cell exact step with gamma(x, p) everywhere."""
    grid = Grid((37, 23), ((0.0, 1.0), (0.0, 0.6)))
    rng = np.random.default_rng(0)
    B = 6
    q = rng.uniform(size=(B, *grid.shape))
    Q = rng.uniform(0, 0.1, size=(B, *grid.shape))
    x = np.concatenate([rng.uniform(-0.1, 1.1, size=(B, 2)), rng.uniform(0, 0.2, size=(B, 1))], 1)
    x[0, :2] = [0.0, 0.0]
    x[1, :2] = [1.0, 0.6]
    gamma = sensor.information_rate(x[:, None, None, :], grid.centers()[None])
    ref = clarity_step(q, gamma, Q, 0.1)
    np.testing.assert_allclose(update_clarity_map(q, Q, x, sensor, grid, 0.1), ref, rtol=1e-14, atol=0)
    for b in range(B):  # the single-robot fast path agrees with the batched one
        np.testing.assert_allclose(update_clarity_map(q[b : b + 1], Q[b : b + 1], x[b : b + 1], sensor, grid, 0.1)[0], ref[b], rtol=1e-14)
    assert np.all((ref >= 0) & (ref <= 1))


def test_map_outside_footprint_only_decays():
    grid = Grid((10, 10))
    q = np.full((1, 10, 10), 0.5)
    out = update_clarity_map(q, 0.01, np.array([[0.05, 0.05]]), DiskFootprint(0.06), grid, 1.0)
    assert out[0, 0, 0] > 0.5
    np.testing.assert_allclose(out[0, 5:, 5:], clarity_decay(0.5, 0.01, 1.0))
    assert q[0, 0, 0] == 0.5  # input untouched


def test_clarity_map_and_metrics():
    grid = Grid((10, 10))
    m = ClarityMap(grid, q=0.1, q_target=np.where(grid.centers()[..., 0] < 0.5, 0.8, 0.2), Q=0.001)
    assert m.mean_deficit == pytest.approx(0.5 * 0.7 + 0.5 * 0.1)
    assert m.mean_error == pytest.approx(0.5 * -0.7 + 0.5 * -0.1)
    assert m.fraction_at_target == 0.0
    for _ in range(200):
        m.update([0.75, 0.5], DiskFootprint(0.3, noise=ConstantNoise(0.5)), 0.1)
    assert 0 < m.fraction_at_target <= 0.5
    assert mean_deficit(m.q, m.q_target) == pytest.approx(m.mean_deficit)
    assert mean_error(m.q, m.q_target) == pytest.approx(m.mean_error)
    assert fraction_at_target(m.q, m.q_target) == pytest.approx(m.fraction_at_target)
    with pytest.raises(ValueError, match="q_target"):
        ClarityMap(grid, q=0.1, q_target=1.5)
    with pytest.raises(ValueError, match="Q"):
        ClarityMap(grid, q=0.1, q_target=0.5, Q=-1.0)


@pytest.mark.parametrize("sensor", [DiskFootprint(0.1, gain=0.7), CameraCone(0.5, gain=0.7), RegionSensor((0, 0), (1, 1), gain=0.7), GaussianFootprint(0.1, gain=0.7)])
def test_sensors_keep_the_dtype_of_torch_inputs(sensor):
    torch = pytest.importorskip("torch")
    x = np.array([[0.5, 0.5, 1.0], [0.3, 0.9, 0.2]])
    p = np.array([[0.55, 0.5], [0.31, 0.88]])
    ref = sensor.information_rate(x, p)
    for dtype in (torch.float64, torch.float32):
        out = sensor.information_rate(torch.tensor(x, dtype=dtype), torch.tensor(p, dtype=dtype))
        assert out.dtype == dtype
        np.testing.assert_allclose(out.numpy(), ref, rtol=1e-15 if dtype == torch.float64 else 1e-6)
