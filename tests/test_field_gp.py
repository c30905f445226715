"""The correlated (GP) Kalman filter over the grid's cells against a dense textbook filter, the independent
per-cell model at zero length scale, its own noise model (calibration), and bad input."""

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from clarity_gym.clarity import clarity_step
from clarity_gym.field.gp import CorrelatedFilter
from clarity_gym.field.kalman import kalman_gain, split_parameters
from clarity_gym.field.kernels import cell_correlation
from clarity_gym.grid import Grid, sensor_windows, update_clarity_map
from clarity_gym.sensing import ConstantNoise, DiskFootprint

DT = 0.1


def textbook_step(mu, P, Kc, a, I, g, z):
    """One step of the plain dense Kalman filter (F = I): predict with ``Qd = diag(a)^1/2 Kc diag(a)^1/2``,
    update with ``H`` selecting cells ``I`` and ``R = diag(1/g)``, predict again."""
    n = len(mu)
    Qd = np.sqrt(a)[:, None] * Kc * np.sqrt(a)[None, :]
    P = P + Qd
    if len(I):
        H = np.eye(n)[I]
        with np.errstate(divide="ignore"):
            R = np.diag(1.0 / g)
        Kg = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
        mu = mu + Kg @ (z - H @ mu)
        P = (np.eye(n) - Kg @ H) @ P
    return mu, P + Qd


def random_measurements(rng, B, n, k_max, pad, gamma_inf=False):
    """Rows of distinct measured cells with random rates and measurements, padded to a common ``k`` with
    ``gamma = 0`` entries whose cells repeat measured ones (or any cell) and whose ``z`` is NaN."""
    k = k_max + pad
    idx = np.zeros((B, k), np.int64)
    gam = np.zeros((B, k))
    z = np.full((B, k), np.nan)
    for b in range(B):
        m = rng.integers(1, k_max + 1)
        cells = rng.choice(n, m, replace=False)
        idx[b, :m] = cells
        gam[b, :m] = rng.uniform(0.5, 30.0, m)
        z[b, :m] = rng.normal(0.0, 2.0, m)
        idx[b, m:] = rng.choice(np.concatenate([cells, rng.integers(0, n, 3)]), k - m)
        perm = rng.permutation(k)
        idx[b], gam[b], z[b] = idx[b, perm], gam[b, perm], z[b, perm]
    if gamma_inf:
        gam[0, np.argmax(gam[0])] = np.inf
    return idx, gam, z


def full_parameters(gam, idx, Q, n, dt):
    """Per-cell ``a`` (``Q dt / 2`` off the footprint) and the measured cells' ``(I, g, a)`` of one row."""
    Qv = np.broadcast_to(np.asarray(Q, float), (n,))
    a_full = Qv * dt / 2.0
    sel = gam > 0
    I = idx[sel]
    exact = np.isinf(gam[sel])  # an exact measurement: no process noise around it, R = 0
    with np.errstate(over="ignore", invalid="ignore"):
        a, g = split_parameters(np.where(exact, 1.0, gam[sel]), Qv[I], dt)
    a, g = np.where(exact, 0.0, a), np.where(exact, np.inf, g)
    a_full = a_full.copy()
    a_full[I] = a
    return a_full, I, g


@pytest.mark.parametrize("length_scale", [0.2, 0.0])
@pytest.mark.parametrize("qmap", [False, True])
def test_matches_dense_textbook_filter(length_scale, qmap):
    grid = Grid((8, 8))
    n = 64
    rng = np.random.default_rng(1)
    filt = CorrelatedFilter(grid, length_scale, nu=1.5)
    Kc = cell_correlation(grid, length_scale, 1.5)
    B = 3
    q0 = np.array([0.3, 0.5, 0.9])
    Q = rng.uniform(0.0, 2.0, (B, n)) if qmap else 0.7
    mu, S = filt.prior(q0, B)
    ref = [(np.zeros(n), (1.0 / q0[b] - 1.0) * Kc) for b in range(B)]
    for t in range(6):
        idx, gam, z = random_measurements(rng, B, n, 10, pad=3, gamma_inf=t == 3)
        mu, S = filt.step(mu, S, Q, gam, idx, z, DT)
        Sd = filt.covariance(S)
        for b in range(B):
            a_full, I, g = full_parameters(gam[b], idx[b], Q[b] if qmap else Q, n, DT)
            ref[b] = textbook_step(*ref[b], Kc, a_full, I, g, z[b][gam[b] > 0])
            np.testing.assert_allclose(mu[b], ref[b][0], rtol=0, atol=1e-10)
            np.testing.assert_allclose(Sd[b], ref[b][1], rtol=0, atol=1e-10)
    assert np.isfinite(Sd).all() and np.isfinite(mu).all()
    if length_scale > 0:
        assert np.abs(Sd - np.diagonal(Sd, 0, 1, 2)[:, :, None] * np.eye(n)).max() > 0.05  # correlated


