"""The field truths of the coverage task (config key ``field``) and their registry.

A truth is a class of the :class:`FieldTruth` interface registered once under its name with
:func:`register_field`; :data:`FIELDS` (the registry) is the only list of field names: the config's
``field`` check and :func:`make_truth` read it. The built-in truths:

- ``"brownian"`` (:class:`BrownianTruth`, the paper's model, eq. mdot): ``dm/dt = w``, ``w ~ N(0, Q(p))``
  per cell (spatially correlated with the filter's Matérn kernel when ``correlation="gp"``), started from
  the filter's prior ``N(0, 1/q0 - 1)``. No options. The truth follows the filter's model, so the squared
  error is calibrated.
- ``"stgp"`` (:class:`STGPFieldTruth`): a spatiotemporal Gaussian process, Matérn in space
  (``field_kwargs`` ``length_scale``, default 0.2 of the domain's x extent; ``nu``, default 1.5) times an
  OU kernel in time (``time_scale`` in s; default ``2 variance / Q(p)`` per cell, the OU process whose
  diffusion is the filter's ``Q``, so a decay map gives fast-changing regions), marginal ``variance``
  (default the prior variance ``1/q0 - 1``); sampled exactly on the grid at the step times
  (:class:`clarity_gym.field.stgp.STGPTruth`).
- ``"data"`` (:class:`DataFieldTruth`): a user's array ``(T, nx, ny)`` or file (``data``; ``.npz``, or
  NetCDF with the ``netcdf`` extra; ``key``, ``data_dt``), resampled to the grid and step times and
  normalised to zero mean and the prior variance (``normalise=True``;
  :class:`clarity_gym.field.data.DataTruth`); each episode starts at a random time of the record (of the
  ``split``'s block of it).
"""

from __future__ import annotations

import math
from types import MappingProxyType

import numpy as np

from ...clarity import variance_from_clarity
from ...config import SCALE, check_bool, check_number
from ...field.noise import stream_normals

__all__ = ["FIELDS", "FieldTruth", "register_field", "make_truth", "BrownianTruth", "STGPFieldTruth", "DataFieldTruth"]

_REGISTRY: dict[str, type] = {}
#: The registered field truths, ``{name: class}`` (read-only; :func:`register_field` adds to it).
FIELDS = MappingProxyType(_REGISTRY)


class FieldTruth:
    """The interface of a field truth: the true quantity ``m`` over the grid's cells, for one config.

    Shapes: ``B`` envs of a batch, the grid ``(nx, ny)``. The truth holds no per-env state: everything an
    env needs between steps is in the arguments (the caller keeps ``m``, ``t0``, ``scale`` and ``streams``
    per env), so a batch row steps exactly as its single env.

    - ``__init__(cfg)``: the truth of a coverage config (its ``grid``, ``dt``, ``horizon``, ``q0``,
      ``split``, ``correlation`` and ``field_kwargs``). Raises ``ValueError`` naming a bad option; an
      option not in :attr:`OPTIONS` is refused by :meth:`options`.
    - ``scale(cfg) -> float``: the field's standard deviation for ``cfg`` (the per-env reset keys, such
      as ``q0``, may differ from the batch config's).
    - ``reset(rng, scale) -> (m, t0)``: one env's initial truth ``m`` ``(nx, ny)`` and its start time
      ``t0`` (float; 0 unless the truth reads a record), drawn from the generator ``rng`` with the scale
      ``scale`` (a number) that :meth:`scale` gave.
    - ``advance(m, t0, step, Q, dt, streams, scale) -> (m_mid, m_end, mid_var, streams)``: one step of
      ``dt`` for ``B`` envs. ``m`` ``(B, nx, ny)`` the truth now, ``t0`` ``(B,)`` the start times,
      ``step`` ``(B,)`` the steps taken, ``Q`` the decay (a number or ``(B, nx, ny)``), ``streams``
      ``(B, k)`` uint8 the envs' noise streams (:mod:`clarity_gym.field.noise`; draw from them with
      :func:`~clarity_gym.field.noise.stream_normals`), ``scale`` ``(B,)``. Returns the truth at the
      step's middle ``m_mid`` ``(B, nx, ny)`` (or ``None``: the mean ``(m + m_end) / 2``), at its end
      ``m_end`` ``(B, nx, ny)``, the variance ``mid_var`` of the middle about ``m_mid`` left to the
      measurement noise (a number or ``(B, nx, ny)``; 0 when the middle is drawn or exact) and the
      advanced ``streams``. Arrays passed in are not changed.
    """

    #: The ``field_kwargs`` options this truth takes.
    OPTIONS: frozenset = frozenset()
    #: The name it is registered under (set by :func:`register_field`).
    name: str = ""

    def options(self, cfg) -> dict:
        """``cfg.field_kwargs``; ``ValueError`` naming the options not in :attr:`OPTIONS`."""
        kwargs = cfg.field_kwargs
        bad = sorted(set(kwargs) - self.OPTIONS)
        if bad:
            raise ValueError(
                f"config key 'field_kwargs' has {bad}, not options of field {self.name!r} (allowed: {sorted(self.OPTIONS)})"
            )
        return kwargs

    def __init__(self, cfg):
        raise NotImplementedError

    def scale(self, cfg) -> float:
        raise NotImplementedError

    def reset(self, rng, scale) -> tuple[np.ndarray, float]:
        raise NotImplementedError

    def advance(self, m, t0, step, Q, dt, streams, scale):
        raise NotImplementedError


