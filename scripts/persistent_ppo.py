"""PPO with the energy filter in the loop on ClarityPersistent-v0 (docs/persistent.md).

The training env is the native vector env (``obs_type="ego"``, the training split) wrapped in
``VectorEnergyReturn``: the learner acts, the filter keeps every robot's return to the station, so no
episode ends in a depletion. Hyper-parameters: ``[ppo."ClarityPersistent-v0"]`` of
clarity_gym/hyperparams.toml. ``--init`` warm-starts actor and critic from a policy file of the decay
benchmark (``ClarityCoverageDecay-v0``, ``obs_type="ego"``; default agents/models/ppo_coverage_decay.safetensors):
its first layers get zero weights for the two new inputs ``soc`` and ``station``, so the start acts as that
model. Writes OUT/model.safetensors (runs as ``energy-return:nominal=ppo:OUT/model.safetensors``), a policy
file per checkpoint under OUT/checkpoints/, OUT/progress.csv and OUT/train.json.

    python scripts/persistent_ppo.py --steps 1000000 --out runs/persistent_ppo [--init PATH|none] [--seed 0]
        [--set learning_rate=3e-4 clip_range=0.2]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ENV_ID = "ClarityPersistent-v0"
INIT = "agents/models/ppo_coverage_decay.safetensors"


def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1_000_000, help="env steps to train (default: %(default)s)")
    ap.add_argument("--seed", type=int, default=0, help="training seed (default: %(default)s)")
    ap.add_argument("--out", default="runs/persistent_ppo", help="output folder (default: %(default)s)")
    ap.add_argument("--init", default=INIT, help="decay-benchmark policy file to start from, or 'none' (default: %(default)s)")
    ap.add_argument("--checkpoint-every", type=int, default=131_072, help="env steps between checkpoint policy files "
                    "(0: none; default: %(default)s)")
    ap.add_argument("--horizon", type=float, default=None, help="training episode length in s (default: the env's, 600)")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                    help="hyper-parameter overrides of the table, e.g. learning_rate=3e-4 clip_range=0.2")
    return ap.parse_args(argv)


def overrides(items) -> dict:
    """``--set KEY=VALUE`` items as a dict (values read as Python literals, else kept as text); ``ValueError``
    naming the item without ``=``."""
    import ast

    out = {}
    for item in items:
        key, eq, text = item.partition("=")
        if not eq or not key.strip():
            raise ValueError(f"--set items must be KEY=VALUE, got {item!r}")
        try:
            out[key.strip()] = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            out[key.strip()] = text
    return out


def schedules(hp: dict) -> dict:
    """``learning_rate`` / ``clip_range`` given as ``"lin_X"`` (rl-zoo's linear decay from X to 0) as SB3
    schedules; ``ValueError`` naming the key for other text."""
    out = dict(hp)
    for key in ("learning_rate", "clip_range"):
        v = out.get(key)
        if isinstance(v, str):
            try:
                x = float(v[4:]) if v.startswith("lin_") else None
            except ValueError:
                x = None
            if x is None or not x > 0:
                raise ValueError(f"hyper-parameter {key!r} must be a number or 'lin_<number > 0>', got {v!r}")
            out[key] = lambda progress, x=x: progress * x
    return out


def check(args) -> None:
    """``ValueError`` naming the bad argument."""
    import math

    if args.steps < 1:
        raise ValueError(f"--steps must be >= 1, got {args.steps}")
    if args.seed < 0:
        raise ValueError(f"--seed must be >= 0, got {args.seed}")
    if args.checkpoint_every < 0:
        raise ValueError(f"--checkpoint-every must be >= 0, got {args.checkpoint_every}")
    if args.horizon is not None and not (math.isfinite(args.horizon) and args.horizon > 0):
        raise ValueError(f"--horizon must be a finite number of seconds > 0, got {args.horizon}")
    if args.init != "none" and not Path(args.init).is_file():
        raise ValueError(f"--init: no such policy file {args.init!r} (or 'none')")
    schedules(overrides(args.set))


def warm_start(model, path) -> None:
    """Copy a decay-benchmark ego policy's weights into ``model``'s, zero columns for the new inputs."""
    import torch

    from clarity_gym.policy_file import load_policy

    pf = load_policy(path)
    if pf.env_id != "ClarityCoverageDecay-v0" or pf.env_kwargs.get("obs_type") != "ego":
        raise ValueError(f"--init {path}: needs a ClarityCoverageDecay-v0 policy on obs_type='ego', got {pf.env_id} "
                         f"{pf.env_kwargs}")
    old_keys = list(pf.policy.observation_space.spaces)
    new_keys = list(model.policy.observation_space.spaces)
    sizes = {k: int(sp.shape[0]) for k, sp in model.policy.observation_space.spaces.items()}
    cols, at = [], 0  # where each old input sits in the new (sorted-key) feature vector
    for k in new_keys:
        if k in old_keys:
            cols.extend(range(at, at + sizes[k]))
        at += sizes[k]
    src = pf.policy.state_dict()
    own = model.policy.state_dict()
    with torch.no_grad():
        for k, t in own.items():
            s = src.get(k)
            if s is None:
                continue
            if t.shape == s.shape:
                t.copy_(s)
            elif t.ndim == 2 and t.shape[0] == s.shape[0] and s.shape[1] == len(cols):
                t.zero_()
                t[:, cols] = s
            else:
                raise ValueError(f"--init {path}: layer {k} {tuple(s.shape)} does not fit {tuple(t.shape)}")
    model.policy.load_state_dict(own)


def main(argv=None) -> int:
    from clarity_gym.commands import fail

    args = parse(argv)
    try:
        check(args)
    except ValueError as e:
        return fail(e)
    import gymnasium as gym
    import torch
    from gymnasium.vector import AutoresetMode
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    import clarity_gym  # noqa: F401
    from clarity_gym.policy_file import save_policy
    from clarity_gym.sb3_vec import SB3VecEnv
    from clarity_gym.training import load_hyperparams
    from clarity_gym.wrappers import VectorEnergyReturn

    torch.set_num_threads(1)
    hp = schedules({**load_hyperparams(ENV_ID, "ppo"), **overrides(args.set)})
    n_envs = hp.pop("n_envs")
    env_kwargs = {**hp.pop("env_kwargs", {}), "split": "train"}
    if args.horizon is not None:
        env_kwargs["horizon"] = args.horizon
    normalize = hp.pop("normalize_reward", False)
    policy_kwargs = hp.pop("policy_kwargs", {})
    venv = gym.make_vec(ENV_ID, num_envs=n_envs, vectorization_mode="vector_entry_point",
                        autoreset_mode=AutoresetMode.SAME_STEP, **env_kwargs)
    venv = VecMonitor(SB3VecEnv(VectorEnergyReturn(venv)))
    venv.seed(args.seed)
    if normalize:
        venv = VecNormalize(venv, norm_obs=False, norm_reward=True, gamma=hp.get("gamma", 0.99))
    model = PPO("MultiInputPolicy", venv, seed=args.seed, device="cpu", verbose=0, policy_kwargs=policy_kwargs, **hp)
    if args.init != "none":
        warm_start(model, args.init)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    model.set_logger(configure(str(out), ["csv"]))
    saved_kwargs = {k: v for k, v in env_kwargs.items() if k != "split"}

    class Checkpoints(BaseCallback):
        def __init__(self):
            super().__init__()
            self.next = args.checkpoint_every

        def _on_step(self) -> bool:
            if args.checkpoint_every and self.num_timesteps >= self.next:
                save_policy(self.model, out / "checkpoints" / f"ppo_{self.num_timesteps}.safetensors", env_id=ENV_ID,
                            env_kwargs=saved_kwargs)
                print(f"{time.strftime('%H:%M:%S')} checkpoint at {self.num_timesteps} steps", flush=True)
                self.next += args.checkpoint_every
            return True

    if args.checkpoint_every:
        save_policy(model, out / "checkpoints" / "ppo_0.safetensors", env_id=ENV_ID, env_kwargs=saved_kwargs)
    t0 = time.perf_counter()
    interrupted = False
    try:
        model.learn(total_timesteps=args.steps, callback=Checkpoints())
    except KeyboardInterrupt:
        interrupted = True
    wall = time.perf_counter() - t0
    path = save_policy(model, out / "model.safetensors", env_id=ENV_ID, env_kwargs=saved_kwargs)
    record = {"env_id": ENV_ID, "algo": "ppo", "steps": int(model.num_timesteps), "seed": args.seed, "init": args.init,
              "env_kwargs": env_kwargs, "n_envs": n_envs, "hyperparams": {k: v for k, v in hp.items()},
              "policy_kwargs": policy_kwargs, "normalize_reward": normalize, "filter": "VectorEnergyReturn()",
              "wall_s": round(wall, 1), "interrupted": interrupted}
    (out / "train.json").write_text(json.dumps(record, indent=2, default=str))
    print(f"wrote {path} ({model.num_timesteps} steps, {wall:.0f} s)")
    return 130 if interrupted else 0


if __name__ == "__main__":
    sys.exit(main())
