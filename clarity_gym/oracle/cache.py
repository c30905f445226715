"""On-disk cache of oracle solves, keyed by a hash of every parameter that affects the result.

Location: the ``cache_dir`` argument, else ``$CLARITY_GYM_CACHE``, else ``$XDG_CACHE_HOME/clarity_gym``
(default ``~/.cache/clarity_gym``), in an ``oracle/`` subfolder (``cache_dir=X`` and
``CLARITY_GYM_CACHE=X`` name the same folder); never inside the repository. A stored solve keeps its full
parameter description and is only returned when that description equals the request, so a hash
collision or a stale file can never be reused for other parameters. A cache that cannot be read or
written is a warning, never a lost solve: the solver re-solves or returns its result unstored.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import secrets
import warnings
import zlib
from pathlib import Path

import torch

__all__ = ["cache_folder", "cache_key", "cache_path", "default_cache_dir", "load_cached", "store"]

#: Bump when the solver's numerics change, so older cached solves are not reused.
SOLVER_VERSION = 3

#: zlib level of the stored tensors (value snapshots and argmax controls compress well: large regions
#: where V does not depend on x, or one control wins).
ZLIB_LEVEL = 3

#: Largest tensor a cache entry may hold, in bytes, checked before it is decompressed.
MAX_TENSOR_BYTES = 1 << 32
#: Largest cache file read, in bytes.
MAX_FILE_BYTES = 1 << 32
#: The tensor types a cache entry may hold.
_DTYPES = {"uint8", "uint16", "int16", "int32", "int64", "float32", "float64", "bool"}


def default_cache_dir() -> Path:
    """The oracle's cache folder: ``$CLARITY_GYM_CACHE/oracle``, else ``$XDG_CACHE_HOME/clarity_gym/oracle``
    (``~/.cache/clarity_gym/oracle``)."""
    env = os.environ.get("CLARITY_GYM_CACHE")
    if env:
        return Path(env).expanduser() / "oracle"
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "clarity_gym" / "oracle"


def cache_folder(cache_dir=None) -> Path:
    """The oracle folder of the cache root ``cache_dir`` (as ``CLARITY_GYM_CACHE``), else the default."""
    return Path(cache_dir).expanduser() / "oracle" if cache_dir is not None else default_cache_dir()


def _canonical(params: dict) -> str:
    return json.dumps({"solver_version": SOLVER_VERSION, **params}, sort_keys=True, separators=(",", ":"))


def cache_key(params: dict) -> str:
    """SHA-256 of the canonical JSON of ``params`` (plus the solver version)."""
    return hashlib.sha256(_canonical(params).encode()).hexdigest()


def cache_path(params: dict, cache_dir=None) -> Path:
    return cache_folder(cache_dir) / f"{cache_key(params)[:32]}.pt"


def warn(message: str):
    warnings.warn(f"oracle cache: {message}", RuntimeWarning, stacklevel=3)


def load_cached(params: dict, cache_dir=None, required=()):
    """The stored payload for exactly ``params`` with every key in ``required``, or ``None`` (with a
    warning when a file is there but cannot be used: unreadable, foreign, corrupt or incomplete)."""
    path = cache_path(params, cache_dir)
    if not path.exists():
        return None
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise ValueError(f"{size} bytes, more than the limit {MAX_FILE_BYTES}")
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # a directory, a truncated or foreign file: it will be re-solved (and replaced)
        warn(f"cannot read {path} ({type(e).__name__}: {e}); solving again")
        return None
    if not isinstance(payload, dict):
        warn(f"{path} holds a {type(payload).__name__}, not an oracle solve; solving again")
        return None
    if payload.get("params") != _canonical(params):
        return None
    try:
        out = {k: _unpack(v) for k, v in payload.items()}
    except (zlib.error, RuntimeError, ValueError, KeyError, TypeError, AttributeError) as e:
        warn(f"{path} is corrupt ({type(e).__name__}: {e}); solving again")
        return None
    missing = sorted(set(required) - set(out))
    if missing:
        warn(f"{path} lacks {missing}; solving again")
        return None
    return out


def _pack(v):
    if not isinstance(v, torch.Tensor):
        return v
    a = v.detach().cpu().contiguous()
    raw = a.view(torch.uint8).numpy().tobytes() if a.numel() else b""
    return {"zlib": torch.frombuffer(bytearray(zlib.compress(raw, ZLIB_LEVEL)), dtype=torch.uint8),
            "dtype": str(a.dtype).removeprefix("torch."), "shape": list(a.shape)}


def _unpack(v):
    """A stored tensor: its dtype and shape checked, then exactly that many bytes decompressed (a larger
    or smaller stream is an error, so a small entry never inflates to more than its header says)."""
    if not (isinstance(v, dict) and "zlib" in v):
        return v
    name, shape, data = v.get("dtype"), v.get("shape"), v["zlib"]
    if name not in _DTYPES:
        raise ValueError(f"stored dtype {str(name)[:40]!r} is not one of {sorted(_DTYPES)}")
    if not (isinstance(shape, list) and len(shape) <= 8 and all(isinstance(n, int) and n >= 0 for n in shape)):
        raise ValueError(f"stored shape {str(shape)[:80]} is not a list of sizes")
    dtype = getattr(torch, name)
    nbytes = math.prod(shape) * torch.empty((), dtype=dtype).element_size()
    if nbytes > MAX_TENSOR_BYTES:
        raise ValueError(f"stored tensor of {nbytes} bytes, more than the limit {MAX_TENSOR_BYTES}")
    if not (isinstance(data, torch.Tensor) and data.dtype == torch.uint8 and data.ndim == 1):
        raise ValueError("stored bytes are not a uint8 tensor")
    inflate = zlib.decompressobj()
    packed = data.numpy().tobytes()
    raw = bytearray(inflate.decompress(packed, nbytes)) if nbytes else bytearray()
    extra = inflate.decompress(inflate.unconsumed_tail if nbytes else packed, 1)  # must be the stream's end
    if len(raw) != nbytes or extra or not inflate.eof:
        raise ValueError(f"stored tensor does not hold the {nbytes} bytes its shape {shape} says")
    if not raw:
        return torch.empty(shape, dtype=dtype)
    return torch.frombuffer(raw, dtype=dtype).reshape(shape)


def store(params: dict, payload: dict, cache_dir=None) -> Path | None:
    """Write ``payload`` (tensors, zlib-compressed, and plain data) atomically; returns the file path, or
    ``None`` with a warning when the cache cannot be written (read-only, full, a directory in the way)."""
    path = cache_path(params, cache_dir)
    payload = {**{k: _pack(v) for k, v in payload.items()}, "params": _canonical(params)}
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.stem}.{secrets.token_hex(8)}.tmp")
        with open(tmp, "xb") as f:  # mode 0666 less the umask, as any file the user writes
            torch.save(payload, f)
        os.replace(tmp, path)
    except OSError as e:
        warn(f"cannot store the solve in {path} ({type(e).__name__}: {e}); the result is returned unstored")
        return None
    finally:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)
    return path
