"""Throughput of the correlated (GP) cell filter :class:`clarity_gym.field.gp.CorrelatedFilter`: filter
steps/s on a square grid with a disk footprint of about ``--cells`` cells per robot.

    python scripts/bench_field_gp.py [--grid 32] [--batch 1,64] [--steps 200] [--backend numpy,torch]
                                     [--dtype float64,float32] [--length-scale 0.1]

Run as a script it uses one thread (BLAS and torch). Each robot takes a random walk; its footprint cells and rates come
from :func:`~clarity_gym.grid.sensor_windows` and the sensor, padded with ``gamma = 0`` to a common ``k``
per step, and are prepared before the clock starts. A configuration runs ``--steps`` steps (fewer when
they would take more than ``--seconds``), split into ``--repeats`` runs; the table shows the best run.
``rows/s`` is ``batch x steps/s``.
"""

from __future__ import annotations

import os

if __name__ == "__main__":  # one BLAS thread, set before numpy loads
    for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[_var] = "1"

import argparse
import math
import time

import numpy as np

from clarity_gym.field.gp import CorrelatedFilter
from clarity_gym.grid import Grid, sensor_windows
from clarity_gym.sensing import DiskFootprint


def footprints(grid: Grid, sensor, batch: int, steps: int, rng):
    """Per step ``(gamma (B, k), idx (B, k), z (B, k))`` of ``batch`` robots on random walks."""
    pos = rng.uniform(0.0, 1.0, (batch, 2))
    out = []
    for _ in range(steps):
        pos = np.clip(pos + rng.normal(0.0, 0.03, pos.shape), 0.0, 1.0)
        rows, cols, pts = sensor_windows(grid, sensor.reach, pos)
        gam = np.broadcast_to(sensor.information_rate(pos[:, None, None, :], pts), (batch, rows.shape[1], cols.shape[1]))
        cells = (rows[:, :, None] * grid.shape[1] + cols[:, None, :]).reshape(batch, -1)
        gam = gam.reshape(batch, -1)
        k = int((gam > 0).sum(1).max())
        order = np.argsort(gam <= 0, axis=1, kind="stable")[:, :k]  # the measured cells first
        out.append((np.take_along_axis(gam, order, 1), np.take_along_axis(cells, order, 1), rng.normal(0.0, 1.0, (batch, k))))
    return out


def bench(grid, sensor, backend, dtype, batch, steps, repeats, seconds, length_scale, Q=0.05, dt=0.1, seed=0):
    """``(best steps/s, mean k, steps timed)`` of one configuration."""
    import torch

    torch.set_num_threads(1)
    device = None if backend == "numpy" else "cpu"
    filt = CorrelatedFilter(grid, length_scale, nu=1.5, device=device, dtype=dtype)
    data = footprints(grid, sensor, batch, steps + 3, np.random.default_rng(seed))
    if device is not None:
        data = [tuple(torch.as_tensor(a) for a in d) for d in data]
    mu, S = filt.prior(0.3, batch)
    for gam, idx, z in data[:3]:  # warm up
        mu, S = filt.step(mu, S, Q, gam, idx, z, dt)
    t = time.perf_counter()
    filt.step(mu, S, Q, *data[3], dt)
    per_step = time.perf_counter() - t
    n = max(repeats, min(steps, int(seconds / max(per_step, 1e-9))))
    run = max(1, n // repeats)
    best = 0.0
    for r in range(repeats):
        chunk = data[3 + r * run : 3 + (r + 1) * run] or data[3 : 3 + run]
        t = time.perf_counter()
        for gam, idx, z in chunk:
            mu, S = filt.step(mu, S, Q, gam, idx, z, dt)
        best = max(best, len(chunk) / (time.perf_counter() - t))
    k = float(np.mean([(np.asarray(d[0]) > 0).sum(1).mean() for d in data]))
    return best, k, run * repeats


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grid", type=int, default=32, help="cells per side")
    ap.add_argument("--batch", default="1,64", help="comma-separated batch sizes")
    ap.add_argument("--steps", type=int, default=200, help="steps per configuration (at most)")
    ap.add_argument("--backend", default="numpy,torch", help="numpy and/or torch (CPU)")
    ap.add_argument("--dtype", default="float64,float32")
    ap.add_argument("--length-scale", type=float, default=0.1)
    ap.add_argument("--cells", type=float, default=30.0, help="footprint size in cells")
    ap.add_argument("--repeats", type=int, default=3, help="runs per configuration; the best is shown")
    ap.add_argument("--seconds", type=float, default=3.0, help="time budget per configuration")
    args = ap.parse_args(argv)

    grid = Grid((args.grid, args.grid))
    radius = math.sqrt(args.cells * grid.cell_area / math.pi)
    sensor = DiskFootprint(radius=radius)
    n = args.grid * args.grid
    print(f"CorrelatedFilter {args.grid}x{args.grid} (n = {n}), length_scale {args.length_scale}, disk footprint ~{args.cells:g} cells, 1 thread")
    print(f"{'backend':8} {'dtype':8} {'batch':>5} {'k':>5} {'steps':>5} {'steps/s':>9} {'rows/s':>9} {'ms/step':>8}")
    results = []
    for backend in args.backend.split(","):
        for dtype in args.dtype.split(","):
            for batch in (int(b) for b in args.batch.split(",")):
                rate, k, done = bench(grid, sensor, backend, dtype, batch, args.steps, args.repeats, args.seconds, args.length_scale)
                results.append((backend, dtype, batch, rate))
                print(f"{backend:8} {dtype:8} {batch:5d} {k:5.1f} {done:5d} {rate:9.1f} {rate * batch:9.1f} {1e3 / rate:8.2f}", flush=True)
    return results


if __name__ == "__main__":
    main()
