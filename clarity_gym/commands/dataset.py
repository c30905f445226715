"""``clarity-gym dataset``: record episodes of registered policies (baselines or a trained model) on fixed
seeds of an env into a Minari dataset, with their observations, actions, rewards and infos, for offline RL.

The dataset is read back with ``minari.load_dataset(ID)``; its ``recover_environment()`` makes the same env
(id and config). Where data sets live: ``MINARI_DATASETS_PATH``, else ``~/.minari/datasets``."""

from __future__ import annotations

import sys


def add_parser(sub):
    p = sub.add_parser(
        "dataset",
        help="record policies' episodes into a Minari dataset (offline RL)",
        description="Record episodes of policies (baselines or a trained model) on fixed seeds of an env, with "
        "their observations, actions, rewards and infos, into a Minari dataset that minari.load_dataset reads "
        "back (needs pip install 'clarity-gym[dataset]'). Data sets live under MINARI_DATASETS_PATH, else "
        "~/.minari/datasets.",
    )
    p.add_argument("--env", required=True, help="env id, e.g. ClarityCoverageDecay-v0")
    p.add_argument("--policies", default=None, metavar="SPEC[,SPEC...]",
                   help="comma-separated policy specs 'name' or 'name:key=value,...' of agents.POLICIES, "
                   "e.g. greedy,ergodic-clarity or ppo:PATH; each runs on the same seeds (default: the task's "
                   "baselines, as for evaluate)")
    p.add_argument("--episodes", type=int, required=True, metavar="N", help="episodes per policy")
    p.add_argument("--out", required=True, metavar="ID",
                   help="the new dataset's Minari id, 'namespace/name-vN' or 'name-vN', e.g. clarity/decay-greedy-v0")
    p.add_argument("--seed", type=int, default=0, metavar="S",
                   help="first seed: episode i of each policy runs on seed S + i (default: %(default)s)")
    p.add_argument("--steps", type=int, default=None, metavar="N",
                   help="max steps per episode (default: the whole episode); a cut episode is marked truncated")
    p.add_argument("--env-kwargs", nargs="*", action="extend", default=[], metavar="KEY=VALUE",
                   help="env config overrides, e.g. start=random obs_type=flat (kept in the dataset's env spec)")
    p.add_argument("--no-progress", action="store_true", help="hide every progress bar (an HJB policy's solve too)")
    p.set_defaults(func=run)


def run(args) -> int:
    import contextlib

    from agents import policy_factories
    from agents.options import parse_assignments
    from clarity_gym._progress import no_progress
    from clarity_gym._signals import EXIT_STATUS, sigterm_as_ctrl_c, stop_message
    from clarity_gym.datasets import check_dataset_id, dataset_path, record_dataset, require_minari

    from . import check_at_least, check_env_id, fail, policy_specs
    from .evaluate import default_policies
    from .runs import versions

    try:
        require_minari("clarity-gym dataset")
        check_env_id(args.env)
        args.policies = args.policies if args.policies is not None else default_policies(args.env)
        specs = policy_specs(args.policies)
        if len(set(specs)) != len(specs):
            raise ValueError(f"--policies names a policy twice: {specs}")
        check_at_least("--episodes", args.episodes, 1)
        check_at_least("--seed", args.seed, 0)
        check_at_least("--steps", args.steps, 1)
        check_dataset_id(args.out, "--out")
        if dataset_path(args.out).exists():
            raise ValueError(f"--out: a Minari dataset {args.out!r} already exists ({dataset_path(args.out)}); "
                             f"choose another name or version, or delete it first (minari delete {args.out})")
        env_kwargs = parse_assignments(args.env_kwargs)
    except ValueError as e:
        return fail(e)
    options = {k: v for k, v in vars(args).items() if k not in ("func", "command")}
    with contextlib.ExitStack() as stack:
        stack.enter_context(no_progress(args.no_progress))
        term = stack.enter_context(sigterm_as_ctrl_c(replace=True))
        try:
            result = record_dataset(args.out, args.env, policy_factories(specs), args.episodes, args.seed, env_kwargs,
                                    args.steps, progress=not args.no_progress,
                                    metadata={"command": "dataset", "options": options, "versions": versions()})
        except ValueError as e:  # a bad env override or policy option, a policy for another task: say which
            return fail(e)
        except KeyboardInterrupt:  # before the first episode (building the env or the policies)
            result = None
        finally:
            term["armed"] = False
    stopped = term["got"] or "SIGINT"
    if result is None or not result.episodes:
        print(f"{stop_message(stopped)} before any episode finished: no dataset written", file=sys.stderr)
        return EXIT_STATUS[stopped]
    per = "  ".join(f"{label}: {len(r)} episode{'s' * (len(r) != 1)}, mean return {sum(r) / len(r):.4f}"
                    for label, r in result.returns.items() if r)
    print(f"env {args.env}  seeds {args.seed}..{args.seed + args.episodes - 1}  overrides {env_kwargs or '{}'}")
    print(per)
    print(f"wrote Minari dataset {args.out}: {result.episodes} episodes, {result.steps} steps "
          f"({dataset_path(args.out)}); read it with minari.load_dataset({args.out!r})")
    if result.interrupted or term["got"]:
        print(f"{stop_message(stopped)}: the dataset holds the {result.episodes} finished episodes", file=sys.stderr)
        return EXIT_STATUS[stopped]
    return 0
