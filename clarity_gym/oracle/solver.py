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
``(n_x, n_q)``), the limiter of the cubic (or quintic) interpolant (the scheme of :mod:`.interpolation`),
an interpolation in ``q`` at the precomputed ``q+`` (cubic, clamped likewise), a max over controls and a
clamp to the exact sensing-everywhere bound (the closed-form clarity at the largest rate).
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from dataclasses import asdict, dataclass

import torch

from .._progress import bars_shown, progress_bar
from ..clarity import clarity_step
from ..dynamics import wrap_angle
from . import cache as _cache
from .grid import OracleGrid
from .interpolation import (
    INTERPOLATIONS,
    bracket_first,
    cell_range,
    clamp_between,
    clamp_rising_,
    clarity_stencil,
    is_limited,
)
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
            if key == "dt" and v is None:  # "the caller picks": e.g. clarity_gym.oracle.tasks.oracle_settings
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

    def torch_dtype(self) -> torch.dtype:
        return _DTYPES[self.dtype]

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


#: Up to this many distinct information-rate paths, the clarity interpolation is one dense matrix each.
MAX_RATE_GROUPS = 64


class _GroupedClarityInterp:
    """``V(., q+)`` at every clarity node when the rates along the step take few patterns (e.g. a
    sensing region: 0 or C^2/R per sub-step): for each pattern the exact ``q+`` of every clarity node is
    the same, so the interpolation is a dense ``(n_q, n_q)`` matrix; rows (control, state) with the most
    common pattern use it in one matmul, the other patterns' rows are redone on their subset."""

    def __init__(self, grid, gamma, inverse, Q, h, settings):
        device = settings.torch_device()
        qn = torch.linspace(0.0, 1.0, grid.q_points, dtype=torch.float64, device=device)
        counts = torch.bincount(inverse, minlength=len(gamma))
        base = int(counts.argmax())
        self.groups = []
        for s in [base] + [s for s in range(len(gamma)) if s != base]:
            q_next = path_clarity(qn, gamma[s][None, :], Q, h)  # (n_q,), exact per sub-step
            i, w, br = clarity_stencil(grid, q_next, settings.interpolation)
            M = torch.zeros(grid.q_points, grid.q_points, dtype=torch.float64, device=device)
            M.scatter_add_(1, i, w)
            lo, hi = (None, None) if br is None else (i.gather(1, br[:, :1])[:, 0], i.gather(1, br[:, 1:])[:, 0])
            rows = None if s == base else torch.nonzero(inverse == s).reshape(-1)
            self.groups.append((rows, M.T.to(settings.torch_dtype()).contiguous(), lo, hi))

    @staticmethod
    def _one(G, MT, lo, hi):
        V = G @ MT
        if lo is not None:  # V is non-decreasing in q: the bracket is [value at lo, value at hi]
            clamp_rising_(V, G.index_select(1, lo), G.index_select(1, hi))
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

    def __init__(self, grid, gamma_rows, Q, h, settings):
        qn = torch.linspace(0.0, 1.0, grid.q_points, dtype=torch.float64, device=settings.torch_device())
        q_next = path_clarity(qn[None, :], gamma_rows[:, None, :], Q, h)  # (rows, n_q), exact per sub-step
        i, a, br = clarity_stencil(grid, q_next, settings.interpolation)
        self.limited = br is not None
        if self.limited:
            i, a = bracket_first(i, a, br)
        self.qi = i.movedim(-1, 0).contiguous()
        self.qa = a.movedim(-1, 0).to(settings.torch_dtype()).contiguous()

    def __call__(self, G):
        qi, qa = self.qi, self.qa
        g = [G.gather(1, qi[k]) for k in range(len(qi))]
        V = sum(qa[k] * g[k] for k in range(len(qi)))
        return clamp_between(V, g[0], g[1]) if self.limited else V


