"""``clarity-gym demo``: a short headless rollout of an env with a sweeping policy; prints metrics,
writes the last frame as a PNG."""

from __future__ import annotations

import os
from pathlib import Path


def add_parser(sub):
    p = sub.add_parser("demo", help="headless demo rollout: print metrics, write a PNG frame")
    p.add_argument("--env", default="ClarityCoverage-v0", help="env id (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=None, help="steps to run (default: the whole episode)")
    p.add_argument("--out", type=Path, default=Path("outputs/demo"), help="output folder (default: %(default)s)")
    p.set_defaults(func=run)


def lawnmower_action(obs, t: float, period: float = 8.0):
    """A boustrophedon sweep in velocity space, enough to show the env without any trained policy."""
    import numpy as np

    phase = (t / period) % 1.0
    vx = 1.0 if phase < 0.5 else -1.0
    return np.array([vx, 0.25], dtype=np.float32)


def run(args) -> int:
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    import gymnasium as gym
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import clarity_gym  # noqa: F401  (registers the env ids)

    env = gym.make(args.env, render_mode="rgb_array")
    obs, info = env.reset(seed=args.seed)
    total, n = 0.0, 0
    while True:
        action = lawnmower_action(obs, info["t"]) if env.action_space.shape == (2,) else env.action_space.sample()
        obs, r, term, trunc, info = env.step(action)
        total += r
        n += 1
        if term or trunc or (args.steps is not None and n >= args.steps):
            break
    args.out.mkdir(parents=True, exist_ok=True)
    frame_path = args.out / "frame.png"
    plt.imsave(frame_path, env.render())
    env.close()
    print(f"env {args.env}  seed {args.seed}  steps {n}  t {info['t']:.1f} s  return {total:.4f}")
    for k in ("mean_deficit", "mean_error", "fraction_at_target"):
        if k in info:
            print(f"  {k:20s} {info[k]: .4f}")
    print(f"wrote {frame_path}")
    return 0
