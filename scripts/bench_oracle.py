"""Speed and accuracy of the perceivability oracle on the Fig. 3 tasks (10 s horizon).

    python scripts/bench_oracle.py [--repeats 2] [--threads 1 2] [--reference] [--ref-factor 2]

Times, with the cache off, the single integrator on 101 x 101 x 51 (x1, x2, q) nodes (target <= 15 s on
the 2-core dev machine) and the Dubins boat on 41 x 41 x 24 x 21 (x1, x2, heading, q; target <= 20 s),
both with the default settings (dt = 0.05 s, cubic interpolation, 3 controls per control axis);
reports the best of ``--repeats`` runs and the precompute share, for each ``--threads`` count. With ``--reference`` it also solves
each task on a grid ``--ref-factor`` times finer in every state axis with half the time step (same
control set), and with 5 controls per axis on the benchmark grid, and prints |V - V_ref| at sample
points (target 2e-3). The machine may be shared: the load average is printed with the figures.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

import clarity_gym  # noqa: F401
from clarity_gym.envs.perceive import PerceiveConfig
from clarity_gym.oracle import SolverSettings, solve

SAMPLES = {
    "single_integrator": (np.array([[-2, -2], [0, 0], [2, 2], [-2, 2], [0.6, -1.2], [-0.5, 1.5]], float),
                          np.array([0.0, 0.0, 0.3, 0.5, 0.2, 0.1])),
    "dubins": (np.array([[-2, -2, 0], [0, 0, 1.5], [2, 2, -1.5], [-2, 2, 3.0], [0.6, -1.2, 0.7], [-0.5, 1.5, -2.0]], float),
               np.array([0.0, 0.0, 0.3, 0.5, 0.2, 0.1])),
}
BENCH = {"single_integrator": ((101, 101), 51), "dubins": ((41, 41, 24), 21)}
TARGET_S = {"single_integrator": 15.0, "dubins": 20.0}


def load() -> str:
    one, five, _ = os.getloadavg()
    return f"load avg {one:.2f} (1 min) {five:.2f} (5 min) on {os.cpu_count()} CPUs"


def run_case(vehicle, shape, nq, dt, controls_per_axis=3, progress=False, threads=1):
    cfg = PerceiveConfig(dynamics=vehicle)
    return solve(cfg.make_problem(controls_per_axis), cfg.oracle_grid(shape, nq), cfg.horizon,
                 SolverSettings(dt=dt, progress=progress, threads=threads), cache=False)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--threads", type=int, nargs="*", default=[1], help="solver threads to time (default: 1)")
    p.add_argument("--vehicles", nargs="*", default=list(BENCH), choices=list(BENCH))
    p.add_argument("--dt", type=float, default=0.05)
    p.add_argument("--reference", action="store_true", help="also solve the finer references (slow)")
    p.add_argument("--ref-factor", type=int, default=2)
    args = p.parse_args(argv)
    print(load())
    out = {}
    for vehicle in args.vehicles:
        shape, nq = BENCH[vehicle]
        for threads in args.threads:
            times, vf = [], None
            for _ in range(args.repeats):
                vf = run_case(vehicle, shape, nq, args.dt, threads=threads)
                times.append((vf.info["solve_time"], vf.info["precompute_time"]))
            best, pre = min(times)
            n = int(np.prod(vf.grid.shape))
            ok = "meets" if best <= TARGET_S[vehicle] else "misses"
            print(f"{vehicle:17s} {'x'.join(map(str, vf.grid.shape))} = {n:,} nodes, {vf.info['n_steps']} steps, "
                  f"{vf.info['n_controls']} controls, {threads} thread(s): best {best:.2f} s of "
                  f"{[round(t, 2) for t, _ in times]} (precompute {pre:.2f} s) -> {ok} the {TARGET_S[vehicle]:g} s target"
                  f"  [{load()}]")
        x, q = SAMPLES[vehicle]
        v = vf.value(0.0, x, q)
        print(f"  V at samples: {np.round(v, 4)}")
        out[vehicle] = {"time": best, "V": v}
        if args.reference:
            f = args.ref_factor
            ref_shape = tuple((s - 1) * f + 1 if i < 2 else s * f for i, s in enumerate(shape))
            t0 = time.perf_counter()
            ref = run_case(vehicle, ref_shape, nq, args.dt / 2, progress=True)
            vr = ref.value(0.0, x, q)
            print(f"  reference {'x'.join(map(str, ref.grid.shape))}, dt {args.dt / 2:g} ({time.perf_counter() - t0:.0f} s): "
                  f"V_ref {np.round(vr, 4)}; max |V - V_ref| = {np.abs(v - vr).max():.4f} (target 2e-3)")
            rich = run_case(vehicle, shape, nq, args.dt, controls_per_axis=5, progress=True)
            vc = rich.value(0.0, x, q)
            print(f"  5 controls per axis ({rich.info['n_controls']} controls, {rich.info['solve_time']:.1f} s): "
                  f"V {np.round(vc, 4)}; max |V - V_5| = {np.abs(v - vc).max():.4f}")
            out[vehicle].update(V_ref=vr, V_5=vc)
    return out


if __name__ == "__main__":
    try:
        main()
    except KeyboardInterrupt:
        print("interrupted")
