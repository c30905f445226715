"""Throughput of every env id: single env, SyncVectorEnv of N single envs, native vector env.

Prints env-steps/s (and, for the coverage ids, cell-updates/s: env-steps/s x cells per map; every cell's
clarity is advanced every step) for each id, backend and N, all measured in one run, with ratios to
SyncVectorEnv at the same N and to the single env, and checks the targets (native >= 3x SyncVectorEnv at
N = 64 for every id; >= 1e8 cell-updates/s on one core for coverage). Resets are timed separately
("reset ms": one reset of all N envs). Episodes autoreset inside the timed loop as they end.

The run also measures the stream bandwidth of this process (a large numpy copy and add, bytes read and
written per second, best of a few): a coverage env-step must at least read and write its clarity map and
write the two map observations (clarity and target, float32), about four passes over a map, so
bandwidth / those bytes bounds its env-steps/s; "x bound" is each coverage row's fraction of that bound.

    python scripts/bench_vector.py                       # every id, CPU, one thread, N = 16 64 256 1024
    python scripts/bench_vector.py --ids ClarityLanding-v0 --n 64
    python scripts/bench_vector.py --ids ClarityCoverage-v0 --device cuda --backends torch --n 1024 16384 65536 262144

The numpy f64 and torch backends exist for the coverage ids only (``ClarityCoverage*``,
``ClarityFieldDecay-v0`` and the battery ids ``ClarityPersistent*``; the other tasks run in float64 numpy).

With ``multi-agent-coverage`` installed (a C++/OpenMP batched 4-agent coverage env on a 32 x 32 map; the
``bench`` extra), its ``BatchedGridEnv`` runs in the same run at every N beside the team ids (global
communication, the shape of ``ClarityCoverageTeamDecay-v0``), and each team row prints its ratio to it
("x peer"); ``--no-peer`` leaves it out.

Writes ``outputs/bench_vector.csv``. Ctrl-C stops early and still prints what was measured.
"""

from __future__ import annotations

import argparse
import os
import sys

# One core for the one-core figure: fix the thread pools before numpy/torch load them.
_THREADS = "1"
if "--threads" in sys.argv:
    _THREADS = sys.argv[sys.argv.index("--threads") + 1]
for _v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[_v] = _THREADS

import csv  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

import clarity_gym  # noqa: E402,F401

BACKENDS = ("single", "sync", "numpy", "numpy64", "torch")
LABELS = {
    "single": "single env",
    "sync": "SyncVectorEnv",
    "numpy": "native numpy f32",
    "numpy64": "native numpy f64",
    "torch": "native torch f32",
}


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--ids", nargs="+", default=list(clarity_gym.ENV_IDS), choices=clarity_gym.ENV_IDS, help="env ids")
    p.add_argument("--n", type=int, nargs="+", default=[16, 64, 256, 1024], help="numbers of envs")
    p.add_argument("--backends", nargs="+", default=list(BACKENDS), choices=BACKENDS)
    p.add_argument("--device", default="cpu", help="torch device of the 'torch' backend (cpu, cuda, ...)")
    p.add_argument("--seconds", type=float, default=1.0, help="timed seconds per measurement (best of --repeats)")
    p.add_argument("--repeats", type=int, default=3, help="timed repeats per measurement; the best is kept")
    p.add_argument("--threads", type=int, default=1, help="CPU threads for numpy/torch (default 1: the one-core figure)")
    p.add_argument("--no-peer", action="store_true", help="leave out multi-agent-coverage even when installed")
    p.add_argument("--out", default="outputs/bench_vector.csv")
    return p.parse_args(argv)


#: Backends every id has; the coverage ids also have float64 maps and torch.
COMMON = ("single", "sync", "numpy")


def is_coverage(env_id):
    """The ids of the coverage model (one robot or a team, with or without a field or a battery)."""
    return env_id.startswith(("ClarityCoverage", "ClarityField", "ClarityPersistent"))


def has_torch(env_id):
    """The coverage ids (one robot or a team, fields and batteries too) run on torch too."""
    return is_coverage(env_id)


def make(env_id, backend, n, device):
    if backend == "single":
        return gym.make(env_id)
    if backend == "sync":
        return gym.make_vec(env_id, num_envs=n, vectorization_mode="sync")
    if not is_coverage(env_id):
        return gym.make_vec(env_id, num_envs=n)
    if backend == "numpy":
        return gym.make_vec(env_id, num_envs=n, dtype="float32")
    if backend == "numpy64":
        return gym.make_vec(env_id, num_envs=n, dtype="float64")
    return gym.make_vec(env_id, num_envs=n, dtype="float32", device=device)


