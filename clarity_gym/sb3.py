"""Stable-Baselines3 support in one import: the vector-env adapter (:mod:`clarity_gym.sb3_vec`: train SB3
algorithms directly on a native batched vector env) and policy files that hold only weights and plain data
(:mod:`clarity_gym.policy_file`: :func:`save_policy`, :func:`load_policy`).

>>> from stable_baselines3 import PPO
>>> from clarity_gym.sb3 import make_sb3_vec_env
>>> venv = make_sb3_vec_env("ClarityCoverage-v0", num_envs=16)   # doctest: +SKIP
>>> PPO("MultiInputPolicy", venv).learn(10_000)                   # doctest: +SKIP
"""

from __future__ import annotations

from .policy_data import MAX_PARAMS, MAX_WIDTH
from .policy_file import (
    MAX_CHAIN,
    POLICY_SUFFIX,
    TRUST_HINT,
    PolicyFile,
    _algo_class,  # noqa: F401  (kept importable from here)
    check_residual,
    check_spec_from_file,
    load_policy,
    load_sb3_model,
    named_by,
    save_policy,
)
from .sb3_vec import SB3VecEnv, _split_infos, make_sb3_vec_env  # noqa: F401  (_split_infos kept importable)

__all__ = [
    "POLICY_SUFFIX",
    "PolicyFile",
    "SB3VecEnv",
    "TRUST_HINT",
    "MAX_CHAIN",
    "MAX_PARAMS",
    "MAX_WIDTH",
    "check_residual",
    "check_spec_from_file",
    "load_policy",
    "named_by",
    "load_sb3_model",
    "make_sb3_vec_env",
    "save_policy",
]
