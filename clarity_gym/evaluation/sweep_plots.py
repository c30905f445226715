"""A sweep's plots: a metric over each swept key (one line per policy) and over two keys (a heat map)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .stats import mean_ci
from .sweep_table import SweepTable, rows_of

if TYPE_CHECKING:
    from .sweep_spec import Cell

__all__ = ["plot_sweep"]


def _label(v) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def _numeric(vals) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals)


def plot_sweep(cells: list[Cell], table: SweepTable, metric: str, keys: list[str], heatmap: list[str] | None,
               out: Path) -> list[Path]:
    """PNGs: ``metric`` over each swept key (mean and 95% CI over the rows with that value, one line per
    policy; a policy option's lines are the policy names), and over the two ``heatmap`` keys (one panel per
    policy; a scatter when a key has many values). Returns the paths written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pairs = [(c, r) for c, r in rows_of(cells, table) if r.get(metric) is not None]
    if not pairs:
        return []
    out = Path(out)
    paths = []
    ylabel = {"mean_error_avg": "time-averaged mean(q - q_T)"}.get(metric, metric)
    for key in keys:
        line = "policy_name" if key.startswith("policy.") else "policy"
        if key == "policy":
            line = None
        groups: dict[Any, dict[Any, list[float]]] = {}
        for c, r in pairs:
            if key not in c.values:
                continue
            g = (c.spec.partition(":")[0] if line == "policy_name" else c.spec) if line else metric
            groups.setdefault(g, {}).setdefault(c.values[key], []).append(float(r[metric]))
        values = list(dict.fromkeys(v for c, _ in pairs if key in c.values for v in [c.values[key]]))
        numeric = _numeric(values)
        if numeric:
            values = sorted(values)
        pos = {v: (v if numeric else i) for i, v in enumerate(values)}
        fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
        for g, by in groups.items():
            xs = [v for v in values if v in by]
            m = [mean_ci(by[v]) for v in xs]
            ax.errorbar([pos[v] for v in xs], [a for a, _ in m], yerr=[b for _, b in m], marker="o", capsize=3,
                        label=str(g))
        if not numeric:
            ax.set_xticks(range(len(values)), [_label(v) for v in values], rotation=20 if len(values) > 3 else 0)
        elif len(values) <= 12:
            ax.set_xticks(values, [_label(v) for v in values])
        ax.set_xlabel(key)
        ax.set_ylabel(ylabel)
        ax.set_title("mean and 95% CI over seeds and the other keys", fontsize=9)
        if line:
            ax.legend(fontsize=8)
        fig.tight_layout()
        path = out / f"{metric}_by_{key}.png"
        fig.savefig(path)
        plt.close(fig)
        paths.append(path)
    if heatmap and len(heatmap) == 2:
        paths.append(_heatmap(plt, pairs, metric, ylabel, heatmap, out))
    return paths


def _heatmap(plt, pairs, metric, ylabel, keys, out: Path) -> Path:
    kx, ky = keys
    policies = list(dict.fromkeys(c.spec for c, _ in pairs if not (kx == "policy" or ky == "policy")))
    panels = policies or [None]
    cells: dict[Any, dict[tuple, list[float]]] = {}
    for c, r in pairs:
        if kx in c.values and ky in c.values:
            p = None if panels == [None] else c.spec
            cells.setdefault(p, {}).setdefault((c.values[kx], c.values[ky]), []).append(float(r[metric]))
    xs = list(dict.fromkeys(x for by in cells.values() for x, _ in by))
    ys = list(dict.fromkeys(y for by in cells.values() for _, y in by))
    xs, ys = (sorted(v) if _numeric(v) else v for v in (xs, ys))
    means = {p: {k: float(np.mean(v)) for k, v in by.items()} for p, by in cells.items()}
    lo = min(v for by in means.values() for v in by.values())
    hi = max(v for by in means.values() for v in by.values())
    fig, axes = plt.subplots(1, len(panels), figsize=(3.6 * len(panels) + 1.2, 3.6), dpi=120, squeeze=False,
                             layout="constrained")
    for ax, p in zip(axes[0], panels):
        by = means.get(p, {})
        if len(xs) <= 12 and len(ys) <= 12:
            grid = np.full((len(ys), len(xs)), np.nan)
            for (x, y), v in by.items():
                grid[ys.index(y), xs.index(x)] = v
            im = ax.imshow(grid, origin="lower", aspect="auto", vmin=lo, vmax=hi, cmap="viridis")
            for (i, j), v in np.ndenumerate(grid):
                if np.isfinite(v):
                    ax.text(j, i, f"{v:.3g}", ha="center", va="center", fontsize=7, color="w")
            ax.set_xticks(range(len(xs)), [_label(v) for v in xs])
            ax.set_yticks(range(len(ys)), [_label(v) for v in ys])
        else:
            pts = list(by.items())
            im = ax.scatter([x for (x, _), _ in pts], [y for (_, y), _ in pts], c=[v for _, v in pts], vmin=lo,
                            vmax=hi, cmap="viridis")
        ax.set_xlabel(kx)
        ax.set_ylabel(ky)
        ax.set_title(p or "", fontsize=8)
    fig.colorbar(im, ax=axes[0].tolist(), label=f"{ylabel} (mean over seeds)")
    path = out / f"{metric}_heatmap_{kx}_{ky}.png"
    fig.savefig(path)
    plt.close(fig)
    return path
