"""PettingZoo on the team task: ``ClarityCoverageTeamDecay-v0`` as a ``ParallelEnv`` of 4 robots.

Shows the agents ``robot_0 .. robot_3``, each with its own ego observation and ``Box(-1, 1, (2,))``
action, one episode driven by a simple per-agent rule (each robot heads for the largest deficit in its own
ego view, with a little exploration noise), the cooperative reward every agent receives, and each robot's
own ``sensing_gain`` in its info. PettingZoo's own ``parallel_api_test`` checks the env first.

Run: ``python examples/pettingzoo_team.py --steps 100``.
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np
from pettingzoo.test import parallel_api_test

import clarity_gym  # noqa: F401  (registers the ids)
from clarity_gym.envs.team.parallel import parallel_env

ENV_ID = "ClarityCoverageTeamDecay-v0"


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description="PettingZoo ParallelEnv of the team coverage task")
    p.add_argument("--steps", type=int, default=100, help="steps of the episode (at most its horizon)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-api-test", action="store_true", help="skip PettingZoo's parallel_api_test")
    return p.parse_args(argv)


def head_for_deficit(obs: dict, rng: np.random.Generator) -> np.ndarray:
    """Velocity towards the cell of the largest deficit in the robot's local window (plus noise)."""
    local = np.asarray(obs["local_deficit"])
    w = int(round(np.sqrt(local.size)))
    i, j = np.unravel_index(int(np.argmax(local)), (w, w))
    direction = np.array([i - w // 2, j - w // 2], dtype=np.float64)
    norm = np.linalg.norm(direction)
    a = direction / norm if norm > 0 else rng.uniform(-1, 1, 2)
    return np.clip(a + 0.2 * rng.standard_normal(2), -1, 1).astype(np.float32)


def main(argv=None) -> dict:
    """Run one episode; returns the team return, steps and each robot's summed sensing gain."""
    args = parse_args(argv)
    if not args.no_api_test:
        with warnings.catch_warnings():  # its probe resets with options={"options": 1}, which the env ignores
            warnings.filterwarnings("ignore", message=".*reset options .* are not config keys")
            parallel_api_test(parallel_env(ENV_ID, obs_type="ego"), num_cycles=20)
    env = parallel_env(ENV_ID, obs_type="ego")
    rng = np.random.default_rng(args.seed)
    obs, infos = env.reset(seed=args.seed)
    print("agents:", env.agents, "| observation keys:", sorted(env.observation_space(env.agents[0]).spaces))
    team_return, gains, steps = 0.0, {a: 0.0 for a in env.agents}, 0
    while env.agents and steps < args.steps:
        actions = {a: head_for_deficit(obs[a], rng) for a in env.agents}
        obs, rewards, terms, truncs, infos = env.step(actions)
        steps += 1
        team_return += rewards[next(iter(rewards))]  # cooperative: every agent gets the team's reward
        for a in rewards:
            gains[a] += infos[a]["sensing_gain"]
    print(f"{steps} steps, team return {team_return:.4f}; sensing gain per robot:",
          {a: round(g, 4) for a, g in gains.items()})
    env.close()
    return {"steps": steps, "team_return": team_return, "gains": gains}


if __name__ == "__main__":
    main()
