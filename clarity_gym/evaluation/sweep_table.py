"""A sweep's table: one row per (cell, seed) of episode summaries, kept in a CSV that a re-run resumes
(:class:`SweepTable`), its Parquet copy, and per-cell means with 95% CIs (:func:`summarise`)."""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path
from typing import TYPE_CHECKING, Iterable

from .._signals import held_signals
from .stats import SUMMARY_METRICS, mean_ci

if TYPE_CHECKING:
    from .sweep_spec import Cell

__all__ = ["SweepTable", "default_metric", "episode_summary", "record_row", "rows_of", "summarise", "summary_columns",
           "write_parquet"]


def episode_summary(record) -> dict:
    """One episode's (:class:`~.chunks.RunRecord`) columns: ``<key>_final`` and ``<key>_avg`` (time
    average over steps 1..n) of each recorded metric but the time ``t``, ``return``, ``steps``."""
    row = {}
    for m, v in record.metrics.items():
        if m == "t":
            continue
        if m == "return":
            row["return"] = float(v[-1])
            continue
        row[f"{m}_final"] = float(v[-1])
        row[f"{m}_avg"] = float(v[1:].mean() if len(v) > 1 else v[0])
    row["steps"] = record.steps
    return row


def summary_columns(env_id: str, env_kwargs: dict, seed: int = 0) -> list[str]:
    """The columns of :func:`episode_summary` that ``env_id`` records (from its ``info`` at reset)."""
    import gymnasium as gym

    from .runner import scalar_entries

    env = gym.make(env_id, **env_kwargs)
    try:
        info = scalar_entries(env.reset(seed=seed)[1])
    finally:
        env.close()
    return [f"{k}_{s}" for k in info if k != "t" for s in ("final", "avg")] + ["return", "steps"]


def record_row(cell: Cell, record, env_id: str) -> dict:
    """The table row of one finished episode (:class:`~.chunks.RunRecord`) of ``cell``."""
    summary = episode_summary(record)
    return {"cell": cell.key, "env_id": env_id, **cell.values, "policy_name": cell.spec.partition(":")[0],
            "seed": record.seed, "steps": summary.pop("steps"), "terminated": bool(record.terminated),
            "wall_s": record.wall_time, **summary}


def _cell_text(v) -> str:
    if isinstance(v, float):
        return repr(v)
    return "" if v is None else str(v)


def _from_text(v: str):
    if v == "":
        return None
    for cast in (int, float):
        try:
            return cast(v)
        except ValueError:
            pass
    return {"True": True, "False": False}.get(v, v)


#: Columns read back as text whatever they look like (a cell key may be all digits).
_TEXT = frozenset({"cell", "env_id", "policy", "policy_name"})


class SweepTable:
    """The CSV table of a sweep: read at start (a torn last line, from a kill mid-write, is dropped),
    appended to and flushed chunk by chunk, each chunk's rows whole (Ctrl-C and SIGTERM held meanwhile);
    a row with new columns rewrites the file with the union of columns (written next to it, then moved
    over it)."""

    def __init__(self, path: Path | str):
        self.path = Path(path)
        self.rows: list[dict] = []
        self.columns: list[str] = []
        if self.path.exists():
            self._read()
        self.done = {(r["cell"], int(r["seed"])) for r in self.rows}

    def _read(self):
        data = self.path.read_bytes()
        if data and not data.endswith(b"\n"):
            data = data[: data.rfind(b"\n") + 1]
            with self.path.open("r+b") as f:
                f.truncate(len(data))
        lines = data.decode().splitlines()
        reader = csv.DictReader(lines)
        self.columns = list(reader.fieldnames or [])
        if self.columns and not {"cell", "seed"} <= set(self.columns):
            raise ValueError(f"{str(self.path)!r} is not a sweep table (no 'cell' and 'seed' columns)")
        seen = set()
        for r in reader:
            if None in r or any(v is None for v in r.values()):
                continue  # a short or long row
            k = (r["cell"], r["seed"])
            if k not in seen:
                seen.add(k)
                self.rows.append({c: v if c in _TEXT else _from_text(v) for c, v in r.items()})

    def add(self, rows: list[dict]) -> None:
        new = list(dict.fromkeys(c for r in rows for c in r if c not in self.columns))
        columns = self.columns + new
        buf = io.StringIO()
        w = csv.writer(buf)
        if new:  # the whole table again, with the union of columns
            w.writerow(columns)
        w.writerows([_cell_text(r.get(c)) for c in columns] for r in (self.rows + rows if new else rows))
        with held_signals():  # the file and the rows here change together, or neither
            if new:
                tmp = self.path.with_name(f".{self.path.name}.tmp")
                tmp.write_text(buf.getvalue(), newline="")
                os.replace(tmp, self.path)
            else:
                with self.path.open("a", newline="") as f:
                    f.write(buf.getvalue())
            self.columns = columns
            self.rows += rows
            self.done |= {(r["cell"], int(r["seed"])) for r in rows}


def write_parquet(table: SweepTable, path: Path | str) -> Path | None:
    """The table as Parquet (a column of mixed types as text) when ``pyarrow`` is installed, else ``None``;
    written next to ``path`` and moved over it."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return None
    cols = {}
    for c in table.columns:
        vals = [r.get(c) for r in table.rows]
        present = [v for v in vals if v is not None]
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present) and not all(
            isinstance(v, bool) for v in present
        ):
            vals = [None if v is None else str(v) for v in vals]
        elif any(isinstance(v, float) for v in present):
            vals = [None if v is None else float(v) for v in vals]
        cols[c] = vals
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    pq.write_table(pa.table(cols), tmp)
    os.replace(tmp, path)
    return path


def default_metric(columns: Iterable[str]) -> str:
    """``mean_error_avg``, else ``mean_deficit_avg``, where recorded; else ``return``."""
    cols = set(columns)
    return next((f"{m}_avg" for m in SUMMARY_METRICS if f"{m}_avg" in cols), "return")


def rows_of(cells: list[Cell], table: SweepTable) -> list[tuple[Cell, dict]]:
    by_key = {c.key: c for c in cells}
    return [(by_key[r["cell"]], r) for r in table.rows if r["cell"] in by_key]


def summarise(cells: list[Cell], table: SweepTable, metric: str, keys: list[str]) -> list[dict]:
    """Per cell of the plan with rows: its ``keys`` values, seeds, ``metric`` mean and 95% CI."""
    groups: dict[str, list[float]] = {}
    for cell, r in rows_of(cells, table):
        if r.get(metric) is not None:
            groups.setdefault(cell.key, []).append(float(r[metric]))
    out = []
    for cell in cells:
        if cell.key in groups:
            v = groups[cell.key]
            row = {"policy": cell.spec, **{k: str(cell.values.get(k, "")) for k in keys if k != "policy"}}
            out.append({**row, "seeds": len(v), metric: mean_ci(v)})
    return out