def disk_footprint(grid, sensor, x):
    """The cells a disk sensor sees from states ``x (B, 2)`` and their rates, padded with ``gamma = 0``."""
    rows, cols, pts = sensor_windows(grid, sensor.reach, x[:, :2])
    gam = sensor.information_rate(x[:, None, None, :], pts)
    idx = (rows[:, :, None] * grid.shape[1] + cols[:, None, :]).reshape(len(x), -1)
    return idx, np.broadcast_to(gam, (len(x), rows.shape[1], cols.shape[1])).reshape(len(x), -1).copy()


def test_zero_length_scale_is_the_independent_model():
    grid = Grid((16, 12))
    sensor = DiskFootprint(radius=0.15, gain=2.0, noise=ConstantNoise(0.5))
    rng = np.random.default_rng(2)
    B, Q = 4, 0.3
    filt = CorrelatedFilter(grid, 0.0)
    assert filt.diagonal
    q0 = np.array([0.1, 0.4, 0.8, 1.0])
    mu, S = filt.prior(q0, B)
    assert S.shape == (B, grid.shape[0] * grid.shape[1])
    q_map = np.broadcast_to(q0[:, None, None], (B, *grid.shape)).copy()
    q_cell = q_map.reshape(B, -1).copy()
    P = 1.0 / q_cell - 1.0
    m = np.zeros_like(P)
    for _ in range(8):
        x = rng.uniform(0, 1, (B, 2))
        idx, gam = disk_footprint(grid, sensor, x)
        z = rng.normal(0, 1, idx.shape)
        mu, S = filt.step(mu, S, Q, gam, idx, z, DT)
        q_map = update_clarity_map(q_map, Q, x, sensor, grid, DT)
        g_full = np.zeros_like(P)
        z_full = np.zeros_like(P)
        np.put_along_axis(g_full, idx, gam, 1)
        np.put_along_axis(z_full, idx, z, 1)
        q_cell = clarity_step(q_cell, g_full, Q, DT)
        a, g = split_parameters(g_full, Q, DT)
        Pm = P + a
        gain = kalman_gain(Pm, g)
        m = m + gain * (z_full - m)
        P = Pm * (1.0 - gain) + a
        np.testing.assert_allclose(filt.clarity(S), q_map, rtol=1e-12, atol=0)
        np.testing.assert_allclose(filt.clarity(S).reshape(B, -1), q_cell, rtol=1e-12, atol=0)
        np.testing.assert_allclose(mu, m, rtol=1e-12, atol=1e-15)
    assert (q_map > q0[:, None, None] + 0.05).any()  # the footprint raised some cells' clarity


def test_small_length_scale_dense_path_equals_diagonal_path():
    """``K`` of a length scale far below the cell size is the identity: the dense algorithm then gives the
    diagonal path's numbers."""
    grid = Grid((6, 6))
    rng = np.random.default_rng(3)
    dense, diag = CorrelatedFilter(grid, 1e-6), CorrelatedFilter(grid, 0.0)
    assert not dense.diagonal and np.array_equal(dense.K, np.eye(36))
    (m1, S1), (m2, S2) = dense.prior(0.4, 2), diag.prior(0.4, 2)
    for _ in range(5):
        idx, gam, z = random_measurements(rng, 2, 36, 6, pad=2)
        m1, S1 = dense.step(m1, S1, 0.5, gam, idx, z, DT)
        m2, S2 = diag.step(m2, S2, 0.5, gam, idx, z, DT)
        np.testing.assert_allclose(dense.clarity(S1), diag.clarity(S2), rtol=1e-12)
        np.testing.assert_allclose(m1, m2, rtol=1e-12, atol=1e-15)
        assert np.abs(S1 - np.diagonal(S1, 0, 1, 2)[:, :, None] * np.eye(36)).max() == 0.0


