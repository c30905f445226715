"""A grid of cells over a rectangle and the per-cell clarity map ``q(t, p)`` (paper Sec. IV-B).

Map arrays are indexed ``[..., ix, iy]`` (x first, like ``meshgrid(indexing="ij")``), with any leading
batch axes. Every cell holds an independent scalar quantity with clarity ``q``, target clarity ``q_T``
and decay ``Q``; a robot at ``x`` raises the clarity of cell ``p`` at rate ``gamma(x, p)``.
"""

from __future__ import annotations

import functools
import math
import numbers
import threading
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from ._backend import arange_like, astype_like, namespace, to_index
from .clarity import _F32_MAX, clarity_decay, clarity_step
from .sensing import Sensor

__all__ = [
    "Grid",
    "update_clarity_map",
    "fuse_clarity_map",
    "sensor_windows",
    "window_axes",
    "AxisPoints",
    "clarity_deficit",
    "mean_deficit",
    "mean_error",
    "fraction_at_target",
    "ClarityMap",
]


@dataclass(frozen=True)
class Grid:
    """``shape = (nx, ny)`` cells over ``[x_lo, x_hi] x [y_lo, y_hi]`` (``bounds``)."""

    shape: tuple[int, int] = (50, 50)
    bounds: tuple[tuple[float, float], tuple[float, float]] = ((0.0, 1.0), (0.0, 1.0))

    def __post_init__(self):
        object.__setattr__(self, "shape", _grid_shape(self.shape))
        object.__setattr__(self, "bounds", _grid_bounds(self.bounds))

    @cached_property
    def cell_size(self) -> tuple[float, float]:
        return tuple((hi - lo) / n for (lo, hi), n in zip(self.bounds, self.shape))

    @property
    def cell_area(self) -> float:
        dx, dy = self.cell_size
        return dx * dy

    @property
    def low(self) -> np.ndarray:
        return np.array([b[0] for b in self.bounds])

    @property
    def high(self) -> np.ndarray:
        return np.array([b[1] for b in self.bounds])

    def axes(self) -> tuple[np.ndarray, np.ndarray]:
        """Cell-centre coordinates along x and along y."""
        return tuple(a.copy() for a in self._axes)

    @cached_property
    def _axes(self) -> tuple[np.ndarray, np.ndarray]:
        return tuple(lo + (np.arange(n) + 0.5) * (hi - lo) / n for (lo, hi), n in zip(self.bounds, self.shape))

    def _axes_on(self, device):
        """:meth:`axes` as float64 torch tensors on ``device`` (cached per device)."""
        cache = self.__dict__.setdefault("_axes_cache", {})
        if device not in cache:
            import torch

            cache[device] = tuple(torch.as_tensor(a, dtype=torch.float64, device=device) for a in self._axes)
        return cache[device]

    def _centers_on(self, device):
        """:meth:`centers` as a float64 torch tensor on ``device`` (cached per device)."""
        cache = self.__dict__.setdefault("_centers_cache", {})
        if device not in cache:
            import torch

            cache[device] = torch.as_tensor(self._centers.copy(), dtype=torch.float64, device=device)
        return cache[device]

    def _window_constants(self, reach: float, device=None):
        """For windows of ``reach``: the grid's low corner and cell size ``(2,)``, the largest window corner
        ``(2,)``, ``arange(wx)``, ``arange(wy)``, the window's flat cell offsets ``(wx * wy,)`` and the cell
        centres' axes; numpy arrays, or (``device``) torch tensors there (cached)."""
        cache = self.__dict__.setdefault("_window_cache", {})
        key = (reach, None if device is None else str(device))
        if key not in cache:
            wx, wy = self.window(reach)
            ar_x, ar_y = np.arange(wx), np.arange(wy)
            consts = (self.low, np.array(self.cell_size), np.array(self.shape) - (wx, wy), ar_x, ar_y,
                      (ar_x[:, None] * self.shape[1] + ar_y).ravel(), *self._axes)
            if device is None:
                for a in consts[:-2]:
                    a.setflags(write=False)
            else:
                import torch

                consts = tuple(torch.as_tensor(a, device=device) for a in consts)
            cache[key] = consts
        return cache[key]

    def centers(self) -> np.ndarray:
        """Cell centres, shape ``(nx, ny, 2)``."""
        return self._centers.copy()

    @cached_property
    def _centers(self) -> np.ndarray:
        c = np.stack(np.meshgrid(*self._axes, indexing="ij"), -1)
        c.setflags(write=False)
        return c

    def cell_of(self, p) -> np.ndarray:
        """Integer cell index ``(ix, iy)`` containing point ``p`` (clipped to the grid), shape ``(..., 2)``."""
        p = np.asarray(p, dtype=np.float64)
        idx = np.floor((p - self.low) / np.array(self.cell_size)).astype(np.int64)
        return np.clip(idx, 0, np.array(self.shape) - 1)

    def window(self, reach: float) -> tuple[int, int]:
        """Size of the smallest index window that holds every cell centre within ``reach`` of a point."""
        if not math.isfinite(reach):
            return self.shape
        return tuple(min(n, int(math.floor(2.0 * reach / d)) + 2) for n, d in zip(self.shape, self.cell_size))


