"""Stable-Baselines3 adapter: train SB3 algorithms directly on a native batched (Gymnasium) vector env;
policy files that hold only weights and plain data (:func:`save_policy`, :func:`load_policy`).

>>> from stable_baselines3 import PPO
>>> from clarity_gym.sb3 import make_sb3_vec_env
>>> venv = make_sb3_vec_env("ClarityCoverage-v0", num_envs=16)   # doctest: +SKIP
>>> PPO("MultiInputPolicy", venv).learn(10_000)                   # doctest: +SKIP

SB3 resets an env in the step that ends its episode and hands the last observation over in
``info["terminal_observation"]``; that is Gymnasium's ``AutoresetMode.SAME_STEP``, which the wrapped
vector env must use (:func:`make_sb3_vec_env` asks for it).

SB3's own ``.zip`` unpickles parts of itself on load, so loading one runs any code placed in it. A policy
file (``.safetensors``) holds the acting policy's weights and, in its header, a JSON of plain data (the
algorithm, SB3 policy class name and constructor arguments, observation and action spaces, the env id
and overrides it was trained on); :func:`load_policy` rebuilds the policy from those alone, and loads an
SB3 zip only when told to trust it (:func:`load_sb3_model`, the one place that calls SB3's loader).
"""

from __future__ import annotations

import contextlib
import contextvars
import json
import math
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from stable_baselines3.common.vec_env import VecEnv

from ._backend import to_numpy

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


# ------------------------------------------------------------------------------------ policy files
POLICY_SUFFIX = ".safetensors"
_FORMAT = "clarity_gym.sb3_policy"
_VERSION = 1
#: How a user opts in to SB3's pickle loader, for the messages that refuse it.
TRUST_HINT = ("convert it once with 'python scripts/export_model.py {path} OUT.safetensors --trust', or, "
              "if you trust the file, load it as '{algo}:{path},trust=1' (load_policy(..., trust=True))")
#: State-dict prefixes of the critic, which acting does not use and a policy file leaves out.
_CRITIC = {"ppo": ("mlp_extractor.value_net.", "value_net."), "sac": ("critic.", "critic_target.")}
#: Constructor arguments a policy file does not keep (rebuilt or irrelevant for acting).
_DROPPED_KWARGS = ("observation_space", "action_space", "lr_schedule", "optimizer_class", "optimizer_kwargs")
#: The classes a policy file may name, by module: torch activations and SB3 feature extractors.
_CLASS_MODULES = {"torch.nn": "torch.nn.Module", "stable_baselines3.common.torch_layers": "BaseFeaturesExtractor"}
#: Largest integer a policy file's constructor arguments may hold (a layer width, a feature size, ...).
MAX_WIDTH = 1 << 16
#: Most parameters (actor and critics) a policy file may ask to build, checked before anything is built.
MAX_PARAMS = 50_000_000
#: Longest chain of policy files naming policy files (a residual base that is itself a residual model).
MAX_CHAIN = 4
#: The policy files whose headers name the policies being made now (innermost last): see :func:`named_by`.
_CHAIN: contextvars.ContextVar[tuple[Path, ...]] = contextvars.ContextVar("clarity_gym_policy_chain", default=())
#: A ``trust=`` option anywhere in a spec.
_TRUST_OPTION = re.compile(r"(?:^|[,;:\s])trust\s*=", re.IGNORECASE)


def _algo_class(algo: str):
    from stable_baselines3 import PPO, SAC

    classes = {"ppo": PPO, "sac": SAC}
    if algo not in classes:
        raise ValueError(f"algo must be one of {sorted(classes)}, got {algo!r}")
    return classes[algo]


@dataclass
class PolicyFile:
    """A loaded acting policy: ``policy`` is the SB3 policy (its ``predict`` is the model's)."""

    policy: Any
    algo: str
    path: Path
    env_id: str | None = None
    env_kwargs: dict | None = None
    pickled: bool = False  #: loaded from a trusted SB3 zip
    #: ``{"policy": SPEC, "scale": s}`` for a residual policy (the env's action is
    #: ``clip(base + s * action)``, :func:`agents.base.residual_action`), else ``None``
    residual: dict | None = None

    @property
    def observation_space(self):
        return self.policy.observation_space

    @property
    def action_space(self):
        return self.policy.action_space


