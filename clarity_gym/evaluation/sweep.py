"""Sweeps: policies on a grid (or random draws) of env configs and policy options, every cell on the same
seeds, into one tidy table (one row per cell and seed) that a re-run resumes, and summary plots.

A spec is a TOML file::

    env = "ClarityCoverageTeamDecay-v0"
    seeds = 20               # a count from seed_start (default 0), or a list of seeds
    steps = 60               # max steps per episode (default: the whole episode)
    mode = "grid"            # every combination; "random": `samples` draws (`sample_seed`) of the [sweep] keys
    chunk = 25               # seeds per vector env run (per Ray task)
    metric = "mean_deficit_avg"   # the plotted column (default: mean_error_avg where recorded)
    heatmap = ["R", "Q"]     # the heat map's two keys (default: the first two swept keys)

    [config]                 # fixed env config overrides
    grid_shape = [20, 20]

    [sweep]                  # swept env config keys: a list of values; random mode also {low, high, log, integer}
    R = [0.02, 0.05]
    Q = [0.1, 0.3]
    n_robots = [1, 2, 4]

    [policies]               # policy name = its options, a list option is swept; or policies = ["greedy", ...]
    team-greedy = {}
    team-ergodic-clarity = { modes = [5, 10] }

A cell is one env config and one policy spec; its key is a hash of its full config (the env id, every
field of the env's resolved config, the policy spec, the step limit), so a re-run skips the (cell, seed)
rows already in the table, however the spec spelled them. Rows carry ``<info key>_final`` and
``<info key>_avg`` (time average over steps 1..n) of every recorded metric, ``return``, ``steps``.

Nothing in a spec names code: ``env`` is a registered env id, policies are registered names with plain
options (never ``trust``, never a ``.zip``). A plan of more than ``max_runs`` runs (cells x seeds; default
:data:`~.harness.MAX_RUNS`) is refused before any cell is built (:func:`check_size`).
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import itertools
import json
import math
import os
import tomllib
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from .._signals import held_signals
from .chunks import DEFAULT_CHUNK, plan_chunks, run_local
from .harness import MAX_RUNS, check_runs
from .stats import SUMMARY_METRICS, mean_ci

__all__ = ["Cell", "SweepSpec", "SweepTable", "check_size", "episode_summary", "load_spec", "plan_cells", "plot_sweep",
           "record_row", "run_sweep", "check_range", "read_toml", "summarise", "summary_columns", "write_parquet"]

_TOP_KEYS = {"env", "seeds", "seed_start", "steps", "mode", "samples", "sample_seed", "chunk", "metric", "heatmap",
             "config", "sweep", "policies"}


@dataclass
class SweepSpec:
    env_id: str
    seeds: Sequence[int]  #: a list, or a ``range`` for a count
    policies: dict[str, dict]  #: policy name -> options (a list: swept)
    env: dict = field(default_factory=dict)  #: fixed overrides
    sweep: dict = field(default_factory=dict)  #: swept keys -> list of values or {low, high, log, integer}
    max_steps: int | None = None
    mode: str = "grid"
    samples: int = 10
    sample_seed: int = 0
    chunk: int = DEFAULT_CHUNK
    metric: str | None = None
    heatmap: list[str] | None = None


@dataclass
class Cell:
    """One env config (``env_kwargs``: the fixed and swept overrides) and one policy ``spec``;
    ``values``: its swept env keys, ``policy`` (the spec) and ``policy.<option>`` columns; ``key``: the hash
    of its full config."""

    env_kwargs: dict
    spec: str
    values: dict
    key: str = ""


def _err(where: str, what: str) -> ValueError:
    return ValueError(f"sweep spec {where}: {what}")


def _tuples(v):
    """TOML arrays as tuples (env configs take tuples), nested too."""
    return tuple(_tuples(x) for x in v) if isinstance(v, list) else v


def _int(path, key, v, low):
    if isinstance(v, bool) or not isinstance(v, int) or v < low:
        raise _err(path, f"{key!r} must be an integer >= {low}, got {v!r}")
    return v


def read_toml(path: Path | str, kind: str = "sweep spec") -> dict:
    """The TOML file at ``path``; ``ValueError`` naming ``kind`` and the file when it cannot be read or
    parsed."""
    try:
        with Path(path).open("rb") as f:
            return tomllib.load(f)
    except OSError as e:
        raise ValueError(f"{kind} {str(path)!r}: {e.strerror or e}") from None
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{kind} {str(path)!r}: not valid TOML: {e}") from None


def load_spec(path: Path | str) -> SweepSpec:
    """Read and check a spec file; ``ValueError`` naming the file and the key otherwise."""
    d = read_toml(path)
    where = repr(str(path))
    unknown = sorted(set(d) - _TOP_KEYS)
    if unknown:
        raise _err(where, f"unknown keys {unknown}; keys: {sorted(_TOP_KEYS)}")
    env_id, fixed = d.get("env"), d.get("config", {})
    if not isinstance(env_id, str) or not env_id:
        raise _err(where, f"needs env = \"ENV_ID\", got {env_id!r}")
    _check_env_id(where, env_id)
    if not isinstance(fixed, dict):
        raise _err(where, f"[config] must be a table of env config overrides, got {fixed!r}")
    seeds = d.get("seeds", 10)
    if isinstance(seeds, list):
        if not seeds or any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in seeds):
            raise _err(where, f"'seeds' must be a count or a list of integers >= 0, got {seeds!r}")
        if len(set(seeds)) != len(seeds):
            raise _err(where, f"'seeds' lists a seed twice: {seeds!r}")
        seeds = list(seeds)
    else:
        n = _int(where, "seeds", seeds, 1)
        start = _int(where, "seed_start", d.get("seed_start", 0), 0)
        seeds = range(start, start + n)
    spec = SweepSpec(env_id, seeds, {}, fixed)
    if "steps" in d:
        spec.max_steps = _int(where, "steps", d["steps"], 1)
    spec.mode = d.get("mode", "grid")
    if spec.mode not in ("grid", "random"):
        raise _err(where, f"'mode' must be 'grid' or 'random', got {spec.mode!r}")
    spec.samples = _int(where, "samples", d.get("samples", 10), 1)
    spec.sample_seed = _int(where, "sample_seed", d.get("sample_seed", 0), 0)
    spec.chunk = _int(where, "chunk", d.get("chunk", DEFAULT_CHUNK), 1)
    spec.metric = d.get("metric")
    if spec.metric is not None and not isinstance(spec.metric, str):
        raise _err(where, f"'metric' must be a column name, got {spec.metric!r}")
    sweep = d.get("sweep", {})
    if not isinstance(sweep, dict):
        raise _err(where, f"[sweep] must be a table of key = [values], got {sweep!r}")
    for key, vals in sweep.items():
        if isinstance(vals, dict):
            if spec.mode != "random":
                raise _err(where, f"[sweep] {key}: a range {vals!r} needs mode = \"random\"; a grid lists values")
            check_range(where, key, vals)
        elif not isinstance(vals, list) or not vals:
            raise _err(where, f"[sweep] {key} must be a non-empty list of values, got {vals!r}")
        if key in fixed:
            raise _err(where, f"{key!r} is both fixed ([config]) and swept ([sweep])")
    spec.sweep = {k: v if isinstance(v, dict) else [_tuples(x) for x in v] for k, v in sweep.items()}
    spec.env = {k: _tuples(v) for k, v in fixed.items()}
    spec.policies = _policies(where, d.get("policies"))
    if "heatmap" in d:
        hm = d["heatmap"]
        if not (isinstance(hm, list) and len(hm) == 2 and all(isinstance(k, str) for k in hm)):
            raise _err(where, f"'heatmap' must name two swept keys, got {hm!r}")
        spec.heatmap = hm
    return spec


def check_range(where: str, key: str, r: dict, table: str = "[sweep]", kind: str = "sweep spec") -> None:
    """``ValueError`` unless ``r`` is a range ``{low, high, log, integer}`` (finite ``low < high``; ``log``
    needs ``low > 0``)."""
    bad = sorted(set(r) - {"low", "high", "log", "integer"})
    if bad or "low" not in r or "high" not in r:
        raise ValueError(f"{kind} {where}: {table} {key}: a range is {{low, high, log, integer}}, got {r!r}")
    lo, hi = r["low"], r["high"]
    if not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in (lo, hi)) or lo >= hi:
        raise ValueError(f"{kind} {where}: {table} {key}: needs finite low < high, got {r!r}")
    if r.get("log") and lo <= 0:
        raise ValueError(f"{kind} {where}: {table} {key}: a log range needs low > 0, got {r!r}")


def _check_env_id(where, env_id: str) -> None:
    """A registered env id (``module:Id``, which gymnasium would import, is refused)."""
    import gymnasium as gym

    import clarity_gym  # noqa: F401  (registers the env ids)

    if ":" in env_id or env_id not in gym.registry:
        raise _err(where, f"env {env_id!r} is not a registered env id; registered: {sorted(clarity_gym.ENV_IDS)}")


#: A policy name, an option name.
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")


def _check_spec_text(where, spec: str) -> None:
    """A policy spec of a spec file names no code: a plain name, no ``trust`` option, no ``.zip``."""
    name, _, arg = spec.partition(":")
    keys = [item.partition("=")[0].strip().lower() for item in re.split(r"[,;]", arg) if "=" in item]
    if not _NAME.fullmatch(name) or "trust" in keys or ".zip" in spec.lower():
        raise _err(where, f"policy {spec!r}: a spec file names registered policies and plain options, never "
                          "'trust' or a pickled '.zip' (those run code)")


def _policies(where, p) -> dict[str, dict]:
    if p is None:
        raise _err(where, "needs policies = [\"greedy\", ...] or a [policies] table")
    if isinstance(p, list):
        if not p or not all(isinstance(s, str) and s for s in p):
            raise _err(where, f"'policies' must list policy specs, got {p!r}")
        for s in p:
            _check_spec_text(where, s)
        return {s: {} for s in p}
    if not isinstance(p, dict) or not p:
        raise _err(where, f"[policies] must map policy names to option tables, got {p!r}")
    for name, opts in p.items():
        if not isinstance(opts, dict):
            raise _err(where, f"[policies] {name} must be a table of options, got {opts!r}")
        _check_spec_text(where, name)
        for k, v in opts.items():
            if not _NAME.fullmatch(k) or k.lower() == "trust":
                raise _err(where, f"[policies] {name}: option {k!r} is not allowed in a spec file (a plain "
                                  "option name, never 'trust')")
            if isinstance(v, list) and not v:
                raise _err(where, f"[policies] {name}.{k}: a swept option lists at least one value, got []")
            for x in v if isinstance(v, list) else [v]:
                if isinstance(x, (list, dict)) or (isinstance(x, str) and any(c in x for c in ",:=;")):
                    raise _err(where, f"[policies] {name}.{k}: an option value is a number, a bool or a plain "
                                      f"word, got {x!r}")
    return {name: dict(opts) for name, opts in p.items()}


def _policy_specs(policies: dict[str, dict]) -> list[tuple[str, dict]]:
    """``(spec, option columns)`` of every policy and combination of its swept options."""
    out = []
    for name, opts in policies.items():
        keys = list(opts)
        for combo in itertools.product(*([v] if not isinstance(v := opts[k], list) else v for k in keys)):
            chosen = dict(zip(keys, combo))
            spec = name + (":" + ",".join(f"{k}={v}" for k, v in chosen.items()) if chosen else "")
            out.append((spec, {f"policy.{k}": v for k, v in chosen.items() if isinstance(opts[k], list)}))
    return out


def _n_policy_specs(policies: dict[str, dict]) -> int:
    """How many specs :func:`_policy_specs` makes, counted, not made."""
    return sum(math.prod(len(v) if isinstance(v, list) else 1 for v in opts.values()) for opts in policies.values())


def check_size(spec: SweepSpec, max_runs: int | None = MAX_RUNS, flag: str = "max_runs") -> tuple[int, int]:
    """``(cells, runs)`` of the plan, counted before any is made (random mode: at most, as draws may
    coincide); ``ValueError`` naming the counts and the limit when ``runs`` exceeds ``max_runs``
    (``None``: no limit)."""
    envs = spec.samples if spec.mode == "random" else math.prod(len(v) for v in spec.sweep.values())
    cells = envs * _n_policy_specs(spec.policies)
    what = (f"sweep of {cells} cells ({envs} env configs x {_n_policy_specs(spec.policies)} policy specs) x "
            f"{len(spec.seeds)} seeds")
    check_runs(what, cells * len(spec.seeds), max_runs, flag)
    return cells, cells * len(spec.seeds)


def _env_draws(spec: SweepSpec) -> list[dict]:
    """The swept env values of every config: the grid's combinations, or ``samples`` random draws."""
    keys = list(spec.sweep)
    if spec.mode == "grid":
        return [dict(zip(keys, combo)) for combo in itertools.product(*(spec.sweep[k] for k in keys))]
    rng = np.random.default_rng(spec.sample_seed)
    out = []
    for _ in range(spec.samples):
        d = {}
        for k in keys:
            r = spec.sweep[k]
            if isinstance(r, list):
                d[k] = r[int(rng.integers(len(r)))]
            elif r.get("integer"):
                d[k] = int(rng.integers(int(math.ceil(r["low"])), int(math.floor(r["high"])) + 1))
            elif r.get("log"):
                d[k] = float(math.exp(rng.uniform(math.log(r["low"]), math.log(r["high"]))))
            else:
                d[k] = float(rng.uniform(r["low"], r["high"]))
        out.append(d)
    return out


