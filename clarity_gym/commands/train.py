"""``clarity-gym train``: train a Stable-Baselines3 agent (PPO or SAC) on an env id with the
hyper-parameters of ``clarity_gym/hyperparams.toml``; progress bar, CSV/TensorBoard logs, checkpoints, the
SB3 model and a policy file of weights only (``model.safetensors``) that
``clarity-gym evaluate --policies ppo:PATH`` loads. ``--algo dagger`` trains the shared team network by
imitation of a centralised expert (``team-net:PATH``; docs/teams.md)."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path


def add_parser(sub):
    p = sub.add_parser(
        "train",
        help="train an SB3 agent (ppo|sac): progress bar, logs, checkpoints, saved model",
        description=__doc__.split("\n\n")[0].replace("``", "'"),
    )
    p.add_argument("--env", default="ClarityCoverageDecay-v0", help="env id (default: %(default)s)")
    p.add_argument("--algo", default="ppo", choices=["ppo", "sac", "dagger"],
                   help="algorithm (default: %(default)s); dagger: a team env's shared network imitating the "
                        "expert of its [dagger] table (rounds, expert, ... in hyperparams.toml)")
    p.add_argument("--steps", type=int, default=None, metavar="N",
                   help="env steps, rounded to the nearest whole number (at least one) of PPO rollouts "
                        "(n_envs x n_steps) or SAC rounds (n_envs x train_freq) (default: 1000000; dagger "
                        "counts rounds: --set rounds=N)")
    p.add_argument("--seed", type=int, default=0, help="training seed (default: %(default)s)")
    p.add_argument(
        "--out", type=Path, default=None, metavar="DIR", help="output folder (default: runs/<algo>_<env>_s<seed>)"
    )
    p.add_argument(
        "--hyperparams", type=Path, default=None, metavar="PATH", help="TOML file of hyper-parameters (default: the package's)"
    )
    p.add_argument(
        "--set",
        nargs="*", action="extend",
        default=[],
        metavar="KEY=VALUE",
        help="hyper-parameter overrides, e.g. n_envs=16 learning_rate=1e-4",
    )
    p.add_argument(
        "--env-kwargs", nargs="*", action="extend", default=[], metavar="KEY=VALUE", help="env config overrides, e.g. horizon=20"
    )
    p.add_argument("--checkpoint-every", type=int, default=250_000, metavar="N",
                   help="env steps between checkpoints, 0: none; else at least n_envs (default: %(default)s)")
    p.add_argument(
        "--save-to",
        type=Path,
        default=None,
        metavar="PATH",
        help="also write the policy file (weights and plain data, no code; same actions) here (.safetensors)",
    )
    p.add_argument("--shield", nargs="*", action="extend", default=None, metavar="KEY=VALUE",
                   help="ClarityLanding-v0: filter every action through the clarity CBF-QP while training "
                        "(options alpha1, alpha2, margin, tilt_limit, e.g. --shield margin=0.01)")
    p.add_argument("--tune", type=Path, default=None, metavar="SPEC",
                   help="hyper-parameter search with Ray Tune (ASHA) over keys of the hyper-parameter table, each "
                        "trial scored on validation seeds; the search table and the best model go to --out "
                        "(spec: docs/scale.md; extra: pip install 'clarity-gym[ray]')")
    p.add_argument("--resume", action="store_true",
                   help="dagger: continue the run in --out from its last finished round")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    import clarity_gym  # noqa: F401
    from agents.options import parse_assignments
    from clarity_gym.training import train

    from . import check_at_least, check_env_id, check_out_dir, fail

    out = args.out or Path("runs") / f"{args.algo}_{args.env}_s{args.seed}"
    if args.algo == "dagger":
        return _dagger(args, out)
    if args.resume:
        return fail("--resume continues a dagger run; SB3 training continues from its model.zip")
    args.steps = 1_000_000 if args.steps is None else args.steps
    try:
        check_env_id(args.env)
        check_at_least("--steps", args.steps, 1)
        check_at_least("--seed", args.seed, 0)
        check_at_least("--checkpoint-every", args.checkpoint_every, 0)
        if out.exists() and not out.is_dir():
            raise ValueError(f"--out {str(out)!r} is a file, not a folder")
        if args.save_to is not None:
            check_out_dir(args.save_to.parent, "--save-to's folder")
        kwargs = dict(hyperparams=parse_assignments(args.set), hyperparams_path=args.hyperparams,
                      env_kwargs=parse_assignments(args.env_kwargs),
                      shield=None if args.shield is None else parse_assignments(args.shield))
        kwargs.update(_residual_base(args.env, args.algo, kwargs["hyperparams"], args.hyperparams))
    except ValueError as e:
        return fail(e)
    if args.tune is not None:
        return _tune(args, args.out or Path("runs") / f"tune_{args.algo}_{args.env}_s{args.seed}", kwargs)
    try:
        result = train(args.env, args.algo, args.steps, args.seed, out, **kwargs, checkpoint_every=args.checkpoint_every,
                       progress=not args.no_progress, log=print)
    except (ValueError, TypeError) as e:  # a bad hyper-parameter or env override: say which
        return fail(str(e).replace("checkpoint_every", "--checkpoint-every"))
    except OSError as e:
        return fail(f"--out {str(out)!r}: {e.strerror or e}")
    info = json.loads((result.out_dir / "train.json").read_text())
    print(
        f"trained {args.algo} on {args.env} (seed {args.seed}): {result.steps} steps in {result.wall_s:.1f} s "
        f"({result.steps / max(result.wall_s, 1e-9):.0f} steps/s), env overrides {info['env_kwargs']}"
    )
    if result.episode_returns:
        print(f"mean episode return: first rollout {result.episode_returns[0]:.4g}, last {result.episode_returns[-1]:.4g}")
    print(f"wrote {result.model_path} (SB3, to continue training)\nwrote {result.policy_path} (policy file, for acting)")
    if args.save_to is not None:
        _save_copy(result.policy_path, args.save_to)
    if result.interrupted:
        from clarity_gym._signals import EXIT_STATUS, stop_message

        print(f"{stop_message(result.stopped_by)}: the saved model is the one at that point", file=sys.stderr)
        return EXIT_STATUS[result.stopped_by or "SIGINT"]
    return 0


def _save_copy(src: Path, save_to: Path) -> None:
    """``--save-to``: a copy of the policy file ``src`` (suffix ``.safetensors``)."""
    dst = save_to if save_to.suffix == ".safetensors" else save_to.with_suffix(".safetensors")
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(src, dst)
    print(f"wrote {dst} ({dst.stat().st_size / 1e6:.2f} MB, for acting)")


def _dagger(args, out: Path) -> int:
    """``--algo dagger``: :func:`clarity_gym.imitation.train_dagger` with the expert its settings name."""
    import gymnasium as gym

    from agents import make_policy
    from agents.options import parse_assignments
    from clarity_gym._signals import EXIT_STATUS, stop_message
    from clarity_gym.imitation import check_expert, load_dagger_settings, train_dagger

    from . import check_at_least, check_env_id, check_out_dir, fail

    try:
        for flag, given in (("--steps", args.steps is not None), ("--shield", args.shield is not None),
                            ("--tune", args.tune is not None), ("--checkpoint-every", args.checkpoint_every != 250_000)):
            if given:
                raise ValueError(f"{flag} does not apply to --algo dagger (its rounds are --set rounds=N)")
        check_env_id(args.env)
        check_at_least("--seed", args.seed, 0)
        settings = load_dagger_settings(args.env, args.hyperparams, parse_assignments(args.set))
        env_kwargs = {**settings.env_kwargs, **parse_assignments(args.env_kwargs)}
        if (out / "dagger.json").exists() and not args.resume:
            raise ValueError(f"--out {str(out)!r} holds a dagger run: give --resume to continue it, or another --out")
        env = gym.make(args.env, **env_kwargs)
        expert = make_policy(settings.expert, env)
        base = None if settings.base is None else make_policy(settings.base, env)
        env.close()
        check_expert(args.env, expert, settings, env_kwargs)
        check_out_dir(out)
        if args.save_to is not None:
            check_out_dir(args.save_to.parent, "--save-to's folder")
        result = train_dagger(args.env, expert, out, settings, env_kwargs=env_kwargs, base=base, seed=args.seed,
                              resume=args.resume, progress=not args.no_progress, expert_checked=True)
    except (ValueError, TypeError) as e:
        return fail(e)
    except OSError as e:
        return fail(f"--out {str(out)!r}: {e.strerror or e}")
    for r in result.history:
        print(f"round {r['round']}: beta {r['beta']:.3g}, {r['samples']} samples, loss {r['loss_last']:.4g}, "
              f"validation mean deficit {r['val_mean_deficit']:.5f}")
    if result.model_path is not None:
        print(f"best round {result.best_round} (validation {result.best_score:.5f}); wrote {result.model_path} "
              f"(team-net:{result.model_path})")
        if args.save_to is not None:
            _save_copy(result.model_path, args.save_to)
    if result.interrupted:
        print(f"{stop_message(result.stopped_by)}: the finished rounds are kept in {out}", file=sys.stderr)
        return EXIT_STATUS[result.stopped_by or "SIGINT"]
    return 0


def _residual_base(env_id: str, algo: str, overrides: dict, path) -> dict:
    """``{"residual_base": factory}`` when the hyper-parameters name a residual base (``residual = SPEC``):
    the factory ``env -> agents.make_policy(SPEC, env)``, which ``train`` calls on one env of the task."""
    import functools

    from agents import make_policy
    from clarity_gym.training import load_hyperparams

    spec = {**load_hyperparams(env_id, algo, path), **overrides}.get("residual")
    if not isinstance(spec, str) or not spec.strip():
        return {}  # none, or a bad value that train names
    return {"residual_base": functools.partial(make_policy, spec.strip())}


def _tune(args, out: Path, kwargs: dict) -> int:
    """``--tune SPEC``: the search of :func:`clarity_gym.distributed.tune_search`, on Ray."""
    from clarity_gym.distributed import check_tune, connect, tune_search

    from . import check_out_dir, fail, make_out_dir

    try:
        spec = check_tune(args.tune, args.env, args.algo, **kwargs)
        check_out_dir(out)
        with connect(spec.address, what="--tune"):
            make_out_dir(out)
            res = tune_search(args.env, args.algo, spec, out, args.seed, args.steps, kwargs, not args.no_progress)
    except ValueError as e:
        return fail(e)
    print(f"searched {res.trials} trials of {args.algo} on {args.env}; wrote {res.table}")
    if res.best is not None:
        print(f"best {res.best['metric']} {res.best['score']:.4g} ({res.best['env_steps']} env steps): "
              f"{res.best['searched']}\nwrote {res.best_dir} (model.safetensors, model.zip, best.json)")
        if args.save_to is not None:
            _save_copy(res.best_dir / "model.safetensors", args.save_to)
    if res.interrupted:
        print("interrupted: the table covers the trials at that point", file=sys.stderr)
        return 130
    return 0 if res.best is not None else 1