def _finite_real(v) -> bool:
    """A real number (Python or numpy, not a bool) that is finite as a float."""
    if type(v) not in (int, float) and (not isinstance(v, numbers.Real) or isinstance(v, (bool, np.bool_))):
        return False
    try:
        return math.isfinite(v)
    except OverflowError:
        return False


def _grid_shape(shape) -> tuple[int, int]:
    """``shape`` as ``(nx, ny)``, two Python ints >= 1; ``ValueError`` for anything else."""
    try:
        pair = tuple(shape)
    except TypeError:
        pair = ()
    ok = len(pair) == 2 and all(_finite_real(n) and float(n).is_integer() and n >= 1 for n in pair)
    if not ok:
        raise ValueError(f"grid shape must be a pair (nx, ny) of integers >= 1, got {shape!r}")
    return int(pair[0]), int(pair[1])


def _grid_bounds(bounds) -> tuple[tuple[float, float], tuple[float, float]]:
    """``bounds`` as ``((x_lo, x_hi), (y_lo, y_hi))`` of finite floats with ``lo < hi``; ``ValueError`` else."""
    try:
        pairs = tuple(tuple(b) for b in bounds)
    except TypeError:
        pairs = ()
    ok = len(pairs) == 2 and all(len(b) == 2 and all(_finite_real(v) for v in b) for b in pairs)
    if not ok or not all(lo < hi for lo, hi in pairs):
        raise ValueError(
            f"grid bounds must be ((x_lo, x_hi), (y_lo, y_hi)), finite numbers with lo < hi, got {bounds!r}"
        )
    return tuple((float(lo), float(hi)) for lo, hi in pairs)