def measure(env_id, backend, n, args, sync_device):
    """(env-steps/s, reset seconds) for one id, backend and batch size."""
    env = make(env_id, backend, n, args.device)
    t0 = time.perf_counter()
    env.reset(seed=0)
    sync_device()
    reset_s = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    batch = 1 if backend == "single" else n
    shape = env.action_space.shape
    actions = [rng.uniform(-1, 1, shape).astype(np.float32) for _ in range(8)]
    if backend == "torch":
        import torch

        actions = [torch.as_tensor(a, device=args.device) for a in actions]
    if backend == "single":
        def step(a):
            out = env.step(a)
            if out[2] or out[3]:
                env.reset()
    else:
        step = env.step
    best = best_rate(step, actions, batch, args, sync_device)
    env.close()
    return best, reset_s


def best_rate(step, actions, batch, args, sync_device=lambda: None) -> float:
    """Env-steps/s of ``step`` over the ``actions`` in turn (``batch`` envs a call), after three warm-up
    calls: the best of ``args.repeats`` timings of at least ``args.seconds`` each."""
    for a in actions[:3]:
        step(a)
    sync_device()
    best = 0.0
    for _ in range(args.repeats):
        k, t0 = 0, time.perf_counter()
        while True:
            for a in actions:
                step(a)
            k += len(actions)
            sync_device()
            dt = time.perf_counter() - t0
            if dt >= args.seconds:
                break
        best = max(best, k * batch / dt)
    return best


PEER = "multi-agent-coverage"


def peer_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("multi_agent_coverage") is not None


def measure_peer(n, args):
    """(env-steps/s, reset seconds) of multi-agent-coverage's ``BatchedGridEnv`` (4 agents, 32 x 32, global
    communication, autoreset) at ``n`` envs, timed as :func:`measure` times ours."""
    from multi_agent_coverage.env_wrapper import BatchedGridEnv

    env = BatchedGridEnv(num_envs=n, n_agents=4, map_size=32, device="cpu", seed=0, global_comms=True)
    t0 = time.perf_counter()
    env.reset(seed=0)
    reset_s = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    actions = [rng.uniform(-1, 1, (n, 4, 2)).astype(np.float32) for _ in range(8)]
    return best_rate(env.step, actions, n, args), reset_s


def is_team(env_id):
    return env_id.startswith("ClarityCoverageTeam")


def stream_bandwidth(mib: int = 64, repeats: int = 5) -> dict:
    """Bytes read and written per CPU second by a numpy copy (``b = a``: 2 x size) and add
    (``c = a + b``: 3 x size) of float32 arrays of ``mib`` MiB each, best of ``repeats``."""
    n = mib * 2**20 // 4
    a, b, c = np.ones(n, np.float32), np.ones(n, np.float32), np.empty(n, np.float32)
    out = {}
    for name, passes, op in (("copy", 2, lambda: np.copyto(c, a)), ("add", 3, lambda: np.add(a, b, out=c))):
        op()
        best = math.inf
        for _ in range(repeats):
            t0 = time.process_time()
            op()
            best = min(best, time.process_time() - t0)
        out[name] = passes * a.nbytes / max(best, 1e-9)
    return out


def step_bytes(env_id, backend) -> int:
    """The fewest bytes a coverage env-step moves: its clarity map(s) read and written (the maps' dtype) and
    the clarity and target observations written (float32); 0 for the other tasks."""
    if not is_coverage(env_id):
        return 0
    cfg = gym.make(env_id).unwrapped.config
    cells = int(np.prod(cfg.grid_shape))
    maps = cfg.n_robots if getattr(cfg, "sharing", "global") == "range" else 1
    item = 4 if backend in ("numpy", "torch") else 8  # single env and SyncVectorEnv: float64 maps
    return maps * cells * (2 * item + 4) + cells * 4