def _full_config(env_id: str, env_kwargs: dict):
    """The env's resolved config as plain data (every field, defaults included); ``ValueError`` for an
    override the env refuses."""
    import gymnasium as gym

    import clarity_gym  # noqa: F401

    env = gym.make(env_id, **env_kwargs)
    try:
        cfg = getattr(env.unwrapped, "config", None)
        return dataclasses.asdict(cfg) if dataclasses.is_dataclass(cfg) else dict(env_kwargs)
    finally:
        env.close()


def cell_key(env_id: str, config, spec: str, max_steps) -> str:
    """16 hex digits of the SHA-256 of a cell's full config."""
    text = json.dumps({"env_id": env_id, "config": config, "policy": spec, "max_steps": max_steps}, sort_keys=True,
                      default=repr)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def plan_cells(spec: SweepSpec, max_runs: int | None = MAX_RUNS) -> list[Cell]:
    """Every cell of the spec, keyed; each env config is built once (``ValueError`` naming a refused
    override and its cell). Random draws that land on the same cell are kept once. A plan over
    ``max_runs`` runs is refused first (:func:`check_size`)."""
    check_size(spec, max_runs)
    specs = _policy_specs(spec.policies)
    cells, seen = [], set()
    for values in _env_draws(spec):
        kw = {**spec.env, **values}
        try:
            config = _full_config(spec.env_id, kw)
        except (ValueError, TypeError) as e:
            raise ValueError(f"sweep cell {values or kw}: {e}") from None
        for pspec, cols in specs:
            key = cell_key(spec.env_id, config, pspec, spec.max_steps)
            if key not in seen:
                seen.add(key)
                cells.append(Cell(kw, pspec, {**values, "policy": pspec, **cols}, key))
    options = list(dict.fromkeys(k for _, cols in specs for k in cols))
    for c in cells:  # every cell has every column (a policy without the option: empty)
        c.values = {**c.values, **{k: c.values.get(k) for k in options}}
    return cells


