"""The oracle's output: value snapshots ``V(t, x, q)``, the perceivability domain, the minimum
perceivable initial clarity, and the optimal control (eq. hjb_u), all first-class."""

from __future__ import annotations

import math

import contextlib

import numpy as np
import torch

from .grid import OracleGrid
from .interpolation import clarity_stencil, in_clarity, is_limited, limit
from .plan import Plan, beam_plan, play

__all__ = ["VALUE_QUANTUM", "ValueFunction", "check_depth"]

#: Resolution of values stored in the cache (16 bits over [0, 1]).
VALUE_QUANTUM = 1.0 / 65535.0


@contextlib.contextmanager
def _threads(n: int | None):
    """Run torch ops with ``n`` intra-op threads (restored after). Small queries (a policy's few
    candidate states) are dominated by per-op overhead, which extra threads only add to, badly so
    on a loaded machine."""
    old = torch.get_num_threads()
    if n is None or n == old:
        yield
        return
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def _as_tensor(a):
    if isinstance(a, torch.Tensor):
        return a.detach().to("cpu", torch.float64)
    return torch.as_tensor(np.asarray(a, dtype=np.float64))


class ValueFunction:
    """``V(t, x, q)``: the largest clarity reachable at ``T`` from clarity ``q`` at state ``x`` at time ``t``.

    ``values[k]`` is ``V`` at time-to-go ``times_to_go[k]`` (ascending from 0, where ``V = q``, to
    ``horizon``), shaped ``(n_x, n_q)`` over the grid's state and clarity nodes; ``best_controls[k]`` is
    the index into ``problem.controls_at(x)`` (``problem.control_set()`` without hold controls) that
    attained the max in the step that produced it.
    Queries interpolate with the solver's scheme in state and clarity and linearly in time (never
    extrapolating: states are clamped to the box, headings wrap).
    """

    def __init__(self, problem, grid: OracleGrid, horizon: float, dt: float, times_to_go, values, best_controls, info=None):
        self.problem = problem
        self.grid = grid
        self.horizon = float(horizon)
        self.dt = float(dt)
        self.times_to_go = torch.as_tensor(times_to_go, dtype=torch.float64)
        self.values = values
        self.best_controls = best_controls
        self.info = dict(info or {})

    # -- persistence ----------------------------------------------------------------------------
    def to_payload(self) -> dict:
        """Plain data for the cache; ``values`` (in [0, 1]) quantised to 16 bits: a loaded solve differs
        from the fresh one by at most ``VALUE_QUANTUM / 2`` (7.6e-6) at every node."""
        info = {k: v for k, v in self.info.items() if isinstance(v, (int, float, str, bool))}
        return {
            "horizon": self.horizon,
            "dt": self.dt,
            "times_to_go": self.times_to_go,
            "values": torch.round(self.values.float().clamp(0.0, 1.0) / VALUE_QUANTUM).to(torch.int32).to(torch.uint16),
            "best_controls": self.best_controls,
            "info": info,
        }

    @classmethod
    def from_payload(cls, payload: dict, problem, grid: OracleGrid) -> ValueFunction:
        """The solve stored by :meth:`to_payload`, after checking it: positive finite ``horizon`` and
        ``dt``; times to go from 0 increasing to ``horizon``, one per snapshot; values in [0, 1] on this
        grid's nodes; control indices of ``problem``. Anything else is a ``ValueError`` saying what."""
        values, taus, best = payload["values"], payload["times_to_go"], payload["best_controls"]
        horizon, dt = payload["horizon"], payload["dt"]
        nodes = math.prod(grid.shape)
        for name, v in (("horizon", horizon), ("dt", dt)):
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0):
                raise ValueError(f"stored {name} {v!r} is not a positive finite number")
        if not isinstance(values, torch.Tensor) or values.ndim < 2 or values[0].numel() != nodes:
            raise ValueError(f"stored values of shape {tuple(getattr(values, 'shape', ()))} do not fit a grid of {nodes} nodes")
        if not (isinstance(taus, torch.Tensor) and taus.is_floating_point() and taus.shape == (len(values),)):
            raise ValueError(f"stored times_to_go do not give one time per snapshot ({len(values)})")
        if not (bool(torch.isfinite(taus).all()) and float(taus[0]) == 0.0 and bool((taus[1:] > taus[:-1]).all())
                and abs(float(taus[-1]) - horizon) <= 1e-9 * max(1.0, horizon)):
            raise ValueError(f"stored times_to_go do not increase from 0 to the horizon {horizon}")
        if values.dtype == torch.uint16:
            values = values.to(torch.int32).float() * VALUE_QUANTUM
        elif not values.is_floating_point() or not bool(((values >= 0) & (values <= 1)).all()):
            raise ValueError("stored values are not clarities in [0, 1]")
        n_u = problem.n_controls()
        if not (isinstance(best, torch.Tensor) and not best.is_floating_point() and best.shape == values.shape
                and (best.numel() == 0 or (int(best.min()) >= 0 and int(best.max()) < n_u))):
            raise ValueError(f"stored best_controls are not indices of the problem's {n_u} controls, one per value")
        return cls(problem, grid, horizon, dt, taus, values, best, payload.get("info"))

    # -- snapshots --------------------------------------------------------------------------------
    def snapshot(self, t: float = 0.0) -> np.ndarray:
        """``V(t)`` on the grid nodes, ``(*state_shape, n_q)`` (linear in time between snapshots)."""
        k, b = self._time_index(torch.tensor([float(t)], dtype=torch.float64))
        k, b = int(k[0]), float(b[0])
        v = (1.0 - b) * self.values[k].double() + b * self.values[k + 1].double()
        return v.reshape(self.grid.shape).numpy()

    def _time_index(self, t: torch.Tensor):
        tau = (self.horizon - t).clamp(0.0, self.horizon)
        taus = self.times_to_go
        k = (torch.searchsorted(taus, tau, right=True) - 1).clamp(0, len(taus) - 2)
        b = ((tau - taus[k]) / (taus[k + 1] - taus[k])).clamp(0.0, 1.0)
        return k, b

    # -- queries ----------------------------------------------------------------------------------
    @property
    def interpolation(self) -> str:
        """The solver's scheme (:mod:`~clarity_gym.oracle.interpolation`), which the queries use too."""
        return self.info.get("interpolation", "linear")

    def value(self, t, x, q):
        """``V(t, x, q)``; see :meth:`evaluate` (small batches run single-threaded)."""
        n = int(np.prod(np.shape(q))) if np.ndim(q) else 1
        with _threads(1 if max(n, int(np.prod(np.shape(x)[:-1]))) < 4096 else None):
            return self.evaluate(t, x, q)

    def evaluate(self, t, x, q):
        """``V(t, x, q)`` for states ``x (..., n)``, clarities ``q (...)`` and times ``t`` (scalar or ``(...)``),
        batched, in torch's current thread setting (:meth:`value` picks the threads).

        Interpolates with the solver's scheme (cubic or quintic in state, cubic in clarity, clamped to
        the bracketing nodes' range, or multilinear) and linearly in time. Returns the type of ``x`` (numpy or torch).
        """
        is_torch = isinstance(x, torch.Tensor)
        xt, qt = _as_tensor(x), _as_tensor(q)
        batch = torch.broadcast_shapes(xt.shape[:-1], qt.shape)
        tt = _as_tensor(t).expand(batch).reshape(-1)
        xt = xt.expand(*batch, xt.shape[-1]).reshape(-1, xt.shape[-1])
        qt = qt.expand(batch).reshape(-1)
        g = self.grid
        order = self.interpolation
        limited = is_limited(order)
        xp = g.project(xt)
        lin_idx, lin_w = g.stencil(xp, "linear")  # (P, 2^n)
        idx, w = g.stencil(xp, order) if limited else (lin_idx, lin_w)
        qi, qw, br = clarity_stencil(g, qt, order)
        qw, br = qw[:, None, :], (None if br is None else br[:, None, :])
        k, b = self._time_index(tt)
        flat = self.values.reshape(-1, g.q_points)

        def in_q(rows):  # rows (P, j) -> V at (node, q) for each of the j state nodes: (P, j)
            return in_clarity(flat[rows[:, :, None], qi[:, None, :]].double(), qw, br)

        def at(kk):
            off = kk[:, None] * g.n_states
            v = (w * in_q(off + idx)).sum(-1)
            return limit(v, in_q(off + lin_idx)) if limited else v

        v = ((1.0 - b) * at(k) + b * at(k + 1)).reshape(batch)
        return v if is_torch else v.numpy()

    def perceivability_domain(self, q_star: float, t: float = 0.0) -> np.ndarray:
        """``D(q*, T - t) = {(x, q): V(t, x, q) >= q*}`` on the grid nodes, bool ``(*state_shape, n_q)``."""
        _check_q_star(q_star)
        return self.snapshot(t) >= q_star

    def min_perceivable_q0(self, q_star: float, t: float = 0.0) -> np.ndarray:
        """Smallest initial clarity from which ``q*`` is perceivable, per state node ``(*state_shape)``.

        ``V`` is non-decreasing in ``q``, so this is where ``V(t, x, .)`` (interpolated in ``q`` as in
        :meth:`value`) crosses ``q*``, found by bisection; 0 where even ``q = 0`` suffices, NaN where not
        even ``q = 1`` does.
        """
        _check_q_star(q_star)
        V = torch.as_tensor(self.snapshot(t).reshape(self.grid.n_states, -1))
        ok = V >= q_star
        out = torch.full((len(V),), float("nan"), dtype=torch.float64)
        out[ok[:, 0]] = 0.0
        rows = torch.nonzero(ok.any(1) & ~ok[:, 0]).reshape(-1)
        if len(rows):
            j = ok[rows].to(torch.int8).argmax(1)  # first node at or above q*
            dq = self.grid.q_spacing
            lo, hi = (j - 1).double() * dq, j.double() * dq
            Vr = V[rows]
            for _ in range(50):  # bisection to ~1e-16 of the clarity spacing
                mid = 0.5 * (lo + hi)
                above = self._interp_q(Vr, mid) >= q_star
                hi, lo = torch.where(above, mid, hi), torch.where(above, lo, mid)
            out[rows] = hi
        return out.reshape(self.grid.state_shape).numpy()

    def _interp_q(self, rows: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        """Interpolate value rows ``(R, n_q)`` at clarities ``q (R,)`` with the solver's scheme in ``q``."""
        qi, qw, br = clarity_stencil(self.grid, q, self.interpolation)
        return in_clarity(rows.gather(1, qi), qw, br)

    def optimal_control(self, t, x, q, step: float | None = None, hold: bool = False, depth: int = 2):
        """The optimal control of eq. hjb_u; see :meth:`_optimal_control` (small batches single-threaded)."""
        depth = check_depth(depth)
        n = int(np.prod(np.shape(x)[:-1])) * self.problem.n_controls() ** depth
        with _threads(1 if n < 4096 else None):
            return self._optimal_control(t, x, q, step, hold, depth)

    def _optimal_control(self, t, x, q, step: float | None = None, hold: bool = False, depth: int = 2):
        """The optimal control of eq. hjb_u, ``argmax_u dV/dx f(x, u)``, by a lookahead of ``depth`` steps.

        Every sequence of ``depth`` controls from the problem's set is played for ``step`` seconds each
        (default: the solver's ``dt``; never past the horizon) with the same dynamics and exact clarity
        steps along the path (the solver's ``rate_samples`` sub-steps) the solver used; the first control
        of the sequence with the largest ``V(t + depth * step, x+, q+)`` wins. ``depth = 1`` is the
        one-step argmax of the dynamic-programming step itself. A longer lookahead scores the clarity
        gained inside a sensing region exactly for longer before leaning on ``V`` interpolated from the
        nodes, which smooths the value's ridge along the region's edge: there a one-step argmax rides
        just outside the edge (Fig. 3's Dubins boat: closed-loop q(T) 0.701 against V = 0.746 at depth 1,
        0.740 at depth 2; see docs/oracle.md).
        ``hold=True`` adds the solver's hold controls (``PerceivabilityProblem.hold_controls``),
        which a closed loop should not use: at a state just outside the sensing region's edge, ``V``
        interpolated from the nodes does not see that the robot is outside, and holding parks it there
        (on Fig. 3 it never entered the square), whereas the grid's controls chatter across the edge.
        ``x (B, n)`` or ``(n,)``, ``q (B,)`` or scalar, ``t`` scalar or ``(B,)``; returns controls
        ``(B, m)`` (or ``(m,)``) as numpy.
        """
        xt, qt = _as_tensor(x), _as_tensor(q)
        single = xt.ndim == 1
        xt = xt.reshape(-1, xt.shape[-1])
        B = len(xt)
        qt = qt.expand(B) if qt.ndim == 0 else qt.reshape(B)
        tt = _as_tensor(t).expand(B) if _as_tensor(t).ndim == 0 else _as_tensor(t).reshape(B)
        h = self.dt if step is None else float(step)
        project = self.grid.project
        samples = int(self.info.get("rate_samples", 1))
        n_u = len(self.problem.controls_at(project(xt[:1]), hold))
        S = n_u**depth  # control sequences; row s * B + b plays sequence s from state b
        X, Qs, T = xt.repeat(S, 1), qt.repeat(S), tt.repeat(S)
        rows = torch.arange(S * B)
        for d in range(depth):
            k = (rows // B) // n_u ** (depth - 1 - d) % n_u  # this step's control index of each row
            u = self.problem.controls_at(project(X), hold)[k, rows]  # (S * B, m)
            if d == 0:
                first = u
            X, Qs, T = play(self.problem, project, X, u, Qs, T, h, self.horizon, samples)
        best = self.evaluate(T, X, Qs).reshape(S, B).argmax(0)  # best sequence per state
        u = first.reshape(S, B, -1)[best, torch.arange(B)].numpy()
        return u[0] if single else u

    def plan(self, t, x, q, step: float | None = None, beam: int = 1000, rate_samples: int | None = None,
             progress: bool = False) -> Plan:
        """An open-loop plan from ``(t, x, q)`` to the horizon by a beam search scored by this value
        (:func:`clarity_gym.oracle.plan.beam_plan`): an actual trajectory, so ``plan.q_final`` is a
        certified lower bound on the true optimum. ``step``: seconds per control (default the solver's
        ``dt``; pass the env's ``dt`` to replay the plan in the env)."""
        with _threads(1):
            return beam_plan(self, t, x, q, self.dt if step is None else step, beam, rate_samples, progress)

    def __repr__(self) -> str:
        return (f"ValueFunction(grid={self.grid.shape}, horizon={self.horizon}, dt={self.dt:.4g}, "
                f"snapshots={len(self.times_to_go)})")


def check_depth(depth) -> int:
    """A lookahead depth (steps, an integer >= 1) as an ``int``; else ``ValueError``."""
    if isinstance(depth, bool) or not isinstance(depth, (int, np.integer)) or depth < 1:
        raise ValueError(f"lookahead depth must be a positive integer, got {depth!r}")
    return int(depth)


def _check_q_star(q_star):
    if isinstance(q_star, bool) or not isinstance(q_star, (int, float, np.floating)) or not (0.0 <= float(q_star) <= 1.0):
        raise ValueError(f"q_star must be a number in [0, 1], got {q_star!r}")
