"""``clarity-gym perceive``: solve the perceivability oracle (eq. HJB) for a ClarityPerceive task, print
V(0, x0, q0), the perceivability domain and the closed loop of the HJB-optimal policy; write a PNG of
the minimum perceivable initial clarity and an ``.npz`` of the value at t = 0."""

from __future__ import annotations

import os
import time
from pathlib import Path

from .._signals import stops_cleanly

VEHICLES = {"single_integrator": "ClarityPerceive-v0", "dubins": "ClarityPerceiveDubins-v0"}


def add_parser(sub):
    p = sub.add_parser(
        "perceive",
        help="perceivability oracle (HJB): domain, V(0, x0, q0), HJB closed loop",
        description="Solve the perceivability oracle (the HJB equation of the clarity task) for a ClarityPerceive "
        "env, print V(0, x0, q0), the perceivability domain and the HJB-optimal closed loop, and write a PNG of "
        "the minimum perceivable initial clarity and an .npz of the value at t = 0. Solves are cached. "
        "Details: docs/oracle.md.",
    )
    p.add_argument("--vehicle", choices=sorted(VEHICLES), default="single_integrator",
                   help="single_integrator (ClarityPerceive-v0) or dubins (ClarityPerceiveDubins-v0) "
                   "(default: %(default)s)")
    p.add_argument("--q-star", type=float, default=None, metavar="Q", help="target clarity (default: the env's, 0.7)")
    p.add_argument("--grid", default=None, metavar="SHAPE",
                   help="state nodes, e.g. 101x101 or 41x41x24 (default per vehicle)")
    p.add_argument("--q-points", type=int, default=None, metavar="N", help="clarity nodes (default per vehicle)")
    p.add_argument("--dt", type=float, default=None, metavar="S",
                   help="solver time step, s (default: 0.05; Dubins: heading spacing / (turn steps * max turn rate))")
    p.add_argument("--turn-steps", type=int, default=1, metavar="N",
                   help="Dubins: steps of dt a turn is held, landing on the next heading node (default: %(default)s)")
    p.add_argument("--beam", type=int, default=0, metavar="WIDTH",
                   help="closed loop by a beam-search plan of this width (0: two-step lookahead; default: %(default)s)")
    p.add_argument("--interpolation", choices=["cubic", "linear", "quintic"], default="cubic",
                   help="interpolation of the value between grid nodes (default: %(default)s)")
    p.add_argument("--controls-per-axis", type=int, default=3, metavar="N", help="control grid per axis (default: %(default)s)")
    p.add_argument("--cache-dir", type=Path, default=None, metavar="DIR", help="oracle cache (default: $CLARITY_GYM_CACHE or ~/.cache/clarity_gym)")
    p.add_argument("--no-cache", action="store_true", help="always solve, store nothing")
    p.add_argument("--env-kwargs", nargs="*", action="extend", default=[], metavar="KEY=VALUE", help="env config overrides, e.g. horizon=8")
    p.add_argument("--out", type=Path, default=Path("outputs/perceive"), metavar="DIR", help="output folder (default: %(default)s)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.set_defaults(func=run)


def parse_grid(text):
    if text is None:
        return None
    try:
        return tuple(int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--grid must look like 101x101 or 41x41x24, got {text!r}") from None


def rollout(env, policy, seed: int = 0) -> dict:
    """One episode; returns ``t``, ``x`` (states), ``q`` (clarity) along it and the final ``info``."""
    from ..evaluation import rollout as run_one

    ep = run_one(policy, env, seed, info=("t", "q"), states=True)
    return {"t": ep.info["t"], "x": ep.states, "q": ep.info["q"], "info": ep.final_info}


@stops_cleanly
def run(args) -> int:
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    import gymnasium as gym
    import matplotlib
    import numpy as np

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import clarity_gym  # noqa: F401
    from agents import make_policy
    from agents.options import parse_assignments

    from ..oracle import SolverSettings, solve_task
    from . import check_at_least, check_out_dir, fail, make_out_dir

    try:
        check_at_least("--beam", args.beam, 0)
        check_at_least("--turn-steps", args.turn_steps, 1)
        if args.dt is not None and not args.dt > 0:
            raise ValueError(f"--dt must be > 0, got {args.dt}")
        overrides = parse_assignments(args.env_kwargs)
        if args.q_star is not None:
            overrides["q_star"] = args.q_star
        env = gym.make(VEHICLES[args.vehicle], **overrides)
        settings = SolverSettings(dt=args.dt, interpolation=args.interpolation, progress=not args.no_progress,
                                  turn_steps=args.turn_steps)
        shape = parse_grid(args.grid)
        out = make_out_dir(check_out_dir(args.out))
        t0 = time.perf_counter()
        vf = solve_task(env.unwrapped.config, shape, args.q_points, settings, args.controls_per_axis,
                        cache=not args.no_cache, cache_dir=args.cache_dir)
    except ValueError as e:
        return fail(e)
    wall = time.perf_counter() - t0
    cfg = env.unwrapped.config
    x0 = np.array(cfg.start + ((cfg.heading,) if cfg.dynamics == "dubins" else ()))
    v0 = float(vf.value(0.0, x0, cfg.q0))
    src = "cache" if vf.info.get("cached") else f"solved in {vf.info['solve_time']:.1f} s"
    print(f"{VEHICLES[args.vehicle]}: grid {vf.grid.shape}, {vf.info['n_steps']} steps of {vf.dt:.3g} s, "
          f"{vf.info['n_controls']} controls, {vf.info['interpolation']} ({src}; {wall:.1f} s wall)")
    print(f"  V(0, x0={tuple(round(float(v), 3) for v in x0)}, q0={cfg.q0}) = {v0:.4f}  ->  q* = {cfg.q_star} "
          f"{'perceivable' if v0 >= cfg.q_star else 'NOT perceivable'}")
    q_min = vf.min_perceivable_q0(cfg.q_star)
    dom = vf.perceivability_domain(cfg.q_star)
    print(f"  perceivability domain D({cfg.q_star}, {cfg.horizon:g} s): {dom.mean():.1%} of (x, q0) nodes; "
          f"from q0 = {cfg.q0}: {np.mean(q_min <= cfg.q0):.1%} of states; "
          f"min perceivable q0 over states: {np.nanmin(q_min):.3f} .. {np.nanmax(q_min):.3f}"
          + (f" ({np.isnan(q_min).mean():.1%} of states: none)" if np.isnan(q_min).any() else ""))
    try:
        pol = make_policy("hjb", env, value_function=vf, beam=args.beam)
    except ValueError as e:
        return fail(e)
    roll = rollout(env, pol)
    qT = roll["q"][-1]
    how = f"beam-search plan, width {args.beam}" if args.beam else "two-step lookahead"
    print(f"  HJB closed loop in the env ({how}): q(T) = {qT:.4f} ({'reached' if qT >= cfg.q_star else 'missed'} q*)")

    np.savez_compressed(out / f"value_{args.vehicle}.npz", V0=vf.snapshot(0.0), q_min=q_min,
                        axes=np.array([vf.grid.axis(i) for i in range(2)]), trajectory=roll["x"], clarity=roll["q"])
    fig, ax = plt.subplots(figsize=(5.2, 4.4))
    qm = q_min if q_min.ndim == 2 else np.nanmax(q_min, axis=2)  # Dubins: worst heading
    ext = [*cfg.bounds[0], *cfg.bounds[1]]
    im = ax.imshow(qm.T, origin="lower", extent=ext, vmin=0, vmax=1, cmap="viridis")
    fig.colorbar(im, ax=ax, label="min perceivable $q_0$" + (" (worst heading)" if q_min.ndim == 3 else ""))
    lo, hi = cfg.region_low, cfg.region_high
    ax.add_patch(plt.Rectangle(lo, hi[0] - lo[0], hi[1] - lo[1], fill=False, ec="lime", lw=2))
    ax.plot(roll["x"][:, 0], roll["x"][:, 1], color="tab:orange", lw=1.5)
    ax.set(title=f"D(q*={cfg.q_star}, T={cfg.horizon:g} s), {args.vehicle}", xlabel="$x_1$", ylabel="$x_2$")
    fig.tight_layout()
    path = out / f"domain_{args.vehicle}.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    print(f"wrote {path}")
    return 0
