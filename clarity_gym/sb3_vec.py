"""Stable-Baselines3 vector-env adapter: SB3's ``VecEnv`` over a native batched Gymnasium vector env.

>>> from stable_baselines3 import PPO
>>> from clarity_gym.sb3 import make_sb3_vec_env
>>> venv = make_sb3_vec_env("ClarityCoverage-v0", num_envs=16)   # doctest: +SKIP
>>> PPO("MultiInputPolicy", venv).learn(10_000)                   # doctest: +SKIP

SB3 resets an env in the step that ends its episode and hands the last observation over in
``info["terminal_observation"]``; that is Gymnasium's ``AutoresetMode.SAME_STEP``, which the wrapped
vector env must use (:func:`make_sb3_vec_env` asks for it).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from stable_baselines3.common.vec_env import VecEnv

from ._backend import to_numpy

__all__ = ["SB3VecEnv", "make_sb3_vec_env"]

#: Keys of a Gymnasium same-step info that are not per-env info entries.
_FINAL_KEYS = ("final_obs", "_final_obs", "final_info", "_final_info")


def _split_infos(infos: dict, n: int) -> list[dict[str, Any]]:
    """Gymnasium's dict of batched infos (with ``_key`` masks) to SB3's list of per-env dicts."""
    out: list[dict[str, Any]] = [{} for _ in range(n)]
    for k, v in infos.items():
        if k.startswith("_") or k in _FINAL_KEYS:
            continue
        mask = to_numpy(infos.get(f"_{k}", np.ones(n, dtype=bool)))
        if isinstance(v, dict):
            sub = _split_infos(v, n)
            for i in np.flatnonzero(mask):
                out[i][k] = sub[i]
            continue
        v = to_numpy(v)
        for i in np.flatnonzero(mask):
            out[i][k] = v[i].item() if v.dtype != object and v[i].ndim == 0 else v[i]
    return out


class SB3VecEnv(VecEnv):
    """An SB3 :class:`~stable_baselines3.common.vec_env.VecEnv` over a Gymnasium ``VectorEnv``.

    The vector env must autoreset in the same step (``metadata["autoreset_mode"] == SAME_STEP``). Torch
    observations and rewards (a ``device=`` backend) are moved to numpy, as SB3 expects. Per-env infos
    carry the step's info, ``"TimeLimit.truncated"`` and, where an episode ended, ``"terminal_observation"``;
    ``reset_infos`` holds the infos of the resets. ``seed()`` / ``set_options()`` act at the next
    :meth:`reset`, with one seed per env; options must be the same for every env (they set the shared
    config).
    """

    def __init__(self, venv: VectorEnv):
        mode = venv.metadata.get("autoreset_mode")
        if mode != AutoresetMode.SAME_STEP:
            raise ValueError(
                f"SB3VecEnv needs a vector env with autoreset_mode=SAME_STEP (SB3's convention), got {mode!r}; "
                "create it with autoreset_mode=gymnasium.vector.AutoresetMode.SAME_STEP"
            )
        self.venv = venv
        self._actions = None
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)

    # -- VecEnv API -----------------------------------------------------------------------------
    def reset(self):
        seed = None if all(s is None for s in self._seeds) else list(self._seeds)
        opts = [o for o in self._options if o]
        if opts and (len(opts) != self.num_envs or any(o != opts[0] for o in opts)):
            raise ValueError("SB3VecEnv: set_options must give every env the same options (they set the shared config)")
        obs, infos = self.venv.reset(seed=seed, options=dict(opts[0]) if opts else None)
        self.reset_infos = _split_infos(infos, self.num_envs)
        self._reset_seeds()
        self._reset_options()
        return self._obs(obs)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        obs, rewards, terminated, truncated, infos = self.venv.step(self._actions)
        terminated, truncated = to_numpy(terminated), to_numpy(truncated)
        dones = terminated | truncated
        step_infos = _split_infos(infos, self.num_envs)
        if dones.any():
            final_infos = _split_infos(infos["final_info"], self.num_envs)
            final_obs = infos["final_obs"]
            for i in np.flatnonzero(dones):
                self.reset_infos[i] = step_infos[i]
                step_infos[i] = final_infos[i]
                step_infos[i]["terminal_observation"] = self._obs(final_obs[i])
        for i, info in enumerate(step_infos):
            info["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        return self._obs(obs), to_numpy(rewards).astype(np.float32), dones, step_infos

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        """The vector env's attribute, once per selected env (the envs share one object)."""
        value = getattr(self.venv, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        """Set an attribute of the vector env (shared by every env; ``indices`` must select all)."""
        if len(list(self._get_indices(indices))) != self.num_envs:
            raise ValueError("SB3VecEnv.set_attr sets a shared attribute: indices must select every env")
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        """Call a method of the vector env once; its result is repeated for every selected env."""
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self):
        """One frame per env (the vector env needs ``render_mode="rgb_array"``)."""
        frames = self.venv.render()
        return [None] * self.num_envs if frames is None else list(frames)

    # -- helpers --------------------------------------------------------------------------------
    @staticmethod
    def _obs(obs):
        if isinstance(obs, dict):
            return {k: to_numpy(v) for k, v in obs.items()}
        return to_numpy(obs)


def make_sb3_vec_env(env_id: str = "ClarityCoverage-v0", num_envs: int = 8, **kwargs) -> SB3VecEnv:
    """``SB3VecEnv(gym.make_vec(env_id, num_envs, autoreset_mode=SAME_STEP, **kwargs))``.

    ``env_id`` must have a native vector env (``vector_entry_point``), e.g. ``ClarityCoverage-v0``;
    ``kwargs`` are its arguments (config keys, ``device``, ``dtype``, ``env_configs``, ...).
    """
    venv = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", autoreset_mode=AutoresetMode.SAME_STEP, **kwargs)
    return SB3VecEnv(venv)