def _plain(value, where: str):
    """``value`` as JSON data: tuples and arrays tagged, torch/SB3 classes by name; else ``ValueError``."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, float, np.integer, np.floating)):
        return value.item() if isinstance(value, np.generic) else value
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, tuple):
        return {"__tuple__": [_plain(v, where) for v in value]}
    if isinstance(value, list):
        return [_plain(v, where) for v in value]
    if isinstance(value, np.ndarray) and value.dtype.kind in "biuf":
        return {"__ndarray__": value.tolist(), "dtype": value.dtype.str}
    if isinstance(value, dict) and all(isinstance(k, str) for k in value):
        return {k: _plain(v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, type):
        mod = "torch.nn" if value.__module__.startswith("torch.nn.") else value.__module__
        if mod in _CLASS_MODULES and _class(mod, value.__name__) is value:
            return {"__class__": f"{mod}.{value.__name__}"}
    raise ValueError(f"{where}: {value!r} cannot be stored as plain data in a policy file")


def _class(module: str, name: str):
    """The class ``module.name`` if it is a torch activation or one of SB3's own feature extractors."""
    import importlib

    import torch

    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

    base, home = {"torch.nn": (torch.nn.Module, "torch.nn.modules.activation"),
                  "stable_baselines3.common.torch_layers": (BaseFeaturesExtractor, module)}[module]
    cls = getattr(importlib.import_module(module), name, None) if isinstance(name, str) and name.isidentifier() else None
    if not (isinstance(cls, type) and issubclass(cls, base) and cls.__module__ == home):
        raise ValueError(f"policy file names {module}.{name}, which is not a {base.__name__} class of {home}")
    return cls


def _unplain(value):
    if isinstance(value, list):
        return [_unplain(v) for v in value]
    if not isinstance(value, dict):
        return value
    if "__tuple__" in value:
        return tuple(_unplain(v) for v in value["__tuple__"])
    if "__ndarray__" in value:
        return np.array(value["__ndarray__"], dtype=np.dtype(value["dtype"]))
    if "__class__" in value:
        mod, _, name = value["__class__"].rpartition(".")
        if mod not in _CLASS_MODULES:
            raise ValueError(f"policy file names the class {value['__class__']!r}, outside {sorted(_CLASS_MODULES)}")
        return _class(mod, name)
    return {k: _unplain(v) for k, v in value.items()}


def _space_data(space: spaces.Space):
    if isinstance(space, spaces.Box):
        return {"type": "Box", "shape": list(space.shape), "dtype": space.dtype.str,
                "low": _plain(space.low, "low"), "high": _plain(space.high, "high")}
    if isinstance(space, spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n), "start": int(space.start)}
    if isinstance(space, spaces.Dict):
        return {"type": "Dict", "spaces": [[k, _space_data(v)] for k, v in space.spaces.items()]}
    raise ValueError(f"a policy file stores Box, Discrete and Dict spaces, got {space}")


def _space(data) -> spaces.Space:
    kind = data.get("type") if isinstance(data, dict) else None
    if kind == "Box":
        shape = data["shape"]
        if not (isinstance(shape, list) and len(shape) <= 8 and all(isinstance(n, int) and 0 <= n <= MAX_PARAMS for n in shape)
                and math.prod(shape) <= MAX_PARAMS):
            raise ValueError(f"policy file: Box shape {str(shape)[:80]} is not a list of sizes with at most {MAX_PARAMS} elements")
        dtype = np.dtype(data["dtype"])
        if dtype.kind not in "biuf":
            raise ValueError(f"policy file: Box dtype {dtype} is not a number type")
        return spaces.Box(_unplain(data["low"]).astype(dtype), _unplain(data["high"]).astype(dtype),
                          tuple(data["shape"]), dtype)
    if kind == "Discrete":
        return spaces.Discrete(int(data["n"]), start=int(data["start"]))
    if kind == "Dict":
        items = data["spaces"]
        if not (isinstance(items, list) and len(items) <= 64 and all(isinstance(kv, list) and len(kv) == 2 for kv in items)):
            raise ValueError("policy file: a Dict space must list at most 64 [key, space] pairs")
        return spaces.Dict({str(k): _space(v) for k, v in items})
    raise ValueError(f"policy file: unknown space type {kind!r}")


