"""Maps of the coverage task: target clarity ``q_T(p)`` (the paper's preset and generators for random
instances, by name in :data:`TARGETS`) and decay ``Q(p)`` (by name in :data:`DECAYS`).

Each generator is ``f(grid, rng, **kwargs) -> (nx, ny) array`` (targets in [0, 1], decays >= 0).
"""

from __future__ import annotations

import numpy as np

from ...config import MAX_SCALE, MIN_SCALE, check_number, check_pair
from ...grid import Grid

__all__ = ["strips", "uniform", "random_blobs", "hotspots", "TARGETS", "DECAYS", "make_target", "make_decay"]

#: The most bumps a random map may draw.
MAX_BUMPS = 1000


def _interval(name: str, value, *, low, high, integer=False) -> tuple:
    """``value`` as a pair ``lo <= hi`` within ``[low, high]`` (integers with ``integer``); ``ValueError``
    naming ``name`` else."""
    lo, hi = check_pair(name, value, low=low, high=high)
    if integer:
        lo, hi = (check_number(name, v, integer=True) for v in (lo, hi))
        lo, hi = int(lo), int(hi)
    if hi < lo:
        raise ValueError(f"config key {name!r} must be a (low, high) pair with low <= high, got {value!r}")
    return lo, hi


def _numbers(name: str, value) -> np.ndarray:
    """``value`` as a 1-D float64 array of finite numbers; ``ValueError`` naming ``name`` else."""
    try:
        items = None if isinstance(value, str) else [check_number(name, v) for v in value]
    except (TypeError, ValueError):
        items = None
    if items is None:
        raise ValueError(f"config key {name!r} must be a sequence of finite numbers, got {value!r}")
    return np.asarray(items, dtype=np.float64)


def strips(grid: Grid, rng=None, levels=(0.8, 0.5, 0.2), edges=(0.3, 0.7)) -> np.ndarray:
    """Vertical strips (paper Fig. 2a): ``levels[i]`` between consecutive ``edges`` along x.

    Default: ``q_T = 0.8`` for ``x < 0.3``, ``0.5`` for ``0.3 <= x < 0.7``, ``0.2`` for ``x >= 0.7``.
    """
    levels, edges = _numbers("levels", levels), _numbers("edges", edges)
    if levels.ndim != 1 or edges.ndim != 1 or len(levels) != len(edges) + 1:
        raise ValueError(f"strips needs len(levels) == len(edges) + 1, got levels={levels!r}, edges={edges!r}")
    if np.any(np.diff(edges) <= 0):
        raise ValueError(f"strip edges must increase, got {edges!r}")
    xs, _ = grid.axes()
    col = levels[np.searchsorted(edges, xs, side="right")]
    return np.repeat(col[:, None], grid.shape[1], axis=1)


def uniform(grid: Grid, rng=None, level=0.5) -> np.ndarray:
    """The same target ``level`` everywhere."""
    return np.full(grid.shape, float(check_number("level", level, low=0, high=1)))


def random_blobs(grid: Grid, rng=None, n_blobs=(2, 5), low=0.0, high=0.8, width=(0.08, 0.25), base=0.05) -> np.ndarray:
    """A random smooth target: ``base`` plus a few Gaussian bumps with peaks in ``[low, high]``.

    ``n_blobs`` is an inclusive range; widths (std, in domain units of x) are drawn from ``width``.
    """
    n_blobs = _interval("n_blobs", n_blobs, low=0, high=MAX_BUMPS, integer=True)
    low, high = _interval("low/high", (low, high), low=0, high=1)
    width = _interval("width", width, low=MIN_SCALE, high=MAX_SCALE)
    base = check_number("base", base, low=0, high=1)
    rng = np.random.default_rng(rng)
    k = int(rng.integers(n_blobs[0], n_blobs[1] + 1))
    return np.clip(_max_of_bumps(grid, rng, k, width, (low, high), np.full(grid.shape, base)), 0.0, 1.0)


