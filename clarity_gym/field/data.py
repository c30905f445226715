"""A user's data as the truth field: a record ``(T, nx_d, ny_d)`` of a quantity over time, loaded from an
array, a ``.npz`` file or a NetCDF file, resampled to a grid and normalised (:class:`DataTruth`).

The shipped example :func:`ocean_temperature_path` is a synthetic sea-surface temperature record made by
``scripts/make_ocean_example.py``.
"""

from __future__ import annotations

import math
import os
import zipfile
import zlib
from importlib import resources
from pathlib import Path

import numpy as np

from ..grid import Grid
from .kernels import check_positive

__all__ = ["MAX_DATA_BYTES", "load_field_data", "npz_headers", "DataTruth", "ocean_temperature_path"]

_NETCDF = (".nc", ".nc4")
#: Largest array a data file may hold, in bytes, checked from its header before it is loaded.
MAX_DATA_BYTES = 1 << 31
_META = ("dt", "units")
_SPLITS = ("train", "val", "test")  # the names of clarity_gym.config.SPLITS, in record order


def ocean_temperature_path() -> Path:
    """Path of the shipped example ``clarity_gym/data/ocean_temperature.npz``: a synthetic temperature
    record (degC) on 24 x 24 cells, keys ``data`` ``(T, 24, 24)``, ``dt`` (s) and ``units``."""
    return Path(str(resources.files("clarity_gym").joinpath("data", "ocean_temperature.npz")))


def _checked(array, where: str) -> np.ndarray:
    """``array`` as float64 ``(T, nx, ny)``; ``ValueError`` naming a wrong rank, empty axis, non-numeric
    dtype or non-finite value."""
    a = np.asarray(array)
    if a.dtype.kind not in "iuf":
        raise ValueError(f"{where} must be real numbers, got dtype {a.dtype}")
    if a.ndim != 3:
        raise ValueError(f"{where} must have shape (T, nx, ny), got {a.shape}")
    if 0 in a.shape:
        raise ValueError(f"{where} has an empty axis: shape {a.shape}")
    a = a.astype(np.float64)
    if not np.isfinite(a).all():
        raise ValueError(f"{where} contains NaN or inf values")
    return a


def _scalar(value, name: str, where: str):
    v = np.asarray(value)
    if v.ndim != 0:
        raise ValueError(f"{where}: entry {name!r} must be a scalar, got shape {v.shape}")
    return v.item()


def npz_headers(path: Path) -> dict:
    """``{name: (shape, dtype)}`` of an ``.npz`` file's arrays, read from their ``.npy`` headers without
    loading them; ``ValueError`` naming the file when it is no zip of ``.npy`` arrays, an array holds
    objects, or an array claims more bytes than its member stores or than :data:`MAX_DATA_BYTES`."""
    with path.open("rb") as f:
        magic = f.read(4)
    if not magic:
        raise ValueError(f"{path} is empty, not an .npz file")
    if magic not in (b"PK\x03\x04", b"PK\x05\x06"):
        raise ValueError(f"{path} is not an .npz file (no zip header; an .npz is written by numpy.savez)")
    out = {}
    try:
        with zipfile.ZipFile(path) as z:
            for info in z.infolist():
                if not info.filename.endswith(".npy"):
                    continue
                with z.open(info) as member:
                    version = np.lib.format.read_magic(member)
                    read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
                    shape, _, dtype = read(member)
                name = info.filename[:-4]
                if dtype.hasobject:
                    raise ValueError(f"{path}: array {name!r} holds object arrays, which are not loaded (they may run code)")
                nbytes = math.prod(shape) * dtype.itemsize
                if nbytes > MAX_DATA_BYTES:
                    raise ValueError(f"{path}: array {name!r} of shape {shape} needs {nbytes} bytes, more than the "
                                     f"limit {MAX_DATA_BYTES}")
                if nbytes > info.file_size:
                    raise ValueError(f"{path}: array {name!r} claims shape {shape} ({nbytes} bytes) but stores "
                                     f"{info.file_size} bytes: the file is truncated or corrupt")
                out[name] = (shape, dtype)
    except (zipfile.BadZipFile, EOFError, OSError, zlib.error, ValueError, SyntaxError) as e:
        if isinstance(e, ValueError) and str(path) in str(e):
            raise
        raise ValueError(f"{path} is not a readable .npz file ({type(e).__name__}: {_no_hint(e)})") from None
    return out


