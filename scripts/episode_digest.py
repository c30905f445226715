"""Digests of whole episodes of every env id (single and vector, with autoresets), to compare two trees
bitwise: ``python scripts/episode_digest.py --out a.json`` in each, then ``--compare a.json b.json``.

Each case steps seeded random actions through full episodes (two autoresets in the vector env) and
hashes every observation, reward, flag and info value in float64 bytes.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

import clarity_gym  # noqa: F401

#: (id, config overrides) of the cases: every id with its option families.
CASES = [
    ("ClarityCoverage-v0", {}),
    ("ClarityCoverage-v0", {"obs_type": "ego"}),
    ("ClarityCoverage-v0", {"dynamics": "dubins"}),
    ("ClarityCoverage-v0", {"field": "brownian"}),
    ("ClarityCoverage-v0", {"field": "stgp", "correlation": "gp", "grid_shape": (12, 12), "horizon": 3.0}),
    ("ClarityCoverageDecay-v0", {}),
    ("ClarityCoverageDecay-v0", {"obs_type": "ego", "obs_keys": ("decay",)}),
    ("ClarityFieldDecay-v0", {}),
    ("ClarityCoverageTeam-v0", {}),
    ("ClarityCoverageTeam-v0", {"sharing": "range", "comm_radius": 0.3}),
    ("ClarityCoverageTeam-v0", {"obs_type": "ego", "min_separation": 0.05}),
    ("ClarityCoverageTeam-v0", {"max_speed": (0.5, 0.3, 0.4, 0.2), "R": (0.5, 0.2, 0.5, 1.0)}),
    ("ClarityCoverageTeamDecay-v0", {}),
    ("ClarityCoverageTeamDecay-v0", {"field": "brownian", "obs_keys": ("decay", "estimate")}),
    ("ClarityCoverageTeam-v0", {"n_robots": 1}),
    ("ClarityLanding-v0", {}),
    ("ClarityPerceive-v0", {}),
    ("ClarityPerceiveDubins-v0", {}),
]


def _feed(h, value):
    if isinstance(value, dict):
        for k in sorted(value):
            h.update(str(k).encode())
            _feed(h, value[k])
    elif isinstance(value, (list, tuple)):
        for v in value:
            _feed(h, v)
    else:
        a = np.asarray(value)
        h.update(a.astype(np.float64).tobytes() if a.dtype.kind in "biuf" else str(a.tolist()).encode())


def digest(env_id: str, kwargs: dict, vector: bool, steps: int, infos: bool = True) -> str:
    h = hashlib.sha256()
    rng = np.random.default_rng(0)
    if vector:
        env = gym.make_vec(env_id, num_envs=3, vectorization_mode="vector_entry_point", dtype="float64", **kwargs)
        obs, info = env.reset(seed=7)
    else:
        env = gym.make(env_id, **kwargs)
        obs, info = env.reset(seed=7)
    _feed(h, (obs, info) if infos else obs)
    space = env.action_space
    for _ in range(steps):
        a = rng.uniform(space.low, space.high).astype(space.dtype)
        out = env.step(a)
        _feed(h, out if infos else out[:4])
        if not vector and (out[2] or out[3]):
            again = env.reset()
            _feed(h, again if infos else again[0])
    env.close()
    return h.hexdigest()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", help="write the digests to this JSON file")
    p.add_argument("--compare", nargs=2, metavar=("A", "B"), help="compare two digest files")
    p.add_argument("--steps", type=int, default=1100, help="steps per case (default: %(default)s)")
    p.add_argument("--no-infos", action="store_true", help="hash observations, rewards and flags only")
    args = p.parse_args(argv)
    if args.compare:
        a, b = (json.loads(Path(f).read_text()) for f in args.compare)
        bad = [k for k in a if a[k] != b.get(k)]
        for k in bad:
            print(f"differs: {k}")
        print(f"{len(a) - len(bad)} of {len(a)} cases equal")
        return 1 if bad else 0
    out = {}
    for env_id, kwargs in CASES:
        for vector in (False, True):
            key = f"{env_id} {json.dumps(kwargs, sort_keys=True)} {'vector' if vector else 'single'}"
            try:
                out[key] = digest(env_id, kwargs, vector, args.steps, infos=not args.no_infos)
            except Exception as e:  # noqa: BLE001  (a case the tree cannot run is reported, not fatal)
                out[key] = f"error: {type(e).__name__}: {e}"
            print(key, out[key][:16], flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps(out, indent=1, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
