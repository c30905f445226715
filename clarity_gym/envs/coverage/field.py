"""The coverage task's field: the true quantity ``m(p, t)`` the robot measures and the filter's estimate
``mu`` kept beside the clarity map (config keys ``field``, ``field_kwargs``, ``correlation``).

The truths (``field=``, each with its ``field_kwargs``) and their registry are in
:mod:`clarity_gym.envs.coverage.truths`.

Over a step the sensor's information rate ``gamma`` is held (the exact clarity step); the filter is the
split of :mod:`clarity_gym.field.kalman`: the measurement ``z = m(t + dt/2) + N(0, 1/g)`` of every cell
with ``gamma > 0`` updates the estimate with gain ``K = g (P + a) / (1 + g (P + a))``, ``P = 1/q - 1``
(:func:`~clarity_gym.field.kalman.estimate_step`).
``m(t + dt/2)`` is the truth's middle of the step (``m_mid`` of its ``advance``, or the mean of the step's
ends with the variance ``mid_var`` about it drawn as part of the measurement noise).

On a torch model (``device=``) the field's arrays live in the state as tensors on the device like every
other part, and the field's equations run once, in numpy: :meth:`FieldPart.step` takes the tensors it reads
to the host and gives its results back on the device (:meth:`FieldPart.on_device`, which the model's reset
also uses for the rows :meth:`FieldPart.reset_rows` fills).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..._backend import to_numpy
from ...clarity import variance_from_clarity
from ...field.kalman import estimate_step, measure, split_parameters
from ...field.noise import seed_streams, stream_bytes
from ...sensing import ConstantNoise, DiskFootprint
from ..base import row_normals
from .truths import BrownianTruth, DataFieldTruth, STGPFieldTruth, make_truth

__all__ = ["make_truth", "FieldPart", "BrownianTruth", "STGPFieldTruth", "DataFieldTruth"]


class FieldPart:
    """The field of a coverage model (numpy): truth reset and advance, the filter's estimate, ``rmse``."""

    def __init__(self, model):
        self.model = model
        cfg = model.config
        self.grid = model.grid
        self._truths: dict[int, object] = {id(cfg): make_truth(cfg)}
        self._keep = [cfg]  # the configs behind the ids in _truths
        self.filter = None
        if cfg.correlation == "gp":
            from ...field.gp import CorrelatedFilter

            self.filter = CorrelatedFilter(self.grid, cfg.correlation_length_scale, cfg.correlation_nu, dtype=getattr(model, "_np_dtype", None))
        # A disk sensor of constant noise has one rate in its footprint: with a scalar Q the split is two
        # numbers, taken once (the same values split_parameters gives cell by cell).
        self._split_levels = None
        sensors = set(model.robots.sensors)  # one sensor per group of equal robots
        sensor = sensors.pop() if len(sensors) == 1 else None
        if isinstance(sensor, DiskFootprint) and isinstance(sensor.noise, ConstantNoise) and not cfg.varying_decay:
            x0 = np.zeros((1, 3 if cfg.dynamics == "dubins" else 2))
            rate = float(np.asarray(sensor.information_rate(x0, x0[:, :2])).reshape(-1)[0])  # at the centre
            a_in, g_in = (float(v) for v in split_parameters(rate, float(cfg.Q), cfg.dt))
            self._split_levels = (rate, a_in, g_in, float(split_parameters(0.0, float(cfg.Q), cfg.dt)[0]))

    def split(self, gamma, Q, dt):
        """``split_parameters(gamma, Q, dt)`` of the sensed window ``gamma``."""
        lv = self._split_levels
        if lv is None or dt != self.model.config.dt:
            return split_parameters(gamma, Q, dt)
        rate, a_in, g_in, a_out = lv
        seen = gamma == rate
        if not np.all(seen | (gamma == 0)):  # not the two levels after all
            return split_parameters(gamma, Q, dt)
        return np.where(seen, a_in, a_out), seen * g_in

    def empty_streams(self, B: int) -> np.ndarray:
        """Room for the noise stream states of ``B`` envs (:func:`clarity_gym.field.noise.seed_streams`)."""
        return np.empty((B, stream_bytes()), np.uint8)

    def empty_covariance(self, B: int) -> np.ndarray:
        """Room for the correlated filter's covariances of ``B`` envs: ``(B, n, n)``, or the diagonal
        ``(B, n)`` at zero length scale."""
        n = self.grid.shape[0] * self.grid.shape[1]
        return np.empty((B, n) if self.filter.diagonal else (B, n, n), self.filter.dtype)

    def truth(self, cfg):
        t = self._truths.get(id(cfg))
        if t is None:
            t = self._truths[id(cfg)] = make_truth(cfg)
            self._keep.append(cfg)
        return t

    def reset_rows(self, cfg, rngs, rows, m, mu, t0, scale, S, streams):
        """Fill rows ``rows`` of the truth ``m``, estimate ``mu``, start times ``t0``, field scales, noise
        ``streams`` and (correlated) covariance ``S`` for config ``cfg``, each row drawing from ``rngs[i]``.
        The truth's steps use only the batch config's keys plus these per-env values, so envs whose
        reset keys differ (``q0``, ``split``) still step as their single envs do."""
        truth = self.truth(cfg)
        scale[rows] = truth.scale(cfg)
        for i in rows:
            m[i], t0[i] = truth.reset(rngs[i], scale[i])
            streams[i] = seed_streams(rngs[i])
        mu[rows] = 0.0
        if S is not None:
            S[rows] = self.filter.prior(float(cfg.q0), len(rows))[1]

    def on_device(self, arrays: dict) -> dict:
        """``arrays`` (numpy, ``None`` kept) as the model's tensors: on its device, float maps in its dtype."""
        dev = self.model.device
        if dev is None:
            return arrays
        import torch

        def one(a):
            if a is None:
                return None
            t = torch.from_numpy(np.ascontiguousarray(a))
            return t.to(device=dev, dtype=self.model.dtype if t.is_floating_point() and a.ndim > 1 else None)

        return {k: one(v) for k, v in arrays.items()}

    def step(self, state, sensed, Q, rngs) -> dict:
        """The state's field after the step, ``{"m", "mu", "S", "q", "streams"}``: the truth advanced (from
        the rows' ``streams``), the estimate updated from measurements of the cells the robots sensed
        (``sensed``: :class:`~clarity_gym.envs.coverage.robots.Sensed`, one robot's window or a team's
        fused cells; the noise of env ``i`` from ``rngs[i]``); ``q`` is the sensed maps (independent cells)
        or the correlated filter's marginal clarity."""
        if rngs is None:
            raise ValueError("a field draws measurement noise: step(state, action, rngs) needs rngs")
        if self.model.device is not None:  # the one numpy implementation, on the host
            host = dataclasses.replace(state, **{k: _host(getattr(state, k)) for k in _HOST_KEYS})
            win = tuple(_host(w) for w in sensed.win) if sensed.win is not None else None
            cells = tuple(_host(c) for c in sensed.cells) if sensed.cells is not None else None
            seen = dataclasses.replace(sensed, q=_host(sensed.q), win=win, gamma=_host(sensed.gamma), cells=cells)
            out = self._step_host(host, seen, _host(Q), rngs)
            same_q = out["q"] is seen.q  # independent cells: the sensed maps as they are
            out = self.on_device(out)
            if same_q:
                out["q"] = sensed.q
            return out
        return self._step_host(state, sensed, Q, rngs)

    def _step_host(self, state, sensed, Q, rngs) -> dict:
        if sensed.cells is not None:
            out = self.step_cells(state, sensed.q, *sensed.cells, Q, rngs)
        else:
            out = self._step_window(state, sensed.q, sensed.win, sensed.gamma, Q, rngs)
        return dict(zip(("m", "mu", "S", "q", "streams"), out))

    def _step_window(self, state, q_new, win, gamma, Q, rngs):
        """:meth:`step` for one robot per map: the cells of its sensing window ``win`` with rates ``gamma``."""
        cfg = self.model.config
        dt = cfg.dt
        m_mid, m_end, mid_var, streams = self.truth(cfg).advance(
            state.m, state.t0, state.step, Q, dt, state.streams, state.m_scale
        )
        if m_mid is None:  # the truth's mean over the step, at the measured cells only
            m_mid = _Midpoint(state.m, m_end)
        if self.filter is None:
            maps = isinstance(Q, np.ndarray)
            mu = state.mu.copy()
            a, g = self.split(gamma, Q[win] if maps else Q, dt)
            noise = row_normals(rngs, g[0].size, len(g)).reshape(g.shape)
            z = measure(m_mid[win], g, noise, mid_var[win] if isinstance(mid_var, np.ndarray) else mid_var)
            P = variance_from_clarity(state.q[win].astype(np.float64))
            mu[win] = estimate_step(mu[win], P, z, a, g)
            return m_end, mu, None, q_new, streams
        if isinstance(m_mid, _Midpoint):
            m_mid = m_mid.full()
        idx, gcells = _flat_window(self.grid, win, gamma)
        B = len(idx)
        Qc = Q.reshape(B, -1) if np.ndim(Q) else Q
        _, g = split_parameters(gcells, np.take_along_axis(Qc, idx, 1) if np.ndim(Q) else Q, dt)
        # mid_var is 0 here: correlated truths draw the middle of the step themselves
        z = measure(np.take_along_axis(m_mid.reshape(B, -1), idx, 1), g, row_normals(rngs, idx.shape[1], B))
        z[g == 0] = 0.0  # padding entries: ignored by the filter, kept finite in its dtype
        # the covariance is stepped in place (a dense copy per step would cost as much as the update)
        mu, S = self.filter.step(state.mu.reshape(B, -1).copy(), state.S, Qc, gcells, idx, z, dt)
        return m_end, mu.reshape(state.mu.shape), S, self.filter.clarity(S).astype(q_new.dtype), streams

    def step_cells(self, state, q_new, rows, idx, gamma, Q, rngs):
        """:meth:`step` with the measured cells given as flat lists (independent cells only): cell
        ``idx[k]`` (``ix * ny + iy``) of batch row ``rows[k]`` is measured once, with the information rate
        ``gamma[k]`` held over the step (a team's fused ``sum_i C_i^2 / R_i``, eq. clarity_dynamics), so
        its information is ``g`` of :func:`~clarity_gym.field.kalman.split_parameters` and its estimate
        takes :func:`~clarity_gym.field.kalman.estimate_step`. Row ``b``'s noise is drawn from ``rngs[b]``
        (all rows from ``rngs`` if it is one generator), one normal per listed cell in the order listed;
        cells with ``gamma = 0`` keep their mean. Returns ``(m, mu, None, q_new, streams)``."""
        if self.filter is not None:
            raise ValueError("FieldPart.step_cells keeps independent cells: correlation='gp' is not supported here")
        cfg = self.model.config
        dt = cfg.dt
        m_mid, m_end, mid_var, streams = self.truth(cfg).advance(
            state.m, state.t0, state.step, Q, dt, state.streams, state.m_scale
        )
        rows, idx = np.asarray(rows, dtype=np.int64), np.asarray(idx, dtype=np.int64)
        ny = state.mu.shape[-1]
        cell = (rows, idx // ny, idx % ny)
        if m_mid is None:  # the truth's mean over the step, (m + m_end) / 2, at the measured cells
            m_at = state.m[cell] + m_end[cell]
            m_at *= 0.5
        else:
            m_at = m_mid[cell]
        a, g = self.split(np.asarray(gamma, dtype=np.float64), Q[cell] if np.ndim(Q) else Q, dt)
        noise = np.empty(len(rows))
        order = np.argsort(rows, kind="stable")
        start = 0
        for b, count in enumerate(np.bincount(rows, minlength=len(state.mu))):
            if count:
                rng = rngs if isinstance(rngs, np.random.Generator) else rngs[b]
                noise[order[start : start + count]] = rng.standard_normal(count)
                start += count
        z = measure(m_at, g, noise, mid_var[cell] if np.ndim(mid_var) else mid_var)
        P = variance_from_clarity(state.q[cell].astype(np.float64))
        mu = state.mu.copy()
        mu[cell] = estimate_step(mu[cell], P, z, a, g)
        return m_end, mu, None, q_new, streams


#: The state's arrays the field reads.
_HOST_KEYS = ("q", "step", "m", "mu", "t0", "m_scale", "S", "streams")


def _host(a):
    """A tensor as numpy (a slice, number or ``None`` as it is)."""
    return a if a is None or isinstance(a, (slice, int, float, np.ndarray)) else to_numpy(a)


class _Midpoint:
    """``(m + m_end) / 2``, evaluated only where indexed."""

    def __init__(self, m, m_end):
        self.m, self.m_end = m, m_end

    def __getitem__(self, win):
        out = self.m[win] + self.m_end[win]
        out *= 0.5
        return out

    def full(self):
        return 0.5 * (self.m + self.m_end)


def _flat_window(grid, win, gamma):
    """``(idx (B, k), gamma (B, k))``: the flat cell indices of an index window of ``update_clarity_map``
    and the rates there."""
    nx, ny = grid.shape
    B = gamma.shape[0]
    _, wi, wj = win
    if isinstance(wi, slice):
        rows = np.arange(nx)[wi][None].repeat(B, 0)
        cols = np.arange(ny)[wj][None].repeat(B, 0)
    else:
        rows, cols = wi[:, :, 0], wj[:, 0, :]
    idx = (rows[:, :, None] * ny + cols[:, None, :]).reshape(B, -1)
    gamma = gamma.reshape(B, -1)
    # keep the sensed cells only (rows padded to a common count with unsensed ones, gamma = 0)
    k = int((gamma > 0).sum(1).max()) if gamma.size else 0
    order = np.argsort(~(gamma > 0), axis=1, kind="stable")[:, :k]
    return np.take_along_axis(idx, order, 1), np.take_along_axis(gamma, order, 1)


def rmse(m, mu):
    """Root-mean-square error of the estimate over the cells of each map ``(B, nx, ny)`` (float64; numpy
    arrays or torch tensors)."""
    if not isinstance(m, np.ndarray):
        d = (m - mu).reshape(len(m), -1).double()
        return (d * d).sum(1).div_(d.shape[1]).sqrt_()
    d = np.subtract(m, mu).reshape(len(m), -1)
    np.square(d, out=d)
    return np.sqrt(d.sum(1, dtype=np.float64) / d.shape[1])  # row by row: a batch row equals its single env bitwise