def save_policy(model, path, *, env_id: str | None = None, env_kwargs: dict | None = None) -> Path:
    """Write the acting policy of a PPO or SAC ``model`` to ``path`` (suffix ``.safetensors``; another
    suffix is replaced): the weights without the critic and a JSON header of plain data. ``env_id`` and
    ``env_kwargs`` default to the model's ``clarity_env_id`` / ``clarity_env_kwargs``; a residual model's
    base policy (``clarity_residual``) is recorded too. Returns the path."""
    import torch
    from safetensors.torch import save_file
    from stable_baselines3 import PPO, SAC

    algo = "ppo" if isinstance(model, PPO) else "sac" if isinstance(model, SAC) else None
    if algo is None:
        raise ValueError(f"save_policy writes PPO and SAC models, got {type(model).__name__}")
    policy = model.policy
    name = next((k for k, c in type(model).policy_aliases.items() if c is type(policy)), None)
    if name is None:
        raise ValueError(f"save_policy writes SB3's built-in policies {sorted(type(model).policy_aliases)}, "
                         f"got {type(policy).__name__}")
    kwargs = {**(model.policy_kwargs or {}), **policy._get_constructor_parameters()}
    kwargs = {k: v for k, v in kwargs.items() if k not in _DROPPED_KWARGS}
    env_id = getattr(model, "clarity_env_id", None) if env_id is None else env_id
    env_kwargs = getattr(model, "clarity_env_kwargs", None) if env_kwargs is None else env_kwargs
    header = {
        "format": _FORMAT,
        "version": _VERSION,
        "algo": algo,
        "policy_class": name,
        "policy_kwargs": _plain(kwargs, "policy_kwargs"),
        "observation_space": _space_data(policy.observation_space),
        "action_space": _space_data(policy.action_space),
        "env_id": env_id,
        "env_kwargs": _plain(dict(env_kwargs or {}), "env_kwargs"),
        "num_timesteps": int(getattr(model, "num_timesteps", 0)),
        "left_out": list(_CRITIC[algo]),
        "residual": check_residual(getattr(model, "clarity_residual", None), "model"),
    }
    tensors, seen = {}, set()
    for key, t in policy.state_dict().items():
        if key.startswith(_CRITIC[algo]) or t.data_ptr() in seen:  # the critic; a shared tensor's alias
            continue
        seen.add(t.data_ptr())
        tensors[key] = t.detach().to("cpu").contiguous().clone()
    path = Path(path)
    path = path if path.suffix == POLICY_SUFFIX else path.with_suffix(POLICY_SUFFIX)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with torch.no_grad():
        save_file(tensors, str(tmp), metadata={_FORMAT: json.dumps(header, sort_keys=True)})
    tmp.replace(path)
    return path


def _resolve(path) -> Path:
    p = Path(path)
    for cand in (p, p.with_suffix(POLICY_SUFFIX), p.with_suffix(".zip")):
        if cand.is_file():
            return cand
    raise ValueError(f"model file not found: {str(path)!r}")


@contextlib.contextmanager
def named_by(path):
    """While active, the policies being made are named by the policy file ``path`` (its residual base):
    :func:`load_policy` then refuses ``trust`` and SB3 zips (nothing read from a file grants trust), a
    file already in the chain (a cycle) and chains longer than :data:`MAX_CHAIN`."""
    token = _CHAIN.set(_CHAIN.get() + (Path(path).resolve(),))
    try:
        yield
    finally:
        _CHAIN.reset(token)


