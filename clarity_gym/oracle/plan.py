"""Open-loop plans from the oracle's value: a beam search over control sequences scored by ``V``.

A plan is an actual trajectory: every candidate is played with the problem's own dynamics and exact
clarity steps along the path (the sensor sampled at ``rate_samples`` points per step, as the env does),
so the clarity a plan reaches at the horizon is achieved by that control sequence, a certified lower
bound on the optimum of that model of the task (and, replayed with a fine sampling of the sensor, on
the continuous-time optimum ``V(t, x, q)`` of eq. HJB), which depends on the grid only through the
ranking of candidates. At each step every kept sequence is extended by every control
of the fixed grid, scored by ``V(t + h, x+, q+)`` interpolated from the nodes (by ``q+`` itself at the
horizon), near-duplicates (states within 1/8 of a grid spacing and clarities within 1e-4) are merged, and
the ``beam`` best are kept. ``beam = 1`` is the greedy one-step closed loop; a wide beam keeps the
alternatives that the interpolated value ranks slightly low (e.g. riding just inside a sensing region's
edge, where ``V`` interpolated from nodes cannot tell inside from outside).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from .._progress import bars_shown, progress_bar
from .problem import path_clarity

__all__ = ["Plan", "beam_plan", "play"]


@dataclass(frozen=True)
class Plan:
    """An open-loop plan from ``(t, x, q)``: ``controls (N, m)`` held ``step`` seconds each (the last one
    up to the horizon), the states ``(N + 1, n)``, clarities ``(N + 1,)`` and times ``(N + 1,)`` along it.
    ``q_final`` is the clarity reached at the horizon; ``value`` is ``V(t, x, q)`` from the nodes."""

    controls: np.ndarray
    states: np.ndarray
    clarity: np.ndarray
    times: np.ndarray
    step: float
    beam: int
    value: float

    @property
    def q_final(self) -> float:
        return float(self.clarity[-1])


def play(problem, project, X, U, Qs, T, h, horizon, samples):
    """Hold controls ``U (B, m)`` for ``h`` seconds from states ``X (B, n)``, clarities ``Qs (B,)`` at
    times ``T (B,)`` (never past ``horizon``), with the problem's dynamics and exact clarity steps over
    ``samples`` rate sub-steps; returns the new ``(X, Qs, T)`` (float64 tensors, inputs untouched)."""
    hh = torch.minimum(torch.full_like(T, float(h)), (horizon - T).clamp(min=0.0))
    X, Qs = X.clone(), Qs.clone()
    live = hh > 0
    if bool(live.any()):
        rates = problem.path_rates(X[live], U[live], hh[live], samples, project)
        Qs[live] = path_clarity(Qs[live], rates, float(problem.Q), hh[live])
        X[live] = project(problem.dynamics.step(X[live], U[live], hh[live, None]))
    return X, Qs, T + hh


def _check_plan_args(beam, step):
    if isinstance(beam, bool) or not isinstance(beam, (int, np.integer)) or beam < 1:
        raise ValueError(f"beam must be a positive integer, got {beam!r}")
    if isinstance(step, bool) or not isinstance(step, (int, float)) or not (math.isfinite(step) and step > 0):
        raise ValueError(f"plan step must be a positive number of seconds, got {step!r}")


def beam_plan(vf, t, x, q, step: float, beam: int = 1000, rate_samples: int | None = None, progress: bool = False) -> Plan:
    """Beam search for the control sequence from ``(t, x, q)`` to the horizon (see the module).

    ``x (n,)``, ``q`` and ``t`` scalars; ``step``: seconds each control is held (e.g. the env's ``dt``, so
    the plan replays exactly in the env); ``rate_samples``: sub-steps of the sensing along each step
    (default: the solver's). Controls: ``problem.control_set()`` (the grid, without hold controls).
    """
    _check_plan_args(beam, step)
    beam = int(beam)
    problem, grid = vf.problem, vf.grid
    project = grid.project
    samples = int(rate_samples if rate_samples is not None else vf.info.get("rate_samples", 1))
    x0 = project(torch.as_tensor(np.asarray(x, dtype=np.float64)).reshape(1, -1))
    q0 = float(q)
    t0 = float(t)
    horizon = vf.horizon
    U = torch.as_tensor(problem.control_set(), dtype=torch.float64)  # (n_u, m)
    n_u = len(U)
    n_steps = max(0, math.ceil((horizon - t0) / step - 1e-9))
    res = torch.tensor([grid.spacing(i) / 8.0 for i in range(grid.ndim)] + [1e-4], dtype=torch.float64)

    X, Qs, T = x0, torch.tensor([q0], dtype=torch.float64), torch.tensor([t0], dtype=torch.float64)
    hist = torch.zeros(1, 0, dtype=torch.long)  # control indices so far, per kept sequence
    for k in progress_bar(range(n_steps), desc="beam plan", unit="step", disable=not bars_shown(progress), leave=False):
        B = len(X)
        Xc, Qc, Tc = X.repeat_interleave(n_u, 0), Qs.repeat_interleave(n_u), T.repeat_interleave(n_u)
        Uc = U.repeat(B, 1)
        Xc, Qc, Tc = play(problem, project, Xc, Uc, Qc, Tc, step, horizon, samples)
        last = k == n_steps - 1
        score = Qc if last else vf.evaluate(Tc, Xc, Qc)
        score = score + 1e-6 * Qc  # ties: prefer the clarity already in hand
        order = torch.argsort(score, descending=True)
        key = torch.round(torch.cat([Xc, Qc[:, None]], 1) / res).to(torch.int64)[order]
        _, inv = torch.unique(key, dim=0, return_inverse=True)
        first = torch.full((int(inv.max()) + 1,), len(order), dtype=torch.long).scatter_reduce(
            0, inv, torch.arange(len(order)), reduce="amin")  # best-scored row of each near-duplicate class
        keep = order[torch.sort(first).values[:beam]]
        X, Qs, T = Xc[keep], Qc[keep], Tc[keep]
        hist = torch.cat([hist.repeat_interleave(n_u, 0)[keep], torch.arange(n_u).repeat(B)[keep, None]], 1)
    best = int(torch.argmax(Qs)) if n_steps else 0
    seq = hist[best]
    # replay the winner to record its path (the same arithmetic as the search)
    Xs, Qv, Tv = [x0], [torch.tensor([q0], dtype=torch.float64)], [torch.tensor([t0], dtype=torch.float64)]
    for j in range(len(seq)):
        xn, qn, tn = play(problem, project, Xs[-1], U[seq[j]][None], Qv[-1], Tv[-1], step, horizon, samples)
        Xs.append(xn)
        Qv.append(qn)
        Tv.append(tn)
    value = float(vf.evaluate(torch.tensor([t0], dtype=torch.float64), x0, torch.tensor([q0], dtype=torch.float64))[0])
    return Plan(
        controls=U[seq].numpy().reshape(len(seq), -1),
        states=torch.cat(Xs).numpy(),
        clarity=torch.cat(Qv).numpy(),
        times=torch.cat(Tv).numpy(),
        step=float(step),
        beam=beam,
        value=value,
    )
