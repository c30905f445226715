"""Safety of learned landing with and without the clarity CBF-QP shield (docs/certificates.md).

On ``ClarityLanding-v0`` with a random site (the training task), held-out seeds 10000.. (training used the
streams of seeds 0..15), each policy lands once per seed: the nominal controller, ``cbf-qp`` (the nominal
under the shield), PPO trained without the shield, PPO trained with the shield in the loop and flown
under it, and PPO trained without it but flown under it. A shielded row runs the env wrapped in
:class:`clarity_gym.wrappers.LandingShield` (the same filter as ``cbf-qp:nominal=ppo:PATH``), whose
``info`` counts the interventions and infeasible steps. Prints a markdown table and writes a CSV of the
episodes.

    python scripts/shield_landing.py [--seeds 200] [--ppo agents/models/ppo_landing.safetensors]
        [--ppo-shield agents/models/ppo_landing_shield.safetensors] [--table-only]
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

ENV_KWARGS = {"site": "random"}
FIELDS = ("min_h", "h_violated", "landing_error", "speed", "landed", "hard_landing", "crashed", "t", "interventions",
          "infeasible_steps")


def rows(ppo: Path | None, ppo_shield: Path | None) -> list[tuple[str, str, bool]]:
    """``(label, policy spec, shielded)`` of the table."""
    out = [("nominal", "landing-nominal", False), ("cbf-qp", "landing-nominal", True)]
    if ppo is not None and ppo.exists():
        out += [("ppo", f"ppo:{ppo}", False), ("ppo (trained without) + shield", f"ppo:{ppo}", True)]
    if ppo_shield is not None and ppo_shield.exists():
        out += [("ppo + shield", f"ppo:{ppo_shield}", True)]
    return out


def run(spec: str, shielded: bool, seeds) -> list[dict]:
    import gymnasium as gym

    import clarity_gym  # noqa: F401
    from agents import make_policy
    from clarity_gym.evaluation import run_episodes
    from clarity_gym.wrappers import LandingShield

    env = gym.make("ClarityLanding-v0", **ENV_KWARGS)
    if shielded:
        env = LandingShield(env)
    policy = make_policy(spec, env)
    out = []
    for ep in run_episodes(policy, env, list(seeds), info=None):
        fi = ep.final_info
        out.append({"seed": ep.seed, **{k: float(fi.get(k, 0.0)) for k in FIELDS}})
    return out


def table(results: dict[str, list[dict]]) -> str:
    """Violations and ``min h`` over every episode; landing error and speed over the episodes that touched
    down (landed or too fast), with 95% CIs."""
    from clarity_gym.evaluation import mean_ci

    lines = ["| policy | episodes | h < 0 (violations) | min h: mean, worst | landed (≤ 1 m/s) | too fast | out of bounds "
             "| never down | landing error (m) | touchdown speed (m/s) | interventions / episode | infeasible steps / episode |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, eps in results.items():
        a = {k: np.array([e[k] for e in eps]) for k in FIELDS}
        down = (a["landed"] + a["hard_landing"]) > 0
        out = (a["crashed"] > 0) & (a["hard_landing"] == 0)

        def ci(v):
            if not len(v):
                return "–"
            m, h = mean_ci(v)
            return f"{m:.3f} ± {h:.3f}"

        lines.append(
            f"| {name} | {len(eps)} | {a['h_violated'].mean():.1%} | {a['min_h'].mean():+.4f}, {a['min_h'].min():+.4f} | "
            f"{a['landed'].mean():.0%} | {a['hard_landing'].mean():.0%} | {out.mean():.0%} | {(~down & ~out).mean():.0%} | "
            f"{ci(a['landing_error'][down])} | {ci(a['speed'][down])} | {a['interventions'].mean():.0f} | "
            f"{a['infeasible_steps'].mean():.1f} |")
    return "\n".join(lines)


def paired_error(results: dict[str, list[dict]], reference: str = "cbf-qp") -> str:
    """Each policy's landing error minus ``reference``'s on the seeds where both touched down: mean and
    95% CI of the paired differences, and the relative change (ratio of the means minus one)."""
    from clarity_gym.evaluation import mean_ci
    from clarity_gym.evaluation.stats import ratio_ci

    if reference not in results:
        return ""
    ref = {e["seed"]: e for e in results[reference] if e["landed"] + e["hard_landing"] > 0}
    lines = [f"| policy | seeds down in both | landing error − {reference} (m, paired) | relative |", "|---|---|---|---|"]
    for name, eps in results.items():
        both = [(e["landing_error"], ref[e["seed"]]["landing_error"]) for e in eps
                if name != reference and e["seed"] in ref and e["landed"] + e["hard_landing"] > 0]
        if len(both) < 2:
            continue
        a, b = np.array(both).T
        d, hd = mean_ci(a - b)
        r, hr = ratio_ci(a, b)
        lines.append(f"| {name} | {len(both)} | {d:+.4f} ± {hd:.4f} | {r:+.1%} ± {hr:.1%} |")
    return "\n".join(lines) if len(lines) > 2 else ""


def load(path: Path) -> dict[str, list[dict]]:
    results: dict[str, list[dict]] = {}
    with path.open() as f:
        for r in csv.DictReader(f):
            results.setdefault(r["policy"], []).append({"seed": int(r["seed"]), **{k: float(r[k]) for k in FIELDS}})
    return results


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=200, help="held-out seeds (default: %(default)s)")
    p.add_argument("--seed-start", type=int, default=10_000, help="first seed (default: %(default)s)")
    p.add_argument("--ppo", type=Path, default=ROOT / "agents" / "models" / "ppo_landing.safetensors",
                   help="PPO trained without the shield (default: %(default)s)")
    p.add_argument("--ppo-shield", type=Path, default=ROOT / "agents" / "models" / "ppo_landing_shield.safetensors",
                   help="PPO trained with the shield in the loop (default: %(default)s)")
    p.add_argument("--out", type=Path, default=ROOT / "outputs" / "shield_landing")
    p.add_argument("--table-only", action="store_true", help="no runs: the table from OUT/episodes.csv")
    args = p.parse_args(argv)
    seeds = range(args.seed_start, args.seed_start + args.seeds)
    if args.table_only:
        results = load(args.out / "episodes.csv")
        print(table(results) + "\n\n" + paired_error(results))
        return 0
    results = {}
    args.out.mkdir(parents=True, exist_ok=True)
    with (args.out / "episodes.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["policy", "seed", *FIELDS])
        for name, spec, shielded in rows(args.ppo, args.ppo_shield):
            t0 = time.perf_counter()
            results[name] = run(spec, shielded, seeds)
            for e in results[name]:
                w.writerow([name, e["seed"], *(e[k] for k in FIELDS)])
            f.flush()
            print(f"{name}: {len(results[name])} episodes in {time.perf_counter() - t0:.0f} s", flush=True)
    print(f"\nClarityLanding-v0 (site random), seeds {seeds[0]}..{seeds[-1]}, start (0, 10) m at rest (h = 0.062 > 0):")
    print(table(results) + "\n\n" + paired_error(results))
    print(f"\nwrote {args.out / 'episodes.csv'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
