"""Tiny array-namespace helper so the core equations run on numpy arrays and torch tensors alike."""

from __future__ import annotations

import math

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


def clamp_max(a, hi):
    """``min(a, hi)`` elementwise, for numpy arrays and torch tensors (NaN stays NaN)."""
    if type(a).__module__.startswith("torch"):
        return a.clamp(max=hi)
    return np.minimum(a, hi)


_LIMITS: dict = {}


def _log2_floor(v) -> int:
    return math.frexp(float(v))[1] - 1


def float_limits(a) -> tuple[float, int, int]:
    """``(largest, emin, emax)`` of the float dtype of ``a`` (float64 for Python numbers and integers).

    ``largest`` is its largest finite value; the powers of two it holds exactly are ``2**k`` for
    ``emin <= k <= emax`` (subnormals included).
    """
    d = getattr(a, "dtype", None)
    lim = _LIMITS.get(d)
    if lim is None:
        if type(a).__module__.startswith("torch"):
            import torch

            fi = torch.finfo(d if d.is_floating_point else torch.get_default_dtype())
        else:
            fi = np.finfo(d if d is not None and d.kind == "f" else np.float64)
        lim = (float(fi.max), _log2_floor(fi.tiny) + _log2_floor(fi.eps), _log2_floor(fi.max))
        _LIMITS[d] = lim
    return lim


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
    """``value`` where ``cond`` else 0 (``+0.0``, also for a negative or infinite ``value``), in the float
    dtype (and device) of ``like``.

    ``torch.where(cond, 1.0, 0.0)`` would give the default dtype (float32) whatever ``like`` is.
    """
    if type(cond).__module__.startswith("torch"):
        import torch

        dtype = like.dtype if getattr(like, "is_floating_point", lambda: False)() else torch.get_default_dtype()
        return torch.zeros_like(cond, dtype=dtype).masked_fill_(cond, value)
    return np.where(cond, float(value), 0.0)


def astype_like(a, like):
    """``a`` in the dtype of ``like`` (``a`` itself when it already has it), numpy or torch."""
    if a.dtype == like.dtype:
        return a
    return a.to(like.dtype) if type(a).__module__.startswith("torch") else a.astype(like.dtype)


#: numpy: the most elements per block of :func:`in_blocks` (64 KB of float64 per temporary). Larger
#: temporaries are fresh memory from the allocator at every call (a page fault per 4 KB page).
STEP_BLOCK = 8192


def in_blocks(f, *operands):
    """``f(*operands)`` for an elementwise ``f`` of numpy operands (arrays, scalars or None), evaluated over
    blocks of at most :data:`STEP_BLOCK` elements of the broadcast result (the same numbers), so that its
    temporaries stay small. The blocks cut the first axis longer than 1; an operand is cut along it where
    it spans that axis and passed whole where it broadcasts. Other operands (a torch tensor) and results
    of at most ``STEP_BLOCK`` elements take one call."""
    arrays = [a for a in operands if isinstance(a, np.ndarray)]
    if not arrays or any(not (a is None or isinstance(a, (np.ndarray, int, float, np.generic))) for a in operands):
        return f(*operands)
    shape = np.broadcast_shapes(*(a.shape for a in arrays))
    if math.prod(shape) <= STEP_BLOCK:
        return f(*operands)
    axis = next(i for i, n in enumerate(shape) if n > 1)
    k = max(1, STEP_BLOCK // math.prod(shape[axis + 1:]))

    def cut(a, sl):  # a's part of the result's slice sl along axis (a aligned to the result's last axes)
        if not isinstance(a, np.ndarray) or a.ndim < len(shape) - axis or a.shape[axis - len(shape)] == 1:
            return a
        return a[(slice(None),) * (a.ndim - len(shape) + axis) + (sl,)]

    out = None
    for i in range(0, shape[axis], k):
        sl = slice(i, i + k)
        part = np.asarray(f(*(cut(a, sl) for a in operands)))
        if out is None:
            out = np.empty(shape, part.dtype)
        out[(slice(None),) * axis + (sl,)] = part
    return out


def to_numpy(a) -> np.ndarray:
    """``a`` as a numpy array (a torch tensor is detached and moved to the CPU)."""
    return a.detach().cpu().numpy() if type(a).__module__.startswith("torch") else np.asarray(a)


def array_module(device=None):
    """``numpy`` for ``device=None``, else ``torch`` (imported only then)."""
    if device is None:
        return np
    import torch

    return torch


class OnDevice:
    """Mixin giving ``xp``, the array namespace of the object's ``device`` attribute (``None``: numpy).

    The namespace is looked up on each read, never stored: a module does not pickle, so an object that
    holds one cannot be deep-copied, pickled or sent to a subprocess.
    """

    device = None

    @property
    def xp(self):
        """``numpy`` or ``torch``: the namespace of :attr:`device`."""
        return array_module(self.device)


class Backend(OnDevice):
    """Array constructors for a model's states: numpy (``device=None``) or torch tensors on ``device``.

    The batched env shell builds its flags, rewards, masks and index arrays through one of these, so the
    shell has no numpy/torch branches of its own.
    """

    def __init__(self, device=None):
        self.device = device

    @property
    def is_torch(self) -> bool:
        return self.device is not None

    def zeros(self, n: int, dtype: str = "float64"):
        """``n`` zeros of ``dtype`` (``"float64"``, ``"bool"``, ``"int64"``)."""
        if self.device is None:
            return np.zeros(n, dtype=dtype)
        return self.xp.zeros(n, dtype=getattr(self.xp, dtype), device=self.device)

    def ones_bool(self, n: int):
        return ~self.zeros(n, "bool")

    def asarray(self, a, dtype: str | None = None):
        """``a`` (numpy, tensor or list) in this namespace, on this device, optionally cast to ``dtype``."""
        if self.device is None:
            return np.asarray(to_numpy(a), dtype=dtype)
        dt = None if dtype is None else getattr(self.xp, dtype)
        return self.xp.as_tensor(a, dtype=dt, device=self.device)

    def index(self, idx):
        """Integer row indices usable on this namespace's arrays."""
        return idx if self.device is None else self.xp.as_tensor(idx, device=self.device)

    def cat(self, parts):
        return parts[0] if len(parts) == 1 else (np.concatenate(parts) if self.device is None else self.xp.cat(parts))

    @staticmethod
    def copy(a):
        return a.clone() if type(a).__module__.startswith("torch") else a.copy()

    @staticmethod
    def where(mask, a, fill):
        """``a`` where ``mask`` else ``fill`` (keeps ``a``'s dtype)."""
        if type(a).__module__.startswith("torch"):
            return a.masked_fill(~mask, fill)
        return np.where(mask, a, np.asarray(fill, dtype=a.dtype))


def numpy_backend(device=None, dtype=None, where: str = "this model"):
    """``(None, numpy.float64)`` for a numpy-only float64 model; a ``ValueError`` naming the option for
    anything else."""
    if device is not None:
        raise ValueError(f"{where} runs on numpy only: device must be None, got {device!r}")
    if dtype is not None and str(dtype).split(".")[-1] != "float64":
        raise ValueError(f"{where} runs in float64 only: dtype must be None or 'float64', got {dtype!r}")
    return None, np.dtype(np.float64)
