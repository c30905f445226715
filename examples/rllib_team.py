"""RLlib PPO on the clarity envs: the PettingZoo team env (multi-agent, one policy shared by every robot, each
acting on its own flat ego observation, ``obs_type="ego_flat"``) and a single-robot id (``obs_type="flat"``).

RLlib's default encoders take a flat ``Box``; both envs give one. RLlib pins an older Gymnasium (ray 2.61:
gymnasium 1.2.2), so install it in its own environment: ``pip install -e ".[rllib]"`` (docs/rl.md).

Run: ``python examples/rllib_team.py --iterations 2 --steps 400`` (``--steps``: env steps per iteration).
"""

from __future__ import annotations

import argparse

TEAM_ID, SINGLE_ID = "ClarityCoverageTeamDecay-v0", "ClarityCoverageDecay-v0"


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description="RLlib PPO on the team env (shared policy) and a single-robot id")
    p.add_argument("--iterations", type=int, default=2, help="training iterations of each run")
    p.add_argument("--steps", type=int, default=400, help="env steps per iteration (the train batch)")
    p.add_argument("--horizon", type=float, default=None, help="episode length in s (default: the id's)")
    p.add_argument("--seed", type=int, default=0)
    return p.parse_args(argv)


def make_team_env(config: dict):
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    from clarity_gym.envs.team.parallel import parallel_env

    return ParallelPettingZooEnv(parallel_env(TEAM_ID, obs_type="ego_flat", **config))


def ppo_config(args, env, env_config: dict):
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig

    return (PPOConfig().environment(env, env_config=env_config)
            .env_runners(num_env_runners=0, rollout_fragment_length=min(args.steps, 100))  # sample in-process
            .learners(num_learners=0)
            .training(train_batch_size_per_learner=args.steps, minibatch_size=max(args.steps // 2, 1), num_epochs=1)
            .rl_module(model_config=DefaultModelConfig(fcnet_hiddens=[64, 64]))
            .debugging(seed=args.seed))


def train(algo, iterations: int, module: str) -> dict:
    """``iterations`` PPO iterations; the mean episode returns, env steps and ``module``'s total losses."""
    results = [algo.train() for _ in range(iterations)]
    return {"returns": [float(r["env_runners"].get("episode_return_mean", float("nan"))) for r in results],
            "losses": [float(r["learners"][module]["total_loss"]) for r in results],
            "env_steps": int(results[-1]["env_runners"]["num_env_steps_sampled_lifetime"])}


def main(argv=None) -> dict:
    """Train both runs; returns ``{"team": ..., "single": ...}`` of :func:`train` (team: its module ids too)."""
    args = parse_args(argv)
    try:
        import ray.rllib  # noqa: F401
    except ImportError as e:
        raise SystemExit(f"this example needs RLlib ({e}): pip install -e '.[rllib]' (docs/rl.md)") from None
    import ray
    from ray.tune.registry import register_env

    import clarity_gym  # noqa: F401  (registers the ids)

    env_config = {} if args.horizon is None else {"horizon": args.horizon}
    if started := not ray.is_initialized():  # one CPU: sampling and learning run in this process
        ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        register_env("clarity_team", make_team_env)
        team = (ppo_config(args, "clarity_team", env_config)  # every robot_i acts with the one policy "shared"
                .multi_agent(policies={"shared"}, policy_mapping_fn=lambda agent_id, episode, **kw: "shared")
                .build_algo())
        out = {"team": {**train(team, args.iterations, "shared"), "modules": sorted(team.config.policies)}}
        team.stop()
        single = ppo_config(args, f"clarity_gym:{SINGLE_ID}", {"obs_type": "flat", **env_config}).build_algo()
        out["single"] = train(single, args.iterations, "default_policy")
        single.stop()
    finally:
        if started:
            ray.shutdown()
    for name, run in out.items():
        print(f"{name}: {run['env_steps']} env steps, episode return {run['returns']}, loss {run['losses']}")
    return out


if __name__ == "__main__":
    main()