def _no_hint(e: Exception) -> str:
    """An error's text without numpy's advice to load pickled data."""
    text = str(e).split("\n")[0]
    return "it holds pickled data, which is never loaded" if "pickle" in text.lower() else text[:200]


def _load_npz(path: Path, key):
    headers = npz_headers(path)
    try:
        data, name, meta = _read_npz(path, key)
    except (zipfile.BadZipFile, EOFError, OSError, zlib.error) as e:
        raise ValueError(f"{path} is not a readable .npz file ({type(e).__name__}: {_no_hint(e)})") from None
    except ValueError as e:
        if str(path) in str(e):
            raise
        raise ValueError(f"{path} is not a readable .npz file ({_no_hint(e)})") from None
    if name not in headers:
        raise ValueError(f"{path}: array {name!r} is not a stored .npy array")
    return data, name, meta


def _read_npz(path: Path, key):
    with np.load(path, allow_pickle=False) as f:
        names = list(f.files)
        if key is not None:
            if key not in names:
                raise ValueError(f"{path}: no array {key!r}; it holds {names}")
            name = key
        elif "data" in names:
            name = "data"
        else:
            arrays = [k for k in names if k not in _META]
            if len(arrays) != 1:
                raise ValueError(f"{path}: holds arrays {arrays}; say which with key=")
            name = arrays[0]
        try:
            data = f[name]
            meta = {k: _scalar(f[k], k, str(path)) for k in _META if k in names and k != name}
        except ValueError as e:
            if "pickle" in str(e).lower():
                raise ValueError(f"{path}: holds object arrays, which are not loaded (they may run code)") from None
            raise
    return data, name, meta


def _seconds(values) -> np.ndarray:
    v = np.asarray(values)
    if v.dtype.kind == "M":
        return (v - v[0]) / np.timedelta64(1, "s")
    if v.dtype.kind == "m":
        return v / np.timedelta64(1, "s")
    return v.astype(np.float64)


def _load_netcdf(path: Path, key):
    try:
        import xarray as xr
    except ImportError:
        raise ImportError(
            f'reading NetCDF ({path.name}) needs xarray and netCDF4: pip install "clarity-gym[netcdf]"') from None
    try:
        ds = xr.open_dataset(path)
    except (OSError, ValueError, RuntimeError) as e:
        raise ValueError(f"{path} is not a readable NetCDF file ({type(e).__name__}: {_no_hint(e)})") from None
    with ds:
        names = [str(k) for k in ds.data_vars]
        if key is not None:
            if key not in names:
                raise ValueError(f"{path}: no variable {key!r}; it holds {names}")
            name = key
        elif len(names) == 1:
            name = names[0]
        else:
            raise ValueError(f"{path}: holds variables {names}; say which with key=")
        var = ds[name]
        nbytes = int(var.size) * int(var.dtype.itemsize)
        if nbytes > MAX_DATA_BYTES:
            raise ValueError(f"{path}: variable {name!r} of shape {var.shape} needs {nbytes} bytes, more than the "
                             f"limit {MAX_DATA_BYTES}")
        dims = tuple(str(d) for d in var.dims)
        if len(dims) == 3 and set(dims) == {"time", "x", "y"}:
            var = var.transpose("time", "x", "y")
        data = np.asarray(var.values)
        meta = {}
        if "units" in var.attrs:
            meta["units"] = str(var.attrs["units"])
        if "dt" in var.attrs:
            meta["dt"] = float(var.attrs["dt"])
        elif "dt" in ds.attrs:
            meta["dt"] = float(ds.attrs["dt"])
        elif var.dims and var.dims[0] in ds.coords and var.shape[0] >= 2:
            t = _seconds(ds[var.dims[0]].values)
            steps = np.diff(t)
            if steps.size and steps[0] > 0 and np.allclose(steps, steps[0], rtol=1e-6, atol=0.0):
                meta["dt"] = float(steps[0])
    return data, name, meta