def main(argv=None):
    args = parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    use_cuda = "torch" in args.backends and torch.device(args.device).type == "cuda"

    def sync_device():
        if use_cuda:
            torch.cuda.synchronize()

    jobs = []
    for env_id in args.ids:
        backends = [b for b in args.backends if (is_coverage(env_id) or b in COMMON) and (b != "torch" or has_torch(env_id))]
        jobs += [(env_id, "single", 1)] if "single" in backends else []
        jobs += [(env_id, b, n) for n in args.n for b in backends if b != "single"]
    peer = not args.no_peer and peer_available() and any(is_team(i) for i in args.ids)
    if peer:
        jobs += [(PEER, PEER, n) for n in args.n]
    dev = torch.cuda.get_device_name(args.device) if use_cuda else f"{os.cpu_count()} CPU cores"
    print(f"throughput; {dev}; threads={args.threads}; best of {args.repeats} x {args.seconds} s")
    bw = stream_bandwidth()
    print(f"stream bandwidth (this process, one thread): copy {bw['copy'] / 1e9:.3g} GB/s, add {bw['add'] / 1e9:.3g} GB/s")
    rows = []
    try:
        for env_id, backend, n in tqdm(jobs, desc="bench", unit="run", leave=False):
            if backend == PEER:
                rate, reset_s = measure_peer(n, args)
                rows.append(dict(env_id=PEER, backend=PEER, n=n, env_steps_per_s=rate, cell_updates_per_s=rate * 1024,
                                 reset_ms=reset_s * 1e3))
                continue
            rate, reset_s = measure(env_id, backend, n, args, sync_device)
            cells = int(np.prod(gym.make(env_id).unwrapped.config.grid_shape)) if is_coverage(env_id) else 0
            rows.append(dict(env_id=env_id, backend=backend, n=n, env_steps_per_s=rate,
                             cell_updates_per_s=rate * cells if cells else float("nan"), reset_ms=reset_s * 1e3))
    except KeyboardInterrupt:
        print("interrupted: partial results", file=sys.stderr)
    again = stream_bandwidth()  # once more at the end: the bound is the better of the two runs
    bound = max(bw["copy"], bw["add"], again["copy"], again["add"])
    print(f"stream bandwidth at the end: copy {again['copy'] / 1e9:.3g} GB/s, add {again['add'] / 1e9:.3g} GB/s; "
          f"bound {bound / 1e9:.3g} GB/s")
    for r in rows:
        on_gpu = r["backend"] == "torch" and use_cuda
        nbytes = 0 if r["backend"] == PEER or on_gpu else step_bytes(r["env_id"], r["backend"])
        r["bytes_per_step"] = nbytes
        r["x_bound"] = r["env_steps_per_s"] * nbytes / bound if nbytes else float("nan")

    peer_rate = {r["n"]: r["env_steps_per_s"] for r in rows if r["backend"] == PEER}
    if peer_rate:
        print(f"\n{PEER} (C++/OpenMP, 4 agents, 32 x 32, global communication)")
        for n, v in peer_rate.items():
            print(f"{'BatchedGridEnv':<18}{n:>7}{v:>14.4g}")
    for env_id in args.ids:
        part = [r for r in rows if r["env_id"] == env_id]
        if not part:
            continue
        single = next((r["env_steps_per_s"] for r in part if r["backend"] == "single"), None)
        sync = {r["n"]: r["env_steps_per_s"] for r in part if r["backend"] == "sync"}
        print(f"\n{env_id}")
        with_peer = bool(peer_rate) and is_team(env_id)
        print(f"{'backend':<18}{'N':>7}{'env-steps/s':>14}{'cell-upd/s':>12}{'x sync':>9}{'x single':>10}{'reset ms':>10}"
              f"{'x bound':>9}" + (f"{'x peer':>9}" if with_peer else ""))
        for r in part:
            xs = r["env_steps_per_s"] / sync[r["n"]] if r["n"] in sync and r["backend"] != "single" else float("nan")
            x1 = r["env_steps_per_s"] / single if single else float("nan")
            r["x_sync"], r["x_single"] = xs, x1
            label = LABELS[r["backend"]] if is_coverage(env_id) or r["backend"] != "numpy" else "native numpy f64"
            label += f" ({args.device})" if r["backend"] == "torch" and args.device != "cpu" else ""
            r["x_peer"] = r["env_steps_per_s"] / peer_rate[r["n"]] if with_peer and r["n"] in peer_rate and r["backend"] in ("numpy", "numpy64", "torch") else float("nan")
            print(f"{label:<18}{r['n']:>7}{r['env_steps_per_s']:>14.4g}{r['cell_updates_per_s']:>12.3g}{xs:>9.2f}{x1:>10.2f}{r['reset_ms']:>10.1f}"
                  f"{r['x_bound']:>9.3f}" + (f"{r['x_peer']:>9.2f}" if with_peer else ""))
        native = [r for r in part if r["backend"] in ("numpy", "numpy64", "torch")]
        at64 = [r for r in native if r["n"] == 64 and 64 in sync]
        if at64:
            best = max(at64, key=lambda r: r["x_sync"])
            ok = best["x_sync"] >= 3.0
            print(f"target native >= 3x SyncVectorEnv at N=64: {best['backend']} {best['x_sync']:.1f}x  {'PASS' if ok else 'FAIL'}")
        if native and env_id.startswith(("ClarityCoverage", "ClarityField")):  # the target's ids (no battery)
            best = max(native, key=lambda r: r["cell_updates_per_s"])
            ok = best["cell_updates_per_s"] >= 1e8
            print(f"target >= 1e8 cell-updates/s (threads={args.threads}): {LABELS[best['backend']]} N={best['n']} "
                  f"{best['cell_updates_per_s']:.3g}  {'PASS' if ok else 'FAIL'}")
            bt = [r for r in native if r["backend"] == "torch"]
            if use_cuda and bt:
                b = max(bt, key=lambda r: r["env_steps_per_s"])
                print(f"GPU goal >= 1e6 env-steps/s: N={b['n']} {b['env_steps_per_s']:.3g}  {'PASS' if b['env_steps_per_s'] >= 1e6 else 'FAIL'}")

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["env_id", "backend", "n", "env_steps_per_s", "cell_updates_per_s", "x_sync", "x_single", "reset_ms",
                                          "bytes_per_step", "x_bound", "x_peer"])
        w.writeheader()
        w.writerows({k: r.get(k) for k in w.fieldnames} for r in rows)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
