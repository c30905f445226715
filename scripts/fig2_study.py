"""Fig. 2 study: why controller C (ergodic, clarity target) trails B (ergodic, uniform) early in mean(q - q_T).

Runs the paper's Fig. 2 setup (``ClarityCoverage-v0``, 50 s, ``terminate_at_target=False``) for controllers
A (greedy), B and C under a list of reconstruction variants, each on a small ensemble of starts (the paper's
(0.2, 0.2) and jitters of 1 cm, half a cell), and scores each variant against what the paper's text says
about Fig. 2(d) (its LaTeX carries no numbers; docs/notes/fig2_study.md):

* ``band_C``: RMS of C's mean(q - q_T) on t in [20, 35] s (caption: "close to 0 for t in [20-35]");
* ``early``:  RMS of max(e_B - e_C, 0) on t in (0, 20] s (the issue's reading of the plot: C ahead of B);
* ``over_B``: RMS of max(max(e_C, 0) - e_B, 0) on t in [35, 50] s (text: C "does not overshoot like B");
* ``total``:  sqrt of the mean of the three squares.

All scores are RMS values on the grid t = 0, 0.1, ..., 50 s; lower is better, 0 meets the statement.
The text says nothing about A's curve, so A has no score (only the speed and start variants change it).

First it prints the facts behind the answer for the default setup: the signed mean error, the mean
deficit mean(max(q_T - q, 0)), the share of cells seen at least once and the share of time spent in the
q_T = 0.8 strip, for A, B, C and a boustrophedon sweep (lanes 2r apart, the best a single pass gets).

    python scripts/fig2_study.py                       # every variant, 5 starts (about 2 min on one core)
    python scripts/fig2_study.py --variants baseline,refresh --starts 1
    python scripts/fig2_study.py --list
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

import clarity_gym  # noqa: F401
from agents import make_policy
from agents.base import Policy
from agents.ergodic import ErgodicPolicy, clarity_time_density
from clarity_gym.envs.coverage import obs_maps
from clarity_gym.evaluation import rollout

GRID = np.round(np.arange(0.0, 50.0 + 1e-9, 0.1), 6)
WINDOWS = {"band_C": (20.0, 35.0), "early": (1e-9, 20.0), "over_B": (35.0, 50.0)}
FACT_TIMES = (2.0, 5.0, 10.0, 20.0, 25.0, 50.0)
JITTER = ((0.0, 0.0), (0.01, 0.0), (0.0, 0.01), (-0.01, 0.0), (0.0, -0.01))


# ----------------------------------------------------------------------------------- variants
class DiscountedErgodic(ErgodicPolicy):
    """(a) ``c_k(t)`` as an exponentially discounted time average with time constant ``tau`` seconds."""

    tau = 10.0

    def smc_step(self, pos, st):
        lam = math.exp(-self.setup.dt / self.tau)
        st["C"] *= lam
        st["t"] *= lam
        return super().smc_step(pos, st)


class WarmStartErgodic(ErgodicPolicy):
    """(c) SMC started as if it had already sampled its target for ``t0`` seconds (C = t0 mu, t = t0)."""

    t0 = 2.0

    def smc_step(self, pos, st):
        new = st["t"] == 0
        if new.any():
            st["C"][new] = self.t0 * st["mu"][new]
            st["t"][new] = self.t0
        return super().smc_step(pos, st)


class DensityErgodic(ErgodicPolicy):
    """(b) controller C with another target density ``kind`` (normalised to a pdf by the basis)."""

    kind = "deficit"

    def target_density(self, q, q_target, Q=None):
        ttc = clarity_time_density(q, q_target, self.setup.gamma, self.setup.Q if Q is None else Q, self.cap)
        if self.kind == "deficit":  # max(q_T - q, 0)
            return np.maximum(q_target - q, 0.0)
        if self.kind == "qT":  # the target map itself
            return q_target
        if self.kind == "info":  # information units 1/(1-q): time-to-clarity with Q = 0, times gamma
            return np.maximum(1.0 / (1.0 - q_target) - 1.0 / (1.0 - q), 0.0)
        if self.kind == "sqrt_ttc":
            return np.sqrt(ttc)
        if self.kind.startswith("mix"):  # (1 - w) time-to-clarity pdf + w uniform pdf
            w = float(self.kind[3:])
            return (1.0 - w) * ttc / ttc.sum((-2, -1), keepdims=True) + w / ttc[0].size
        raise ValueError(f"unknown density kind {self.kind!r}")


class Boustrophedon(Policy):
    """Lawnmower sweep, lanes along x spaced 2 r apart, at full speed: a reference, not a Fig. 2 controller."""

    def __init__(self, observation_space, action_space, config=None):
        super().__init__(observation_space, action_space, config)
        r, self.v, self.dt = config.footprint_radius, config.max_speed, config.dt
        (x0, x1), (y0, y1) = config.bounds
        pts = []
        for i, y in enumerate(np.arange(y0 + r, y1, 2 * r)):
            ends = (x0 + r, x1 - r) if i % 2 == 0 else (x1 - r, x0 + r)
            pts += [(ends[0], y), (ends[1], y)]
        self.pts = np.array(pts)

    def initial_state(self, batch_size):
        return {"i": np.zeros(batch_size, dtype=np.int64)}

    def act(self, observation, state, deterministic=True):
        x = np.asarray(observation["state"], dtype=np.float64)[:, :2]
        i = state["i"].copy()
        u = np.zeros_like(x)
        for b in range(len(x)):
            while np.linalg.norm(self.pts[i[b] % len(self.pts)] - x[b]) < 1e-3:
                i[b] += 1
            d = self.pts[i[b] % len(self.pts)] - x[b]
            n = np.linalg.norm(d)
            u[b] = d / max(n, 1e-12) * min(1.0, n / (self.v * self.dt))
        return u, {"i": i}


def ergodic(target, cls=ErgodicPolicy, opts=None, **attrs):
    """Factory ``env -> policy``: ``cls`` (with class attributes ``attrs``) for ``target`` and options."""
    klass = type(cls.__name__, (cls,), attrs) if attrs else cls
    return lambda env: klass.from_env(env, target=target, **(opts or {}))


def spec(s):
    return lambda env: make_policy(s, env)


def variants() -> dict:
    """name -> {A, B, C: factories env -> policy, env: env kwargs}."""
    base = {"A": spec("greedy"), "B": ergodic("uniform"), "C": ergodic("clarity"), "env": {}}
    V = {}

    def var(name, **kw):
        V[name] = {**base, **kw}

    def both(cls=ErgodicPolicy, opts=None, **attrs):
        return {"B": ergodic("uniform", cls, opts, **attrs), "C": ergodic("clarity", cls, opts, **attrs)}

    var("baseline")
    for tau in (5, 10, 20):
        var(f"a: discounted c_k, tau={tau} s, B and C", **both(DiscountedErgodic, tau=tau))
    var("a: discounted c_k, tau=10 s, C only", C=ergodic("clarity", DiscountedErgodic, tau=10))
    for kind in ("deficit", "qT", "info", "sqrt_ttc", "mix0.3", "mix0.5"):
        var(f"b: C density {kind}", C=ergodic("clarity", DensityErgodic, kind=kind))
    for r in (2, 5, 10):
        var(f"b: C target refresh={r} s", C=ergodic("clarity", opts={"refresh": r}))
    var("b: C density deficit, refresh=5 s", C=ergodic("clarity", DensityErgodic, {"refresh": 5}, kind="deficit"))
    var("c: warm start t0=2 s, B and C", **both(WarmStartErgodic, t0=2.0))
    var("c: twist=0, B and C", **both(opts={"twist": 0.0}))
    var("c: twist=0, wall=clip, B only", B=ergodic("uniform", opts={"twist": 0.0, "wall": "clip"}))
    var("c: wall=clip, B and C", **both(opts={"wall": "clip"}))
    for tw in (0.005, 0.02, 0.05, 0.1, 0.2):
        var(f"c: twist={tw}, B and C", **both(opts={"twist": tw}))
    for st in ((0.1, 0.1), (0.2, 0.8)):
        var(f"c: start {st}", env={"start": st})
    for v in (0.25, 0.75, 1.0):
        var(f"d: speed {v} m/s", env={"max_speed": v})
    var("e: modes=10, B and C", **both(opts={"modes": 10}))
    return V


# ----------------------------------------------------------------------------------- runs
def run(make, env_kw=None, seed=0) -> dict:
    """One 50 s episode: t, mean(q - q_T), mean deficit, share of cells seen, robot x."""
    env = gym.make("ClarityCoverage-v0", terminate_at_target=False, **(env_kw or {}))
    cfg = env.unwrapped.config
    ep = rollout(make(env), env, seed, info=("t", "mean_error"), observations=True)
    env.close()
    maps = [obs_maps(o, cfg.grid_shape) for o in ep.observations]
    q = np.stack([m[0] for m in maps]).astype(np.float64)
    qt = maps[0][1].astype(np.float64)
    return {
        "t": np.asarray(ep.info["t"], dtype=np.float64),
        "e": np.asarray(ep.info["mean_error"], dtype=np.float64),
        "deficit": np.maximum(qt - q, 0.0).mean((1, 2)),
        "seen": (q > cfg.q0 + 1e-6).mean((1, 2)),
        "x": np.array([o["state"][0] for o in ep.observations]),
    }


def on_grid(r, key="e"):
    return np.interp(GRID, r["t"], r[key])


def rms(v) -> float:
    return float(np.sqrt(np.mean(np.square(v))))


def scores(A, B, C) -> dict:
    """The three text-derived RMS scores (module docstring) and their total; A is carried for its values."""
    b, c = on_grid(B), on_grid(C)
    w = {k: (GRID >= lo) & (GRID <= hi) for k, (lo, hi) in WINDOWS.items()}
    s = {
        "band_C": rms(c[w["band_C"]]),
        "early": rms(np.maximum(b - c, 0.0)[w["early"]]),
        "over_B": rms(np.maximum(np.maximum(c, 0.0) - b, 0.0)[w["over_B"]]),
    }
    s["total"] = math.sqrt(sum(v * v for v in s.values()) / 3)
    for name, r in zip("ABC", (A, B, C)):
        for t in (10.0, 25.0, 50.0):
            s[f"{name}@{t:g}"] = float(np.interp(t, r["t"], r["e"]))
    return s


def facts(bar) -> list[dict]:
    """The default setup's A, B, C and the boustrophedon sweep at FACT_TIMES."""
    rows = []
    for name, make in (("A greedy", spec("greedy")), ("B ergodic, uniform", ergodic("uniform")),
                       ("C ergodic, clarity", ergodic("clarity")), ("boustrophedon sweep", Boustrophedon.from_env)):
        r = run(make)
        bar.update()
        row = {"controller": name}
        for t in FACT_TIMES:
            i = int(np.argmin(np.abs(r["t"] - t)))
            row[f"e@{t:g}"] = float(r["e"][i])
            row[f"deficit@{t:g}"] = float(r["deficit"][i])
            row[f"seen@{t:g}"] = float(r["seen"][i])
        row["time in 0.8 strip, 0-20 s"] = float(np.mean(r["x"][r["t"] <= 20.0] < 0.3))
        rows.append(row)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog="Scores: see the module docstring.")
    ap.add_argument("--variants", default="all",
                    help="comma-separated substrings of variant names, or 'all' (default); see --list")
    ap.add_argument("--starts", type=int, default=5, choices=range(1, len(JITTER) + 1),
                    help="start jitters per variant: the paper's start plus up to 4 offsets of 1 cm (default 5)")
    ap.add_argument("--no-facts", action="store_true", help="skip the facts table of the default setup")
    ap.add_argument("--out", type=Path, default=Path("outputs/fig2_study"), help="CSV/JSON output folder")
    ap.add_argument("--list", action="store_true", help="list the variants and exit")
    args = ap.parse_args(argv)
    V = variants()
    if args.list:
        print("\n".join(V))
        return 0
    keys = [s.strip() for s in args.variants.split(",") if s.strip()]
    names = list(V) if keys == ["all"] else [n for n in V if any(k in n for k in keys)]
    if not names:
        ap.error(f"no variant matches {args.variants!r}; see --list")
    jit = JITTER[: args.starts]
    fact_rows, table = [], {}
    n_runs = (0 if args.no_facts else 4) + len(names) * len(jit) * 3
    try:
        with tqdm(total=n_runs, unit="run", file=sys.stderr) as bar:
            if not args.no_facts:
                bar.set_postfix_str("facts")
                fact_rows = facts(bar)
            cache_A = {}
            for name in names:
                v = V[name]
                bar.set_postfix_str(name)
                per = []
                for dx, dy in jit:
                    x0, y0 = v["env"].get("start", (0.2, 0.2))
                    env_kw = {**v["env"], "start": (x0 + dx, y0 + dy)}
                    key = json.dumps(env_kw, sort_keys=True)
                    if key not in cache_A:  # A only depends on the env (its factory is the same everywhere)
                        cache_A[key] = run(v["A"], env_kw)
                    bar.update()
                    B = run(v["B"], env_kw)
                    bar.update()
                    C = run(v["C"], env_kw)
                    bar.update()
                    per.append(scores(cache_A[key], B, C))
                table[name] = {k: (float(np.mean([p[k] for p in per])), float(np.std([p[k] for p in per])))
                               for k in per[0]}
    except KeyboardInterrupt:
        print("interrupted: partial results", file=sys.stderr)
    if fact_rows:
        print("default setup (start (0.2, 0.2)): e = mean(q - q_T), deficit = mean(max(q_T - q, 0)), "
              "seen = share of cells sensed at least once")
        for row in fact_rows:
            print(f"  {row['controller']:20s} " + "  ".join(
                f"t={t:g}: e {row[f'e@{t:g}']:+.3f} def {row[f'deficit@{t:g}']:.3f} seen {row[f'seen@{t:g}']:.2f}"
                for t in (5.0, 10.0, 20.0)) + f"  | in 0.8 strip (0-20 s) {row['time in 0.8 strip, 0-20 s']:.2f}")
    if table:
        print(f"\nscores, mean ± sd over {len(jit)} start(s) (RMS on t = 0..50 s step 0.1; lower is better)")
        print(f"  {'variant':42s} {'band_C':>15s} {'early':>15s} {'over_B':>15s} {'total':>15s}"
              f" {'B@10':>7s} {'C@10':>7s} {'C@50':>7s}")
        for name, s in table.items():
            print(f"  {name:42s} " + " ".join(f"{s[k][0]:.4f}±{s[k][1]:.4f}" for k in ("band_C", "early", "over_B", "total"))
                  + "".join(f" {s[k][0]:+7.3f}" for k in ("B@10", "C@10", "C@50")))
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "fig2_study.json").write_text(json.dumps({"facts": fact_rows, "scores": table}, indent=1))
    if table:
        with (args.out / "fig2_study_scores.csv").open("w", newline="") as fh:
            w = csv.writer(fh)
            cols = list(next(iter(table.values())))
            w.writerow(["variant", *(f"{c}_{m}" for c in cols for m in ("mean", "sd"))])
            for name, s in table.items():
                w.writerow([name, *(f"{s[c][i]:.6f}" for c in cols for i in (0, 1))])
    print(f"wrote {args.out / 'fig2_study.json'}")
    return 0 if len(table) == len(names) and (fact_rows or args.no_facts) else 130


if __name__ == "__main__":
    raise SystemExit(main())
