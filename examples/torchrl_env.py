"""TorchRL on a clarity_gym env: ``GymEnv`` by id (or ``GymWrapper`` over ``gym.make``), ``check_env_specs``,
random rollouts.

Shows the Dict observation arriving as TensorDict entries (TorchRL names the ``state`` key
``observation``), TorchRL's spec check, a random rollout of ``--steps`` steps (batch ``[steps]``),
TorchRL's own batching with ``SerialEnv`` (batch ``[num_envs, steps]``), and the native vector env
wrapped as it is (batch ``[num_envs, steps]``). TorchRL wraps a Gymnasium vector env in
``autoreset_mode`` ``SAME_STEP`` or ``DISABLED`` and refuses Gymnasium's default ``NEXT_STEP``; the native
vector envs offer ``SAME_STEP``: ``gym.make_vec(id, N, autoreset_mode=AutoresetMode.SAME_STEP)``.
``GymEnv(id, num_envs=N)`` (TorchRL's ``AsyncVectorEnv`` of N single envs) works too. The infos are flat
(``reward_<term>`` and the other metrics, one number per env), so TorchRL reads every key as an entry.
Needs TorchRL: ``pip install -e ".[torchrl]"``.

Run: ``python examples/torchrl_env.py --steps 200``.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
from gymnasium.vector import AutoresetMode
from torchrl.envs import GymEnv, GymWrapper, SerialEnv
from torchrl.envs.utils import check_env_specs

ENV_ID = "clarity_gym:ClarityCoverage-v0"


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description="TorchRL GymWrapper, check_env_specs and random rollouts")
    p.add_argument("--steps", type=int, default=200, help="rollout length")
    p.add_argument("--num-envs", type=int, default=2, help="envs in the SerialEnv rollout")
    p.add_argument("--seed", type=int, default=0)
    return p.parse_args(argv)


def make_env() -> GymEnv:
    """TorchRL builds the env from its id (it tries ``frameskip=`` first and retries without it on the
    ``TypeError`` an unknown config key raises)."""
    return GymEnv(ENV_ID)


def wrap_env() -> GymWrapper:
    """The same env made by Gymnasium, wrapped."""
    return GymWrapper(gym.make(ENV_ID))


def wrap_vector_env(num_envs: int) -> GymWrapper:
    """The native vector env, in the autoreset mode TorchRL takes (``SAME_STEP``), wrapped."""
    return GymWrapper(gym.make_vec(ENV_ID, num_envs, autoreset_mode=AutoresetMode.SAME_STEP))


def main(argv=None):
    """Check the specs and roll out; return the single-env, the SerialEnv and the vector-env rollouts
    (TensorDicts)."""
    args = parse_args(argv)
    env = make_env()
    env.set_seed(args.seed)
    check_env_specs(env)
    print("observation keys:", list(env.observation_spec.keys()))
    rollout = env.rollout(args.steps, break_when_any_done=False)  # random actions from the action spec
    print(rollout)
    print("mean reward:", rollout["next", "reward"].mean().item())
    env.close()

    batched = SerialEnv(args.num_envs, wrap_env)
    batched.set_seed(args.seed)
    batched_rollout = batched.rollout(args.steps, break_when_any_done=False)
    print("SerialEnv rollout batch size:", tuple(batched_rollout.batch_size))
    batched.close()

    vector = wrap_vector_env(args.num_envs)
    vector.set_seed(args.seed)
    vector_rollout = vector.rollout(args.steps, break_when_any_done=False)
    print("vector env rollout batch size:", tuple(vector_rollout.batch_size))
    vector.close()
    return rollout, batched_rollout, vector_rollout


if __name__ == "__main__":
    main()
