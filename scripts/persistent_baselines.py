"""Persistent monitoring on a battery: the baselines of ClarityPersistent-v0 on the same seeds.

Runs the energy-unaware `ergodic-clarity`, `energy-return` around ergodic and greedy, the fixed-period
`periodic-return` and the Fig. 1 rule `dwell-and-move` (clarity_gym.evaluation.evaluate) and prints, per
policy, the depleted episodes, the time-averaged mean clarity deficit and the time charging (s) with 95%
CIs over seeds. Ctrl-C keeps the finished episodes.

    python scripts/persistent_baselines.py [--seeds 5] [--seed-start 0] [--horizon 600] [--policies SPECS]
"""

from __future__ import annotations

import argparse
import math
import sys

ENV_ID = "ClarityPersistent-v0"
POLICIES = ("ergodic-clarity,energy-return:nominal=ergodic-clarity,energy-return:nominal=greedy,"
            "periodic-return,dwell-and-move")


def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5, help="number of seeds (default: %(default)s)")
    ap.add_argument("--seed-start", type=int, default=0, help="first seed (default: %(default)s)")
    ap.add_argument("--horizon", type=float, default=None, help="episode length in s (default: the env's, 600)")
    ap.add_argument("--policies", default=POLICIES, help="comma-separated policy specs (default: %(default)s)")
    ap.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return ap.parse_args(argv)


def check(args) -> tuple[list[str], dict]:
    """The policy specs and env overrides of valid arguments; ``ValueError`` naming the bad one."""
    from agents import POLICIES as REGISTERED
    from agents.options import split_policy_specs

    if args.seeds < 1:
        raise ValueError(f"--seeds must be >= 1, got {args.seeds}")
    if args.seed_start < 0:
        raise ValueError(f"--seed-start must be >= 0, got {args.seed_start}")
    if args.horizon is not None and not (math.isfinite(args.horizon) and args.horizon > 0):
        raise ValueError(f"--horizon must be a finite number of seconds > 0, got {args.horizon}")
    try:
        specs = split_policy_specs(args.policies)
    except ValueError:
        specs = []
    if not specs:
        raise ValueError(f"--policies names no policy: {args.policies!r}")
    unknown = [s for s in specs if s.partition(":")[0] not in REGISTERED]
    if unknown:
        raise ValueError(f"--policies: unknown policies {unknown}; registered: {sorted(REGISTERED)}")
    return specs, ({} if args.horizon is None else {"horizon": args.horizon})


def summary(result) -> list[dict]:
    """One row per policy: depleted episodes, time-averaged mean deficit, time charging at the end."""
    import numpy as np

    from clarity_gym.evaluation.stats import mean_ci

    rows = []
    for label in result.policies:
        runs = result.runs_of(label)
        if not runs:
            continue
        depleted = sum(bool(r.metrics["depleted"][-1]) for r in runs)
        deficit = mean_ci([float(np.mean(r.metrics["mean_deficit"])) for r in runs])
        charging = mean_ci([float(r.metrics["time_charging"][-1]) for r in runs])
        rows.append({"policy": label, "seeds": len(runs), "depleted": f"{depleted}/{len(runs)}",
                     "mean_deficit (avg)": f"{deficit[0]:.4f} ± {deficit[1]:.4f}",
                     "time_charging (s)": f"{charging[0]:.1f} ± {charging[1]:.1f}",
                     "steps": f"{int(np.mean([r.steps for r in runs]))}"})
    return rows


def main(argv=None) -> int:
    from clarity_gym.commands import fail

    args = parse(argv)
    try:
        specs, env_kwargs = check(args)
    except ValueError as e:
        return fail(e)
    import clarity_gym  # noqa: F401
    from agents import policy_factories
    from clarity_gym.evaluation import evaluate, format_table

    seeds = range(args.seed_start, args.seed_start + args.seeds)
    try:
        result = evaluate(ENV_ID, policy_factories(specs), seeds, env_kwargs, progress=not args.no_progress,
                          metrics=["depleted", "mean_deficit", "time_charging"])
    except ValueError as e:  # a bad policy option or env override: before any run
        return fail(e)
    except KeyboardInterrupt:  # while building the env or the policies
        print("stopped before any run finished", file=sys.stderr)
        return 130
    horizon = env_kwargs.get("horizon", 600.0)
    print(f"env {ENV_ID}  seeds {seeds[0]}..{seeds[-1]}  horizon {horizon:g} s; ± is the 95% CI half-width over seeds")
    print(format_table(summary(result)))
    if result.interrupted:
        print(f"interrupted: the table covers the {len(result.runs)} finished episodes", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
