"""``clarity-gym evaluate``: run registered policies on the same fixed seeds of an env, headless; print a
table of the final and time-averaged task metrics with 95% CIs; write a per-step CSV, a PNG of a metric
over time and the run's run.json."""

from __future__ import annotations

import sys
from pathlib import Path

DEFAULT_POLICIES = "greedy,ergodic-uniform,ergodic-clarity"
#: The baselines ``--policies`` defaults to, by the task of the env id (its entry point's package).
TASK_POLICIES = {
    "coverage": DEFAULT_POLICIES,
    "team": "team-greedy,team-ergodic-uniform,team-ergodic-clarity,team-lloyd",
    "landing": "landing-nominal,cbf-qp",
    "perceive": "hjb,fly-and-stay",
}


def default_policies(env_id: str) -> str:
    """The baselines of ``env_id``'s task (:data:`TASK_POLICIES`); the coverage ones for an unknown id."""
    import gymnasium as gym

    try:
        entry = str(gym.spec(env_id).entry_point)
    except gym.error.Error:
        return DEFAULT_POLICIES
    for task, specs in TASK_POLICIES.items():
        if f".envs.{task}." in entry:
            return specs
    return DEFAULT_POLICIES


def add_parser(sub):
    from clarity_gym.evaluation.chunks import DEFAULT_CHUNK

    p = sub.add_parser(
        "evaluate",
        help="run policies on fixed seeds: table with 95%% CIs, per-step CSV, PNG (the main job)",
        description=__doc__.split("\n\n")[0].replace("``", "'"),
    )
    p.add_argument("--env", default="ClarityCoverage-v0", help="env id (default: %(default)s)")
    p.add_argument(
        "--policies",
        default=None,
        help="comma-separated policy specs 'name' or 'name:key=value,...' of agents.POLICIES "
        f"(default: the task's baselines: {DEFAULT_POLICIES} for coverage, "
        f"{TASK_POLICIES['team']} for teams, {TASK_POLICIES['landing']} for landing, "
        f"{TASK_POLICIES['perceive']} for perceive)",
    )
    p.add_argument("--seeds", type=int, default=5, help="number of seeds (default: %(default)s)")
    p.add_argument("--seed-start", type=int, default=0, help="first seed (default: %(default)s)")
    p.add_argument("--steps", type=int, default=None, help="max steps per episode (default: the whole episode)")
    p.add_argument(
        "--env-kwargs",
        nargs="*", action="extend",
        default=[],
        metavar="KEY=VALUE",
        help="env config overrides, e.g. terminate_at_target=False start=random",
    )
    p.add_argument("--out", type=Path, default=Path("outputs/evaluate"), help="output folder (default: %(default)s)")
    p.add_argument(
        "--metrics",
        default=None,
        help="comma-separated info keys to summarise (default: the task's headline metrics, its config's "
        "METRICS: mean_error,mean_deficit for coverage, rmse too with a field, landing_error,min_h,landed for "
        "landing, q,reached for perceive)",
    )
    p.add_argument("--metric", default=None,
                   help="metric to plot (default: the first of --metrics, else the task's first headline metric)")
    p.add_argument(
        "--vector",
        action="store_true",
        help="run the seeds of a policy --chunk at a time in the env's vector env, predicting on the batch",
    )
    p.add_argument(
        "--chunk",
        type=int,
        default=None,
        metavar="N",
        help=f"with --vector or --ray: seeds per vector env run (per Ray task) (default: {DEFAULT_CHUNK})",
    )
    add_ray_option(p, " (implies --vector; the same results)")
    p.add_argument(
        "--paired",
        default=None,
        metavar="SPEC",
        help="also print paired differences (same seeds) of SPEC's time-averaged --paired-metric against "
        "every other policy, with 95%% CIs",
    )
    p.add_argument("--paired-metric", default=None,
                   help="metric of --paired (default: the first of --metrics, else the task's first headline metric)")
    add_max_runs_option(p, "policies x seeds")
    p.add_argument("--no-progress", action="store_true", help="hide every progress bar (an HJB policy's solve too)")
    p.set_defaults(func=run)


def add_max_runs_option(p, what: str) -> None:
    """``--max-runs N``: the most runs (episodes) the command starts."""
    from clarity_gym.evaluation.harness import MAX_RUNS

    p.add_argument("--max-runs", type=int, default=MAX_RUNS, metavar="N",
                   help=f"refuse to start more than N runs ({what}) (default: %(default)s)")