def swept_keys(spec: SweepSpec) -> list[str]:
    """Columns that vary across cells: swept env keys, ``policy`` (when more than one), swept options."""
    keys = [k for k, v in spec.sweep.items() if not isinstance(v, list) or len(v) > 1]
    if _n_policy_specs(spec.policies) > 1:
        keys.append("policy")
    for opts in spec.policies.values():
        keys += [c for k, v in opts.items() if isinstance(v, list) and (c := f"policy.{k}") not in keys]
    return keys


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


@dataclass
class SweepRun:
    rows: list[dict]  #: the rows this run added
    skipped: int  #: (cell, seed) pairs already in the table
    interrupted: bool = False


def run_sweep(spec: SweepSpec, cells: list[Cell], factories: dict[str, Callable], table: SweepTable,
              executor: Callable | None = None, progress: bool = True) -> SweepRun:
    """Run every (cell, seed) not yet in ``table``: the missing seeds of a cell in chunks of
    ``spec.chunk`` (:func:`~.chunks.run_chunk`, here or through ``executor``), each chunk's rows appended
    as it finishes. ``factories``: policy spec -> factory ``env -> policy``. A tqdm bar counts episodes;
    Ctrl-C stops cleanly (pending tasks cancelled, finished rows kept, ``interrupted`` set)."""
    from tqdm.auto import tqdm

    chunks, owner = [], []
    skipped = 0
    for cell in cells:
        todo = [s for s in spec.seeds if (cell.key, s) not in table.done]
        skipped += len(spec.seeds) - len(todo)
        if todo:
            part = plan_chunks({cell.spec: factories[cell.spec]}, spec.env_id, todo, spec.chunk, cell.env_kwargs,
                               spec.max_steps, key=cell.key)
            chunks += part
            owner += [cell] * len(part)
    run = SweepRun([], skipped)
    bar = tqdm(total=sum(len(c.seeds) for c in chunks), disable=not progress, unit="episode", dynamic_ncols=True)
    results = run_local(chunks) if executor is None else executor(chunks)
    try:
        for res in results:
            cell = owner[res.index]
            rows = [record_row(cell, r, spec.env_id) for r in res.records]
            with held_signals():  # the table and the run have a chunk's rows, or neither
                table.add(rows)
                run.rows += rows
            bar.update(len(rows))
    except KeyboardInterrupt:
        run.interrupted = True
    finally:
        close = getattr(results, "close", None)
        if close is not None:
            close()
        bar.close()
    return run