def load_field_data(source, key=None) -> tuple[np.ndarray, dict]:
    """``(data, meta)``: a record ``(T, nx, ny)`` as float64 and its metadata (``dt``, ``units`` where given).

    ``source`` is an array, or a path to a ``.npz`` file (loaded without pickle: the array under
    ``key``, else ``"data"``, else the only array; scalar entries ``dt`` and ``units`` go to ``meta``) or
    to a NetCDF file ``.nc`` / ``.nc4`` (needs the ``netcdf`` extra: the variable ``key`` or the only data
    variable, dims ``(time, x, y)`` -- reordered to that when so named; ``units`` from its attributes, ``dt``
    from a ``dt`` attribute or an evenly spaced time coordinate, in seconds). ``ValueError`` for a missing
    file, an unknown suffix, a non-numeric dtype, a wrong rank, an empty axis or a NaN / inf value."""
    if isinstance(source, (str, os.PathLike)):
        path = Path(source)
        suffix = path.suffix.lower()
        if suffix != ".npz" and suffix not in _NETCDF:
            raise ValueError(f"unknown data file suffix {path.suffix!r} ({path}); expected .npz, .nc or .nc4")
        if not path.is_file():
            raise ValueError(f"data file not found: {path}")
        data, name, meta = _load_npz(path, key) if suffix == ".npz" else _load_netcdf(path, key)
        where = f"{path} [{name!r}]"
    else:
        if key is not None:
            raise ValueError("key= applies to files only, not to an array")
        data, meta, where = source, {}, "data"
    data = _checked(data, where)
    if "dt" in meta:
        dt = meta["dt"]
        if isinstance(dt, (bool, str)) or not isinstance(dt, (int, float)) or not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"{where}: dt must be a finite number > 0, got {dt!r}")
        meta["dt"] = float(dt)
    if "units" in meta:
        meta["units"] = str(meta["units"])
    return data, meta


def _resample_matrix(n_from: int, n_to: int) -> np.ndarray:
    """``(n_to, n_from)`` linear interpolation from ``n_from`` cell-centred values to ``n_to`` cell centres
    tiling the same interval; the edge values are held beyond the outer centres."""
    src = (np.arange(n_from) + 0.5) / n_from
    dst = (np.arange(n_to) + 0.5) / n_to
    w = np.zeros((n_to, n_from))
    if n_from == 1:
        w[:, 0] = 1.0
        return w
    pos = np.clip((dst - src[0]) * n_from, 0.0, n_from - 1.0)
    lo = np.minimum(np.floor(pos).astype(np.int64), n_from - 2)
    frac = pos - lo
    rows = np.arange(n_to)
    w[rows, lo] = 1.0 - frac
    w[rows, lo + 1] += frac
    return w


