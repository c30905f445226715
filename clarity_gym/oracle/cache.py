"""On-disk cache of oracle solves, keyed by a hash of every parameter that affects the result.

Location: the ``cache_dir`` argument, else ``$CLARITY_GYM_CACHE``, else ``$XDG_CACHE_HOME/clarity_gym``
(default ``~/.cache/clarity_gym``), in an ``oracle/`` subfolder; never inside the repository. A stored
solve keeps its full parameter description and is only returned when that description equals the
request, so a hash collision or a stale file can never be reused for other parameters.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import zlib
from pathlib import Path

import torch

__all__ = ["cache_key", "cache_path", "default_cache_dir", "load_cached", "store"]

#: Bump when the solver's numerics change, so older cached solves are not reused.
SOLVER_VERSION = 3

#: zlib level of the stored tensors (value snapshots and argmax controls compress well: large regions
#: where V does not depend on x, or one control wins).
ZLIB_LEVEL = 3


def default_cache_dir() -> Path:
    env = os.environ.get("CLARITY_GYM_CACHE")
    if env:
        return Path(env).expanduser() / "oracle"
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "clarity_gym" / "oracle"


def _canonical(params: dict) -> str:
    return json.dumps({"solver_version": SOLVER_VERSION, **params}, sort_keys=True, separators=(",", ":"))


def cache_key(params: dict) -> str:
    """SHA-256 of the canonical JSON of ``params`` (plus the solver version)."""
    return hashlib.sha256(_canonical(params).encode()).hexdigest()


def cache_path(params: dict, cache_dir=None) -> Path:
    root = Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()
    return root / f"{cache_key(params)[:32]}.pt"


def load_cached(params: dict, cache_dir=None):
    """The stored payload for exactly ``params``, or ``None``."""
    path = cache_path(params, cache_dir)
    if not path.is_file():
        return None
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:  # a truncated or foreign file: ignore it, it will be overwritten
        return None
    if payload.get("params") != _canonical(params):
        return None
    try:
        return {k: _unpack(v) for k, v in payload.items()}
    except (zlib.error, RuntimeError, ValueError, KeyError, TypeError, AttributeError):  # a corrupt entry
        return None


def _pack(v):
    if not isinstance(v, torch.Tensor):
        return v
    a = v.detach().cpu().contiguous()
    raw = a.view(torch.uint8).numpy().tobytes() if a.numel() else b""
    return {"zlib": torch.frombuffer(bytearray(zlib.compress(raw, ZLIB_LEVEL)), dtype=torch.uint8),
            "dtype": str(a.dtype).removeprefix("torch."), "shape": list(a.shape)}


def _unpack(v):
    if not (isinstance(v, dict) and "zlib" in v):
        return v
    raw = bytearray(zlib.decompress(v["zlib"].numpy().tobytes()))
    dtype = getattr(torch, v["dtype"])
    if not raw:
        return torch.empty(v["shape"], dtype=dtype)
    return torch.frombuffer(raw, dtype=dtype).reshape(v["shape"])


def store(params: dict, payload: dict, cache_dir=None) -> Path:
    """Write ``payload`` (tensors, zlib-compressed, and plain data) atomically; returns the file path."""
    path = cache_path(params, cache_dir)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {**{k: _pack(v) for k, v in payload.items()}, "params": _canonical(params)}
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    os.close(fd)
    try:
        torch.save(payload, tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path
