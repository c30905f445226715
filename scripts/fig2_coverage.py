"""Reproduce the paper's Fig. 2: three coverage controllers on ``ClarityCoverage-v0`` (the paper's setup).

(A) greedy, (B) SMC ergodic with a uniform target, (C) SMC ergodic with the clarity-based target (5 cosine
modes per axis, target computed once from the prior). Panels: clarity-map snapshots at t = 10, 25, 50 s
with the paths so far, and (d) mean(q - q_T) against t. Prints the curve at t = 5, 10, 25, 50 s, when each
curve first reaches 0, its largest value, and the time it spends within +-0.03 of 0.

The env runs the whole 50 s (``terminate_at_target=False``) so the three curves span the same horizon.

    python scripts/fig2_coverage.py [--out outputs/fig2] [--policies greedy,ergodic-uniform,ergodic-clarity]
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

import clarity_gym  # noqa: F401
from agents import make_policy
from agents.options import split_policy_specs
from clarity_gym.envs.coverage import obs_maps
from clarity_gym.evaluation import rollout

SNAPSHOTS = (10.0, 25.0, 50.0)
REPORT_TIMES = (5.0, 10.0, 25.0, 50.0)
LABELS = {"greedy": "A: greedy", "ergodic-uniform": "B: ergodic, uniform", "ergodic-clarity": "C: ergodic, clarity"}


def run_controller(spec: str, seed: int, bar) -> dict:
    env = gym.make("ClarityCoverage-v0", terminate_at_target=False)
    cfg = env.unwrapped.config
    ep = rollout(make_policy(spec, env), env, seed, info=("t", "mean_error"), observations=True, bar=bar)
    env.close()
    t, obs = ep.info["t"], ep.observations
    path = np.array([o["state"][:2] for o in obs])
    snaps = {}
    for ts in SNAPSHOTS:
        near = np.flatnonzero(np.abs(t[1:] - ts) < cfg.dt / 2) + 1
        if len(near):
            i = near[-1]
            snaps[ts] = (obs_maps(obs[i], cfg.grid_shape)[0].copy(), path[: i + 1])
    return {"t": t, "mean_error": ep.info["mean_error"], "snapshots": snaps,
            "target": obs_maps(obs[-1], cfg.grid_shape)[1], "bounds": cfg.bounds}


def curve_facts(t, e, band=0.03) -> dict:
    at = {ts: float(np.interp(ts, t, e)) for ts in REPORT_TIMES}
    cross = np.flatnonzero(e >= 0)
    dt = t[1] - t[0]
    return {
        "at": at,
        "first_zero": float(t[cross[0]]) if len(cross) else float("nan"),
        "max": float(e.max()),
        "t_max": float(t[e.argmax()]),
        "time_in_band": float(np.sum(np.abs(e) <= band) * dt),
        "band_span": (float(t[np.abs(e) <= band][0]), float(t[np.abs(e) <= band][-1])) if np.any(np.abs(e) <= band) else None,
    }


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(results)
    fig = plt.figure(figsize=(3.0 * len(SNAPSHOTS) + 4.5, 2.9 * n), dpi=110)
    outer = fig.add_gridspec(1, 2, width_ratios=[len(SNAPSHOTS), 1.9], wspace=0.18)
    gs = outer[0].subgridspec(n, len(SNAPSHOTS), wspace=0.05, hspace=0.08)
    snap_axes = []
    for i, (spec, r) in enumerate(results.items()):
        (x0, x1), (y0, y1) = r["bounds"]
        for j, ts in enumerate(SNAPSHOTS):
            ax = fig.add_subplot(gs[i, j])
            snap_axes.append(ax)
            if ts in r["snapshots"]:
                q, p = r["snapshots"][ts]
                im = ax.imshow(q.T, origin="lower", extent=(x0, x1, y0, y1), vmin=0, vmax=1, cmap="viridis")
                ax.plot(p[:, 0], p[:, 1], color="w", lw=0.6, alpha=0.8)
                ax.plot(*p[-1], "o", color="r", ms=4)
            for xe in (0.3, 0.7):
                ax.axvline(xe, color="k", lw=0.5, ls=":")
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(f"t = {ts:g} s")
            if j == 0:
                ax.set_ylabel(LABELS.get(spec, spec))
    fig.colorbar(im, ax=snap_axes, location="left", shrink=0.6, label="clarity q")
    ax = fig.add_subplot(outer[1])
    for spec, r in results.items():
        ax.plot(r["t"], r["mean_error"], label=LABELS.get(spec, spec))
    ax.axhline(0, color="k", lw=0.8, ls="--")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("mean(q - q_T)")
    ax.set_title("(d)")
    ax.legend()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("outputs/fig2"))
    ap.add_argument("--policies", default="greedy,ergodic-uniform,ergodic-clarity")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    specs = split_policy_specs(args.policies)
    n_steps = gym.make("ClarityCoverage-v0").unwrapped.config.n_steps
    results = {}
    try:
        with tqdm(total=n_steps * len(specs), unit="step") as bar:
            for spec in specs:
                bar.set_postfix_str(spec)
                results[spec] = run_controller(spec, args.seed, bar)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        if not results:
            return 130
    header = "controller".ljust(22) + "".join(f"t={ts:g}s".rjust(10) for ts in REPORT_TIMES)
    print("mean(q - q_T), paper Fig. 2(d)")
    print(header + "   first>=0   max (at t)      |e|<=0.03 for")
    facts = {}
    for spec, r in results.items():
        f = facts[spec] = curve_facts(r["t"], r["mean_error"])
        span = f"{f['time_in_band']:.1f} s in [{f['band_span'][0]:.1f}, {f['band_span'][1]:.1f}]" if f["band_span"] else "never"
        first = f"{f['first_zero']:6.1f} s" if np.isfinite(f["first_zero"]) else "   never"
        print(
            LABELS.get(spec, spec).ljust(22)
            + "".join(f"{f['at'][ts]:+10.4f}" for ts in REPORT_TIMES)
            + f"   {first}   {f['max']:+.4f} ({f['t_max']:.1f})   {span}"
        )
    png = args.out / "fig2_coverage.png"
    plot(results, png)
    with (args.out / "fig2_mean_error.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", *results])
        for i, t in enumerate(next(iter(results.values()))["t"]):
            w.writerow([f"{t:.2f}", *(f"{r['mean_error'][i]:.6f}" for r in results.values())])
    print(f"wrote {png}\nwrote {args.out / 'fig2_mean_error.csv'}")
    if len(results) < len(specs):
        return 130
    return facts


if __name__ == "__main__":
    out = main()
    raise SystemExit(out if isinstance(out, int) else 0)