@pytest.mark.parametrize("length_scale", [0.25, 0.0])
def test_torch_matches_numpy(length_scale):
    grid = Grid((7, 5))
    n = 35
    rng = np.random.default_rng(4)
    fn = CorrelatedFilter(grid, length_scale, nu=2.5)
    ft = CorrelatedFilter(grid, length_scale, nu=2.5, device="cpu")
    ft32 = CorrelatedFilter(grid, length_scale, nu=2.5, device="cpu", dtype=torch.float32)
    q0 = np.array([0.2, 0.6])
    Q = rng.uniform(0, 1, (2, n))
    (mn, Sn), (mt, St), (m32, S32) = fn.prior(q0, 2), ft.prior(torch.tensor(q0), 2), ft32.prior(q0, 2)
    for t in range(5):
        idx, gam, z = random_measurements(rng, 2, n, 8, pad=2, gamma_inf=t == 2)
        Qt = Q if t % 2 else 0.4
        mn, Sn = fn.step(mn, Sn, Qt, gam, idx, z, DT)
        mt, St = ft.step(mt, St, Qt if t % 2 else 0.4, torch.tensor(gam), torch.tensor(idx), torch.tensor(z), DT)
        m32, S32 = ft32.step(m32, S32, Qt, gam, idx, z, DT)
        assert St.dtype == torch.float64 and S32.dtype == torch.float32
        np.testing.assert_allclose(St.numpy(), Sn, rtol=0, atol=1e-12)
        np.testing.assert_allclose(mt.numpy(), mn, rtol=0, atol=1e-12)
        np.testing.assert_allclose(ft.clarity(St).numpy(), fn.clarity(Sn), rtol=1e-12)
        np.testing.assert_allclose(ft32.clarity(S32).numpy(), fn.clarity(Sn), atol=2e-5)
        np.testing.assert_allclose(m32.numpy(), mn, atol=1e-4)


