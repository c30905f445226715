"""clarity_gym.field.stgp: exact Matérn samples on a grid and the AR(1) spatiotemporal-GP truth."""

import math

import numpy as np
import pytest

from clarity_gym.field.stgp import MaternSampler, STGPTruth
from clarity_gym.grid import Grid

WIDE = Grid((6, 5), ((0.0, 2.0), (-0.5, 0.5)))  # non-square domain, non-square cells


def transform_matrix(sampler):
    """``T`` of shape ``(n_normals, n)``: row ``i`` is the sample made from the ``i``-th unit vector."""
    return sampler.transform(np.eye(sampler.n_normals)).reshape(sampler.n_normals, -1)


def mc_zscore(samples, cov):
    """Largest |S_ij - C_ij| / sd(S_ij) of the zero-mean empirical covariance ``S`` of ``samples``
    ``(N, n)`` against ``cov``: for Gaussian samples ``Var(S_ij) = (C_ii C_jj + C_ij^2) / N``."""
    n_samples = samples.shape[0]
    emp = samples.T @ samples / n_samples
    d = np.diag(cov)
    sd = np.sqrt((np.outer(d, d) + cov**2) / n_samples)
    return np.max(np.abs(emp - cov) / sd)


@pytest.mark.parametrize("method", ["fft", "dense"])
@pytest.mark.parametrize("nu", [0.5, 1.5, 2.5, math.inf])
def test_transform_is_an_exact_square_root(method, nu):
    s = MaternSampler(WIDE, 0.45, nu, variance=2.5, method=method)
    assert s.method == method
    t = transform_matrix(s)
    assert t.shape == (s.n_normals, 30)
    np.testing.assert_allclose(t.T @ t, s.covariance(), rtol=0, atol=1e-10)
    if method == "fft":
        mx, my = s.embedding_shape
        assert mx >= 10 and my >= 8 and s.n_normals == mx * my
    else:
        assert s.n_normals == 30


def test_fft_path_exact_on_a_larger_grid_with_padding():
    g = Grid((12, 10), ((0.0, 1.2), (0.0, 1.0)))
    s = MaternSampler(g, 0.3, 2.5, method="fft")
    mx, my = s.embedding_shape
    assert mx * my > 22 * 18  # the minimal torus is not nonnegative definite here: padding was needed
    t = transform_matrix(s)
    np.testing.assert_allclose(t.T @ t, s.covariance(), rtol=0, atol=1e-10)


@pytest.mark.parametrize("nu", [0.5, 1.5, math.inf])
@pytest.mark.parametrize("method", ["auto", "fft"])
def test_empirical_covariance_matches(nu, method):
    s = MaternSampler(WIDE, 0.6, nu, variance=1.7, method=method)
    x = s.sample(np.random.default_rng(7), 4000).reshape(4000, -1)
    cov = s.covariance()
    # 465 distinct entries: 5 standard deviations keeps a false alarm below 1e-3 even if independent
    assert mc_zscore(x, cov) < 5.0
    wrong = MaternSampler(WIDE, 0.9, nu, variance=1.7, method="dense").covariance()
    assert mc_zscore(x, wrong) > 7.0  # the check tells a neighbouring kernel apart


def test_white_noise_is_iid_cells():
    s = MaternSampler(WIDE, 0.0, 1.5, variance=3.0)
    assert s.method == "identity" and s.n_normals == 30
    np.testing.assert_array_equal(transform_matrix(s), math.sqrt(3.0) * np.eye(30))
    np.testing.assert_array_equal(s.covariance(), 3.0 * np.eye(30))
    z = np.random.default_rng(0).standard_normal((2, 30))
    np.testing.assert_array_equal(s.transform(z), (math.sqrt(3.0) * z).reshape(2, 6, 5))


def test_transform_is_a_deterministic_linear_map_and_sample_uses_it():
    s = MaternSampler(Grid((20, 20)), 0.15, 1.5)
    assert s.method == "fft"
    rng = np.random.default_rng(3)
    z1, z2 = rng.standard_normal((2, 4, s.n_normals))
    np.testing.assert_array_equal(s.transform(z1), s.transform(z1))
    np.testing.assert_allclose(s.transform(2.0 * z1 - z2), 2.0 * s.transform(z1) - s.transform(z2), atol=1e-12)
    x = s.sample(np.random.default_rng(5), batch=3)
    np.testing.assert_array_equal(x, s.transform(np.random.default_rng(5).standard_normal((3, s.n_normals))))
    assert x.shape == (3, 20, 20) and x.dtype == np.float64
    # each row depends on its own normals only
    np.testing.assert_array_equal(s.transform(z1[1:2])[0], s.transform(z1)[1])