def default_metric(columns: Iterable[str]) -> str:
    """``mean_error_avg``, else ``mean_deficit_avg``, where recorded; else ``return``."""
    cols = set(columns)
    return next((f"{m}_avg" for m in SUMMARY_METRICS if f"{m}_avg" in cols), "return")


def _rows_of(cells: list[Cell], table: SweepTable) -> list[tuple[Cell, dict]]:
    by_key = {c.key: c for c in cells}
    return [(by_key[r["cell"]], r) for r in table.rows if r["cell"] in by_key]


def summarise(cells: list[Cell], table: SweepTable, metric: str, keys: list[str]) -> list[dict]:
    """Per cell of the plan with rows: its ``keys`` values, seeds, ``metric`` mean and 95% CI."""
    groups: dict[str, list[float]] = {}
    for cell, r in _rows_of(cells, table):
        if r.get(metric) is not None:
            groups.setdefault(cell.key, []).append(float(r[metric]))
    out = []
    for cell in cells:
        if cell.key in groups:
            v = groups[cell.key]
            row = {"policy": cell.spec, **{k: str(cell.values.get(k, "")) for k in keys if k != "policy"}}
            out.append({**row, "seeds": len(v), metric: mean_ci(v)})
    return out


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

    pairs = [(c, r) for c, r in _rows_of(cells, table) if r.get(metric) is not None]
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