class DataTruth:
    """A user's quantity over time as the truth ``m(p, t)``: resampled to the grid's cell centres (bilinear
    in space; the data's cells are taken to tile the grid's bounds, cell-centred, edge values held) and
    linearly in time at the step times; normalised by the rule below.

    ``data``: anything :func:`load_field_data` accepts, or its ``(array, meta)`` result. ``data_dt`` (time
    between frames) is the file's ``dt``, else the argument (required then; both given must agree). The
    record lasts ``D = (T - 1) * data_dt``; an episode of ``horizon`` with steps ``dt`` occupies
    ``[t0, t0 + span]``, ``span = max(horizon, round(horizon / dt) * dt)``.

    Normalisation: ``normalise=True`` gives ``(data - mean) / std * sqrt(variance)`` with ``mean`` and
    ``std`` over the whole resampled record (all times and cells), so the field's spread matches a filter
    prior of variance ``variance``; ``normalise=False`` keeps the raw units. :attr:`mean` and :attr:`std`
    are the record's statistics in data units; :meth:`to_units` maps truth values (or estimates) back.

    Splits: the record is cut into consecutive train / val / test blocks of fractions ``splits``; an
    episode lies inside one block (:meth:`start_range`), so episodes of different splits share at most
    a block boundary instant. A split of fraction 0 has no episodes.
    """

    def __init__(self, data, grid: Grid, dt, horizon, data_dt=None, normalise=True, variance=1.0,
                 splits=(0.6, 0.2, 0.2)):
        if not isinstance(grid, Grid):
            raise ValueError(f"grid must be a clarity_gym.grid.Grid, got {type(grid).__name__}")
        self.grid = grid
        self.dt = check_positive(dt, "dt")
        self.horizon = check_positive(horizon, "horizon")
        self.variance = check_positive(variance, "variance")
        self.normalise = bool(normalise)
        if isinstance(data, tuple) and len(data) == 2 and isinstance(data[1], dict):
            array, meta = load_field_data(data[0])
            meta = {**meta, **data[1]}
        else:
            array, meta = load_field_data(data)
        self.units = meta.get("units")
        if data_dt is not None:
            data_dt = check_positive(data_dt, "data_dt")
        if "dt" in meta:
            file_dt = check_positive(meta["dt"], "the data's dt")
            if data_dt is not None and not math.isclose(data_dt, file_dt, rel_tol=1e-9):
                raise ValueError(f"data_dt={data_dt!r} disagrees with the data's own dt={file_dt!r}")
            data_dt = file_dt
        if data_dt is None:
            raise ValueError("data_dt is required: the data carries no dt")
        self.data_dt = data_dt
        self.n_frames = array.shape[0]
        self.duration = (self.n_frames - 1) * data_dt
        self.span = max(self.horizon, round(self.horizon / self.dt) * self.dt)
        if self.duration < self.span:
            raise ValueError(f"the record lasts {self.duration:g} ({self.n_frames} frames of {data_dt:g}), "
                             f"shorter than one horizon of {self.span:g}")
        self.splits = self._check_splits(splits)
        bounds = np.concatenate([[0.0], np.cumsum(self.splits)]) * self.duration
        bounds[-1] = self.duration
        self._blocks = {name: (float(bounds[i]), float(bounds[i + 1])) for i, name in enumerate(_SPLITS)}
        for name, f in zip(_SPLITS, self.splits):
            lo, hi = self._blocks[name]
            if f > 0 and hi - lo < self.span:
                raise ValueError(f"the {name} block ({f:g} of the record) lasts {hi - lo:g}, shorter than one "
                                 f"horizon of {self.span:g}; the record lasts {self.duration:g}")

        nx, ny = grid.shape
        wx = _resample_matrix(array.shape[1], nx)
        wy = _resample_matrix(array.shape[2], ny)
        frames = np.einsum("ia,tab,jb->tij", wx, array, wy, optimize=True)
        self.mean = float(frames.mean())
        self.std = float(frames.std())
        if self.normalise:
            if not self.std > 0:
                raise ValueError("the data is constant over the grid and record; it cannot be normalised")
            self._offset, self._scale = self.mean, self.std / math.sqrt(self.variance)
            frames = (frames - self._offset) / self._scale
        else:
            self._offset, self._scale = 0.0, 1.0
        frames.setflags(write=False)
        self.frames = frames

    @staticmethod
    def _check_splits(splits) -> tuple[float, float, float]:
        try:
            f = tuple(float(s) for s in splits)
        except (TypeError, ValueError):
            f = ()
        ok = len(f) == 3 and all(math.isfinite(s) and s >= 0 for s in f) and math.isclose(sum(f), 1.0, abs_tol=1e-9)
        if not ok:
            raise ValueError(f"splits must be three fractions >= 0 (train, val, test) summing to 1, got {splits!r}")
        return f

    def start_range(self, split=None) -> tuple[float, float]:
        """``(t_lo, t_hi)``: the admissible episode start times (data time) of ``split`` (``"train"``,
        ``"val"``, ``"test"``; ``None``: the whole record), so that ``[t0, t0 + span]`` lies in its block."""
        if split is None:
            lo, hi = 0.0, self.duration
        elif split in self._blocks:
            lo, hi = self._blocks[split]
            if hi - lo < self.span:
                raise ValueError(f"split {split!r} has fraction 0 of the record: no episodes")
        else:
            raise ValueError(f"split must be one of {_SPLITS} or None, got {split!r}")
        return lo, hi - self.span

    def at(self, t) -> np.ndarray:
        """The truth ``(B, nx, ny)`` (float64, a new array) at data times ``t`` of shape ``(B,)``, linear in
        time between frames; ``ValueError`` for a time outside ``[0, duration]``."""
        t = np.asarray(t, dtype=np.float64)
        if t.ndim != 1:
            raise ValueError(f"t must have shape (B,), got {t.shape}")
        slack = 1e-9 * max(self.duration, self.data_dt)
        if not np.all((t >= -slack) & (t <= self.duration + slack)):
            bad = t[~((t >= -slack) & (t <= self.duration + slack))][0]
            raise ValueError(f"time {bad!r} lies outside the record [0, {self.duration:g}]")
        pos = np.clip(t / self.data_dt, 0.0, self.n_frames - 1.0)
        k = np.minimum(np.floor(pos).astype(np.int64), self.n_frames - 2)
        w = (pos - k)[:, None, None]
        return (1.0 - w) * self.frames[k] + w * self.frames[k + 1]

    def to_units(self, values) -> np.ndarray:
        """Truth values or estimates in data units (the inverse of the normalisation)."""
        return np.asarray(values, dtype=np.float64) * self._scale + self._offset