def update_clarity_map(q, Q, x, sensor: Sensor, grid: Grid, dt, position=None, return_rates: bool = False):
    """Advance every cell's clarity by ``dt`` with the robot at state ``x`` (held over the step).

    ``q``: ``(B, nx, ny)``; ``Q``: scalar or ``(B, nx, ny)``; ``x``: ``(B, n)``; ``position``: the
    sensing point ``(B, 2)`` (defaults to ``x[:, :2]``). Cells outside the sensor's ``reach`` get the
    exact decay :func:`~clarity_gym.clarity.clarity_decay`; cells inside get the exact step
    :func:`~clarity_gym.clarity.clarity_step` with ``gamma = sensor.information_rate(x, p)``. Only an index
    window around each robot is evaluated, so the cost is that of the decay plus a footprint.
    Returns a new array of ``q``'s dtype (the step is evaluated in the rates' precision, float64 for the
    built-in sensors, and rounded to it); ``q`` is not modified.

    ``return_rates``: return ``(q, window, gamma)``, the evaluated index window (an index into ``q``) and
    the information rates there (cells of the window with ``gamma = 0`` took the decay).
    """
    xp = namespace(q, x)
    pos = x[:, :2] if position is None else position
    wx, wy = grid.window(sensor.reach)
    out = _decayed(q, Q, dt) if xp is np else astype_like(clarity_decay(q, Q, dt), q)
    B = q.shape[0]
    Q_is_map = getattr(Q, "ndim", 0) == q.ndim
    if (wx, wy) == grid.shape:  # non-local sensor: every cell
        c = grid._centers if xp is np else grid._centers_on(q.device)
        gamma = sensor.information_rate(x[:, None, None, :], c[None])
        seen = gamma > 0
        out = xp.where(seen, astype_like(clarity_step(q, gamma, Q, dt), q), out)
        return (out, (slice(None),) * 3, xp.broadcast_to(gamma, q.shape)) if return_rates else out
    (x_lo, _), (y_lo, _) = grid.bounds
    dx, dy = grid.cell_size
    r = sensor.reach
    if B == 1:  # one robot: basic slicing is several times faster than gathering
        i0 = min(max(int(math.floor((float(pos[0, 0]) - r - x_lo) / dx - 0.5)), 0), grid.shape[0] - wx)
        j0 = min(max(int(math.floor((float(pos[0, 1]) - r - y_lo) / dy - 0.5)), 0), grid.shape[1] - wy)
        win = (slice(None), slice(i0, i0 + wx), slice(j0, j0 + wy))
        centers = grid._centers if xp is np else grid._centers_on(q.device)
        pts = centers[None, i0 : i0 + wx, j0 : j0 + wy]
    else:
        rows, cols, pts = window_axes(grid, r, pos)
        win = (arange_like(B, rows)[:, None, None], rows[:, :, None], cols[:, None, :])
    gamma = sensor.information_rate(x[:, None, None, :], pts)  # (B, wx, wy)
    level = getattr(sensor, "rate_level", None)
    if level is not None and xp is np and gamma.size >= _LEVELS_MIN:  # the rate is 0 or level: tau at those two
        level = ((0.0, level), (gamma > 0).view(np.int8))
    else:
        level = None
    if B > 1 and ((q.flags.c_contiguous and out.flags.c_contiguous) if xp is np else B * wx * wy >= 4096):
        # the window's cells as flat indices: take/put (numpy) and index_select/index_copy_ (torch) are
        # several times cheaper than 3-axis indexing (on torch once the windows outweigh building the indices)
        nx, ny = grid.shape
        corner = arange_like(B, rows) * (nx * ny) + rows[:, 0] * ny + cols[:, 0]  # cell (i0, j0) of map b
        flat = corner[:, None, None] + grid._window_constants(r, None if xp is np else q.device)[5].reshape(wx, wy)
        if xp is not np:
            out = out.contiguous()  # flat writes go through a view
        Q_win = Q
        if Q_is_map:
            Q_win = _take(Q.reshape(-1), flat) if (Q.flags.c_contiguous if xp is np else Q.is_contiguous()) else Q[win]
        _put(out.reshape(-1), flat, clarity_step(_take(q.reshape(-1), flat), gamma, Q_win, dt, level))
        return (out, win, gamma) if return_rates else out
    step = clarity_step(q[win], gamma, Q[win] if Q_is_map else Q, dt, level)
    out[win] = step if xp is np else step.to(out.dtype)  # numpy casts on assignment; torch's index_put does not
    return (out, win, gamma) if return_rates else out