@dataclass
class _Group:
    """The controls ``which`` (indices into ``problem.controls_at``), each held ``steps`` steps, with the
    characteristics of such a hold: the sparse foot-interpolation matrix ``A`` (``(n * n_x, n_x)``), the
    limiter's cell of every foot, the clarity interpolation at the exact ``q+`` and the largest
    information rate on the way; ``G``, ``bounds``: buffers reused every step (on large grids fresh ones
    cost more in page faults than the math)."""

    steps: int
    which: list
    A: torch.Tensor
    cells: torch.Tensor
    interp: object
    gamma_max: float
    G: torch.Tensor
    bounds: torch.Tensor | None

    @property
    def n(self) -> int:
        return len(self.which)


def _characteristics(problem, grid, h, settings, which):
    """``A``, the limiter cells, the clarity interpolation and the largest rate for the controls
    ``which`` held ``h`` seconds (the fields of :class:`_Group`)."""
    device, dtype = settings.torch_device(), settings.torch_dtype()
    X = grid.nodes(torch.float64, device)  # (n_x, n)
    U = problem.controls_at(X)[list(which)]  # (n_u, n_x, m), per state with hold controls
    n_u, n_x = len(U), len(X)
    rows, cols, vals, cells, gammas = [], [], [], [], []
    for k in range(n_u):
        u = U[k]
        foot = grid.project(problem.dynamics.step(X.clone(), u, h))
        idx, w = grid.stencil(foot, settings.interpolation)
        # drop zero weights: a foot on a node of some axis (a heading-exact turn, a held coordinate)
        # needs 1 of that axis's 4 cubic (6 quintic) weights; |w| <= 1e-12 is rounding residue of such a zero
        keep = (w.abs() > 1e-12).reshape(-1)
        rows.append((torch.arange(n_x, device=device) + k * n_x)[:, None].expand_as(idx).reshape(-1)[keep])
        cols.append(idx.reshape(-1)[keep])
        vals.append(w.reshape(-1)[keep])
        cells.append(grid.cell(foot))
        gammas.append(problem.path_rates(X, u, h, settings.rate_samples, grid.project))  # (n_x, rate_samples)
    A = torch.sparse_coo_tensor(
        torch.stack([torch.cat(rows), torch.cat(cols)]), torch.cat(vals).to(dtype), (n_u * n_x, n_x),
        check_invariants=False,
    ).coalesce()
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta")
        A = A.to_sparse_csr()
    gamma = torch.cat(gammas)  # (n_u * n_x, rate_samples)
    values, inverse = torch.unique(gamma, dim=0, return_inverse=True)
    if len(values) <= MAX_RATE_GROUPS:
        interp = _GroupedClarityInterp(grid, values, inverse, float(problem.Q), h, settings)
    else:
        interp = _RowClarityInterp(grid, gamma, float(problem.Q), h, settings)
    return A, torch.cat(cells), interp, float(gamma.max())


def _control_groups(problem, grid, steps, dt, settings) -> list[_Group]:
    """The controls grouped by how many steps of ``dt`` they are held (``steps``, from :func:`hold_steps`),
    each group with its characteristics and step buffers."""
    device, dtype = settings.torch_device(), settings.torch_dtype()
    n_x, n_q = grid.n_states, grid.q_points
    groups = []
    for m in sorted(set(steps)):
        which = [k for k, s in enumerate(steps) if s == m]
        A, cells, interp, g_max = _characteristics(problem, grid, m * dt, settings, which)
        n = len(which)
        G = torch.empty((n * n_x, n_q), dtype=dtype, device=device)
        bounds = torch.empty((2, n * n_x, n_q), dtype=dtype, device=device) if is_limited(settings.interpolation) else None
        groups.append(_Group(m, which, A, cells, interp, g_max, G, bounds))
    return groups


def _time_grid(horizon, settings, steps):
    """``(dt, n_steps, taus)``: the step and the times to go ``tau_j`` of the solve. With every control
    held one step the horizon is split evenly (``tau_j = j dt``); else ``dt`` is exact (turns land on
    heading nodes) and the first step takes the remainder."""
    n_steps = max(1, math.ceil(horizon / settings.dt - 1e-9))
    if max(steps) == 1:
        dt = horizon / n_steps
        return dt, n_steps, [j * dt for j in range(n_steps + 1)]
    dt = float(settings.dt)
    first = horizon - (n_steps - 1) * dt
    return dt, n_steps, [0.0] + [first + (j - 1) * dt for j in range(1, n_steps + 1)]