def add_ray_option(p, note: str = "") -> None:
    """``--ray [ADDRESS]``: ``None`` when absent, ``"local"`` alone, else the address."""
    p.add_argument(
        "--ray",
        nargs="?",
        const="local",
        default=None,
        metavar="ADDRESS",
        help=f"run the chunks as Ray tasks{note}: on a local Ray instance, or 'auto' / host:port to join a "
        "running cluster (extra: pip install 'clarity-gym[ray]')",
    )


def run(args) -> int:
    import contextlib

    from agents import policy_factories
    from agents.options import parse_assignments
    from clarity_gym._progress import no_progress
    from clarity_gym._signals import EXIT_STATUS, sigterm_as_ctrl_c, stop_message
    from clarity_gym.distributed import ray_executor, require_ray
    from clarity_gym.evaluation import CsvWriter, evaluate, write_csv
    from clarity_gym.evaluation.harness import check_runs

    from . import check_at_least, check_env_id, check_out_dir, fail, make_out_dir, policy_specs

    try:
        check_env_id(args.env)
        args.policies = args.policies if args.policies is not None else default_policies(args.env)
        specs = policy_specs(args.policies)
        check_at_least("--seeds", args.seeds, 1)
        check_at_least("--seed-start", args.seed_start, 0)
        check_at_least("--steps", args.steps, 1)
        check_at_least("--chunk", args.chunk, 1)
        check_at_least("--max-runs", args.max_runs, 1)
        check_runs(f"--seeds {args.seeds} x {len(specs)} policies", args.seeds * len(specs), args.max_runs,
                   "--max-runs")
        if args.chunk is not None and not (args.vector or args.ray is not None):
            raise ValueError("--chunk sets the seeds of a vector env run: it needs --vector or --ray")
        if args.ray is not None:
            require_ray()
        if args.paired is not None and args.paired not in specs:
            raise ValueError(f"--paired {args.paired!r} is not one of the --policies {specs}")
        metrics = args.metrics.split(",") if args.metrics else None
        required = [*(metrics or []), *([args.metric] if args.metric else []),
                    *([args.paired_metric] if args.paired is not None and args.paired_metric else [])]
        env_kwargs = parse_assignments(args.env_kwargs)
        out = check_out_dir(args.out)
    except ValueError as e:
        return fail(e)
    seeds = range(args.seed_start, args.seed_start + args.seeds)
    csv_path = out / "metrics.csv"
    run = _RunFiles(out, args, specs, env_kwargs, seeds)
    with contextlib.ExitStack() as stack:
        stack.enter_context(no_progress(args.no_progress))  # before Ray starts its workers, which inherit it
        try:
            executor = stack.enter_context(ray_executor(args.ray))
            make_out_dir(out)
        except ValueError as e:
            return fail(e)
        term = stack.enter_context(sigterm_as_ctrl_c(replace=True))  # after Ray, which sets its own
        with CsvWriter(csv_path) as csv:
            try:
                result = evaluate(args.env, policy_factories(specs), seeds, env_kwargs, args.steps, not args.no_progress,
                                  args.vector, metrics=required, on_run=run.on_run(csv), chunk=args.chunk,
                                  executor=executor, max_runs=None)
            except ValueError as e:  # a bad env override, policy option or metric: say which
                kept = f" ({csv.runs} finished runs kept in {csv_path})" if csv.runs else ""
                run.finish("failed", csv.runs)
                return fail(f"{e}{kept}")
            except KeyboardInterrupt:  # before the first run (building the env or the policies)
                result = None
            except Exception:
                if csv.runs:
                    print(f"{csv.runs} finished runs kept in {csv_path}", file=sys.stderr)
                run.finish("crashed", csv.runs)
                raise
            finally:
                term["armed"] = False  # a SIGTERM from here on waits for the table and the plot
        stopped = term["got"] or "SIGINT"
        if result is None or not result.runs:
            print(f"{stop_message(stopped)} before any run finished", file=sys.stderr)
            return EXIT_STATUS[stopped]
        if executor is not None or result.interrupted:  # in policy and seed order, exactly the result's runs
            write_csv(result, csv_path)
        failed = _report(args, result, metrics, csv_path, out, seeds, run)
        if failed is not None:
            run.finish("failed", len(result.runs))
            return failed
        run.finish("stopped" if result.interrupted or term["got"] else "finished", len(result.runs))
        if result.interrupted or term["got"]:
            print(f"{stop_message(stopped)}: the table, the CSV and the plot cover the {len(result.runs)} finished "
                  "runs", file=sys.stderr)
            return EXIT_STATUS[stopped]
        return 0