def check_spec_from_file(spec, where: str) -> str:
    """A policy spec read from a file (a policy file's residual base, a hyper-parameter table, a sweep
    spec): a string naming a baseline or a policy file, never an SB3 zip and never ``trust=``; else a
    ``ValueError`` naming ``where``. Returns the stripped spec."""
    if not isinstance(spec, str) or not spec.strip() or len(spec) > 1000:
        raise ValueError(f"{where}: a policy spec must be a non-empty string of at most 1000 characters, "
                         f"got {str(spec)[:80]!r}")
    if _TRUST_OPTION.search(spec):
        raise ValueError(f"{where}: policy spec {spec!r} asks for trust=; nothing read from a file may grant "
                         "trust (give trust=1 on the command line, or convert the zip to a policy file)")
    if re.search(r"\.zip\b", spec, re.IGNORECASE):
        raise ValueError(f"{where}: policy spec {spec!r} names an SB3 zip; a spec read from a file may name "
                         "baselines and policy files (.safetensors) only")
    return spec.strip()


def _check_chain(p: Path, trust: bool, is_zip: bool) -> None:
    chain = _CHAIN.get()
    if not chain:
        return
    origin = chain[-1]
    if trust or is_zip:
        raise ValueError(f"{origin} names {p}{' with trust' if trust else ', an SB3 zip'}: a policy file may "
                         "name baselines and other policy files only, and nothing read from a file grants trust")
    if p.resolve() in chain:
        names = " -> ".join(str(c) for c in (*chain, p.resolve()))
        raise ValueError(f"{p}: policy files name each other in a cycle ({names})")
    if len(chain) >= MAX_CHAIN:
        raise ValueError(f"{chain[0]}: its chain of policy files naming policy files is longer than {MAX_CHAIN}")


def _check_env_id(env_id, p: Path):
    """A header's env id: ``None`` or a registered id of this package (nothing else is imported)."""
    if env_id is None:
        return None
    ok = isinstance(env_id, str) and len(env_id) <= 200
    name = env_id.removeprefix("clarity_gym:") if ok else None
    spec = gym.registry.get(name) if ok and ":" not in name else None
    entry = getattr(spec, "entry_point", None)
    if not (isinstance(entry, str) and entry.startswith("clarity_gym.")):
        raise ValueError(f"{p}: env_id {str(env_id)[:80]!r} is not a registered clarity_gym id")
    return env_id


def _walk_ints(value, where: str, p: Path):
    if isinstance(value, bool) or value is None:
        return
    if isinstance(value, int):
        if not 0 <= value <= MAX_WIDTH:
            raise ValueError(f"{p}: {where} = {value} is outside [0, {MAX_WIDTH}]")
    elif isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"{p}: {where} = {value} is not finite")
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _walk_ints(v, f"{where}[{i}]", p)
    elif isinstance(value, dict):
        for k, v in value.items():
            _walk_ints(v, f"{where}.{k}", p)


def _mlp_params(n_in: int, widths, n_out: int, where: str, p: Path) -> int:
    if not (isinstance(widths, list) and all(isinstance(w, int) and not isinstance(w, bool) and w > 0 for w in widths)):
        raise ValueError(f"{p}: net_arch {where} must be a list of positive layer widths, got {widths!r}")
    total = 0
    for w in [*widths, n_out]:
        total += (n_in + 1) * w
        n_in = w
    return total


def _check_sizes(header: dict, tensors: dict, obs_space, act_space, p: Path) -> None:
    """Refuse a header whose constructor arguments would build more than :data:`MAX_PARAMS` parameters,
    or an actor larger than the weights stored, before anything is built."""
    kwargs = header["policy_kwargs"]
    if not isinstance(kwargs, dict):
        raise ValueError(f"{p}: policy_kwargs must be a mapping, got {type(kwargs).__name__}")
    _walk_ints(kwargs, "policy_kwargs", p)
    algo = header["algo"]
    n_obs = spaces.flatdim(obs_space)
    n_act = int(np.prod(act_space.shape)) if isinstance(act_space, spaces.Box) else int(act_space.n)
    net = kwargs.get("net_arch")
    net = ([64, 64] if algo == "ppo" else [256, 256]) if net is None else net
    critic_key = "vf" if algo == "ppo" else "qf"
    pi, critic = (net.get("pi", []), net.get(critic_key, [])) if isinstance(net, dict) else (net, net)
    if algo == "ppo":
        actor = _mlp_params(n_obs, pi, n_act, "pi", p) + n_act
        critics = _mlp_params(n_obs, critic, 1, critic_key, p)
    else:
        actor = _mlp_params(n_obs, pi, 2 * n_act, "pi", p)
        critics = 2 * int(kwargs.get("n_critics", 2) or 0) * _mlp_params(n_obs + n_act, critic, 1, critic_key, p)
    stored = sum(int(t.numel()) for t in tensors.values())
    if actor + critics > MAX_PARAMS:
        raise ValueError(f"{p}: its net_arch asks for {actor + critics:.3g} parameters, more than the limit {MAX_PARAMS:.3g}")
    if actor > stored:
        raise ValueError(f"{p}: its net_arch asks for an actor of {actor} parameters, but the file stores {stored}")