@pytest.mark.parametrize("length_scale", [0.3, 0.0])
def test_padding_changes_nothing(length_scale):
    grid = Grid((6, 6))
    rng = np.random.default_rng(5)
    filt = CorrelatedFilter(grid, length_scale)
    (m1, S1), (m2, S2) = filt.prior(0.5, 1), filt.prior(0.5, 1)
    for _ in range(4):
        idx, gam, z = random_measurements(rng, 1, 36, 5, pad=0)
        sel = gam[0] > 0
        I, G, Z = idx[:, sel], gam[:, sel], z[:, sel]
        pad_idx = np.concatenate([I, I[:, :1], rng.integers(0, 36, (1, 4))], 1)  # a pad repeats a measured cell
        pad_g = np.concatenate([G, np.zeros((1, 5))], 1)
        pad_z = np.concatenate([Z, np.full((1, 5), np.nan)], 1)
        m1, S1 = filt.step(m1, S1, 0.2, G, I, Z, DT)
        m2, S2 = filt.step(m2, S2, 0.2, pad_g, pad_idx, pad_z, DT)
        np.testing.assert_allclose(S2, S1, rtol=0, atol=1e-14)
        np.testing.assert_allclose(m2, m1, rtol=0, atol=1e-14)
    # a row of only padding is the pure predict
    m3, S3 = filt.step(m1.copy(), S1.copy(), 0.2, np.zeros((1, 3)), np.array([[0, 0, 7]]), np.full((1, 3), np.nan), DT)
    m4, S4 = filt.step(m1.copy(), S1.copy(), 0.2, np.zeros((1, 0)), np.zeros((1, 0), np.int64), np.zeros((1, 0)), DT)
    np.testing.assert_allclose(S3, S4, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(m3, m1)
    np.testing.assert_array_equal(m4, m1)


@pytest.mark.parametrize("length_scale", [0.3, 0.0])
@pytest.mark.parametrize("Q", [0.5, 0.0])
def test_exact_measurement(length_scale, Q):
    grid = Grid((5, 5))
    filt = CorrelatedFilter(grid, length_scale)
    mu, S = filt.prior(0.25, 1)
    mu, S = filt.step(mu, S, 0.1, np.array([[2.0, 1.0]]), np.array([[3, 4]]), np.array([[0.3, -0.2]]), DT)
    idx, gam, z = np.array([[12, 4, 0]]), np.array([[np.inf, 5.0, 0.0]]), np.array([[1.5, 0.1, np.nan]])
    mu, S = filt.step(mu, S, Q, gam, idx, z, DT)
    assert np.isfinite(S).all() and np.isfinite(mu).all()
    var = filt.variance(S)[0]
    assert var[12] <= 1e-14 and filt.clarity(S)[0].reshape(-1)[12] == pytest.approx(1.0, abs=1e-14)
    assert mu[0, 12] == pytest.approx(1.5, abs=1e-12)
    if length_scale > 0:
        C = filt.covariance(S)[0]
        assert np.abs(C[12]).max() <= 1e-12  # an exactly known cell is uncorrelated with the rest
        assert var[13] > 0.1  # its neighbours keep an uncertainty


def test_q_map_equals_per_cell_scalar_runs():
    grid = Grid((6, 4))
    n = 24
    rng = np.random.default_rng(6)
    values = np.array([0.0, 0.2, 1.5])
    Qmap = values[rng.integers(0, 3, (2, n))]
    filt = CorrelatedFilter(grid, 0.0)
    runs = [filt.prior(0.3, 2) for _ in range(len(values) + 1)]
    for _ in range(6):
        idx, gam, z = random_measurements(rng, 2, n, 6, pad=2)
        runs[0] = filt.step(*runs[0], Qmap.reshape(2, 6, 4), gam, idx, z, DT)
        for j, v in enumerate(values):
            runs[j + 1] = filt.step(*runs[j + 1], v, gam, idx, z, DT)
    mu, S = runs[0]
    for j, v in enumerate(values):
        cells = Qmap == v
        assert cells.any()
        np.testing.assert_allclose(S[cells], runs[j + 1][1][cells], rtol=1e-14, atol=0)
        np.testing.assert_allclose(mu[cells], runs[j + 1][0][cells], rtol=1e-14, atol=1e-16)


@pytest.mark.parametrize("qmap", [False, True])
def test_calibration_against_the_model(qmap):
    """Truth drawn from the filter's own model: correlated prior, correlated Brownian process noise with the
    same ``a``, measurements of the mid-step truth. The error ``e = m - mu`` is then ``N(0, S)``: per cell
    ``E[e_i^2 / S_ii] = 1`` with standard error ``sqrt(2 / N)`` over ``N`` independent rows, and the
    whitened ``e^T S^-1 e`` is chi-square with ``n`` degrees of freedom (mean ``n``, s.e. ``sqrt(2 n / N)``)."""
    grid = Grid((4, 4))
    n, N, T = 16, 4000, 8
    rng = np.random.default_rng(7)
    ell, dt = 0.35, 0.2
    filt = CorrelatedFilter(grid, ell, nu=1.5)
    Lk = np.linalg.cholesky(filt.K)
    Q = rng.uniform(0.2, 1.0, n) if qmap else 0.6
    Qv = np.broadcast_to(Q, (n,))
    q0 = 0.4
    m = math.sqrt(1 / q0 - 1) * rng.standard_normal((N, n)) @ Lk.T
    mu, S = filt.prior(q0, N)
    for _ in range(T):
        k = 5
        idx = np.argsort(rng.random((N, n)), 1)[:, :k]
        gam = rng.uniform(0.5, 20.0, (N, k))
        a, g = split_parameters(gam, Qv[idx], dt)
        a_full = np.broadcast_to(Qv * dt / 2.0, (N, n)).copy()
        np.put_along_axis(a_full, idx, a, 1)
        s = np.sqrt(a_full)
        m = m + s * (rng.standard_normal((N, n)) @ Lk.T)
        z = np.take_along_axis(m, idx, 1) + rng.standard_normal((N, k)) / np.sqrt(g)
        m = m + s * (rng.standard_normal((N, n)) @ Lk.T)
        mu, S = filt.step(mu, S, Q, gam, idx, z, dt)
    e = m - mu
    ratio = (e * e / filt.variance(S)).mean(0)
    tol = 5 * math.sqrt(2 / N)
    assert np.abs(ratio - 1).max() < tol, ratio
    chi2 = np.einsum("bi,bi->b", e, np.linalg.solve(S, e[:, :, None])[:, :, 0]).mean()
    assert abs(chi2 - n) < 5 * math.sqrt(2 * n / N), chi2


def test_bad_input():
    grid = Grid((4, 4))
    for ell in (-0.1, float("nan"), float("inf"), "x"):
        with pytest.raises(ValueError, match="length_scale"):
            CorrelatedFilter(grid, ell)
    with pytest.raises(ValueError, match="nu"):
        CorrelatedFilter(grid, 0.2, nu=1.0)
    with pytest.raises(ValueError, match="dtype"):
        CorrelatedFilter(grid, 0.2, dtype="int32")
    for filt in (CorrelatedFilter(grid, 0.2), CorrelatedFilter(grid, 0.0), CorrelatedFilter(grid, 0.2, device="cpu")):
        for q0 in (0.0, 1.5, -0.2, float("nan"), [0.5, 1.2]):
            with pytest.raises(ValueError, match="q0"):
                filt.prior(q0, 2)
        with pytest.raises(ValueError, match="q0"):
            filt.prior([0.5, 0.5, 0.5], 2)
        with pytest.raises(ValueError, match="batch"):
            filt.prior(0.5, 0)
        mu, S = filt.prior(0.5, 2)
        idx, gam, z = np.array([[0, 5], [3, 15]]), np.ones((2, 2)), np.zeros((2, 2))
        cases = [
            ({"idx": np.array([[0, 16], [1, 2]])}, "idx"),
            ({"idx": np.array([[-1, 2], [1, 2]])}, "idx"),
            ({"idx": np.array([[0.0, 2.0], [1.0, 2.0]])}, "idx"),
            ({"idx": np.array([[0, 5]])}, "idx"),
            ({"idx": np.array([[4, 4], [1, 2]])}, "idx"),  # the same cell measured twice
            ({"gamma_cells": np.ones((2, 3))}, "gamma_cells"),
            ({"gamma_cells": np.array([[1.0, -1.0], [1.0, 1.0]])}, "gamma_cells"),
            ({"gamma_cells": np.array([[1.0, np.nan], [1.0, 1.0]])}, "gamma_cells"),
            ({"z": np.zeros((2, 1))}, "z"),
            ({"Q": np.ones(15)}, "Q"),
            ({"Q": -0.1}, "Q"),
            ({"Q": np.full((2, 16), np.nan)}, "Q"),
            ({"dt": -0.1}, "dt"),
            ({"dt": float("nan")}, "dt"),
            ({"mu": mu[:, :15]}, "mu"),
            ({"S": S[:1]}, "S"),
        ]
        for kw, name in cases:
            args = {"mu": mu, "S": S, "Q": 0.1, "gamma_cells": gam, "idx": idx, "z": z, "dt": DT} | kw
            with pytest.raises(ValueError, match=name):
                filt.step(**args)
        with pytest.raises(ValueError, match="S"):  # a dense filter's state in a diagonal one and back
            CorrelatedFilter(grid, 0.0 if not filt.diagonal else 0.2, device=filt.device).step(mu, S, 0.1, gam, idx, z, DT)


def test_benchmark_script_runs(capsys):
    path = Path(__file__).resolve().parents[1] / "scripts" / "bench_field_gp.py"
    spec = importlib.util.spec_from_file_location("bench_field_gp", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    res = mod.main(["--grid", "6", "--batch", "1,3", "--steps", "6", "--seconds", "0.2", "--cells", "5"])
    assert len(res) == 8 and all(rate > 0 for *_, rate in res)
    assert "steps/s" in capsys.readouterr().out
