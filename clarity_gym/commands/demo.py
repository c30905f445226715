"""``clarity-gym demo``: a short headless rollout of an env with a sweeping policy (or ``--policy``); prints
metrics, writes the last frame as a PNG and, with ``--record out.gif`` (or ``.mp4``), the whole episode."""

from __future__ import annotations

import os
from pathlib import Path

from .._signals import stops_cleanly


def add_parser(sub):
    p = sub.add_parser(
        "demo",
        help="headless demo rollout: print metrics, write a PNG frame",
        description="Run one headless episode of an env id with a lawnmower sweep (or --policy), print its "
        "metrics and write its last frame as frame.png; --record also writes the whole episode as a GIF or video.",
    )
    p.add_argument("--env", default="ClarityCoverage-v0", help="env id (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="episode seed (default: %(default)s)")
    p.add_argument("--steps", type=int, default=None, metavar="N", help="steps to run (default: the whole episode)")
    p.add_argument("--out", type=Path, default=Path("outputs/demo"), metavar="DIR",
                   help="output folder (default: %(default)s)")
    p.add_argument("--policy", default=None, metavar="SPEC", help="a registered policy instead of the sweep, e.g. team-greedy")
    p.add_argument("--record", type=Path, default=None, metavar="PATH",
                   help="also record the episode's frames to PATH: .gif, or .mp4 (needs imageio-ffmpeg)")
    p.add_argument("--fps", type=int, default=30, metavar="N", help="frames per second of --record (default: %(default)s)")
    p.set_defaults(func=run)


#: Animation formats of --record (imageio writes them: pillow for GIF, ffmpeg for the videos).
RECORD_SUFFIXES = (".gif", ".mp4", ".webm", ".avi")


def write_animation(path: Path, frames, fps: int) -> Path:
    """Write ``frames`` (``(H, W, 3)`` uint8 arrays) to a GIF that loops, or a video, with imageio."""
    import imageio.v3 as iio

    if path.suffix.lower() == ".gif":
        iio.imwrite(path, frames, duration=1000.0 / fps, loop=0)
    else:
        iio.imwrite(path, frames, fps=fps)
    return path


def lawnmower_action(obs, t: float, period: float = 8.0):
    """A boustrophedon sweep in velocity space, enough to show the env without any trained policy."""
    import numpy as np

    phase = (t / period) % 1.0
    vx = 1.0 if phase < 0.5 else -1.0
    return np.array([vx, 0.25], dtype=np.float32)


class Sweep:
    """SB3-style ``predict`` of the demo: :func:`lawnmower_action` at the episode's time (its recurrent
    state counts the steps of ``dt``) for a 2-D action space, else a random action."""

    def __init__(self, action_space, dt: float):
        self.action_space, self.dt = action_space, dt

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        k = 0 if state is None or (episode_start is not None and episode_start[0]) else state
        if self.action_space.shape[-1:] != (2,):
            return self.action_space.sample(), k + 1
        import numpy as np

        # a team (n_robots, 2): every robot sweeps alike
        return np.broadcast_to(lawnmower_action(observation, k * self.dt), self.action_space.shape), k + 1


@stops_cleanly
def run(args) -> int:
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    import gymnasium as gym
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import clarity_gym  # noqa: F401  (registers the env ids)
    from clarity_gym.evaluation import rollout

    from . import check_at_least, check_env_id, check_out_dir, fail, make_out_dir

    try:
        check_env_id(args.env)
        check_at_least("--seed", args.seed, 0)
        check_at_least("--steps", args.steps, 1)
        out = check_out_dir(args.out)
        check_at_least("--fps", args.fps, 1)
        if args.record is not None:
            if args.record.suffix.lower() not in RECORD_SUFFIXES:
                raise ValueError(f"--record must end in one of {list(RECORD_SUFFIXES)}, got {str(args.record)!r}")
            check_out_dir(args.record.parent, "--record's folder")
        env = gym.make(args.env, render_mode="rgb_array")
        if args.policy is None:
            policy = Sweep(env.action_space, env.unwrapped.config.dt)
        else:
            from agents import make_policy

            policy = make_policy(args.policy, env)
        make_out_dir(out)
        if args.record is not None:
            make_out_dir(args.record.parent, "--record's folder")
    except ValueError as e:
        return fail(e)
    frames = [] if args.record is not None else None
    record = None if frames is None else (lambda obs, action: frames.append(env.render()))
    ep = rollout(policy, env, args.seed, max_steps=args.steps, info=None, callback=record)
    info = ep.final_info
    frame_path = out / "frame.png"
    last = env.render()
    plt.imsave(frame_path, last)
    env.close()
    print(f"env {args.env}  seed {args.seed}  steps {ep.steps}  t {info['t']:.1f} s  return {ep.episode_return:.4f}")
    for k in ("mean_deficit", "mean_error", "fraction_at_target"):
        if k in info:
            print(f"  {k:20s} {info[k]: .4f}")
    print(f"wrote {frame_path}")
    if frames is not None:
        frames.append(last)
        print(f"wrote {write_animation(args.record, frames, args.fps)} ({len(frames)} frames at {args.fps} fps)")
    return 0
