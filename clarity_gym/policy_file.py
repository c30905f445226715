"""Policy files: an acting policy's weights and plain data (:func:`save_policy`, :func:`load_policy`).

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

from .algos import algo_class as _algo_class
from .policy_data import check_sizes, plain, space_data, space_from_data, unplain

__all__ = [
    "MAX_CHAIN",
    "POLICY_SUFFIX",
    "PolicyFile",
    "TRUST_HINT",
    "check_residual",
    "check_env_id",
    "check_spec_from_file",
    "load_policy",
    "load_sb3_model",
    "named_by",
    "save_policy",
]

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
#: Longest chain of policy files naming policy files (a residual base that is itself a residual model).
MAX_CHAIN = 4
#: The policy files whose headers name the policies being made now (innermost last): see :func:`named_by`.
_CHAIN: contextvars.ContextVar[tuple[Path, ...]] = contextvars.ContextVar("clarity_gym_policy_chain", default=())
#: A ``trust=`` option anywhere in a spec.
_TRUST_OPTION = re.compile(r"(?:^|[,;:\s])trust\s*=", re.IGNORECASE)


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
        "policy_kwargs": plain(kwargs, "policy_kwargs"),
        "observation_space": space_data(policy.observation_space),
        "action_space": space_data(policy.action_space),
        "env_id": env_id,
        "env_kwargs": plain(dict(env_kwargs or {}), "env_kwargs"),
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


def check_env_id(env_id, p: Path):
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
                          check_env_id(getattr(model, "clarity_env_id", None), p),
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
    env_id = check_env_id(header.get("env_id"), p)
    residual = check_residual(header.get("residual"), str(p))
    try:
        obs_space, act_space = space_from_data(header["observation_space"]), space_from_data(header["action_space"])
        check_sizes(header, tensors, obs_space, act_space, p)
        policy = cls(obs_space, act_space, lambda _: 0.0, **unplain(header["policy_kwargs"]))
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
    env_kwargs = unplain(header.get("env_kwargs") or {})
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
