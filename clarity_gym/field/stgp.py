"""Spatiotemporal-GP truth fields: exact Gaussian samples of a Matérn field on the cell centres of a grid
and its AR(1) evolution at the step times.

A sample is a fixed linear map of standard normals ``z`` (a batch of rows, one row per sample), so a
caller that draws ``z`` from its own generators controls every random number. Two exact maps:

* circulant embedding: the grid's covariance is a principal block of a block-circulant covariance on a
  padded torus of ``Mx x My`` cells, whose eigenvalues are the 2-D FFT of its first row; the padding grows
  until no eigenvalue is below ``-1e-10`` times the largest, the remaining round-off negatives are set
  to 0, and a sample ``irfft2(sqrt(lambda) * rfft2(z))[:nx, :ny]`` takes ``Mx * My`` normals;
* dense: the symmetric square root ``S = V sqrt(max(w, 0)) V^T`` of the ``(n, n)`` covariance
  (``n = nx * ny`` normals), chosen for grids of at most 256 cells, when the embedding would cost more
  operations than the dense product, or when no embedding within :data:`MAX_EMBEDDING` cells exists.

``length_scale = 0`` (white noise) is the identity map scaled by ``sqrt(variance)``.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import scipy.fft as sfft

from .._backend import in_blocks
from ..config import check_number
from ..grid import Grid
from .kernels import cell_correlation, check_kernel, check_positive, matern

__all__ = ["MaternSampler", "STGPTruth", "MAX_EMBEDDING", "MAX_DENSE"]

#: Largest padded torus (cells) the circulant embedding may use.
MAX_EMBEDDING = 2**21
#: Largest grid (cells) the dense square root may factor.
MAX_DENSE = 4096
_DENSE_ALWAYS = 256  # grids with at most this many cells use the dense square root
_FFT_OVER_DENSE = 6.5  # cost of one FFT sample per M log2 M over one dense sample per n^2
_NEG_TOL = 1e-10
_METHODS = ("auto", "fft", "dense")


def _fft_cost(m: int) -> float:
    return _FFT_OVER_DENSE * m * math.log2(max(m, 2))


def _torus_eigenvalues(grid: Grid, ell: float, nu: float, mx: int, my: int) -> np.ndarray:
    """Eigenvalues (``rfft2`` layout) of the circulant correlation on an ``mx x my`` torus of grid cells."""
    dx, dy = grid.cell_size
    i, j = np.arange(mx), np.arange(my)
    rx = dx * np.minimum(i, mx - i)
    ry = dy * np.minimum(j, my - j)
    c = matern(np.hypot(rx[:, None], ry[None, :]), ell, nu)
    return sfft.rfft2(c).real


def _embedding(grid: Grid, ell: float, nu: float, max_cells: int, max_cost: float):
    """``(mx, my, eigenvalues)`` of the smallest tried torus whose eigenvalues are all >= ``-1e-10`` times
    the largest; ``None`` when every torus within ``max_cells`` cells and ``max_cost`` fails.

    Tried tori add the same extra length ``e`` (0, then ``ell * 2^(k/2)``) to both axes beyond twice the
    span of the cell centres, rounded up to FFT-friendly sizes; an axis of one cell stays one cell."""
    (nx, ny), (dx, dy) = grid.shape, grid.cell_size
    extras = [0.0] + [ell * 2.0 ** (k / 2) for k in range(-4, 60)]
    seen = set()
    for e in extras:
        size = []
        for n, d in ((nx, dx), (ny, dy)):
            if n == 1:
                size.append(1)
                continue
            base = max(2 * (n - 1), math.ceil((2 * (n - 1) * d + e) / d - 1e-9))
            size.append(sfft.next_fast_len(base, real=True))
        mx, my = size
        if (mx, my) in seen:
            continue
        seen.add((mx, my))
        if mx * my > max_cells or _fft_cost(mx * my) > max_cost:
            return None
        lam = _torus_eigenvalues(grid, ell, nu, mx, my)
        top = lam.max()
        if lam.min() >= -_NEG_TOL * top:
            return mx, my, np.maximum(lam, 0.0)
    return None


@functools.lru_cache(maxsize=16)
def _factor(grid: Grid, ell: float, nu: float, variance: float, method: str):
    """``(kind, n_normals, data)``: the square root of ``variance`` times the Matérn correlation of
    ``grid``'s cell centres. ``kind`` is ``"identity"`` (``data = sqrt(variance)``), ``"fft"``
    (``data = (mx, my, sqrt(variance * lambda))``) or ``"dense"`` (``data`` = the symmetric root)."""
    n = grid.shape[0] * grid.shape[1]
    if ell == 0.0:
        return "identity", n, math.sqrt(variance)
    if method == "auto" and n <= _DENSE_ALWAYS:
        method = "dense"
    if method in ("auto", "fft"):
        max_cost = n * n if method == "auto" and n <= MAX_DENSE else math.inf
        emb = _embedding(grid, ell, nu, MAX_EMBEDDING, max_cost)
        if emb is not None:
            mx, my, lam = emb
            root = np.sqrt(variance * lam)
            root.setflags(write=False)
            return "fft", mx * my, (mx, my, root)
        if method == "fft":
            raise ValueError(
                f"no circulant embedding of at most {MAX_EMBEDDING} cells is nonnegative definite for "
                f"length_scale={ell!r}, nu={nu!r} on a {grid.shape} grid; use method='dense' or 'auto'")
        if n > MAX_DENSE:
            raise ValueError(
                f"length_scale={ell!r} is too long for exact sampling on a {grid.shape} grid: no circulant "
                f"embedding of at most {MAX_EMBEDDING} cells is nonnegative definite and the grid has more "
                f"than {MAX_DENSE} cells for the dense square root; shorten the length scale or coarsen the grid")
    elif n > MAX_DENSE:
        raise ValueError(f"method='dense' factors at most {MAX_DENSE} cells, the grid has {n}")
    w, v = np.linalg.eigh(variance * cell_correlation(grid, ell, nu))
    root = (v * np.sqrt(np.maximum(w, 0.0))) @ v.T
    root = 0.5 * (root + root.T)
    root.setflags(write=False)
    return "dense", n, root


def _normals(z, n_normals: int) -> np.ndarray:
    z = np.asarray(z, dtype=np.float64)
    if z.ndim != 2 or z.shape[1] != n_normals:
        raise ValueError(f"z must have shape (B, {n_normals}), got {z.shape}")
    return z


class MaternSampler:
    """Exact zero-mean Gaussian samples of an isotropic Matérn field on the cell centres of a grid:
    covariance ``variance * matern(|p - p'|, length_scale, nu)``.

    :meth:`transform` maps ``z`` of shape ``(B, n_normals)`` to ``(B, nx, ny)`` samples; the map is
    the circulant-embedding or the dense square root of the covariance (see the module), picked by
    ``method="auto"`` or forced by ``"fft"`` / ``"dense"``. The factorisation is cached per
    ``(grid, length_scale, nu, variance, method)``.
    """

    def __init__(self, grid: Grid, length_scale, nu=1.5, variance=1.0, method: str = "auto"):
        if not isinstance(grid, Grid):
            raise ValueError(f"grid must be a clarity_gym.grid.Grid, got {type(grid).__name__}")
        if method not in _METHODS:
            raise ValueError(f"method must be one of {_METHODS}, got {method!r}")
        self.grid = grid
        self.length_scale, self.nu = check_kernel(length_scale, nu)
        self.variance = check_positive(variance, "variance")
        self.method, self.n_normals, self._data = _factor(grid, self.length_scale, self.nu, self.variance, method)

    @property
    def embedding_shape(self) -> tuple[int, int] | None:
        """``(Mx, My)`` of the padded torus on the FFT path, else ``None``."""
        return self._data[:2] if self.method == "fft" else None

    def transform(self, z) -> np.ndarray:
        """Samples ``(B, nx, ny)`` (float64, a new array) from standard normals ``z`` of shape ``(B, n_normals)``."""
        z = _normals(z, self.n_normals)
        nx, ny = self.grid.shape
        b = z.shape[0]
        if self.method == "identity":
            return (self._data * z).reshape(b, nx, ny)
        if self.method == "dense":  # row by row, so that a row's sample does not depend on the batch
            return np.concatenate([z[i : i + 1] @ self._data for i in range(b)] or [np.empty((0, nx * ny))]).reshape(b, nx, ny)
        if b == 0:
            return np.empty((0, nx, ny))
        mx, my, root = self._data
        f = sfft.rfft2(z.reshape(b, mx, my))
        f *= root
        # irfft2 with s=(mx, my), cropped: the inverse along x (complex), then the real inverse along y of
        # the nx rows kept only (the same transforms in the same order, so the same numbers)
        f = sfft.ifft(f, axis=-2, overwrite_x=True)[:, :nx]
        return np.ascontiguousarray(sfft.irfft(f, n=my, axis=-1)[:, :, :ny])

    def sample(self, rng: np.random.Generator, batch: int = 1) -> np.ndarray:
        """``transform(rng.standard_normal((batch, n_normals)))``."""
        return self.transform(rng.standard_normal((batch, self.n_normals)))

    def covariance(self) -> np.ndarray:
        """The dense ``(n, n)`` covariance, ``n = nx * ny``, cells in C order of ``[ix, iy]``."""
        return self.variance * cell_correlation(self.grid, self.length_scale, self.nu)


def _check_time_scale(time_scale, shape):
    """``time_scale`` as a float or a read-only float64 ``shape`` array, every value > 0 (``inf`` allowed);
    a scalar is checked by :func:`clarity_gym.config.check_number` (not a bool or a string), a map must be a
    real (not boolean) array."""
    if np.ndim(time_scale) == 0:
        tau = time_scale.item() if isinstance(time_scale, np.ndarray) else time_scale
        return float(check_number("time_scale", tau, low=0, low_open=True, allow_inf=True))
    try:
        tau = np.asarray(time_scale)
    except ValueError:  # a ragged nested list
        tau = np.asarray(None)
    if tau.dtype.kind not in "iuf":
        raise ValueError(f"time_scale map must be a real array, got {time_scale!r}")
    tau = np.array(tau, dtype=np.float64)
    if tau.shape != tuple(shape):
        raise ValueError(f"time_scale map must have the grid's shape {tuple(shape)}, got {tau.shape}")
    bad = ~(tau > 0)
    if bad.any():
        ix, iy = np.argwhere(bad)[0]
        raise ValueError(f"time_scale map values must be > 0 (inf: static), got {tau[ix, iy]!r} at cell ({ix}, {iy})")
    tau.setflags(write=False)
    return tau


class STGPTruth:
    """Spatiotemporal GP on the grid: Matérn in space times an OU (Matérn-1/2) kernel in time with time
    scale ``tau`` (a scalar, or an ``(nx, ny)`` map for spatially varying speed; ``inf`` = static).

    Exact in law at the step times: ``m_{k+1} = rho * m_k + sqrt(1 - rho^2) * eps_k``,
    ``rho = exp(-dt / tau)``, ``eps_k`` iid :class:`MaternSampler` samples, ``m_0`` a
    :class:`MaternSampler` sample. With constant ``tau`` this is exactly the separable kernel
    ``variance * k_s(|p - p'|) * exp(-|t - t'| / tau)``; with a map it is the nonstationary AR(1) that keeps
    every cell's marginal variance equal to ``variance``. Each of :meth:`initial` and :meth:`advance`
    consumes one row of ``n_normals`` standard normals per batch member.
    """

    def __init__(self, grid: Grid, dt, length_scale, nu=1.5, variance=1.0, time_scale=math.inf, method: str = "auto"):
        step = check_positive(dt, "dt")
        self.sampler = MaternSampler(grid, length_scale, nu, variance, method)
        self.grid, self.dt = grid, step
        self.time_scale = _check_time_scale(time_scale, grid.shape)
        with np.errstate(divide="ignore"):
            x = np.divide(step, self.time_scale)
        self.rho = np.exp(-x)
        self._innovation = np.sqrt(-np.expm1(-2.0 * x))
        self.static = bool(np.all(self._innovation == 0.0))
        if np.ndim(self.rho):
            self.rho.setflags(write=False)
        else:
            self.rho, self._innovation = float(self.rho), float(self._innovation)

    @property
    def n_normals(self) -> int:
        return self.sampler.n_normals

    def initial(self, z) -> np.ndarray:
        """``m_0``, shape ``(B, nx, ny)``, from normals ``z`` of shape ``(B, n_normals)``."""
        return self.sampler.transform(z)

    def advance(self, m, z, dt_over_tau=None, scale=1.0) -> np.ndarray:
        """``m_{k+1}`` (a new array) from ``m_k`` of shape ``(B, nx, ny)`` and normals ``z`` of shape
        ``(B, n_normals)``; ``m`` is left untouched. ``dt_over_tau`` (optional, ``>= 0``, broadcasting to
        ``m``) replaces the time scale's ``dt / tau``, e.g. for per-episode time-scale maps; ``scale``
        (broadcasting to ``m``) multiplies the innovation: the standard deviation of a field whose
        sampler has unit variance."""
        m = np.asarray(m, dtype=np.float64)
        z = _normals(z, self.n_normals)
        want = (z.shape[0], *self.grid.shape)
        if m.shape != want:
            raise ValueError(f"m must have shape {want} (B from z), got {m.shape}")
        if dt_over_tau is not None:
            return in_blocks(_ar1, m, self.sampler.transform(z), dt_over_tau, scale)
        if self.static:
            return m.copy()
        return self.rho * m + (self._innovation * scale) * self.sampler.transform(z)


def _ar1(m, sample, x, scale):
    """``exp(-x) m + sqrt(1 - exp(-2 x)) scale sample``: the AR(1) step over ``dt / tau = x``."""
    return np.exp(-x) * m + (np.sqrt(-np.expm1(-2.0 * x)) * scale) * sample