def _max_of_bumps(grid: Grid, rng, k: int, width, peak, out) -> np.ndarray:
    """``out`` raised cell by cell to the largest of ``k`` Gaussian bumps ``p exp(-|c - mu|^2 / (2 sd^2))``
    over the cell centres ``c``, each drawn from ``rng`` in turn: centre ``mu`` uniform in the domain, ``sd``
    uniform in ``width`` (domain units of x), peak ``p`` uniform in ``peak``. The squared distance is the
    two axes' squares added (the grid is a product of its axes)."""
    ax, ay = grid._axes
    (x_lo, x_hi), (y_lo, y_hi) = grid.bounds
    for _ in range(k):
        # rng.uniform(grid.low, grid.high) as two scalar draws: the same numbers, without array arguments' cost
        mu0, mu1 = rng.uniform(x_lo, x_hi), rng.uniform(y_lo, y_hi)
        sd = rng.uniform(*width) * (x_hi - x_lo)
        p = rng.uniform(*peak)
        d0, d1 = ax - mu0, ay - mu1
        d2 = np.add.outer(d0 * d0, d1 * d1)
        d2 *= -0.5
        d2 /= sd**2
        np.maximum(out, p * np.exp(d2, out=d2), out=out)
    return out


TARGETS = {"strips": strips, "uniform": uniform, "random": random_blobs}


def _map_array(key: str, kinds: str, names, spec, grid: Grid) -> np.ndarray:
    """``spec`` as a float64 map of ``grid.shape``; ``ValueError`` naming ``key`` for a non-real array or
    another shape."""
    try:
        arr = np.asarray(spec)
    except ValueError:  # a ragged nested list
        raise ValueError(f"config key {key!r} must be {kinds} {sorted(names)} or a real array, got {spec!r}") from None
    if arr.dtype.kind not in "iuf":
        raise ValueError(f"config key {key!r} must be {kinds} {sorted(names)} or a real array, got an array of {arr.dtype}")
    out = arr.astype(np.float64)
    if out.shape != grid.shape:
        raise ValueError(f"config key {key!r} map must have shape grid_shape {grid.shape}, got {out.shape}")
    return out


def make_target(spec, grid: Grid, rng=None, **kwargs) -> np.ndarray:
    """``spec`` is a name in :data:`TARGETS` or an array of shape ``grid.shape`` with values in [0, 1]."""
    if isinstance(spec, str):
        if spec not in TARGETS:
            raise ValueError(f"config key 'target' must be one of {sorted(TARGETS)} or an array, got {spec!r}")
        q = TARGETS[spec](grid, rng, **kwargs)
    else:
        q = _map_array("target", "a name in", TARGETS, spec, grid)
    if not np.all((q >= 0) & (q <= 1)):
        raise ValueError(f"config key 'target' must lie in [0, 1], got values in [{q.min()!r}, {q.max()!r}]")
    return q


def hotspots(grid: Grid, rng=None, base=0.02, peak=(0.5, 1.5), n_spots=(1, 3), width=(0.08, 0.2)) -> np.ndarray:
    """A random decay map: ``base`` everywhere plus ``n_spots`` (inclusive range) Gaussian bumps whose
    peaks are drawn from ``peak`` and widths (std, in domain units of x) from ``width``: fast-changing
    regions on a slowly changing background (the largest bump wins where they overlap)."""
    base = check_number("base", base, low=0, high=MAX_SCALE)
    peak = _interval("peak", peak, low=0, high=MAX_SCALE)
    n_spots = _interval("n_spots", n_spots, low=0, high=MAX_BUMPS, integer=True)
    width = _interval("width", width, low=MIN_SCALE, high=MAX_SCALE)
    rng = np.random.default_rng(rng)
    k = int(rng.integers(n_spots[0], n_spots[1] + 1))
    return base + _max_of_bumps(grid, rng, k, width, peak, np.zeros(grid.shape))


DECAYS = {"hotspots": hotspots}


def make_decay(spec, grid: Grid, rng=None, **kwargs):
    """The decay ``Q``: a number (returned as a float), a name in :data:`DECAYS` (drawn from ``rng``) or an
    array of shape ``grid.shape``; ``ValueError`` naming a wrong shape, a negative or non-finite value."""
    if isinstance(spec, str):
        if spec not in DECAYS:
            raise ValueError(f"config key 'Q' must be a number >= 0, one of {sorted(DECAYS)} or an array, got {spec!r}")
        Q = DECAYS[spec](grid, rng, **kwargs)
    elif np.ndim(spec) == 0:
        return spec
    else:
        Q = _map_array("Q", "a number, a name in", DECAYS, spec, grid)
    if not np.all((Q >= 0) & (Q <= MAX_SCALE)):
        raise ValueError(
            f"config key 'Q' map must lie in [0, {MAX_SCALE:g}], got values in [{np.min(Q)!r}, {np.max(Q)!r}]")
    return Q