def register_field(name: str, cls=None):
    """Register the truth class ``cls`` (a :class:`FieldTruth`) as ``field=name``; the only way a field
    name is added. Usable as a decorator, ``@register_field("name")``. ``ValueError`` for a name already
    registered or a class that is not a ``FieldTruth``."""

    def add(cls):
        if not isinstance(name, str) or not name:
            raise ValueError(f"a field name must be a non-empty string, got {name!r}")
        if name in _REGISTRY:
            raise ValueError(f"field {name!r} is already registered ({_REGISTRY[name].__qualname__})")
        if not (isinstance(cls, type) and issubclass(cls, FieldTruth)):
            raise ValueError(f"field {name!r}: {cls!r} is not a FieldTruth class")
        cls.name = name
        _REGISTRY[name] = cls
        return cls

    return add if cls is None else add(cls)


def make_truth(cfg):
    """The truth of a config with a registered ``field`` (``ValueError`` naming a bad option)."""
    try:
        return _REGISTRY[cfg.field](cfg)
    except TypeError as e:
        raise ValueError(f"config key 'field_kwargs' does not fit field {cfg.field!r}: {e}") from None


def _prior_variance(cfg) -> float:
    return float(variance_from_clarity(float(cfg.q0)))


def _variance_option(kw: dict):
    """``field_kwargs['variance']`` popped from ``kw`` and checked (``None``: the prior variance)."""
    v = kw.pop("variance", None)
    if v is not None:
        check_number("field_kwargs['variance']", v, **SCALE)
    return v


@register_field("brownian")
class BrownianTruth(FieldTruth):
    """``dm/dt = w`` per cell (eq. mdot), from the prior ``N(0, P0)``; spatially correlated increments and
    prior (the filter's kernel, ``correlation_length_scale`` and ``correlation_nu``) with
    ``correlation="gp"``."""

    def __init__(self, cfg):
        self.options(cfg)
        self.grid = cfg.grid
        self.P0 = _prior_variance(cfg)
        self.sampler = None
        if cfg.correlation == "gp":
            from ...field.stgp import MaternSampler

            self.sampler = MaternSampler(self.grid, cfg.correlation_length_scale, cfg.correlation_nu, 1.0)

    @property
    def n_normals(self) -> int:
        """Standard normals one unit-variance sample of the increments (or the prior) takes."""
        return self.grid.shape[0] * self.grid.shape[1] if self.sampler is None else self.sampler.n_normals

    def _field(self, z):
        """Unit-variance samples ``(B, nx, ny)`` from normals ``z (B, n_normals)``."""
        return z.reshape(len(z), *self.grid.shape) if self.sampler is None else self.sampler.transform(z)

    def _unit(self, streams):
        z, streams = stream_normals(streams, self.n_normals)
        return self._field(z), streams

    def scale(self, cfg) -> float:
        return math.sqrt(_prior_variance(cfg))

    def reset(self, rng, scale) -> tuple[np.ndarray, float]:
        return scale * self._field(rng.standard_normal((1, self.n_normals)))[0], 0.0

    def advance(self, m, t0, step, Q, dt, streams, scale):
        """With independent cells the end is drawn and the middle is ``None`` (the bridge mean), its
        bridge variance ``Q dt / 4`` left to the measurement noise; with correlated cells both halves are
        drawn."""
        if self.sampler is None:
            z, streams = self._unit(streams)
            z *= np.sqrt(Q * dt)
            return None, m + z, Q * (dt / 4.0), streams
        half = np.sqrt(Q * (dt / 2.0))
        z1, streams = self._unit(streams)
        z2, streams = self._unit(streams)
        m_mid = m + half * z1
        return m_mid, m_mid + half * z2, 0.0, streams


