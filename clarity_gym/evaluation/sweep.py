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

The parts: the spec (:mod:`.sweep_spec`), the table (:mod:`.sweep_table`), the plots (:mod:`.sweep_plots`);
here, the plan of cells and the run. The TOML helpers are :mod:`clarity_gym.toml_spec`, shared with Tune.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .._signals import held_signals
from ..toml_spec import check_range, read_toml
from .chunks import plan_chunks, run_local
from .harness import MAX_RUNS, check_runs
from .sweep_plots import plot_sweep
from .sweep_spec import Cell, SweepSpec, load_spec, n_policy_specs, policy_specs, swept_keys
from .sweep_table import (
    SweepTable,
    default_metric,
    episode_summary,
    record_row,
    summarise,
    summary_columns,
    write_parquet,
)

__all__ = ["Cell", "SweepRun", "SweepSpec", "SweepTable", "cell_key", "check_range", "check_size", "default_metric",
           "episode_summary", "load_spec", "plan_cells", "plot_sweep", "read_toml", "record_row", "run_sweep",
           "summarise", "summary_columns", "swept_keys", "write_parquet"]


def check_size(spec: SweepSpec, max_runs: int | None = MAX_RUNS, flag: str = "max_runs") -> tuple[int, int]:
    """``(cells, runs)`` of the plan, counted before any is made (random mode: at most, as draws may
    coincide); ``ValueError`` naming the counts and the limit when ``runs`` exceeds ``max_runs``
    (``None``: no limit)."""
    envs = spec.samples if spec.mode == "random" else math.prod(len(v) for v in spec.sweep.values())
    cells = envs * n_policy_specs(spec.policies)
    what = (f"sweep of {cells} cells ({envs} env configs x {n_policy_specs(spec.policies)} policy specs) x "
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
    specs = policy_specs(spec.policies)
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
    from .._progress import progress_bar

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
    bar = progress_bar(total=sum(len(c.seeds) for c in chunks), disable=not progress, unit="episode", dynamic_ncols=True)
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
