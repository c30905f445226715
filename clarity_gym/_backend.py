"""Tiny array-namespace helper so the core equations run on numpy arrays and torch tensors alike."""

from __future__ import annotations

import numpy as np


def namespace(*arrays):
    """Return ``torch`` if any argument is a torch tensor, else ``numpy``.

    torch is only imported when a tensor is actually passed, so numpy-only users never pay for it.
    """
    for a in arrays:
        if type(a).__module__.startswith("torch"):
            import torch

            return torch
    return np


def coerce(*arrays):
    """``(xp, *arrays)`` with every argument turned into an array of one namespace.

    With a torch tensor among the arguments, numbers and numpy arrays become tensors on its device and
    of its dtype; otherwise numbers and integer arrays become float64 numpy arrays (float32 arrays are
    kept, so float32 maps stay float32).
    """
    xp = namespace(*arrays)
    if xp is np:
        out = []
        for a in arrays:
            a = np.asarray(a)
            out.append(a if a.dtype.kind == "f" else a.astype(np.float64))
        return (np, *out)
    ref = next(a for a in arrays if type(a).__module__.startswith("torch"))
    dtype = ref.dtype if ref.dtype.is_floating_point else xp.get_default_dtype()
    out = [a if type(a).__module__.startswith("torch") else xp.as_tensor(a, dtype=dtype, device=ref.device) for a in arrays]
    return (xp, *out)


def clamp_min(a, lo):
    """``max(a, lo)`` elementwise, for numpy arrays and torch tensors."""
    if type(a).__module__.startswith("torch"):
        return a.clamp(min=lo)
    return np.maximum(a, lo)


def to_index(a):
    """Floor to integer indices (int64), numpy or torch."""
    if type(a).__module__.startswith("torch"):
        return a.floor().long()
    return np.floor(a).astype(np.int64)


def arange_like(n, like):
    """``arange(n)`` as int64 in the namespace (and on the device) of ``like``."""
    if type(like).__module__.startswith("torch"):
        import torch

        return torch.arange(n, device=like.device)
    return np.arange(n)


def indicator(cond, value: float, like):
    """``value`` where ``cond`` else 0, in the float dtype (and device) of ``like``.

    ``torch.where(cond, 1.0, 0.0)`` would give the default dtype (float32) whatever ``like`` is.
    """
    if type(cond).__module__.startswith("torch"):
        import torch

        dtype = like.dtype if getattr(like, "is_floating_point", lambda: False)() else torch.get_default_dtype()
        return cond.to(dtype) * value
    return np.where(cond, float(value), 0.0)


def to_numpy(a) -> np.ndarray:
    """``a`` as a numpy array (a torch tensor is detached and moved to the CPU)."""
    return a.detach().cpu().numpy() if type(a).__module__.startswith("torch") else np.asarray(a)
