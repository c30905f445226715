"""Statistics over an evaluation's seeds: 95% t confidence intervals, per-policy summaries, paired
differences on the same seeds."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from .headline import SUMMARY_METRICS  # re-exported: the table's default metrics

if TYPE_CHECKING:
    from .harness import EvaluationResult

__all__ = [
    "SUMMARY_METRICS",
    "mean_ci",
    "RELATIVE_CI",
    "paired_differences",
    "ratio_ci",
    "seed_averages",
    "seed_independent_policies",
    "student_t_975",
    "summary_rows",
]


#: Two-sided 95% Student-t quantiles t_{0.975, df} for df = 1..30.
_T975 = (
    12.7062, 4.3027, 3.1824, 2.7764, 2.5706, 2.4469, 2.3646, 2.3060, 2.2622, 2.2281,
    2.2010, 2.1788, 2.1604, 2.1448, 2.1314, 2.1199, 2.1098, 2.1009, 2.0930, 2.0860,
    2.0796, 2.0739, 2.0687, 2.0639, 2.0595, 2.0555, 2.0518, 2.0484, 2.0452, 2.0423,
)  # fmt: skip


def student_t_975(df: int) -> float:
    """``t_{0.975}`` of Student's t with ``df`` degrees of freedom (table to 30, Cornish-Fisher beyond)."""
    if df < 1:
        raise ValueError(f"degrees of freedom must be >= 1, got {df!r}")
    if df <= 30:
        return _T975[df - 1]
    z = 1.959963984540054
    return z + (z**3 + z) / (4 * df) + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * df**2)


def mean_ci(values) -> tuple[float, float]:
    """Mean and half-width of the 95% t confidence interval of the mean (exactly 0 for a single value or
    values that are all equal)."""
    v = np.asarray(values, dtype=np.float64)
    if len(v) and np.all(v == v[0]):
        return float(v[0]), 0.0
    m = float(v.mean())
    if len(v) < 2:
        return m, 0.0
    return m, float(student_t_975(len(v) - 1) * v.std(ddof=1) / math.sqrt(len(v)))


#: How :func:`ratio_ci` (the ``relative_%`` of :func:`paired_differences`) computes its interval.
RELATIVE_CI = "relative = mean / mean(other) - 1, 95% CI by the delta method (carries both means' spread)"


def ratio_ci(values, reference) -> tuple[float, float]:
    """Relative change ``R - 1``, ``R = mean(values) / mean(reference)``, of paired samples (one pair per
    seed) and the half-width of its 95% CI by the delta method:
    ``t_{n-1} sd(values - R reference) / (sqrt(n) |mean(reference)|)``. Unlike dividing the difference's CI
    by a fixed ``mean(reference)``, the reference's own spread widens it. ``nan`` for a zero reference mean;
    half-width 0 for a single pair."""
    a, b = np.asarray(values, dtype=np.float64), np.asarray(reference, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 1 or not len(a):
        raise ValueError(f"ratio_ci needs two equal-length 1-D samples, got shapes {a.shape} and {b.shape}")
    mb = float(b.mean())
    if mb == 0:
        return float("nan"), float("nan")
    r = float(a.mean()) / mb
    if len(a) < 2:
        return r - 1.0, 0.0
    return r - 1.0, float(student_t_975(len(a) - 1) * (a - r * b).std(ddof=1) / (math.sqrt(len(a)) * abs(mb)))


def summary_rows(result: EvaluationResult, metrics=None) -> list[dict]:
    """Per policy: final and time-averaged value (mean, 95% CI half-width over seeds) of each summary
    metric (``metrics``; default the task's headline metrics, ``result.headline``, else ``mean_error``,
    ``mean_deficit`` where recorded), the final return, mean steps, and wall time. An unrecorded metric
    raises ``ValueError`` naming it."""
    if metrics is None:
        names = [m for m in (result.headline or SUMMARY_METRICS) if m in result.metric_names]
    else:
        names = list(metrics)
        bad = [m for m in names if result.runs and m not in result.metric_names]
        if bad:
            raise ValueError(f"metrics {bad} were not recorded; recorded: {result.metric_names}")
    names = [m for m in names if m != "return"]
    out = []
    for spec in result.policies:
        runs = result.runs_of(spec)
        if not runs:
            continue
        row = {"policy": spec, "seeds": len(runs)}
        for m in names:
            a = result.stacked(spec, m)
            row[f"{m}_final"] = mean_ci(a[:, -1])
            row[f"{m}_avg"] = mean_ci(a[:, 1:].mean(1) if a.shape[1] > 1 else a[:, 0])
        row["return"] = mean_ci([r.metrics["return"][-1] for r in runs])
        row["steps"] = float(np.mean([r.steps for r in runs]))
        row["wall_s"] = float(sum(r.wall_time for r in runs))
        out.append(row)
    return out


def seed_averages(result: EvaluationResult, policy: str, metric: str) -> dict[int, float]:
    """Per seed, ``policy``'s time-averaged ``metric`` over its episode (steps 1..n; the reset value
    alone for an episode of no steps)."""
    out = {}
    for r in result.runs_of(policy):
        v = r.metrics[metric]
        out[r.seed] = float(v[1:].mean() if len(v) > 1 else v[0])
    return out


def paired_differences(result: EvaluationResult, policy: str, metric: str = "mean_deficit") -> list[dict]:
    """``policy`` against every other policy on the seeds both ran: per seed the difference of the
    time-averaged ``metric`` (``policy`` minus the other), its mean and 95% t CI half-width over seeds
    (``diff``), and the relative change ``mean / mean(other) - 1`` in percent with its delta-method 95% CI
    (:func:`ratio_ci`, ``relative_%``). Seeds pair the episodes (same start and target map), so the CI is
    far tighter than comparing the two policies' own CIs. An unknown policy or metric raises
    ``ValueError`` naming it."""
    if policy not in result.policies:
        raise ValueError(f"policy {policy!r} is not in this evaluation: {result.policies}")
    if result.runs and metric not in result.metric_names:
        raise ValueError(f"metric {metric!r} was not recorded; recorded: {result.metric_names}")

    mine = seed_averages(result, policy, metric)
    rows = []
    for other in result.policies:
        if other == policy:
            continue
        theirs = seed_averages(result, other, metric)
        seeds = sorted(set(mine) & set(theirs))
        if not seeds:
            continue
        a, b = np.array([mine[s] for s in seeds]), np.array([theirs[s] for s in seeds])
        diff = mean_ci(a - b)
        rel = ratio_ci(a, b)
        rows.append(
            {
                "policy": f"{policy} - {other}",
                "seeds": len(seeds),
                f"{metric}_avg_diff": diff,
                "relative_%": (100 * rel[0], 100 * rel[1]),
                "ci_excludes_0": bool(abs(diff[0]) > diff[1]),
            }
        )
    return rows


def seed_independent_policies(result: EvaluationResult) -> list[str]:
    """Policies (with more than one run) whose runs all recorded exactly the same metrics."""
    out = []
    for spec in result.policies:
        runs = result.runs_of(spec)
        first = runs[0].metrics if runs else {}
        if len(runs) > 1 and all(
            r.metrics.keys() == first.keys() and all(np.array_equal(r.metrics[k], first[k]) for k in first) for r in runs
        ):
            out.append(spec)
    return out

