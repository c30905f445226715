"""The plain data of a policy file's header: constructor arguments and spaces to and from JSON data (tuples,
arrays and the few classes allowed, tagged), and the bounds checked on them before a policy is built.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from gymnasium import spaces

__all__ = ["MAX_PARAMS", "MAX_WIDTH", "check_sizes", "plain", "space_data", "space_from_data", "unplain"]

#: The classes a policy file may name, by module: torch activations and SB3 feature extractors.
_CLASS_MODULES = {"torch.nn": "torch.nn.Module", "stable_baselines3.common.torch_layers": "BaseFeaturesExtractor"}
#: Largest integer a policy file's constructor arguments may hold (a layer width, a feature size, ...).
MAX_WIDTH = 1 << 16
#: Most parameters (actor and critics) a policy file may ask to build, checked before anything is built.
MAX_PARAMS = 50_000_000


def plain(value, where: str):
    """``value`` as JSON data: tuples and arrays tagged, torch/SB3 classes by name; else ``ValueError``."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, float, np.integer, np.floating)):
        return value.item() if isinstance(value, np.generic) else value
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, tuple):
        return {"__tuple__": [plain(v, where) for v in value]}
    if isinstance(value, list):
        return [plain(v, where) for v in value]
    if isinstance(value, np.ndarray) and value.dtype.kind in "biuf":
        return {"__ndarray__": value.tolist(), "dtype": value.dtype.str}
    if isinstance(value, dict) and all(isinstance(k, str) for k in value):
        return {k: plain(v, f"{where}.{k}") for k, v in value.items()}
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


def unplain(value):
    if isinstance(value, list):
        return [unplain(v) for v in value]
    if not isinstance(value, dict):
        return value
    if "__tuple__" in value:
        return tuple(unplain(v) for v in value["__tuple__"])
    if "__ndarray__" in value:
        return np.array(value["__ndarray__"], dtype=np.dtype(value["dtype"]))
    if "__class__" in value:
        mod, _, name = value["__class__"].rpartition(".")
        if mod not in _CLASS_MODULES:
            raise ValueError(f"policy file names the class {value['__class__']!r}, outside {sorted(_CLASS_MODULES)}")
        return _class(mod, name)
    return {k: unplain(v) for k, v in value.items()}


def space_data(space: spaces.Space):
    if isinstance(space, spaces.Box):
        return {"type": "Box", "shape": list(space.shape), "dtype": space.dtype.str,
                "low": plain(space.low, "low"), "high": plain(space.high, "high")}
    if isinstance(space, spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n), "start": int(space.start)}
    if isinstance(space, spaces.Dict):
        return {"type": "Dict", "spaces": [[k, space_data(v)] for k, v in space.spaces.items()]}
    raise ValueError(f"a policy file stores Box, Discrete and Dict spaces, got {space}")


def space_from_data(data) -> spaces.Space:
    kind = data.get("type") if isinstance(data, dict) else None
    if kind == "Box":
        shape = data["shape"]
        if not (isinstance(shape, list) and len(shape) <= 8 and all(isinstance(n, int) and 0 <= n <= MAX_PARAMS for n in shape)
                and math.prod(shape) <= MAX_PARAMS):
            raise ValueError(f"policy file: Box shape {str(shape)[:80]} is not a list of sizes with at most {MAX_PARAMS} elements")
        dtype = np.dtype(data["dtype"])
        if dtype.kind not in "biuf":
            raise ValueError(f"policy file: Box dtype {dtype} is not a number type")
        return spaces.Box(unplain(data["low"]).astype(dtype), unplain(data["high"]).astype(dtype),
                          tuple(data["shape"]), dtype)
    if kind == "Discrete":
        return spaces.Discrete(int(data["n"]), start=int(data["start"]))
    if kind == "Dict":
        items = data["spaces"]
        if not (isinstance(items, list) and len(items) <= 64 and all(isinstance(kv, list) and len(kv) == 2 for kv in items)):
            raise ValueError("policy file: a Dict space must list at most 64 [key, space] pairs")
        return spaces.Dict({str(k): space_from_data(v) for k, v in items})
    raise ValueError(f"policy file: unknown space type {kind!r}")



def _walk_ints(value, where: str, p: Path):
    if isinstance(value, bool) or value is None:
        return
    if isinstance(value, int):
        if not -MAX_WIDTH <= value <= MAX_WIDTH:
            raise ValueError(f"{p}: {where} = {value} is outside [-{MAX_WIDTH}, {MAX_WIDTH}]")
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


def check_sizes(header: dict, tensors: dict, obs_space, act_space, p: Path) -> None:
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