def load_policy(path, algo: str | None = None, *, trust: bool = False, device: str = "cpu") -> PolicyFile:
    """The acting policy of a policy file (:func:`save_policy`), rebuilt from its weights and plain data
    alone. An SB3 ``.zip`` is refused unless ``trust`` (SB3 unpickles it, running any code inside); then
    it is loaded with :func:`load_sb3_model`. ``algo`` (``"ppo"``/``"sac"``), when given, must be the
    file's. Within :func:`named_by` (a policy named by another file) ``trust`` and zips are refused.
    Anything else is a ``ValueError`` naming the file."""
    p = _resolve(path)
    with p.open("rb") as f:
        magic = f.read(4)
    _check_chain(p, bool(trust), magic == b"PK\x03\x04")
    if magic == b"PK\x03\x04":
        model = load_sb3_model(p, algo, trust=trust, device=device)
        from stable_baselines3 import PPO

        return PolicyFile(model.policy, "ppo" if isinstance(model, PPO) else "sac", p,
                          _check_env_id(getattr(model, "clarity_env_id", None), p),
                          dict(getattr(model, "clarity_env_kwargs", {}) or {}),
                          pickled=True, residual=check_residual(getattr(model, "clarity_residual", None), str(p)))
    header, tensors = _read_policy_file(p)
    if header.get("algo") not in _CRITIC:
        raise ValueError(f"{p}: unknown algo {str(header.get('algo'))[:40]!r}; expected one of {sorted(_CRITIC)}")
    if algo is not None and header["algo"] != algo:
        raise ValueError(f"{p} holds a {header['algo']} policy, not {algo}: load it as '{header['algo']}:{p}'")
    name = header.get("policy_class")
    cls = _algo_class(header["algo"]).policy_aliases.get(name) if isinstance(name, str) else None
    if cls is None:
        raise ValueError(f"{p}: unknown {header['algo']} policy class {str(name)[:40]!r}")
    env_id = _check_env_id(header.get("env_id"), p)
    residual = check_residual(header.get("residual"), str(p))
    try:
        obs_space, act_space = _space(header["observation_space"]), _space(header["action_space"])
        _check_sizes(header, tensors, obs_space, act_space, p)
        policy = cls(obs_space, act_space, lambda _: 0.0, **_unplain(header["policy_kwargs"]))
    except (TypeError, KeyError, AssertionError, AttributeError) as e:
        raise ValueError(f"{p}: cannot rebuild its {header['policy_class']} ({type(e).__name__}: {e})") from None
    except ValueError as e:
        raise ValueError(str(e) if str(p) in str(e) else f"{p}: cannot rebuild its {header['policy_class']} ({e})") from None
    own = policy.state_dict()
    missing, unexpected = sorted(set(own) - set(tensors)), sorted(set(tensors) - set(own))
    aliased = {k for k in missing if any(own[k].data_ptr() == own[j].data_ptr() for j in tensors if j in own)}
    missing = [k for k in missing if k not in aliased and not k.startswith(tuple(header.get("left_out", ())))]
    wrong = [k for k in tensors if k in own and tuple(own[k].shape) != tuple(tensors[k].shape)]
    if missing or unexpected or wrong:
        raise ValueError(f"{p}: weights do not fit its {header['policy_class']}: missing {missing}, "
                         f"unexpected {unexpected}, wrong shape {wrong}")
    policy.load_state_dict(tensors, strict=False)
    policy.set_training_mode(False)
    policy.to(device)
    env_kwargs = _unplain(header.get("env_kwargs") or {})
    if not isinstance(env_kwargs, dict):
        raise ValueError(f"{p}: env_kwargs must be a mapping, got {type(env_kwargs).__name__}")
    return PolicyFile(policy, header["algo"], p, env_id, env_kwargs, residual=residual)