class AxisPoints:
    """The cell centres of index windows as their two axes, ``px (K, wx, 1)`` and ``py (K, 1, wy)``:
    ``p[..., 0]`` and ``p[..., 1]`` are those, which broadcast to the window, so a sensor's distance to
    them (:func:`clarity_gym.sensing._sqdist`) costs ``wx + wy`` subtractions per window instead of
    ``wx * wy``, with the same values. Sensors with a finite ``reach`` read points only that way."""

    __slots__ = ("px", "py")

    def __init__(self, px, py):
        self.px, self.py = px, py

    def __getitem__(self, key):
        if key == (Ellipsis, 0):
            return self.px
        if key == (Ellipsis, 1):
            return self.py
        raise IndexError(f"window points are read as p[..., 0] and p[..., 1], got p[{key!r}]")


def window_axes(grid: Grid, reach: float, pos):
    """:func:`sensor_windows` with the centres as :class:`AxisPoints` (no ``(K, wx, wy, 2)`` array built)."""
    xp = namespace(pos)
    wx, wy = grid.window(reach)
    (x_lo, _), (y_lo, _) = grid.bounds
    dx, dy = grid.cell_size
    i0 = xp.clip(to_index((pos[:, 0] - reach - x_lo) / dx - 0.5), 0, grid.shape[0] - wx)
    j0 = xp.clip(to_index((pos[:, 1] - reach - y_lo) / dy - 0.5), 0, grid.shape[1] - wy)
    rows = i0[:, None] + arange_like(wx, i0)[None]  # (K, wx)
    cols = j0[:, None] + arange_like(wy, j0)[None]  # (K, wy)
    # Cell centres looked up (float64) from the grid's axes: bitwise the one-robot slicing path's centres.
    ax, ay = grid._axes if xp is np else grid._axes_on(pos.device)
    return rows, cols, AxisPoints(ax[rows][:, :, None], ay[cols][:, None, :])


def sensor_windows(grid: Grid, reach: float, pos):
    """The index windows of :func:`update_clarity_map` around sensing points ``pos (K, 2)``: rows
    ``(K, wx)`` and columns ``(K, wy)`` of the cells whose centres may lie within ``reach``
    (``grid.window(reach)`` cells, kept inside the grid), and those centres ``(K, wx, wy, 2)`` (float64,
    from the grid's axes). numpy arrays or torch tensors."""
    rows, cols, axes = window_axes(grid, reach, pos)
    K, wx, wy = rows.shape[0], rows.shape[1], cols.shape[1]
    if isinstance(rows, np.ndarray):
        planes = np.empty((2, K, wx, wy))
        planes[0], planes[1] = axes.px, axes.py
        return rows, cols, np.moveaxis(planes, 0, -1)
    import torch

    return rows, cols, torch.stack([axes.px.expand(K, wx, wy), axes.py.expand(K, wx, wy)], -1)


