"""Reports of an evaluation: a fixed-width table, a long-format CSV, a PNG of a metric over time."""

from __future__ import annotations

import csv
import io
import math
import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .._signals import held_signals
from .stats import SUMMARY_METRICS, student_t_975

if TYPE_CHECKING:
    from .harness import EvaluationResult

__all__ = ["CsvWriter", "default_metric", "format_table", "plot_metric", "write_csv"]


def default_metric(result: EvaluationResult, metrics=None) -> str:
    """The metric a plot shows unless told: the first of ``metrics`` (what the table summarises), else the
    task's first headline metric (``result.headline``; else ``mean_error``, ``mean_deficit``) recorded, else
    ``return``."""
    if metrics:
        return metrics[0]
    return next((m for m in (result.headline or SUMMARY_METRICS) if m in result.metric_names), "return")


def _cell(v, flat: bool = False) -> str:
    if isinstance(v, tuple):
        return f"{v[0]:+.4f}" if flat else f"{v[0]:+.4f} ± {v[1]:.4f}"
    return f"{v:.2f}" if isinstance(v, float) else str(v)


def _no_spread(v, seeds) -> bool:
    """Whether ``v`` is a (mean, half-width) cell over two or more seeds that all gave the same value."""
    return isinstance(v, tuple) and isinstance(seeds, int) and seeds > 1 and v[1] == 0


def format_table(rows: list[dict]) -> str:
    """A fixed-width text table of :func:`summary_rows` (or :func:`paired_differences`); ``a ± b`` is the
    mean and 95% CI half-width over the seeds. A value that every seed gave alike has no CI: it reads
    ``a (all equal)``, and a row where that holds for every value reads ``N identical runs`` in its ``seeds``
    column and shows the values alone."""
    if not rows:
        return "(no finished runs)"
    cols = [c for c in rows[0] if c != "policy"]
    table = [["policy", *cols]]
    for r in rows:
        seeds = r.get("seeds")
        cis = [c for c in cols if isinstance(r[c], tuple)]
        same = bool(cis) and all(_no_spread(r[c], seeds) for c in cis)
        cells = []
        for c in cols:
            if same and c == "seeds":
                cells.append(f"{seeds} identical runs")
            elif same:
                cells.append(_cell(r[c], flat=True))
            elif _no_spread(r[c], seeds):
                cells.append(f"{_cell(r[c], flat=True)} (all equal)")
            else:
                cells.append(_cell(r[c]))
        table.append([r["policy"], *cells])
    widths = [max(len(line[i]) for line in table) for i in range(len(cols) + 1)]
    lines = [
        "  ".join(s.ljust(w) if i == 0 else s.rjust(w) for i, (s, w) in enumerate(zip(line, widths))) for line in table
    ]
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)


class CsvWriter:
    """Long-format CSV written run by run: one row per (policy, seed, step) with every recorded metric.

    The file is created at the first :meth:`add` (header: that run's metrics); each run is written whole
    in one write (Ctrl-C and SIGTERM held meanwhile, :func:`~clarity_gym._signals.held_signals`) and
    flushed, so whatever stops an evaluation leaves the finished runs in it and no part of another. Use as
    a context manager or :meth:`close`.
    """

    def __init__(self, path: Path):
        self.path = Path(path)
        self.runs = 0
        self._file = self._names = None

    def add(self, record) -> None:
        header = self._file is None
        names = list(record.metrics) if header else self._names
        buf = io.StringIO()
        writer = csv.writer(buf)
        if header:
            writer.writerow(["policy", "seed", "step", *names])
        n = len(next(iter(record.metrics.values())))
        cols = [record.metrics.get(m) for m in names]
        for i in range(n):
            writer.writerow([record.policy, record.seed, i, *("" if c is None else repr(float(c[i])) for c in cols)])
        with held_signals():
            if header:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self._file, self._names = self.path.open("w", newline=""), names
            self._file.write(buf.getvalue())
            self._file.flush()
            self.runs += 1

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def write_csv(result: EvaluationResult, path: Path) -> Path:
    """The :class:`CsvWriter` file of every run of ``result``, in their order; written next to ``path``
    and moved over it, so an existing file is replaced whole or not at all."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    with CsvWriter(tmp) as w:
        for r in result.runs:
            w.add(r)
    os.replace(tmp, path)
    return path


def plot_metric(result: EvaluationResult, path: Path, metric: str | None = None) -> Path:
    """PNG of ``metric`` (default :func:`default_metric`: the task's first headline metric) against time:
    mean over seeds with a 95% CI band, one line per policy."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = result.metric_names
    metric = metric or default_metric(result)
    if metric not in names:
        raise ValueError(f"metric {metric!r} was not recorded; recorded: {names}")
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    for spec in result.policies:
        if not result.runs_of(spec):
            continue
        a = result.stacked(spec, metric)
        x = result.stacked(spec, "t")[0] if "t" in names else np.arange(a.shape[1])
        m = a.mean(0)
        half = student_t_975(len(a) - 1) * a.std(0, ddof=1) / math.sqrt(len(a)) if len(a) > 1 else 0 * m
        ax.plot(x, m, label=spec)
        ax.fill_between(x, m - half, m + half, alpha=0.25)
    if metric == "mean_error":
        ax.axhline(0.0, color="k", lw=0.8, ls="--")
    ax.set_xlabel("t [s]" if "t" in names else "step")
    ax.set_ylabel({"mean_error": "mean(q - q_T)"}.get(metric, metric))
    ax.set_title(f"{result.env_id}: {len(result.seeds)} seeds, mean and 95% CI")
    ax.legend()
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
