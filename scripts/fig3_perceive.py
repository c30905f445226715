"""Fig. 3 of the paper: perceivability domain and HJB-optimal trajectories in the ocean current.

Solves the perceivability oracle (eq. HJB, HJB_bc; cached on disk) for the single integrator
(``ClarityPerceive-v0``, |u_i| <= 2) and the Dubins boat (``ClarityPerceiveDubins-v0``, v = 2,
|u| <= 1), drives both from (-2, -2), q0 = 0 with the HJB-optimal policy (eq. hjb_u), by a beam-search
plan scored by V (``--beam``, default 1000) and by the two-step lookahead, and prints, per vehicle,
V(0, x0, q0), both closed-loop q(T) in the env and the solve time (or that the value came from the cache). Writes the figure (trajectories: the
plans):
(a) the single integrator's minimum perceivable q0 over x for q* = 0.7, T = 10 s (the domain is the
states above that surface) and (a') the same at a q* where the domain is non-trivial from q0 = 0,
(b) the two optimal trajectories (Dubins headings as arrows), (c) clarity against time.

    python scripts/fig3_perceive.py [--q-star-alt 0.82] [--dt 0.05] [--turn-steps 1] [--beam 1000]
                                    [--out outputs/fig3_perceive.png]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import gymnasium as gym
import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt

import clarity_gym  # noqa: F401  (registers the env ids)
from agents import make_policy
from clarity_gym.commands.perceive import parse_grid
from clarity_gym.evaluation import rollout
from clarity_gym.oracle import SolverSettings, solve_task

VEHICLES = {"single integrator": "ClarityPerceive-v0", "Dubins boat": "ClarityPerceiveDubins-v0"}


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--si-grid", default="100x100", help="single-integrator state nodes (default: %(default)s)")
    p.add_argument("--dubins-grid", default="40x40x48", help="Dubins state nodes (default: %(default)s)")
    p.add_argument("--si-q-points", type=int, default=51)
    p.add_argument("--dubins-q-points", type=int, default=21)
    p.add_argument("--dt", type=float, default=None,
                   help="solver time step, s (default: 0.05; Dubins: heading spacing / (turn steps * max turn rate))")
    p.add_argument("--turn-steps", type=int, default=1, help="Dubins: steps a turn is held (default: %(default)s)")
    p.add_argument("--beam", type=int, default=1000, help="width of the beam-search plan (default: %(default)s)")
    p.add_argument("--q-star-alt", type=float, default=0.82, help="second q* for panel (a') (default: %(default)s)")
    p.add_argument("--cache-dir", type=Path, default=None)
    p.add_argument("--no-cache", action="store_true")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--out", type=Path, default=Path("outputs/fig3_perceive.png"))
    return p.parse_args(argv)


def main(argv=None) -> dict:
    args = parse_args(argv)
    settings = SolverSettings(dt=args.dt, progress=not args.no_progress)
    dubins_settings = SolverSettings(dt=args.dt, progress=not args.no_progress, turn_steps=args.turn_steps)
    grids = {"single integrator": (parse_grid(args.si_grid), args.si_q_points),
             "Dubins boat": (parse_grid(args.dubins_grid), args.dubins_q_points)}
    results = {}
    for name, env_id in VEHICLES.items():
        env = gym.make(env_id)
        shape, nq = grids[name]
        t0 = time.perf_counter()
        vf = solve_task(env.unwrapped.config, shape, nq, dubins_settings if "Dubins" in env_id else settings,
                        cache=not args.no_cache, cache_dir=args.cache_dir)
        wall = time.perf_counter() - t0
        cfg = env.unwrapped.config
        x0 = np.array(cfg.start + ((cfg.heading,) if cfg.dynamics == "dubins" else ()))
        v0 = float(vf.value(0.0, x0, cfg.q0))
        t1 = time.perf_counter()
        ep = rollout(make_policy("hjb", env, value_function=vf, beam=args.beam), env, 0, info=("t", "q"), states=True)
        roll = {"t": ep.info["t"], "x": ep.states, "q": ep.info["q"]}
        plan_s = time.perf_counter() - t1
        q_look = float(rollout(make_policy("hjb", env, value_function=vf), env, 0, info=("q",)).info["q"][-1])
        results[name] = dict(vf=vf, cfg=cfg, v0=v0, roll=roll, qT=float(roll["q"][-1]), wall=wall)
        solve_s = vf.info["solve_time"]
        turns = vf.info.get("turn_steps", 1)
        print(f"{name:17s} grid {vf.grid.shape}, dt {vf.dt:.3g} s{f', turns held {turns} steps' if turns > 1 else ''}: "
              f"V(0, x0, q0) = {v0:.4f} ({'>=' if v0 >= cfg.q_star else '<'} q* = {cfg.q_star}); closed-loop q(T) = "
              f"{results[name]['qT']:.4f} by a beam-{args.beam} plan ({plan_s:.1f} s), {q_look:.4f} by the two-step "
              f"lookahead ({'reached' if results[name]['qT'] >= cfg.q_star else 'missed'}); "
              + (f"value from the cache ({wall:.1f} s)" if vf.info.get("cached") else f"solved in {solve_s:.1f} s"))

    si = results["single integrator"]
    vf, cfg = si["vf"], si["cfg"]
    for q_star in (cfg.q_star, args.q_star_alt):
        qm = vf.min_perceivable_q0(q_star)
        print(f"single integrator D({q_star}, {cfg.horizon:g} s): perceivable from q0 = 0 at {np.mean(qm == 0):.1%} "
              f"of states; min perceivable q0 {np.nanmin(qm):.3f} .. {np.nanmax(qm):.3f}")
    db = results["Dubins boat"]
    qd = db["vf"].min_perceivable_q0(cfg.q_star)
    print(f"Dubins boat D({cfg.q_star}, {cfg.horizon:g} s): perceivable from q0 = 0 at {np.mean(qd == 0):.1%} "
          f"of (x1, x2, heading) nodes")

    fig, axs = plt.subplots(1, 4, figsize=(17, 4.2))
    ext = [*cfg.bounds[0], *cfg.bounds[1]]
    lo, hi = cfg.region_low, cfg.region_high
    for ax, q_star, tag in ((axs[0], cfg.q_star, "(a)"), (axs[1], args.q_star_alt, "(a')")):
        qm = vf.min_perceivable_q0(q_star)
        top = max(0.05, float(np.nanmax(qm))) if np.isfinite(qm).any() else 1.0
        im = ax.imshow(qm.T, origin="lower", extent=ext, vmin=0, vmax=top, cmap="Blues_r")
        ax.contour(vf.grid.axis(0), vf.grid.axis(1), qm.T, levels=[1e-9], colors="k", linewidths=0.8)
        ax.add_patch(plt.Rectangle(lo, hi[0] - lo[0], hi[1] - lo[1], fill=False, ec="lime", lw=2))
        ax.set(title=f"{tag} min perceivable $q_0$, $q^*$={q_star}, T={cfg.horizon:g} s", xlabel="$x_1$", ylabel="$x_2$")
        fig.colorbar(im, ax=ax, fraction=0.046)
    ax = axs[2]
    ax.add_patch(plt.Rectangle(lo, hi[0] - lo[0], hi[1] - lo[1], color="lime", alpha=0.35))
    colors = {"single integrator": "tab:orange", "Dubins boat": "tab:blue"}
    for name, r in results.items():
        x = r["roll"]["x"]
        ax.plot(x[:, 0], x[:, 1], color=colors[name], lw=1.6, label=name)
        if x.shape[1] == 3:
            k = slice(0, len(x), 20)
            ax.quiver(x[k, 0], x[k, 1], np.cos(x[k, 2]), np.sin(x[k, 2]), color=colors[name], scale=18, width=0.005)
    ax.plot(*cfg.start, "ko")
    ax.set(xlim=cfg.bounds[0], ylim=cfg.bounds[1], aspect="equal", title=f"(b) HJB-optimal trajectories (beam {args.beam})",
           xlabel="$x_1$", ylabel="$x_2$")
    ax.legend(loc="lower right", fontsize=8)
    ax = axs[3]
    for name, r in results.items():
        ax.plot(r["roll"]["t"], r["roll"]["q"], color=colors[name], label=f"{name}: q(T)={r['qT']:.3f}")
        ax.axhline(r["v0"], color=colors[name], ls=":", lw=1)
    ax.axhline(cfg.q_star, color="r", ls="--", lw=1, label=f"q* = {cfg.q_star}")
    ax.set(title="(c) clarity (dotted: V(0, x0, q0))", xlabel="t [s]", ylabel="q", ylim=(0, 1))
    ax.legend(fontsize=8)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    plt.close(fig)
    print(f"wrote {args.out}")
    return {k: {"v0": r["v0"], "qT": r["qT"], "cached": bool(r["vf"].info.get("cached")),
                "solve_time": r["vf"].info["solve_time"]} for k, r in results.items()}


if __name__ == "__main__":
    try:
        main()
    except KeyboardInterrupt:
        print("interrupted")