def test_method_choice_and_cache():
    assert MaternSampler(Grid((16, 16)), 0.2).method == "dense"
    assert MaternSampler(Grid((32, 32)), 0.1).method == "fft"
    # a length scale near the domain size needs a torus far larger than the grid: dense is cheaper
    assert MaternSampler(Grid((32, 32)), 1.0, 2.5).method == "dense"
    a = MaternSampler(Grid((32, 32)), 0.1, 1.5, 2.0)
    b = MaternSampler(Grid((32, 32)), 0.1, 1.5, 2.0)
    assert a._data is b._data  # the factorisation is computed once


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(length_scale=-0.1), "length_scale"),
        (dict(length_scale=float("nan")), "length_scale"),
        (dict(length_scale=0.2, nu=1.0), "nu"),
        (dict(length_scale=0.2, variance=0.0), "variance"),
        (dict(length_scale=0.2, variance=-1.0), "variance"),
        (dict(length_scale=0.2, variance=float("inf")), "variance"),
        (dict(length_scale=0.2, variance=float("nan")), "variance"),
        (dict(length_scale=0.2, method="cholesky"), "method"),
    ],
)
def test_sampler_rejects_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MaternSampler(WIDE, **kwargs)


def test_sampler_rejects_bad_grid_and_z():
    with pytest.raises(ValueError, match="Grid"):
        MaternSampler((6, 5), 0.2)
    s = MaternSampler(WIDE, 0.2)
    for z in (np.zeros(s.n_normals), np.zeros((2, s.n_normals + 1)), np.zeros((1, 1, s.n_normals))):
        with pytest.raises(ValueError, match=rf"z must have shape \(B, {s.n_normals}\)"):
            s.transform(z)


def linear_maps(truth, steps):
    """Coefficients of ``m_0 .. m_steps`` in all the normals used: ``(steps + 1)`` arrays ``(R, n)``."""
    k, n = truth.n_normals, math.prod(truth.grid.shape)
    rows = (steps + 1) * k
    blocks = [np.zeros((rows, k)) for _ in range(steps + 1)]
    for j, b in enumerate(blocks):
        b[j * k:(j + 1) * k] = np.eye(k)
    m = truth.initial(blocks[0])
    out = [m.reshape(rows, n)]
    for j in range(1, steps + 1):
        m = truth.advance(m, blocks[j])
        out.append(m.reshape(rows, n))
    return out


def test_constant_time_scale_is_the_separable_kernel():
    dt, tau, var = 0.5, 2.0, 1.3
    truth = STGPTruth(WIDE, dt, 0.5, 1.5, var, time_scale=tau)
    spatial = truth.sampler.covariance()
    maps = linear_maps(truth, 5)
    for k, mk in enumerate(maps):
        np.testing.assert_allclose(mk.T @ mk, spatial, atol=1e-10)  # stationary in time
        np.testing.assert_allclose(mk.T @ maps[0], math.exp(-k * dt / tau) * spatial, atol=1e-10)
        np.testing.assert_allclose(np.diag(mk.T @ mk), var, atol=1e-10)


def test_lag_correlation_monte_carlo():
    dt, tau = 1.0, 3.0
    truth = STGPTruth(Grid((8, 8)), dt, 0.3, 0.5, time_scale=tau)
    rng = np.random.default_rng(11)
    n = 3000
    m = [truth.initial(rng.standard_normal((n, truth.n_normals)))]
    for _ in range(4):
        m.append(truth.advance(m[-1], rng.standard_normal((n, truth.n_normals))))
    for k in (1, 2, 4):
        corr = np.mean(m[k] * m[0]) / np.sqrt(np.mean(m[k] ** 2) * np.mean(m[0] ** 2))
        assert corr == pytest.approx(math.exp(-k * dt / tau), abs=0.03)
    assert np.var(m[4]) == pytest.approx(1.0, abs=0.06)


