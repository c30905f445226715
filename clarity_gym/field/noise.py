"""Bulk standard normals for the field's truth, one stream per env held as a value in the env state.

A field draws a normal per cell per step; the normals come from torch's vectorised CPU generator
(float32; docs/fields.md has its cost against numpy's). Each env row keeps its torch
generator's state (a ``uint8`` array) in its model state, seeded at reset from the row's numpy
generator, so streams stay per row (a vector env draws what its single envs draw) and a state can be
copied, stored or pickled like any other array.
"""

from __future__ import annotations

import numpy as np

__all__ = ["seed_streams", "stream_bytes", "stream_normals"]

_gen = None


def _generator():
    global _gen
    if _gen is None:
        import torch

        _gen = torch.Generator()
    return _gen


def stream_bytes() -> int:
    """Bytes of one stream state (the length of :func:`seed_streams`' vector)."""
    return int(_generator().get_state().numel())


def seed_streams(rng: np.random.Generator) -> np.ndarray:
    """A fresh stream state (``uint8`` vector) seeded by one draw from ``rng``."""
    g = _generator()
    g.manual_seed(int(rng.integers(0, 2**63)))
    return g.get_state().numpy().copy()


def stream_normals(states: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """``(normals (B, k) float32, new states (B, L))``: row ``i``'s ``k`` standard normals drawn from
    stream ``states[i]``; ``states`` is not modified."""
    import torch

    g = _generator()
    B = len(states)
    out = torch.empty((B, k), dtype=torch.float32)
    new = np.empty_like(states)
    for i in range(B):
        g.set_state(torch.from_numpy(states[i]))
        out[i].normal_(generator=g)
        new[i] = g.get_state().numpy()
    return out.numpy(), new