def _report(args, result, metrics, csv_path, out, seeds, run) -> int | None:
    """Print the table (and the paired differences) and write the plot; the exit status of an error."""
    from clarity_gym.evaluation import (
        RELATIVE_CI,
        default_metric,
        format_table,
        paired_differences,
        plot_metric,
        seed_independent_policies,
        summary_rows,
    )

    from . import fail
    from .runs import RUN_FILE

    try:  # the metrics were checked at reset; an entry missing at some step is still named
        rows = summary_rows(result, metrics)
        paired_metric = args.paired_metric or default_metric(result, metrics)
        paired = paired_differences(result, args.paired, paired_metric) if args.paired is not None else None
    except ValueError as e:
        return fail(f"{e} (the runs are in {csv_path})")
    n_steps = max(r.steps for r in result.runs)
    print(f"env {args.env}  seeds {seeds[0]}..{seeds[-1]}  steps <= {n_steps}  overrides {result.env_kwargs or '{}'}")
    print("final = at the last step, avg = time average over the episode; ± is the 95% CI half-width over seeds")
    print(format_table(rows))
    if paired is not None:
        print(f"paired differences of the time-averaged {paired_metric} (negative: {args.paired} lower), "
              f"95% CI over seeds; {RELATIVE_CI}")
        print(format_table(paired))
    same = seed_independent_policies(result)
    if same:
        keys = randomisable_keys(result.env_id, result.env_kwargs)
        hint = f" (try --env-kwargs {' or '.join(f'{k}=random' for k in keys)})" if keys else ""
        print(f"note: every seed gave the same episode for {same}: this env config does not randomise its episodes{hint}")
    metric = args.metric or default_metric(result, metrics)
    png_path = plot_metric(result, out / f"{metric}.png", metric)
    run.files.append(png_path.name)
    print(f"wrote {csv_path}\nwrote {png_path}\nwrote {out / RUN_FILE}")
    return None


class _RunFiles:
    """This run's ``run.json`` (:mod:`clarity_gym.commands.runs`): written, and the previous run's CSV and
    PNGs removed, when the first run finishes (so a command that fails before any run leaves the folder as
    it was); rewritten with the files and status at the end."""

    OUTPUTS = ("metrics.csv", "*.png")

    def __init__(self, out, args, specs, env_kwargs, seeds):
        self.out, self.files, self.record = out, ["metrics.csv"], None
        options = {k: (str(v) if hasattr(v, "__fspath__") else v) for k, v in vars(args).items()
                   if k not in ("func", "command")}
        self.info = dict(options=options, env_id=args.env, env_kwargs=env_kwargs, policies=list(specs),
                         seeds={"first": seeds[0], "last": seeds[-1], "count": len(seeds)})

    def on_run(self, csv):
        """``csv.add``, starting the record before the first run is written."""
        from .runs import start_run

        def add(record):
            if self.record is None:
                self.record = start_run(self.out, "evaluate", self.OUTPUTS, self.files, **self.info)
            csv.add(record)

        return add

    def finish(self, status: str, runs: int) -> None:
        from .runs import finish_run

        if self.record is not None:
            self.record = finish_run(self.out, self.record, self.files, status, runs=runs)


#: Config keys that some env configs accept as ``"random"`` (drawn from the episode's seed).
RANDOM_KEYS = ("start", "target", "site")


def randomisable_keys(env_id: str, env_kwargs: dict) -> list[str]:
    """The keys of :data:`RANDOM_KEYS` that ``env_id``'s config has and accepts as ``"random"``."""
    import dataclasses

    import gymnasium as gym

    env = gym.make(env_id, **env_kwargs)
    cfg = getattr(env.unwrapped, "config", None)
    env.close()
    if cfg is None or not dataclasses.is_dataclass(cfg):
        return []
    names = {f.name for f in dataclasses.fields(cfg)}
    out = []
    for key in RANDOM_KEYS:
        if key in names and getattr(cfg, key) != "random":
            try:
                dataclasses.replace(cfg, **{key: "random"})
            except (ValueError, TypeError):
                continue
            out.append(key)
    return out