def test_time_scale_map_gives_each_cell_its_rho_and_keeps_the_variance():
    dt = 0.4
    tau = np.linspace(0.5, 6.0, 30).reshape(6, 5)
    tau[0, 0] = math.inf
    truth = STGPTruth(WIDE, dt, 0.5, 2.5, 2.0, time_scale=tau)
    rho = np.exp(-dt / tau)
    np.testing.assert_allclose(truth.rho, rho)
    m = np.random.default_rng(1).standard_normal((3, 6, 5))
    np.testing.assert_allclose(truth.advance(m, np.zeros((3, truth.n_normals))), rho * m, rtol=0, atol=1e-15)
    maps = linear_maps(truth, 4)
    for k, mk in enumerate(maps):
        np.testing.assert_allclose(np.diag(mk.T @ mk), 2.0, atol=1e-10)
        np.testing.assert_allclose(np.diag(mk.T @ maps[0]), 2.0 * rho.ravel() ** k, atol=1e-10)
    np.testing.assert_array_equal(maps[4][:, 0], maps[0][:, 0])  # the static cell never moves


def test_infinite_time_scale_is_static_and_advance_copies():
    truth = STGPTruth(WIDE, 0.1, 0.3)
    assert truth.static
    rng = np.random.default_rng(2)
    m = truth.initial(rng.standard_normal((2, truth.n_normals)))
    keep = m.copy()
    out = truth.advance(m, rng.standard_normal((2, truth.n_normals)))
    np.testing.assert_array_equal(out, keep)
    assert out is not m
    moving = STGPTruth(WIDE, 0.1, 0.3, time_scale=1.0)
    moving.advance(m, rng.standard_normal((2, moving.n_normals)))
    np.testing.assert_array_equal(m, keep)  # m untouched


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(dt=0.0), "dt"),
        (dict(dt=-1.0), "dt"),
        (dict(dt=float("nan")), "dt"),
        (dict(dt=float("inf")), "dt"),
        (dict(time_scale=0.0), "time_scale"),
        (dict(time_scale=-2.0), "time_scale"),
        (dict(time_scale=float("nan")), "time_scale"),
        (dict(time_scale=np.ones((5, 6))), r"shape \(6, 5\)"),
        (dict(time_scale=np.full((6, 5), np.nan)), "time_scale map"),
        (dict(time_scale=np.zeros((6, 5))), "time_scale map"),
        (dict(variance=0.0), "variance"),
        (dict(length_scale=-1.0), "length_scale"),
    ],
)
def test_stgp_rejects_bad_arguments(kwargs, match):
    args = dict(dt=0.1, length_scale=0.3, time_scale=2.0) | kwargs
    with pytest.raises(ValueError, match=match):
        STGPTruth(WIDE, **args)


def test_stgp_rejects_bad_state_and_normals():
    truth = STGPTruth(WIDE, 0.1, 0.3, time_scale=1.0)
    z = np.zeros((2, truth.n_normals))
    with pytest.raises(ValueError, match=r"m must have shape \(2, 6, 5\)"):
        truth.advance(np.zeros((3, 6, 5)), z)
    with pytest.raises(ValueError, match="z must have shape"):
        truth.advance(np.zeros((2, 6, 5)), z[:, :-1])
    with pytest.raises(ValueError, match="z must have shape"):
        truth.initial(z[0])


@pytest.mark.parametrize("B", [3, 40])
@pytest.mark.parametrize("rate", ["map", "shared map", "number"])
def test_advance_by_rows_is_bitwise_the_whole_batch_formula(B, rate):
    # dt_over_tau per env: the AR(1) step over row blocks is the formula over the whole batch, bitwise
    grid = Grid((32, 32))
    truth = STGPTruth(grid, 0.1, 0.2)
    rng = np.random.default_rng(B)
    m, z = rng.standard_normal((B, 32, 32)), rng.standard_normal((B, truth.n_normals))
    x = {"map": rng.uniform(0, 0.2, (B, 32, 32)), "shared map": rng.uniform(0, 0.2, (32, 32)), "number": 0.05}[rate]
    s = rng.uniform(0.5, 2.0, (B, 1, 1))
    whole = np.exp(-x) * m + (np.sqrt(-np.expm1(-2.0 * x)) * s) * truth.sampler.transform(z)
    out = truth.advance(m, z, dt_over_tau=x, scale=s)
    assert out.shape == (B, 32, 32) and out.dtype == np.float64
    np.testing.assert_array_equal(out, whole)
