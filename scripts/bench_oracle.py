"""Speed and accuracy of the perceivability oracle on the Fig. 3 tasks (10 s horizon).

    python scripts/bench_oracle.py [--repeats 2] [--threads 1 2] [--reference] [--vehicles dubins]

Times, with the cache off, the benchmark solve of each vehicle with the default settings (cubic
interpolation, hold controls where the dynamics allow, 8 rate samples per step, 3 controls per axis):

- single integrator on 100 x 100 x 51 (x1, x2, q) nodes, dt = 0.05 s (target <= 15 s on the 2-core dev
  machine for the 101 x 101 x 51 grid; 100 nodes per axis put the sensing square's edges on nodes);
- Dubins boat on 40 x 40 x 24 x 21 (x1, x2, heading, q) nodes (target <= 20 s for 41 x 41 x 24 x 21),
  with dt = heading spacing / max turn rate (``--dubins-dt``, default: that), so turning feet land on
  heading nodes (no interpolation, hence no diffusion, in heading).

It reports the best of ``--repeats`` runs and the precompute share, for each ``--threads`` count, and V
at six sample points. With ``--reference`` it solves each task on a much finer, converged-in-every-
direction reference (see ``REFERENCE``) and prints max |V - V_ref| at the samples (target 2e-3).
The machine may be shared: the load average is printed with the figures.
"""

from __future__ import annotations

import argparse
import math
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
#: vehicle -> (state nodes, clarity nodes, dt; None: heading spacing / max turn rate)
BENCH = {"single_integrator": ((100, 100), 51, 0.05), "dubins": ((40, 40, 24), 21, None)}
#: vehicle -> (state nodes, clarity nodes, dt, controls per axis, rate samples) of the reference
#: (Dubins: twice the nodes in x and 4x the headings, heading-exact dt 0.065 s: 6 min, 3.6 GB to
#: precompute; it still differs by up to 0.005 from 40 x 40 x 96 and from 79 x 79 x 48, see the README.)
REFERENCE = {"single_integrator": ((199, 199), 51, 0.025, 5, 16), "dubins": ((79, 79, 96), 21, None, 3, 8)}
TARGET_S = {"single_integrator": 15.0, "dubins": 20.0}
TARGET_ERR = 2e-3


def load() -> str:
    one, five, _ = os.getloadavg()
    return f"load avg {one:.2f} (1 min) {five:.2f} (5 min) on {os.cpu_count()} CPUs"


def heading_dt(cfg: PerceiveConfig, n_headings: int) -> float:
    """The time step that turns by exactly one heading node at the maximum turn rate."""
    return 2.0 * math.pi / n_headings / cfg.max_turn_rate


def run_case(vehicle, shape, nq, dt, controls_per_axis=3, rate_samples=8, progress=False, threads=1):
    cfg = PerceiveConfig(dynamics=vehicle)
    if dt is None:
        dt = heading_dt(cfg, shape[2])
    return solve(cfg.make_problem(controls_per_axis), cfg.oracle_grid(shape, nq), cfg.horizon,
                 SolverSettings(dt=dt, rate_samples=rate_samples, progress=progress, threads=threads), cache=False)


def describe(vf) -> str:
    return (f"{'x'.join(map(str, vf.grid.shape))}, dt {vf.dt:.4g} s ({vf.info['n_steps']} steps), "
            f"{vf.info['n_controls']} controls, {vf.info['rate_samples']} rate samples")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--threads", type=int, nargs="*", default=[1], help="solver threads to time (default: 1)")
    p.add_argument("--vehicles", nargs="*", default=list(BENCH), choices=list(BENCH))
    p.add_argument("--si-dt", type=float, default=None, help="single-integrator dt (default 0.05 s)")
    p.add_argument("--dubins-dt", type=float, default=None, help="Dubins dt (default: heading spacing / max turn rate)")
    p.add_argument("--reference", action="store_true", help="also solve the converged references (minutes)")
    args = p.parse_args(argv)
    print(load())
    out = {}
    for vehicle in args.vehicles:
        shape, nq, dt = BENCH[vehicle]
        dt = {"single_integrator": args.si_dt, "dubins": args.dubins_dt}[vehicle] or dt
        for threads in args.threads:
            times, vf = [], None
            for _ in range(args.repeats):
                vf = run_case(vehicle, shape, nq, dt, threads=threads)
                times.append((vf.info["solve_time"], vf.info["precompute_time"]))
            best, pre = min(times)
            n = int(np.prod(vf.grid.shape))
            ok = "meets" if best <= TARGET_S[vehicle] else "misses"
            print(f"{vehicle:17s} {describe(vf)}, {n:,} nodes, {threads} thread(s): best {best:.2f} s of "
                  f"{[round(t, 2) for t, _ in times]} (precompute {pre:.2f} s) -> {ok} the {TARGET_S[vehicle]:g} s target"
                  f"  [{load()}]")
        x, q = SAMPLES[vehicle]
        v = vf.value(0.0, x, q)
        print(f"  V at samples: {np.round(v, 4)}")
        out[vehicle] = {"time": best, "V": v}
        if args.reference:
            r_shape, r_nq, r_dt, r_cpa, r_rs = REFERENCE[vehicle]
            t0 = time.perf_counter()
            ref = run_case(vehicle, r_shape, r_nq, r_dt, controls_per_axis=r_cpa, rate_samples=r_rs, progress=True)
            vr = ref.value(0.0, x, q)
            err = np.abs(v - vr).max()
            print(f"  reference {describe(ref)} ({time.perf_counter() - t0:.0f} s): V_ref {np.round(vr, 4)}")
            print(f"  max |V - V_ref| = {err:.4f} ({'meets' if err <= TARGET_ERR else 'misses'} the {TARGET_ERR:g} target); "
                  f"V - V_ref = {np.round(v - vr, 4)}")
            out[vehicle].update(V_ref=vr, err=err)
    return out


if __name__ == "__main__":
    try:
        main()
    except KeyboardInterrupt:
        print("interrupted")
