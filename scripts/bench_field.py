"""Step cost of the coverage field (truth and estimate beside the clarity map), measured in one run.

- ``independent``: ``ClarityCoverage-v0`` (50 x 50 cells) with clarity alone and with ``field="brownian"``
  (the truth advanced every step, the per-cell Kalman estimate updated in the footprint, ``rmse`` in the
  info), as the single env and as the native vector env at ``--n`` envs; the two configs alternate, the
  best of ``--repeats`` is kept, and the ratio is field / clarity alone (target <= 1.3).
- ``correlated``: ``correlation="gp"`` on 32 x 32 cells (the dense joint covariance of 1024 cells), single
  env steps/s (target >= 300 on one core) and the native vector env's env-steps/s at ``--n`` envs.

    python scripts/bench_field.py
    python scripts/bench_field.py --parts independent --n 64 --repeats 7

One CPU thread by default (``--threads``). Ctrl-C stops early and prints what was measured.
"""

from __future__ import annotations

import argparse
import os
import sys

_THREADS = sys.argv[sys.argv.index("--threads") + 1] if "--threads" in sys.argv else "1"
for _v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[_v] = _THREADS

import time  # noqa: E402

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import clarity_gym  # noqa: E402,F401

BASE = dict(terminate_at_target=False, horizon=1e4)
CORRELATED = dict(grid_shape=(32, 32), field="brownian", correlation="gp", correlation_length_scale=0.1)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--parts", nargs="+", default=["independent", "correlated"], choices=["independent", "correlated"])
    p.add_argument("--n", type=int, default=64, help="envs of the native vector env (default 64)")
    p.add_argument("--steps", type=int, default=300, help="steps per timed run (default 300)")
    p.add_argument("--repeats", type=int, default=5, help="timed runs per config; the best is kept (default 5)")
    p.add_argument("--threads", type=int, default=1, help="CPU threads for numpy/torch (default 1)")
    args = p.parse_args(argv)
    for name in ("n", "steps", "repeats", "threads"):
        if getattr(args, name) < 1:
            p.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    return args


def _actions(shape, steps, seed=0):
    return np.random.default_rng(seed).uniform(-1, 1, (steps, *shape)).astype(np.float32)


def _timer(env, steps, n=1):
    """A function timing ``steps`` steps of the reset ``env`` (``n`` envs): seconds per env-step."""
    env.reset(seed=0)
    acts = _actions(env.action_space.shape, steps)

    def run():
        t = time.perf_counter()
        for a in acts:
            env.step(a)
        return (time.perf_counter() - t) / (steps * n)

    return run


def _single(kw, steps):
    return _timer(gym.make("ClarityCoverage-v0", **BASE, **kw).unwrapped, steps)


def _vector(kw, n, steps):
    return _timer(gym.make_vec("ClarityCoverage-v0", num_envs=n, **BASE, **kw), steps, n)


def _best_alternating(runs: dict, repeats: int) -> dict:
    """Best time per key, the keys' runs interleaved so that load changes hit them alike."""
    best = {k: float("inf") for k in runs}
    for _ in range(repeats):
        for k, run in runs.items():
            best[k] = min(best[k], run())
    return best


def independent(args):
    print(f"independent cells, 50 x 50, best of {args.repeats} x {args.steps} steps (alternating)")
    print(f"{'env':<26}{'clarity alone':>16}{'truth + estimate':>18}{'ratio':>8}")
    for label, make in (("single env", lambda kw: _single(kw, args.steps)), (f"native vector, N={args.n}", lambda kw: _vector(kw, args.n, args.steps))):
        best = _best_alternating({"clarity": make({}), "field": make({"field": "brownian"})}, args.repeats)
        a, b = best["clarity"], best["field"]
        print(f"{label:<26}{a * 1e6:>13.1f} us{b * 1e6:>15.1f} us{b / a:>8.2f}")


def correlated(args):
    print(f"correlated (gp) filter, 32 x 32 cells (n = 1024), best of {args.repeats}")
    single = _best_alternating({"s": _single(CORRELATED, max(20, args.steps // 5))}, args.repeats)["s"]
    print(f"{'single env':<26}{1.0 / single:>10.0f} steps/s")
    vec = _best_alternating({"v": _vector(CORRELATED, args.n, max(5, args.steps // 30))}, max(1, args.repeats // 2))["v"]
    print(f"{f'native vector, N={args.n}':<26}{1.0 / vec:>10.0f} env-steps/s")


def main(argv=None):
    args = parse_args(argv)
    try:
        for part in args.parts:
            {"independent": independent, "correlated": correlated}[part](args)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
