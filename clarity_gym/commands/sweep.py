"""``clarity-gym sweep SPEC.toml``: policies over a grid (or random draws) of env config keys and policy
options, every cell on the same seeds, here or on Ray; one tidy table (``sweep.csv``, and
``sweep.parquet`` when pyarrow is installed) that a re-run resumes, a summary table and plots.
The spec format and the outputs: docs/scale.md."""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path


def add_parser(sub):
    from .evaluate import add_max_runs_option, add_ray_option

    p = sub.add_parser(
        "sweep",
        help="policies over a grid or random draws of env and policy options: resumable table, plots",
        description=__doc__.split("\n\n")[0].replace("``", "'"),
    )
    p.add_argument("spec", type=Path, metavar="SPEC.toml", help="the sweep's TOML file (format: docs/scale.md)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR", help="output folder (default: outputs/sweep/<spec name>)")
    add_ray_option(p)
    add_max_runs_option(p, "cells x seeds, counting those already in the table")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.set_defaults(func=run)


def _check_policies(spec, cells) -> dict:
    """Factories of the cells' policy specs, each built once on its first cell's env (a bad name or
    option is a ``ValueError`` naming it); also checks ``spec.metric`` against what the env records."""
    import gymnasium as gym

    from agents import POLICIES, make_policy, policy_factories
    from clarity_gym.evaluation.sweep import summary_columns

    names = sorted({c.spec.partition(":")[0] for c in cells} - set(POLICIES))
    if names:
        raise ValueError(f"unknown policies {names}; registered: {sorted(POLICIES)}")
    if spec.metric is not None:
        columns = summary_columns(spec.env_id, cells[0].env_kwargs, spec.seeds[0])
        if spec.metric not in columns:
            raise ValueError(f"sweep spec metric {spec.metric!r} is not a column; columns: {columns}")
    first = {}
    for c in cells:
        first.setdefault(c.spec, c)
    for pspec, c in first.items():
        env = gym.make(spec.env_id, **c.env_kwargs)
        try:
            make_policy(pspec, env)
        except ValueError as e:
            raise ValueError(f"policy {pspec!r} on {c.values or c.env_kwargs}: {e}") from None
        finally:
            env.close()
    return policy_factories(list(first))


def run(args) -> int:
    from clarity_gym._signals import EXIT_STATUS, sigterm_as_ctrl_c, stop_message
    from clarity_gym.distributed import ray_executor, require_ray
    from clarity_gym.evaluation.sweep import SweepTable, check_size, load_spec, plan_cells, run_sweep, swept_keys

    from . import check_at_least, check_env_id, check_out_dir, fail, make_out_dir

    out = args.out or Path("outputs") / "sweep" / args.spec.stem
    try:
        check_at_least("--max-runs", args.max_runs, 1)
        spec = load_spec(args.spec)
        check_env_id(spec.env_id)
        n_cells, n_runs = check_size(spec, args.max_runs, "--max-runs")
        keys = swept_keys(spec)
        if spec.heatmap is not None:
            bad = [k for k in spec.heatmap if k not in keys]
            if bad:
                raise ValueError(f"sweep spec heatmap keys {bad} are not swept; swept: {keys}")
        if args.ray is not None:
            require_ray()
        up_to = "up to " if spec.mode == "random" else ""  # random draws may land on the same cell
        print(f"sweep {args.spec.name}: {up_to}{n_cells} cells x {len(spec.seeds)} seeds = {up_to}{n_runs} runs "
              f"(at most --max-runs {args.max_runs})", flush=True)
        cells = plan_cells(spec, max_runs=None)
        factories = _check_policies(spec, cells)
        out = check_out_dir(out)
        table = SweepTable(out / "sweep.csv")
    except ValueError as e:
        return fail(e)
    heatmap = spec.heatmap or (keys[:2] if len(keys) >= 2 else None)
    with contextlib.ExitStack() as stack:
        try:
            executor = stack.enter_context(ray_executor(args.ray))
            make_out_dir(out)
        except ValueError as e:
            return fail(e)
        term = stack.enter_context(sigterm_as_ctrl_c(replace=True))  # after Ray, which sets its own
        try:
            result = run_sweep(spec, cells, factories, table, executor, progress=not args.no_progress)
        finally:
            term["armed"] = False  # a SIGTERM from here on waits for the table and the plots
        stopped = term["got"] or "SIGINT"
        _report(args, spec, cells, table, keys, heatmap, out, result)
        if result.interrupted or term["got"]:
            print(f"{stop_message(stopped)}: the table keeps the finished rows; run the same command again to resume",
                  file=sys.stderr)
            return EXIT_STATUS[stopped]
    return 0


def _report(args, spec, cells, table, keys, heatmap, out, result) -> None:
    """Print the summary table; write the Parquet copy (read back from the CSV) and the plots."""
    from clarity_gym.evaluation import format_table
    from clarity_gym.evaluation.sweep import SweepTable, default_metric, plot_sweep, summarise, write_parquet

    metric = spec.metric or default_metric(table.columns)
    print(f"sweep {args.spec.name}: {spec.env_id}, {len(cells)} cells x {len(spec.seeds)} seeds; ran "
          f"{len(result.rows)}, skipped {result.skipped} already in the table")
    print(f"{metric}: mean and 95% CI half-width over seeds")
    print(format_table(summarise(cells, table, metric, keys)))
    paths = [table.path] if table.rows else []
    if table.rows:
        paths += [p for p in [write_parquet(SweepTable(table.path), out / "sweep.parquet")] if p is not None]
        paths += plot_sweep(cells, table, metric, keys, heatmap, out)
    for p in paths:
        print(f"wrote {p}")
