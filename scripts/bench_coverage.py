"""Throughput of ``gym.make("ClarityCoverage-v0")`` with random actions: env steps/s and cell-updates/s.

    python scripts/bench_coverage.py [--steps 20000] [--grid 50]

Runs on one thread; the target on the reference 2-core machine is >= 10,000 steps/s at 50 x 50.
The clarity map update alone (decay of every cell plus the exact step in the footprint window) is timed
separately, and so is a full exact step of every cell for comparison.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import clarity_gym  # noqa: E402, F401
from clarity_gym.clarity import clarity_step  # noqa: E402
from clarity_gym.grid import update_clarity_map  # noqa: E402


def timeit(fn, n):
    fn()
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / n


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--grid", type=int, default=50)
    ap.add_argument("--repeats", type=int, default=3, help="best of this many runs")
    args = ap.parse_args(argv)

    env = gym.make("ClarityCoverage-v0", grid_shape=(args.grid, args.grid))
    cells = args.grid * args.grid
    actions = np.random.default_rng(0).uniform(-1, 1, (args.steps, 2)).astype(np.float32)
    best = 0.0
    for _ in range(args.repeats):
        env.reset(seed=0)
        t = time.perf_counter()
        for a in actions:
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()
        best = max(best, args.steps / (time.perf_counter() - t))
    print(f"ClarityCoverage-v0 {args.grid}x{args.grid}: {best:,.0f} steps/s (best of {args.repeats}), {best * cells:,.3g} cell-updates/s")

    m = env.unwrapped.model
    st = m.reset(np.random.default_rng(0))
    x = st.x[:, 0]  # the one robot's state (B, n)
    n = 5000
    t_map = timeit(lambda: update_clarity_map(st.q, 0.001, x, m.sensor, m.grid, 0.1), n)
    centers = m.grid.centers()[None]

    def full_map():  # the same update without the window: gamma and the exact step for every cell
        gamma = m.sensor.information_rate(x[:, None, None, :], centers)
        return clarity_step(st.q, gamma, 0.001, 0.1)

    t_full = timeit(full_map, n)
    print(f"clarity map update: windowed {1e6 * t_map:.1f} us/step, every cell {1e6 * t_full:.1f} us/step "
          f"(ratio {t_full / t_map:.2f})")
    print(f"env step total: {1e6 / best:.1f} us/step")
    return best


if __name__ == "__main__":
    main()