class _LastHold:
    """``V(0, ., q+) = q+`` (eq. HJB_bc) after holding a group's controls for the ``h`` seconds still to
    go: a hold that reaches the horizon is scored exactly, with no interpolation."""

    def __init__(self, problem, grid, settings):
        self.problem, self.grid, self.settings = problem, grid, settings
        device = settings.torch_device()
        self.qn = torch.linspace(0.0, 1.0, grid.q_points, dtype=torch.float64, device=device)
        self.X = grid.nodes(torch.float64, device)
        self.U = problem.controls_at(self.X)
        self.chunk = max(1, _EXACT_BLOCK // (grid.q_points * settings.rate_samples))

    def __call__(self, group: _Group, h: float) -> torch.Tensor:
        problem, grid, settings, X, U, c = self.problem, self.grid, self.settings, self.X, self.U, self.chunk
        n_x = grid.n_states
        out = torch.empty(group.n, n_x, grid.q_points, dtype=settings.torch_dtype(), device=settings.torch_device())
        for i, k in enumerate(group.which):
            for s in range(0, n_x, c):  # in blocks of nodes: bounded float64 temporaries
                rates = problem.path_rates(X[s:s + c], U[k, s:s + c], h, settings.rate_samples, grid.project)
                out[i, s:s + c] = path_clarity(self.qn[None, :], rates[:, None, :], float(problem.Q), h)
        return out


def _level(V, corners):
    """A source level of the step: ``V`` and, for the limited schemes (``corners`` given), the range of
    each cell's corner values (:func:`~clarity_gym.oracle.interpolation.cell_range`)."""
    return (V, None, None) if corners is None else (V, *cell_range(V, corners))


def _backward_step(groups, levels, k, tau, dt, last_hold, n_x, n_q):
    """Every control's ``V(tau_{k - steps}, X, q+)`` (the max's candidates of eq. HJB's DP step), one
    ``(n, n_x, n_q)`` part per group: at the feet by ``A`` and the limiter, then in ``q`` at the exact ``q+``."""
    parts = []
    for g in groups:
        src = k - g.steps
        if tau < g.steps * dt - 1e-9 * dt or src < 0:  # the control's hold reaches past the horizon
            parts.append(last_hold(g, tau))
            continue
        Vs, lo, hi = levels[src]
        G = torch.mm(g.A, Vs, out=g.G)  # V at every control's foot, every clarity node: (n * n_x, n_q)
        if lo is not None:
            b_lo, b_hi = g.bounds
            G.clamp_(min=torch.index_select(lo, 0, g.cells, out=b_lo), max=torch.index_select(hi, 0, g.cells, out=b_hi))
        parts.append(g.interp(G).view(g.n, n_x, n_q))
    return parts


def _max_over_controls(parts, order, argmax: bool):
    """The max over the controls' parts and, with ``argmax``, the control index (``order``: stacked row ->
    control index) attaining it (max with indices is ~20x slower than amax: only where it is kept)."""
    if argmax:
        V, arg = (parts[0] if len(parts) == 1 else torch.cat(parts)).max(0)
        return V, (order[arg] if len(parts) > 1 else arg)
    V = parts[0].amax(0)
    for part in parts[1:]:  # group by group: the same maximum without concatenating
        torch.maximum(V, part.amax(0), out=V)
    return V, None


class _Snapshots:
    """The kept ``V`` (every ``every`` steps and the last) with the argmax controls of their steps."""

    def __init__(self, V0, every, n_steps, n_u):
        self.every, self.n_steps = every, n_steps
        self.index_dtype = torch.uint8 if n_u <= 256 else torch.int16
        self.taus, self.values = [0.0], [V0.cpu().clone()]
        self.best = [torch.zeros(V0.shape, dtype=torch.uint8)]

    def due(self, k: int) -> bool:
        return k % self.every == 0 or k == self.n_steps

    def keep(self, tau, V, arg):
        self.taus.append(tau)
        self.values.append(V.cpu().clone())
        self.best.append(arg.to(self.index_dtype).cpu())

    def tensors(self):
        """``(times_to_go, values, best_controls)``."""
        return torch.tensor(self.taus, dtype=torch.float64), torch.stack(self.values), torch.stack(self.best)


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
            d = wrap_angle(dyn.step(X.clone(), U[k], settings.dt)[:, a] - X[:, a])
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
        raise ValueError("solver setting 'dt' is None: pass a time step (e.g. clarity_gym.oracle.tasks.oracle_dt(config, grid))")
    steps = hold_steps(problem, grid, settings)  # validates turn_steps before any cache lookup
    params = solve_params(problem, grid, horizon, settings) if cache else None
    if cache:
        payload = _cache.load_cached(params, cache_dir, required=PAYLOAD_KEYS)
        if payload is not None:
            try:
                vf = ValueFunction.from_payload(payload, problem, grid)
            except (KeyError, ValueError, TypeError, RuntimeError, IndexError) as e:
                _cache.warn(f"the stored solve does not fit this grid ({type(e).__name__}: {e}); solving again")
            else:
                vf.info["cached"] = True
                return vf

    if progress is not None:
        settings = dataclasses.replace(settings, progress=progress)
    with _threads(settings.threads):
        vf = _solve(problem, grid, horizon, settings, steps)
    if cache:  # return what a later load gives (values quantised to VALUE_QUANTUM), so both agree exactly
        payload = vf.to_payload()
        _cache.store(params, payload, cache_dir)
        vf = ValueFunction.from_payload(payload, problem, grid)
    return vf


#: What a cached solve must hold to be loaded.
PAYLOAD_KEYS = ("horizon", "dt", "times_to_go", "values", "best_controls")


def _solve(problem, grid, horizon, settings, steps) -> ValueFunction:
    """Eq. HJB's DP from ``V(tau = 0) = q`` back to ``tau = horizon``, each control held ``steps`` steps."""
    device, dtype = settings.torch_device(), settings.torch_dtype()
    dt, n_steps, taus = _time_grid(horizon, settings, steps)
    t0 = time.perf_counter()
    groups = _control_groups(problem, grid, steps, dt, settings)
    gamma_max = max(g.gamma_max for g in groups)
    order = torch.tensor([k for g in groups for k in g.which])  # stacked row -> control index
    corners = [c.to(device) for c in grid.cell_corners()] if is_limited(settings.interpolation) else None
    last_hold = _LastHold(problem, grid, settings)
    t_pre = time.perf_counter() - t0

    n_x, n_q = grid.n_states, grid.q_points
    qn = torch.linspace(0.0, 1.0, n_q, dtype=torch.float64, device=device)
    V0 = torch.linspace(0.0, 1.0, n_q, dtype=dtype, device=device).expand(n_x, n_q).contiguous()  # eq. HJB_bc
    levels = {0: _level(V0, corners)}
    snaps = _Snapshots(V0, max(1, int(round(settings.snapshot_dt / dt))), n_steps, len(order))
    for k in progress_bar(range(1, n_steps + 1), desc="HJB solve", unit="step", disable=not bars_shown(settings.progress), leave=False):
        tau = taus[k]
        parts = _backward_step(groups, levels, k, tau, dt, last_hold, n_x, n_q)
        keep = snaps.due(k)
        V, arg = _max_over_controls(parts, order, keep)
        # never above sensing at the largest rate all the time (exact, eq. closed_form_clarity): the cubic
        # interpolation in q, though clamped to its bracket, can accumulate ~1e-5 over many steps
        torch.minimum(V, clarity_step(qn, gamma_max, float(problem.Q), tau).to(dtype)[None, :], out=V)
        if k < n_steps:  # the last level is no step's source
            levels[k] = _level(V, corners)
        levels.pop(k - max(steps) - 1, None)
        if keep:
            snaps.keep(tau, V, arg)
    solve_time = time.perf_counter() - t0
    times_to_go, values, best = snaps.tensors()
    info = {
        "solve_time": solve_time,
        "precompute_time": t_pre,
        "n_steps": n_steps,
        "n_controls": len(order),
        "rate_samples": settings.rate_samples,
        "turn_steps": max(steps),
        "interpolation": settings.interpolation,
        "device": str(device),
        "cached": False,
    }
    return ValueFunction(problem, grid, horizon, dt, times_to_go, values, best, info=info)
