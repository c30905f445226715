"""A lower bound on the time-averaged mean deficit that any team policy can reach, per seed, against the
team baselines on the same seeds (docs/teams.md, "How low can a team go").

The bound relaxes the team task (single-integrator robots with disk sensors) in three ways, each of which
can only lower the deficit:

1. **No decay.** ``dq/dt = gamma (1 - q)^2 - Q q^2 <= gamma (1 - q)^2``, so by comparison a cell's clarity
   without decay is at least its clarity with decay for the same exposure. Without decay the clarity is a
   function of the cell's exposure ``E = int gamma dt`` alone: ``1 / (1 - q) = 1 / (1 - q0) + E``, and the
   deficit ``d(E) = max(q_T - q(E), 0)`` is convex and decreasing in ``E``.
2. **Exposure as a budget.** A robot senses at the start of each step (rates held for ``dt``), so in one
   step it exposes at most ``K`` cells (the most cell centres a disk of its radius can hold, counted on a
   fine grid of positions with the radius widened by the grid spacing) by ``gamma dt`` each
   (``gamma = C^2 / R``). By step ``k`` the team has spent at most ``k sum_i K_i gamma_i dt`` in total, and a
   cell can have received at most ``sum_i gamma_i dt max(0, k - s_i)``, where ``s_i`` is the first step at
   which robot ``i``, flying straight at full speed, can have the cell in its footprint.
3. **Each step on its own.** The deficit at step ``k`` is at least the least total deficit over all
   exposures meeting those two limits at ``k`` (a separable convex allocation, solved exactly by bisection
   on its multiplier), without asking that the exposures of different steps come from one trajectory.

The time average of these per-step minima (steps 1..n, as :func:`clarity_gym.evaluation.evaluate` averages)
is a lower bound for every policy on that seed. Prints, over the seeds, the bound and each policy's
time-averaged mean deficit (mean and 95% CI), the bound as a fraction of the best policy, and the largest
relative improvement over that policy the bound allows.

    python scripts/team_bound.py                       # ClarityCoverageTeamDecay-v0, seeds 0..199, team-lloyd
    python scripts/team_bound.py --seeds 20 --policies team-lloyd,team-greedy
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def disk_capacity(radius: float, spacing: tuple[float, float], samples: int = 64) -> int:
    """An upper bound on the number of cell centres (a lattice of ``spacing``) within ``radius`` of any
    point: the most centres within ``radius + delta`` of the positions of a ``samples x samples`` grid over
    one lattice cell, ``delta`` the largest distance from a point to its nearest sample."""
    hx, hy = spacing
    delta = 0.5 * math.hypot(hx, hy) / samples
    reach = radius + delta
    n = int(math.ceil(reach / min(hx, hy))) + 2
    ix, iy = np.meshgrid(np.arange(-n, n + 1) * hx, np.arange(-n, n + 1) * hy, indexing="ij")
    centres = np.stack([ix.ravel(), iy.ravel()], 1)
    u = (np.arange(samples) + 0.5) / samples
    pts = np.stack(np.meshgrid(u * hx, u * hy, indexing="ij"), -1).reshape(-1, 2)
    d2 = ((pts[:, None, :] - centres[None]) ** 2).sum(-1)
    return int((d2 <= reach**2).sum(1).max())


def allocation_minimum(a, target_exposure, cap, budget, qt, iters: int = 100) -> float:
    """``min sum_c d_c(E_c)`` over ``0 <= E_c <= cap_c``, ``sum_c E_c <= budget``, with
    ``d_c(E) = max(qt_c - 1 + 1 / (a_c + E), 0)`` (``a_c = 1 / (1 - q0_c)``, ``target_exposure_c`` the
    exposure that brings cell ``c`` to ``qt_c``). Convex and separable: ``E_c(lam) = clip(lam^-1/2 - a_c, 0,
    min(cap_c, target_exposure_c))`` at the multiplier ``lam`` that spends the budget (bisection in log)."""
    top = np.minimum(cap, target_exposure)

    def spend(lam):
        return np.clip(1.0 / np.sqrt(lam) - a, 0.0, top)

    if top.sum() <= budget:
        e = top
    else:
        lo, hi = 1e-12, 1e12  # spend(lo) = top (sum > budget), spend(hi) = 0
        for _ in range(iters):
            mid = math.sqrt(lo * hi)
            if spend(mid).sum() > budget:
                lo = mid
            else:
                hi = mid
        e = spend(hi)  # within the budget
    return float(np.maximum(qt - 1.0 + 1.0 / (a + e), 0.0).sum())


def seed_bound(env, seed: int) -> float:
    """The lower bound on the time-averaged mean deficit (steps 1..n) of ``env`` (a team env) on ``seed``."""
    return float(step_bounds(env, seed).mean())


def step_bounds(env, seed: int) -> np.ndarray:
    """Lower bounds on the mean deficit after each step ``k = 1..n`` of ``env`` (a team env) on ``seed``."""
    env.reset(seed=seed)
    u = env.unwrapped
    cfg, model, st = u.config, u.model, u.state
    if cfg.dynamics != "single_integrator" or cfg.sensor != "disk":
        raise ValueError(f"the bound covers single-integrator robots with disk sensors, got {cfg.dynamics!r} / {cfg.sensor!r}")
    centres = model.grid.centers().reshape(-1, 2)
    q0 = np.asarray(st.q, np.float64).reshape(-1)
    qt = np.asarray(st.q_target, np.float64).reshape(-1)
    x0 = np.asarray(st.x[0], np.float64)[:, :2]
    speed = np.array(cfg.robot_values("max_speed"), np.float64)
    radius = np.array(cfg.robot_values("footprint_radius"), np.float64)
    gamma = cfg.C**2 / np.array(cfg.robot_values("R"), np.float64)
    lo, hi = np.asarray(cfg.bounds, np.float64).T
    spacing = tuple((hi - lo) / np.asarray(cfg.grid_shape))
    K = np.array([disk_capacity(r, spacing) for r in radius])
    dist = np.sqrt(((centres[None] - x0[:, None]) ** 2).sum(-1))  # (N, cells)
    first = np.maximum(np.ceil((dist - radius[:, None]) / (speed[:, None] * cfg.dt) - 1e-9), 0.0)  # s_i(c)
    a = 1.0 / (1.0 - q0)
    need = np.where(qt > q0, 1.0 / (1.0 - np.minimum(qt, 1 - 1e-12)) - a, 0.0)
    per_step = float((K * gamma).sum() * cfg.dt)
    out = np.empty(cfg.n_steps)
    for k in range(1, cfg.n_steps + 1):
        cap = (gamma[:, None] * cfg.dt * np.maximum(k - first, 0.0)).sum(0)
        out[k - 1] = allocation_minimum(a, need, cap, k * per_step, qt) / len(qt)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="ClarityCoverageTeamDecay-v0", help="team env id (default: %(default)s)")
    p.add_argument("--seeds", type=int, default=200, help="number of seeds (default: %(default)s)")
    p.add_argument("--seed-start", type=int, default=0, help="first seed (default: %(default)s)")
    p.add_argument("--policies", default="team-lloyd", help="comma-separated team policies to compare (default: %(default)s)")
    args = p.parse_args(argv)

    import gymnasium as gym
    from tqdm.auto import tqdm

    import clarity_gym  # noqa: F401
    from agents import make_policy, policy_factories
    from agents.options import split_policy_specs
    from clarity_gym.commands import check_at_least, check_env_id, fail
    from clarity_gym.evaluation import evaluate, mean_ci
    from clarity_gym.evaluation.stats import ratio_ci, seed_averages

    try:  # every argument checked before the bound and the episodes
        check_at_least("--seeds", args.seeds, 2)
        check_at_least("--seed-start", args.seed_start, 0)
        check_env_id(args.env)
        env = gym.make(args.env)
        if not hasattr(env.unwrapped.config, "robot_values"):
            raise ValueError(f"--env: {args.env} is not a team env id")
        specs = split_policy_specs(args.policies)
        for spec in specs:
            make_policy(spec, env)
        seeds = list(range(args.seed_start, args.seed_start + args.seeds))
        bound = np.array([seed_bound(env, s) for s in tqdm(seeds, desc="bound", unit="seed")])
    except ValueError as e:
        return fail(e)
    result = evaluate(args.env, policy_factories(specs), seeds, vector=True)
    m, h = mean_ci(bound)
    print(f"{args.env}, seeds {seeds[0]}..{seeds[-1]}: time-averaged mean deficit (steps 1..n), mean ± 95% CI")
    print("| policy | time-avg mean deficit | bound / policy (paired) | largest improvement the bound allows |")
    print("|---|---|---|---|")
    print(f"| lower bound (any policy) | {m:.5f} ± {h:.5f} | | |")
    for spec in specs:
        avg = seed_averages(result, spec, "mean_deficit")
        v = np.array([avg[s] for s in seeds])
        pm, ph = mean_ci(v)
        r, rh = ratio_ci(bound, v)
        print(f"| {spec} | {pm:.5f} ± {ph:.5f} | {1 + r:.3f} ± {rh:.3f} | {-r:.1%} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
