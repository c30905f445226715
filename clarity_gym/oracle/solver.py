"""Semi-Lagrangian dynamic programming for the perceivability HJB (eq. HJB, HJB_bc).

In time-to-go ``tau = T - t`` the value ``V(tau, x, q)`` (the best clarity reachable at the end,
eq. HJB's proof) obeys the dynamic-programming step over ``dt``

    V(tau + dt, x, q) = max_u V(tau, X(x, u, dt), q+(x, u, q)),   V(0, x, q) = q   (eq. HJB_bc)

with ``X`` the robot's state after ``dt`` (``dynamics.step``, clamped to the box: a state constraint;
periodic axes wrap) and ``q+`` the *exact* clarity step (``clarity_step``, no Euler) composed over
``rate_samples`` equal sub-steps, each at the information rate ``gamma`` at its midpoint on the
characteristic (exact for a rate that is constant on each sub-step; an indicator region is entered by
the share of the step spent inside it, not by one all-or-nothing sample). As ``dt, dx -> 0`` this converges to the
viscosity solution of eq. HJB; it needs no CFL condition.

Because ``q`` carries no control and ``f`` does not depend on ``q``, the feet ``X`` and their
interpolation weights are the same for every clarity node: they form one sparse matrix ``A`` of shape
``(n_u * n_x, n_x)``, built once. A step is then one sparse-dense product ``A @ V`` (``V`` is
``(n_x, n_q)``), a clamp of the cubic (or quintic) interpolant to the range of its cell's corner values (so ``V``
never leaves the range of its data: ``0 <= V <= 1``, no overshoot past the sensing-everywhere value),
an interpolation in ``q`` at the precomputed ``q+`` (cubic, clamped likewise), a max over controls and a
clamp to the exact sensing-everywhere bound (the closed-form clarity at the largest rate).
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import asdict, dataclass

import torch
from tqdm.auto import tqdm

from ..clarity import clarity_step
from . import cache as _cache
from .grid import INTERPOLATIONS, OracleGrid
from .problem import PerceivabilityProblem, path_clarity
from .value import ValueFunction, _threads

__all__ = ["SolverSettings", "solve", "solve_params"]

_DTYPES = {"float32": torch.float32, "float64": torch.float64}
#: elements (nodes x clarity nodes x rate samples) per block of the exact last-hold values
_EXACT_BLOCK = 1 << 22


@dataclass(frozen=True)
class SolverSettings:
    """Numerical settings of :func:`solve` (plain data).

    ``dt``: time step (s; the horizon is split into ``ceil(T / dt)`` equal steps). ``interpolation``:
    ``"cubic"`` (Keys' cubic convolution in every state axis and in
    ``q``, clamped to the range of the bracketing nodes' values), ``"quintic"`` (the same with 6-point
    Lagrange interpolation in the state axes: ~10% slower, closer to the converged value on the Fig. 3
    tasks) or ``"linear"`` (multilinear: monotone, first order). ``snapshot_dt``: keep ``V`` every this many seconds of
    time-to-go (rounded to whole steps; the terminal and initial values are always kept).
    ``rate_samples``: sub-steps per step along which the information rate is sampled (see the module).
    ``turn_steps``: for dynamics with a heading (an angle axis driven by the control, the Dubins boat),
    a control that turns is held for this many steps of ``dt``, which must turn the heading by a whole
    number of grid nodes (``dt = heading spacing / (turn_steps * turn rate)``); the other controls are
    held one step. Paths can then switch between straight and turning every ``dt`` while every turn
    still lands on heading nodes (no interpolation, so no numerical diffusion, in heading). With
    ``turn_steps > 1``, ``dt`` is used exactly (the first step is the remainder of the horizon); with
    1 (default) every control is held one step and ``dt`` is shrunk to split the horizon evenly.
    ``dtype``: ``"float32"`` or ``"float64"``. ``device``: a torch device (``None``: CUDA if available).
    ``progress``: show a progress bar. ``threads``: torch intra-op threads for the solve (default 1:
    on a shared machine extra threads mostly wait on each other; ``None`` keeps torch's setting, for a
    dedicated multi-core machine). ``device``, ``progress`` and ``threads`` do
    not change the result.
    """

    dt: float | None = 0.05
    interpolation: str = "cubic"
    snapshot_dt: float = 0.5
    rate_samples: int = 8
    turn_steps: int = 1
    dtype: str = "float32"
    device: str | None = None
    progress: bool = True
    threads: int | None = 1

    def __post_init__(self):
        for key in ("dt", "snapshot_dt"):
            v = getattr(self, key)
            if key == "dt" and v is None:  # "the caller picks": e.g. PerceiveConfig.oracle_dt
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise ValueError(f"solver setting {key!r} must be a positive finite number, got {v!r}")
        if self.interpolation not in INTERPOLATIONS:
            raise ValueError(f"solver setting 'interpolation' must be one of {list(INTERPOLATIONS)}, "
                             f"got {self.interpolation!r}")
        if self.threads is not None and (isinstance(self.threads, bool) or not isinstance(self.threads, int) or self.threads < 1):
            raise ValueError(f"solver setting 'threads' must be a positive integer or None, got {self.threads!r}")
        for key in ("rate_samples", "turn_steps"):
            r = getattr(self, key)
            if isinstance(r, bool) or not isinstance(r, int) or r < 1:
                raise ValueError(f"solver setting {key!r} must be a positive integer, got {r!r}")
        if self.dtype not in _DTYPES:
            raise ValueError(f"solver setting 'dtype' must be one of {sorted(_DTYPES)}, got {self.dtype!r}")

    def numerics(self) -> dict:
        """The settings that affect the result (the cache key's share)."""
        d = asdict(self)
        d.pop("device")
        d.pop("progress")
        d.pop("threads")
        if d["turn_steps"] == 1:  # the classic scheme: same key as before the setting existed
            d.pop("turn_steps")
        return {k: (repr(float(v)) if isinstance(v, float) else v) for k, v in d.items()}

    def torch_device(self) -> torch.device:
        if self.device is not None:
            return torch.device(self.device)
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def _check(problem: PerceivabilityProblem, grid: OracleGrid, horizon) -> float:
    if not isinstance(problem, PerceivabilityProblem):
        raise ValueError(f"problem must be a PerceivabilityProblem, got {problem!r}")
    if not isinstance(grid, OracleGrid):
        raise ValueError(f"grid must be an OracleGrid, got {grid!r}")
    if isinstance(horizon, bool) or not isinstance(horizon, (int, float)) or not (math.isfinite(horizon) and horizon > 0):
        raise ValueError(f"horizon must be a positive finite number of seconds, got {horizon!r}")
    n = problem.dynamics.state_dim
    if grid.ndim != n:
        raise ValueError(f"grid has {grid.ndim} state axes but the dynamics have {n} states")
    missing = sorted(set(problem.dynamics.angle_dims) - set(grid.periodic))
    if missing:
        raise ValueError(f"state axes {missing} are angles of the dynamics; make them periodic in the grid")
    return float(horizon)


def solve_params(problem: PerceivabilityProblem, grid: OracleGrid, horizon: float, settings: SolverSettings) -> dict:
    """Everything that determines a solve's result: the cache key."""
    return {
        "problem": problem.fingerprint(),
        "grid": grid.describe(),
        "horizon": repr(float(horizon)),
        "settings": settings.numerics(),
    }


def _complement(bracket):
    """The two stencil positions (of 0..3) not in ``bracket (..., 2)`` (consecutive positions)."""
    lo = bracket[..., :1]
    # bracket is (0,1), (1,2) or (2,3): the others are (2,3), (0,3), (0,1)
    first = torch.where(lo == 0, 2, 0)
    second = torch.where(lo == 2, 1, 3)
    return torch.cat([first, second], -1)


def _clamp_between(v, a, b):
    return torch.maximum(torch.minimum(v, torch.maximum(a, b)), torch.minimum(a, b))


#: Up to this many distinct information-rate paths, the clarity interpolation is one dense matrix each.
MAX_RATE_GROUPS = 64


class _GroupedClarityInterp:
    """``V(., q+)`` at every clarity node when the rates along the step take few patterns (e.g. a
    sensing region: 0 or C^2/R per sub-step): for each pattern the exact ``q+`` of every clarity node is
    the same, so the interpolation is a dense ``(n_q, n_q)`` matrix; rows (control, state) with the most
    common pattern use it in one matmul, the other patterns' rows are redone on their subset."""

    def __init__(self, grid, gamma, inverse, Q, dt, order, dtype, device):
        qn = torch.linspace(0.0, 1.0, grid.q_points, dtype=torch.float64, device=device)
        counts = torch.bincount(inverse, minlength=len(gamma))
        base = int(counts.argmax())
        self.cubic = order == "cubic"
        self.groups = []
        for s in [base] + [s for s in range(len(gamma)) if s != base]:
            q_next = path_clarity(qn, gamma[s][None, :], Q, dt)  # (n_q,), exact per sub-step
            M = torch.zeros(grid.q_points, grid.q_points, dtype=torch.float64, device=device)
            if self.cubic:
                i, w, br = grid.q_stencil_cubic(q_next)
                M.scatter_add_(1, i, w)
                lo, hi = i.gather(1, br[:, :1])[:, 0], i.gather(1, br[:, 1:])[:, 0]
            else:
                i0, a = grid.q_stencil(q_next)
                M.scatter_add_(1, torch.stack([i0, i0 + 1], 1), torch.stack([1.0 - a, a], 1))
                lo = hi = None
            rows = None if s == base else torch.nonzero(inverse == s).reshape(-1)
            self.groups.append((rows, M.T.to(dtype).contiguous(), lo, hi))

    def _one(self, G, MT, lo, hi):
        V = G @ MT
        if self.cubic:  # V is non-decreasing in q, so the bracket is [value at lo, value at hi]
            a, b = G.index_select(1, lo), G.index_select(1, hi)
            V.clamp_(min=torch.minimum(a, b, out=a), max=b)  # in place: fewer large temporaries
        return V

    def __call__(self, G):
        rows, MT, lo, hi = self.groups[0]
        V = self._one(G, MT, lo, hi)
        for rows, MT, lo, hi in self.groups[1:]:
            if len(rows):
                V.index_copy_(0, rows, self._one(G.index_select(0, rows), MT, lo, hi))
        return V


class _RowClarityInterp:
    """``V(., q+)`` with a stencil per (control, state, clarity node): any information rate field."""

    def __init__(self, grid, gamma_rows, Q, dt, order, dtype, device):
        qn = torch.linspace(0.0, 1.0, grid.q_points, dtype=torch.float64, device=device)
        q_next = path_clarity(qn[None, :], gamma_rows[:, None, :], Q, dt)  # (rows, n_q), exact per sub-step
        self.cubic = order == "cubic"
        if self.cubic:
            i, a, br = grid.q_stencil_cubic(q_next)
            order_idx = torch.cat([br, _complement(br)], -1)  # bracketing nodes first
            i, a = i.gather(-1, order_idx), a.gather(-1, order_idx)
        else:
            i0, a = grid.q_stencil(q_next)
            i, a = torch.stack([i0, i0 + 1], -1), torch.stack([1.0 - a, a], -1)
        self.qi = i.movedim(-1, 0).contiguous()
        self.qa = a.movedim(-1, 0).to(dtype).contiguous()

    def __call__(self, G):
        qi, qa = self.qi, self.qa
        g = [G.gather(1, qi[k]) for k in range(len(qi))]
        V = sum(qa[k] * g[k] for k in range(len(qi)))
        return _clamp_between(V, g[0], g[1]) if self.cubic else V


def _characteristics(problem, grid, dt, order, dtype, device, rate_samples=1, which=None):
    """The sparse foot-interpolation matrix ``A``, the limiter cells and the clarity interpolation, for
    the controls ``which`` (indices into ``problem.controls_at``; default all) held ``dt`` seconds."""
    X = grid.nodes(torch.float64, device)  # (n_x, n)
    U = problem.controls_at(X)  # (n_u, n_x, m), per state with hold controls
    if which is not None:
        U = U[list(which)]
    n_u, n_x = len(U), len(X)
    rows, cols, vals, cells, gammas = [], [], [], [], []
    for k in range(n_u):
        u = U[k]
        foot = grid.project(problem.dynamics.step(X.clone(), u, dt))
        idx, w = grid.stencil(foot, order)
        # drop zero weights: a foot on a node of some axis (a heading-exact turn, a held coordinate)
        # needs 1 of that axis's 4 cubic (6 quintic) weights; |w| <= 1e-12 is rounding residue of such a zero
        keep = (w.abs() > 1e-12).reshape(-1)
        rows.append((torch.arange(n_x, device=device) + k * n_x)[:, None].expand_as(idx).reshape(-1)[keep])
        cols.append(idx.reshape(-1)[keep])
        vals.append(w.reshape(-1)[keep])
        cells.append(grid.cell(foot))
        gammas.append(problem.path_rates(X, u, dt, rate_samples, grid.project))  # (n_x, rate_samples)
    A = torch.sparse_coo_tensor(
        torch.stack([torch.cat(rows), torch.cat(cols)]), torch.cat(vals).to(dtype), (n_u * n_x, n_x),
        check_invariants=False,
    ).coalesce()
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta")
        A = A.to_sparse_csr()
    gamma = torch.cat(gammas)  # (n_u * n_x, rate_samples)
    values, inverse = torch.unique(gamma, dim=0, return_inverse=True)
    q_order = "linear" if order == "linear" else "cubic"  # in q: cubic for every higher order in x
    if len(values) <= MAX_RATE_GROUPS:
        interp = _GroupedClarityInterp(grid, values, inverse, float(problem.Q), dt, q_order, dtype, device)
    else:
        interp = _RowClarityInterp(grid, gamma, float(problem.Q), dt, q_order, dtype, device)
    return A, torch.cat(cells), interp, n_u, float(gamma.max())


def hold_steps(problem: PerceivabilityProblem, grid: OracleGrid, settings: SolverSettings) -> list[int]:
    """Steps of ``settings.dt`` each control of ``problem.control_set()`` is held (``turn_steps`` for a
    control that turns the heading, else 1); ``ValueError`` if a turn would not land on heading nodes."""
    m = settings.turn_steps
    n_u = problem.n_controls()
    if m == 1:
        return [1] * n_u
    dyn = problem.dynamics
    angles = [a for a in dyn.angle_dims if a in grid.periodic]
    if not angles:
        raise ValueError(f"solver setting 'turn_steps'={m} needs dynamics with a heading (an angle axis), "
                         f"which {type(dyn).__name__} does not have; use turn_steps=1")
    X = grid.nodes(torch.float64)
    U = problem.controls_at(X)
    steps = []
    for k in range(n_u):
        turned = []
        for a in angles:
            d = torch.remainder(dyn.step(X.clone(), U[k], settings.dt)[:, a] - X[:, a] + math.pi, 2 * math.pi) - math.pi
            turned.append(d * m / grid.spacing(a))  # heading nodes moved in turn_steps steps
        nodes = torch.stack(turned, -1)
        if float(nodes.abs().max()) <= 1e-9:
            steps.append(1)
            continue
        off = float((nodes - torch.round(nodes)).abs().max())
        if off > 1e-6:
            moved = float(nodes.reshape(-1)[0])
            raise ValueError(f"solver setting 'turn_steps'={m} with dt={settings.dt!r}: control "
                             f"{problem.control_set()[k].tolist()} turns the heading by {moved:.6g} grid nodes, not a "
                             f"whole number; use dt = heading spacing / (turn_steps * turn rate) = "
                             f"{settings.dt / abs(moved):.6g}")
        steps.append(m)
    return steps


def solve(
    problem: PerceivabilityProblem,
    grid: OracleGrid,
    horizon: float,
    settings: SolverSettings | None = None,
    *,
    cache: bool = True,
    cache_dir=None,
    progress: bool | None = None,
) -> ValueFunction:
    """Solve eq. HJB with ``V(T, x, q) = q`` over ``horizon`` seconds; returns the :class:`ValueFunction`.

    With ``cache`` (default) a solve with identical parameters (problem, grid, horizon, numerical
    settings) is loaded from ``cache_dir`` (see :mod:`clarity_gym.oracle.cache`) instead of recomputed,
    and a new solve is stored there (values quantised to 16 bits, see ``ValueFunction.to_payload``; the
    returned solve is the stored one, so fresh and loaded solves agree exactly). Ctrl-C interrupts
    cleanly (nothing is written).
    """
    settings = settings or SolverSettings()
    horizon = _check(problem, grid, horizon)
    if not isinstance(settings, SolverSettings):
        raise ValueError(f"settings must be SolverSettings, got {settings!r}")
    if settings.dt is None:
        raise ValueError("solver setting 'dt' is None: pass a time step (e.g. PerceiveConfig.oracle_dt(grid))")
    steps = hold_steps(problem, grid, settings)  # validates turn_steps before any cache lookup
    params = solve_params(problem, grid, horizon, settings) if cache else None
    if cache:
        payload = _cache.load_cached(params, cache_dir)
        if payload is not None:
            vf = ValueFunction.from_payload(payload, problem, grid)
            vf.info["cached"] = True
            return vf

    with _threads(settings.threads):
        vf = _solve(problem, grid, horizon, settings, steps, progress)
    if cache:  # return what a later load gives (values quantised to VALUE_QUANTUM), so both agree exactly
        payload = vf.to_payload()
        _cache.store(params, payload, cache_dir)
        vf = ValueFunction.from_payload(payload, problem, grid)
    return vf


def _solve(problem, grid, horizon, settings, steps, progress=None):
    device, dtype = settings.torch_device(), _DTYPES[settings.dtype]
    n_steps = max(1, math.ceil(horizon / settings.dt - 1e-9))
    if max(steps) == 1:  # split the horizon evenly: tau_j = j dt
        dt = horizon / n_steps
        taus = [j * dt for j in range(n_steps + 1)]
    else:  # dt exact (turns land on heading nodes); the first step takes the remainder
        dt = float(settings.dt)
        first = horizon - (n_steps - 1) * dt
        taus = [0.0] + [first + (j - 1) * dt for j in range(1, n_steps + 1)]
    every = max(1, int(round(settings.snapshot_dt / dt)))
    t0 = time.perf_counter()
    limited = settings.interpolation != "linear"  # cubic, quintic: clamped to each cell's corner range
    # controls grouped by how many steps they are held: each group has its own characteristics
    groups = []
    for m in sorted(set(steps)):
        which = [k for k, s in enumerate(steps) if s == m]
        A, cells, interp, n_g, g_max = _characteristics(problem, grid, m * dt, settings.interpolation, dtype, device,
                                                        settings.rate_samples, which)
        groups.append({"steps": m, "which": which, "A": A, "cells": cells, "interp": interp, "n": n_g, "gamma_max": g_max})
    gamma_max = max(g["gamma_max"] for g in groups)
    order = torch.tensor([k for g in groups for k in g["which"]])  # stacked row -> control index
    n_u = len(order)
    corners = [c.to(device) for c in grid.cell_corners()] if limited else None
    n_x, n_q = grid.n_states, grid.q_points
    for g in groups:  # buffers reused every step (on large grids fresh ones cost more in page faults than the math)
        g["G"] = torch.empty((g["n"] * n_x, n_q), dtype=dtype, device=device)
        g["bounds"] = torch.empty((2, g["n"] * n_x, n_q), dtype=dtype, device=device) if limited else None
    qn = torch.linspace(0.0, 1.0, n_q, dtype=torch.float64, device=device)
    X = grid.nodes(torch.float64, device)
    U = problem.controls_at(X)
    exact_chunk = max(1, _EXACT_BLOCK // (n_q * settings.rate_samples))

    def exact(g, h):
        """``V(0, ., q+) = q+`` (eq. HJB_bc) after holding the group's controls for the ``h`` seconds to go:
        a path that ends at the horizon needs no interpolation."""
        out = torch.empty(len(g["which"]), n_x, n_q, dtype=dtype, device=device)
        for i, k in enumerate(g["which"]):
            for s in range(0, n_x, exact_chunk):  # in blocks of nodes: bounded float64 temporaries
                rates = problem.path_rates(X[s:s + exact_chunk], U[k, s:s + exact_chunk], h, settings.rate_samples,
                                           grid.project)
                out[i, s:s + exact_chunk] = path_clarity(qn[None, :], rates[:, None, :], float(problem.Q), h)
        return out

    t_pre = time.perf_counter() - t0

    def level(V):
        """``V`` with, for the limiter, the min and max of each cell's corner values (per lower corner)."""
        if not limited:
            return V, None, None
        lo = V.index_select(0, corners[0])
        hi, vc = lo.clone(), torch.empty_like(lo)
        for c in corners[1:]:  # in place: on large grids fresh temporaries cost more in page faults than the math
            torch.index_select(V, 0, c, out=vc)
            torch.minimum(lo, vc, out=lo)
            torch.maximum(hi, vc, out=hi)
        return V, lo, hi

    V0 = torch.linspace(0.0, 1.0, n_q, dtype=dtype, device=device).expand(n_x, n_q).contiguous()  # eq. HJB_bc
    levels = {0: level(V0)}
    keep_levels = max(steps)
    snap_taus, snaps, best = [0.0], [V0.cpu().clone()], [torch.zeros(n_x, n_q, dtype=torch.uint8)]
    show = settings.progress if progress is None else progress
    for k in tqdm(range(1, n_steps + 1), desc="HJB solve", unit="step", disable=not show, leave=False):
        tau = taus[k]
        parts = []
        for g in groups:
            h = g["steps"] * dt
            src = k - g["steps"]
            if tau < h - 1e-9 * dt or (src < 0):  # the control's hold reaches past the horizon
                parts.append(exact(g, tau))
                continue
            Vs, lo, hi = levels[src]
            G = torch.mm(g["A"], Vs, out=g["G"])  # V at every control's foot, every clarity node: (n_g * n_x, n_q)
            if limited:
                b_lo, b_hi = g["bounds"]
                G.clamp_(min=torch.index_select(lo, 0, g["cells"], out=b_lo),
                         max=torch.index_select(hi, 0, g["cells"], out=b_hi))
            parts.append(g["interp"](G).view(g["n"], n_x, n_q))  # in q at the exact q+ (cubic: clamped)
        keep = k % every == 0 or k == n_steps
        if keep:  # the argmax only where a snapshot keeps it (max with indices is ~20x slower than amax)
            V, arg = (parts[0] if len(parts) == 1 else torch.cat(parts)).max(0)
            if len(groups) > 1:
                arg = order[arg]
        else:  # group by group: the same maximum without concatenating
            V = parts[0].amax(0)
            for part in parts[1:]:
                torch.maximum(V, part.amax(0), out=V)
        # never above sensing at the largest rate all the time (exact, eq. closed_form_clarity): the cubic
        # interpolation in q, though clamped to its bracket, can accumulate ~1e-5 over many steps
        torch.minimum(V, clarity_step(qn, gamma_max, float(problem.Q), tau).to(dtype)[None, :], out=V)
        if k < n_steps:  # the last level is no step's source
            levels[k] = level(V)
        levels.pop(k - keep_levels - 1, None)
        if keep:
            snap_taus.append(tau)
            snaps.append(V.cpu().clone())
            best.append(arg.to(torch.uint8 if n_u <= 256 else torch.int16).cpu())
    solve_time = time.perf_counter() - t0
    vf = ValueFunction(
        problem,
        grid,
        horizon,
        dt,
        torch.tensor(snap_taus, dtype=torch.float64),
        torch.stack(snaps),
        torch.stack(best),
        info={
            "solve_time": solve_time,
            "precompute_time": t_pre,
            "n_steps": n_steps,
            "n_controls": n_u,
            "rate_samples": settings.rate_samples,
            "turn_steps": max(steps),
            "interpolation": settings.interpolation,
            "device": str(device),
            "cached": False,
        },
    )
    return vf