@register_field("stgp")
class STGPFieldTruth(FieldTruth):
    """The ``"stgp"`` truth: :class:`clarity_gym.field.stgp.STGPTruth` (unit variance, scaled per env by
    the standard deviation of its config) with the decay-derived time scale ``2 variance / Q(p)``."""

    OPTIONS = frozenset({"length_scale", "nu", "variance", "time_scale"})

    def __init__(self, cfg):
        from ...field.stgp import STGPTruth

        kw = dict(self.options(cfg))
        (x_lo, x_hi), _ = cfg.grid.bounds
        self.variance = _variance_option(kw)
        ts = kw.pop("time_scale", None)
        self.decay_time_scale = ts is None  #: tau = 2 variance / Q, per cell and env
        self.truth = STGPTruth(cfg.grid, cfg.dt, kw.pop("length_scale", 0.2 * (x_hi - x_lo)), kw.pop("nu", 1.5), 1.0, math.inf if ts is None else ts)

    def scale(self, cfg) -> float:
        return math.sqrt(self.variance if self.variance is not None else _prior_variance(cfg))

    def reset(self, rng, scale):
        return scale * self.truth.initial(rng.standard_normal((1, self.truth.n_normals)))[0], 0.0

    def advance(self, m, t0, step, Q, dt, streams, scale):
        z, streams = stream_normals(streams, self.truth.n_normals)
        s = scale[:, None, None]
        rate = Q * dt / (2.0 * s * s) if self.decay_time_scale else None  # dt / tau
        return None, self.truth.advance(m, z, dt_over_tau=rate, scale=s), 0.0, streams


@register_field("data")
class DataFieldTruth(FieldTruth):
    """The ``"data"`` truth: :class:`clarity_gym.field.data.DataTruth`, an episode a window of the record
    starting at a uniform random time of the split's block."""

    OPTIONS = frozenset({"data", "key", "data_dt", "normalise", "variance"})

    def __init__(self, cfg):
        from ...field.data import DataTruth

        kw = dict(self.options(cfg))
        if "data" not in kw:
            raise ValueError("field 'data' needs field_kwargs={'data': an array (T, nx, ny) or a .npz/.nc path}")
        source = kw.pop("data")
        if "key" in kw:
            from ...field.data import load_field_data

            source = load_field_data(source, key=kw.pop("key"))
        self.variance = _variance_option(kw)
        if kw.get("data_dt") is not None:
            kw["data_dt"] = check_number("field_kwargs['data_dt']", kw["data_dt"], **SCALE)
        if "normalise" in kw:
            kw["normalise"] = check_bool("field_kwargs['normalise']", kw["normalise"])
        self.normalise = kw.get("normalise", True)
        try:
            self.truth = DataTruth(source, cfg.grid, cfg.dt, cfg.horizon, variance=1.0, **kw)
            self.range = self.truth.start_range(cfg.split)
        except ValueError as e:
            if "field_kwargs" in str(e):
                raise
            raise ValueError(f"config key 'field_kwargs' of field 'data': {e}") from None

    def scale(self, cfg) -> float:
        """The normalised record's standard deviation (1 for raw units)."""
        if not self.normalise:
            return 1.0
        return math.sqrt(self.variance if self.variance is not None else _prior_variance(cfg))

    def reset(self, rng, scale):
        t0 = float(rng.uniform(*self.range)) if self.range[1] > self.range[0] else float(self.range[0])
        return scale * self.truth.at(np.array([t0]))[0], t0

    def advance(self, m, t0, step, Q, dt, streams, scale):
        t = t0 + step * dt
        s = scale[:, None, None]
        return s * self.truth.at(t + 0.5 * dt), s * self.truth.at(t + dt), 0.0, streams