def check_residual(residual, where: str) -> dict | None:
    """A residual record ``{"policy": SPEC, "scale": s}`` (``s`` finite, > 0; ``SPEC`` a baseline or a
    policy file, :func:`check_spec_from_file`) as plain data, or ``None``; anything else is a
    ``ValueError`` naming ``where``."""
    if residual is None:
        return None
    ok = isinstance(residual, dict) and set(residual) == {"policy", "scale"} and isinstance(residual["policy"], str)
    scale = residual.get("scale") if isinstance(residual, dict) else None
    ok = ok and isinstance(scale, (int, float)) and not isinstance(scale, bool) and math.isfinite(scale) and scale > 0
    if not ok:
        raise ValueError(f"{where}: residual must be {{'policy': SPEC, 'scale': positive number}}, got {str(residual)[:200]!r}")
    return {"policy": check_spec_from_file(residual["policy"], f"{where}: residual base"), "scale": float(scale)}


def _read_policy_file(p: Path):
    from safetensors import SafetensorError, safe_open

    try:
        with safe_open(str(p), framework="pt") as f:
            meta = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except (SafetensorError, OSError, ValueError) as e:
        raise ValueError(f"{p} is not a policy file (.safetensors) or an SB3 model (.zip): {e}") from None
    try:
        header = json.loads(meta[_FORMAT])
    except (KeyError, ValueError, RecursionError):
        raise ValueError(f"{p} is a safetensors file but not a clarity_gym policy file (no {_FORMAT!r} header)") from None
    if not isinstance(header, dict):
        raise ValueError(f"{p}: its {_FORMAT!r} header is not a JSON object")
    if header.get("format") != _FORMAT or header.get("version") != _VERSION:
        raise ValueError(f"{p}: unsupported policy file format {header.get('format')!r} version {header.get('version')!r}")
    return header, tensors


def _sb3_zip_algo(p: Path) -> str | None:
    """The algorithm of an SB3 zip from the plain JSON of its ``data`` member (nothing unpickled);
    ``ValueError`` when it is no SB3 model."""
    try:
        with zipfile.ZipFile(p) as z:
            names = set(z.namelist())
            if not {"data", "policy.pth"} <= names:
                raise ValueError(f"{p} is a zip but not a Stable-Baselines3 model (no 'data' and 'policy.pth' in it)")
            data = json.loads(z.read("data"))
    except (zipfile.BadZipFile, json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{p} is not a readable Stable-Baselines3 model: {e}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{p} is not a Stable-Baselines3 model (its 'data' is no JSON object)")
    if "clip_range" in data and "n_epochs" in data:
        return "ppo"
    if "tau" in data and "target_entropy" in data:
        return "sac"
    return None


def load_sb3_model(path, algo: str | None = None, *, trust: bool = False, device: str = "cpu"):
    """SB3's ``PPO.load`` / ``SAC.load`` of a zip, only with ``trust=True`` (it unpickles the file, which
    runs any code inside it). The zip's algorithm is read from its plain JSON first and must be ``algo``
    when given; every failure is a ``ValueError`` naming the file."""
    p = _resolve(path)
    found = _sb3_zip_algo(p)
    if algo is not None and found is not None and found != algo:
        raise ValueError(f"{p} is an SB3 {found} model, not {algo}: load it as '{found}:{p}'")
    if not trust:
        raise ValueError(f"{p} is a pickled Stable-Baselines3 zip, refused: loading it runs any code inside it; "
                         + TRUST_HINT.format(algo=algo or found or "ppo", path=p))
    algo = algo or found
    if algo is None:
        raise ValueError(f"{p} is not a PPO or SAC model")
    try:
        return _algo_class(algo).load(p, device=device)
    except Exception as e:  # noqa: BLE001  (SB3 raises anything on a broken zip: say which file)
        raise ValueError(f"{p}: not a loadable {algo} model ({type(e).__name__}: {e})") from None