def fuse_clarity_map(q, Q, sensing, grid: Grid, dt, return_seen: bool = False, return_values: bool = False):
    """Advance maps ``q (M, nx, ny)`` by ``dt`` with several robots measuring them (numpy or torch).

    ``sensing``: a sequence of ``(x (K, n), sensor, rows (K,))``: robot ``k`` at state ``x[k]`` (held over
    the step) with ``sensor`` measures map ``rows[k]``. Measurements of different robots are independent,
    so the information rates of all robots seeing a cell add, ``gamma(p) = sum_k C_k(x_k, p)^2 / R_k``
    (eq. clarity_dynamics), and every cell with ``gamma > 0`` takes one exact step
    :func:`~clarity_gym.clarity.clarity_step` with that rate; the others take the exact decay (the step at
    ``gamma = 0``; bitwise the same in float64). Only the index windows around the robots
    (:func:`sensor_windows`) are evaluated. With one robot per map and float64 maps this is
    :func:`update_clarity_map`, bitwise. ``Q``: a scalar or ``(M, nx, ny)``. Rates must be finite and
    ``>= 0`` (every built-in sensor's are). Returns a new array of ``q``'s dtype.

    The rates are added in float64: per entry of ``sensing`` robot by robot (in the order of ``x``), then
    the entries' sums in their order, only where some map is measured by several robots (on numpy in a kept
    scratch buffer; on torch with ``index_add_``, so on a GPU in any order, equal to float rounding).

    ``return_seen``: also return, per entry of ``sensing``, the cells its robots see as flat arrays
    ``(k, idx, gamma_k, gamma)``: the robot (row of ``x``), the cell's flat index into ``q``, the robot's
    own rate there and the fused rate (a cell seen by several robots appears once per robot).
    ``return_values`` (with ``return_seen``): also return, per entry, ``(q_k, q_k+)``: the clarity of those
    cells before and after the step (``q``'s dtype), i.e. ``q`` and the result read at ``idx``.
    """
    if isinstance(q, np.ndarray):
        return _fuse_numpy(q, Q, sensing, grid, dt, return_seen, return_values)
    import torch

    cells = grid.shape[0] * grid.shape[1]
    size = q.shape[0] * cells
    out = astype_like(clarity_decay(q, Q, dt), q).contiguous()
    seen, terms, dtype = [], [], None  # per entry: (k, idx, g) of its seen cells; the (cells, rates) it adds
    sensing = [(x, sensor, torch.as_tensor(rows, device=q.device)) for x, sensor, rows in sensing]
    live = [rows for x, _, rows in sensing if len(x)]
    shared = _repeats(live[0] if len(live) == 1 else torch.cat(live)) if live else False
    for x, sensor, rows in sensing:
        if not len(x):
            empty = torch.zeros(0, dtype=torch.int64, device=q.device)
            seen.append((empty, empty, empty.double()))
            continue
        flat, g = _window_rates(grid, x, sensor, rows, cells)
        flat, g = flat.reshape(-1), g.reshape(-1)
        pos = torch.arange(len(g), device=g.device).masked_select(g > 0)  # nonzero()[:, 0], cheaper on the CPU
        idx_s, g_s = flat.index_select(0, pos), g.index_select(0, pos)
        dtype = g.dtype if dtype is None else dtype  # the sums' (the first entry's)
        seen.append((_seen_robot(pos, flat.numel() // len(x)), idx_s, g_s))
        if shared:  # zero rates add nothing; a NaN or negative rate adds where its robot does not see
            terms.append((idx_s, g_s) if bool(g.min() >= 0) else (flat, g))
    at = torch.cat([s[1] for s in seen])
    rate = None
    for flat, g in terms:
        part = g.new_zeros(size).index_add_(0, flat, g).index_select(0, at)
        rate = part if rate is None else rate.add_(part)
    if not shared and len(at):  # one robot per map: its own rates are the fused ones
        rate = torch.cat([s[2] for s in seen]).to(dtype)
    q_at = q.reshape(-1).index_select(0, at)
    new = q_at
    if rate is not None:
        Q_at = Q.reshape(-1).index_select(0, at) if getattr(Q, "ndim", 0) == q.ndim else Q
        new = clarity_step(q_at, rate, Q_at, dt).to(out.dtype)
        out.reshape(-1).index_copy_(0, at, new)  # a cell seen twice gets the same value twice
    if not return_seen:
        return out
    cuts = _entry_slices(seen)
    result = [(k, idx, g, rate[c] if rate is not None else g) for (k, idx, g), c in zip(seen, cuts)]
    return (out, result, [(q_at[c], new[c]) for c in cuts]) if return_values else (out, result)


def _entry_slices(seen) -> list[slice]:
    """Per entry of ``seen`` (its seen cells ``idx`` second), its slice of the entries' cells concatenated."""
    ends = np.cumsum([len(s[1]) for s in seen], dtype=np.int64)
    return [slice(int(e - len(s[1])), int(e)) for s, e in zip(seen, ends)]


def _seen_robot(pos, W: int):
    """The window (robot) of each flat position ``pos`` in ``(K, W)`` windows: ``pos // W`` (a shift for
    a power of two ``W``)."""
    return pos >> (W.bit_length() - 1) if W & (W - 1) == 0 else pos // W


def _fuse_numpy(q, Q, sensing, grid: Grid, dt, return_seen: bool = False, return_values: bool = False):
    """:func:`fuse_clarity_map` on numpy: where some map is measured by several robots, every entry's seen
    cells (every window cell, for an entry with a NaN or negative rate) are summed in a kept scratch buffer
    (:func:`_summed_rates`); else every robot's own rates are the fused ones. A cell seen by one robot sums
    to its own rate exactly (``0 + g = g``)."""
    cells = grid.shape[0] * grid.shape[1]
    out = _decayed(q, Q, dt)
    seen, sums = [], []  # per entry: (k, idx, g, total) of its seen cells; (entry, cells, rates, picks) to add
    live = [np.asarray(rows) for x, _, rows in sensing if len(x)]
    shared = _repeats(live[0] if len(live) == 1 else np.concatenate(live)) if live else False
    for x, sensor, rows in sensing:
        if not len(x):
            seen.append((np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros(0)))
            continue
        idx, g = _window_rates(grid, x, sensor, rows, cells)
        pos = np.flatnonzero(g > 0)
        k = _seen_robot(pos, g.shape[1])
        idx_s, g_s = idx.ravel().take(pos), g.ravel().take(pos)
        if g_s.dtype != np.float64:
            g_s = g_s.astype(np.float64)
        seen.append((k, idx_s, g_s, g_s))
        if shared:
            if g.min() >= 0:  # zero rates add nothing: the seen cells' rates are the terms (a NaN fails the test)
                sums.append((len(seen) - 1, idx_s, g_s, None))
            else:  # a NaN or negative rate adds where its robot does not see: every window cell
                sums.append((len(seen) - 1, idx.ravel(), g.ravel(), pos))
    if sums:
        for (i, _, _, pick), fused in zip(sums, _summed_rates([s[1:3] for s in sums], q.size)):
            k, idx_s, g_s, _ = seen[i]
            seen[i] = (k, idx_s, g_s, fused if pick is None else fused[pick])
    at = seen[0][1] if len(seen) == 1 else np.concatenate([s[1] for s in seen] or [np.zeros(0, np.int64)])
    q_at = new = q.reshape(-1).take(at)
    if len(at):
        rate = seen[0][3] if len(seen) == 1 else np.concatenate([s[3] for s in seen])
        Q_at = Q.reshape(-1).take(at) if getattr(Q, "ndim", 0) == q.ndim else Q
        new = astype_like(clarity_step(q_at, rate, Q_at, dt, _fused_levels(sensing, shared, rate)), q)
        out.reshape(-1)[at] = new
    if not return_seen:
        return out
    if not return_values:
        return out, seen
    return out, seen, [(q_at[c], new[c]) for c in _entry_slices(seen)]


#: numpy: the fewest cells for which tau is taken at the rate levels (below it, cell by cell is as cheap).
_LEVELS_MIN = 512


def _fused_levels(sensing, shared: bool, rate):
    """``(values, which)`` of :func:`~clarity_gym.clarity.clarity_step` for the fused rates ``rate`` of
    one entry of robots with one :attr:`~clarity_gym.sensing.Sensor.rate_level` ``c``, else None. A cell
    seen by ``m`` robots has the rate ``c`` added ``m`` times in order from 0 (:func:`_summed_rates`), which
    is ``values[m]``; ``m = rint(rate / c)`` (exact: the sum is within ``m`` roundings of ``m c``)."""
    if len(sensing) != 1 or len(rate) < _LEVELS_MIN:
        return None
    x, sensor, _ = sensing[0]
    c = getattr(sensor, "rate_level", None)
    if c is None or not 0.0 < c < _F32_MAX or not len(x):
        return None
    if not shared:  # every seen cell's rate is its one robot's
        return (c,), np.zeros(len(rate), np.int8)
    return _level_sums(c, len(x)), np.rint(rate / c).astype(np.intp)


@functools.lru_cache(maxsize=64)
def _level_sums(c: float, n: int) -> np.ndarray:
    """``[0, c, c + c, ...]``: ``c`` added ``0..n`` times in order (float64, read-only)."""
    values = [0.0]
    for _ in range(n):
        values.append(values[-1] + c)
    out = np.array(values)
    out.setflags(write=False)
    return out


def _repeats(rows) -> bool:
    """Whether some map index occurs twice in ``rows`` (indices >= 0; numpy or torch)."""
    return len(rows) > 1 and int((np.bincount(rows) if isinstance(rows, np.ndarray) else rows.bincount()).max()) > 1


def _decayed(q, Q, dt):
    """``clarity_decay(q, Q, dt)`` in ``q``'s dtype, C-contiguous; for a scalar ``Q`` the same operations
    in one buffer."""
    k = Q * dt
    scalar = type(k) is float or (isinstance(k, np.floating) and k.dtype.itemsize <= q.dtype.itemsize)
    if scalar and k <= _F32_MAX and q.dtype.kind == "f" and q.flags.c_contiguous:
        out = np.multiply(q, k)
        out += 1.0
        return np.divide(q, out, out=out)
    return np.ascontiguousarray(astype_like(clarity_decay(q, Q, dt), q))


def _window_rates(grid: Grid, x, sensor, rows, cells):
    """For robots ``x (K, n)`` measuring maps ``rows``: the windows of :func:`sensor_windows` as flat cell
    indices ``(K, wx * wy)`` into the maps and the sensor's rates there ``(K, wx * wy)`` (at the same cell
    centres). numpy arrays or torch tensors."""
    torch = not isinstance(x, np.ndarray)
    lo, size, top, ar_x, ar_y, offsets, ax, ay = grid._window_constants(sensor.reach, x.device if torch else None)
    if x.dtype != lo.dtype:  # in x's precision, as Python floats would be
        lo, size = (lo.to(x.dtype), size.to(x.dtype)) if torch else (lo.astype(x.dtype), size.astype(x.dtype))
    ij = to_index((x[:, :2] - sensor.reach - lo) / size - 0.5)  # the windows' corners (i0, j0), as in window_axes
    if torch:
        ij = ij.clamp_(min=0).minimum(top)
    else:
        np.minimum(np.maximum(ij, 0, out=ij), top, out=ij)  # np.clip is slow on small arrays
    i0, j0 = ij[:, 0], ij[:, 1]
    pts = AxisPoints(_take(ax, i0[:, None] + ar_x)[:, :, None], _take(ay, j0[:, None] + ar_y)[:, None, :])
    g = sensor.information_rate(x[:, None, None, :], pts)
    K, wx, wy = len(x), len(ar_x), len(ar_y)
    if tuple(g.shape) != (K, wx, wy):
        g = g.expand(K, wx, wy) if torch else np.broadcast_to(g, (K, wx, wy))
    rows = rows.long() if torch else np.asarray(rows, dtype=np.int64)
    corner = rows * cells + i0 * grid.shape[1] + j0  # cell (i0, j0) of map rows[k]
    return corner[:, None] + offsets, g.reshape(K, wx * wy)


def _take(a, idx):
    """``a[idx]`` of a 1-D ``a`` for integer ``idx``, by ``take`` / ``index_select`` (cheaper than advanced
    indexing)."""
    if isinstance(a, np.ndarray):
        return a.take(idx)
    return a.index_select(0, idx.reshape(-1)).reshape(idx.shape)


def _put(a, idx, values):
    """``a[idx] = values`` of a 1-D ``a`` (cast to its dtype) for integer ``idx`` without repeats; on torch
    by ``index_copy_``."""
    if isinstance(a, np.ndarray):
        a[idx] = values
    else:
        a.index_copy_(0, idx.reshape(-1), values.reshape(-1).to(a.dtype))


_SCRATCH = threading.local()  # per thread, kept: the zeroed float64 buffer of _summed_rates


def _summed_rates(parts, size):
    """``[(idx, rates), ...]``: per part the rates added cell by cell in order (as ``np.bincount``), then the
    parts' sums added in order, returned at each part's ``idx``. A zeroed scratch buffer of ``size``
    float64s (one per thread, kept) holds the sums; it is zeroed again before returning."""
    buf = getattr(_SCRATCH, "buf", None)
    if buf is None or len(buf) < size:
        buf = _SCRATCH.buf = np.zeros(size)
    try:
        if len(parts) == 1:
            idx, rates = parts[0]
            np.add.at(buf, idx, rates)
            return [buf.take(idx)]
        every = np.concatenate([p[0] for p in parts])
        total = None
        for idx, rates in parts:
            np.add.at(buf, idx, rates)
            part = buf.take(every)
            buf[idx] = 0.0
            total = part if total is None else np.add(total, part, out=total)
        return np.split(total, np.cumsum([len(p[0]) for p in parts])[:-1])
    finally:
        for idx, _ in parts:
            buf[idx] = 0.0


def clarity_deficit(q, q_target):
    """Per-cell deficit ``max(q_T - q, 0)``."""
    d = q_target - q
    return d * (d > 0)


def mean_deficit(q, q_target):
    """``mean_p max(q_T(p) - q(p), 0)`` over the last two (map) axes: the coverage env's cost."""
    return clarity_deficit(q, q_target).mean((-2, -1))


def mean_error(q, q_target):
    """``mean_p (q(p) - q_T(p))``: the paper's Fig. 2(d) curve."""
    return (q - q_target).mean((-2, -1))


def fraction_at_target(q, q_target):
    """Fraction of cells with ``q >= q_T``."""
    return (q >= q_target).mean((-2, -1)) if namespace(q) is np else (q >= q_target).float().mean((-2, -1))


@dataclass
class ClarityMap:
    """Clarity ``q``, target ``q_target`` and decay ``Q`` over ``grid`` (single map, no batch axis)."""

    grid: Grid
    q: np.ndarray
    q_target: np.ndarray
    Q: np.ndarray | float = 0.0
    _history: list = field(default_factory=list, repr=False)

    def __post_init__(self):
        self.q = np.broadcast_to(np.asarray(self.q, dtype=np.float64), self.grid.shape).copy()
        self.q_target = np.broadcast_to(np.asarray(self.q_target, dtype=np.float64), self.grid.shape).copy()
        self.Q = np.broadcast_to(np.asarray(self.Q, dtype=np.float64), self.grid.shape).copy()
        for name in ("q", "q_target"):
            a = getattr(self, name)
            if not np.all((a >= 0) & (a <= 1)):
                raise ValueError(f"{name} must lie in [0, 1], got values in [{a.min()!r}, {a.max()!r}]")
        if not np.all(self.Q >= 0) or not np.all(np.isfinite(self.Q)):
            raise ValueError(f"Q must be finite and >= 0, got min {self.Q.min()!r}")

    def update(self, x, sensor: Sensor, dt: float) -> None:
        """Advance by ``dt`` with the robot at state ``x`` (see :func:`update_clarity_map`)."""
        x = np.asarray(x, dtype=np.float64).reshape(1, -1)
        self.q = update_clarity_map(self.q[None], self.Q[None], x, sensor, self.grid, dt)[0]

    @property
    def mean_deficit(self) -> float:
        return float(mean_deficit(self.q, self.q_target))

    @property
    def mean_error(self) -> float:
        return float(mean_error(self.q, self.q_target))

    @property
    def fraction_at_target(self) -> float:
        return float(fraction_at_target(self.q, self.q_target))
