"""Flat observations: one float32 ``Box`` holding a dict observation's content, for the learners and
wrappers that take no ``Dict`` space (RLlib's default encoders, SuperSuit's ``flatten_v0`` /
``pad_observations_v0``, SB3's ``MlpPolicy``, TorchRL's MLPs).

Layout: the dict observation's keys in their fixed (declared) order, each key's box flattened in C order
and placed after the previous one; :func:`layout` gives ``[(key, slice)]`` and every model exposes it as
``flat_layout()`` (``env.unwrapped.model.flat_layout()``; the team model also ``robot_flat_layout()``
for each robot's flat view). :func:`unflatten` splits a (batched) flat observation back into the dict.
The bounds are those of the dict's boxes, concatenated; the values are the dict observation's, so a
policy of the dict form reads the flat form through :func:`unflatten`.

A dict observation type supplies ``parts(model)`` (its boxes, an insertion-ordered dict: the flat order)
and ``observe(model, state)`` (batched arrays); :class:`FlatObservation` wraps one. numpy arrays or torch
tensors (the model's backend).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from gymnasium import spaces

__all__ = ["FlatObservation", "flat_space", "flatten", "layout", "unflatten"]


def layout(parts: Mapping[str, spaces.Box]) -> list[tuple[str, slice]]:
    """``[(key, slice)]``: where each key's flattened box lies in the flat vector, in ``parts``' order."""
    out, at = [], 0
    for k, box in parts.items():
        n = int(np.prod(box.shape, dtype=np.int64))
        out.append((k, slice(at, at + n)))
        at += n
    return out


def flat_space(parts: Mapping[str, spaces.Box]) -> spaces.Box:
    """The float32 ``Box`` of the concatenated boxes of ``parts`` (bounds concatenated)."""
    low = np.concatenate([np.asarray(b.low, np.float32).ravel() for b in parts.values()])
    high = np.concatenate([np.asarray(b.high, np.float32).ravel() for b in parts.values()])
    return spaces.Box(low, high, dtype=np.float32)


def flatten(observation: Mapping, keys) -> np.ndarray:
    """A batched dict observation ``{key: (..., *shape)}`` as one float32 array ``(..., n)``, the keys in
    the order of ``keys`` (key names, or a :func:`layout`). numpy arrays or torch tensors; a dict of
    unbatched arrays gives one unbatched vector. Leading axes: those of the first key's array minus the
    box's own (pass batched arrays whose last axis is the flattened box, as every ``observe`` gives)."""
    names = [k[0] if isinstance(k, tuple) else k for k in keys]
    arrays = [observation[k] for k in names]
    first = arrays[0]
    if not isinstance(first, np.ndarray) and type(first).__module__.startswith("torch"):
        import torch

        lead = first.shape[:-1]
        return torch.cat([a.reshape(*lead, -1).to(torch.float32) for a in arrays], -1)
    lead = np.shape(first)[:-1]
    return np.concatenate([np.asarray(a, np.float32).reshape(*lead, -1) for a in arrays], -1)


def unflatten(flat, flat_layout, space: spaces.Dict | None = None) -> dict:
    """The dict observation of a (batched) flat one: ``{key: flat[..., slice]}`` for the ``(key, slice)``
    of ``flat_layout``; with the dict ``space``, each part reshaped to its box's shape (views)."""
    out = {}
    for k, sl in flat_layout:
        part = flat[..., sl]
        if space is not None and len(space[k].shape) != 1:
            part = part.reshape(*part.shape[:-1], *space[k].shape)
        out[k] = part
    return out


class FlatObservation:
    """``obs_type="flat"`` (or ``"ego_flat"``) of a dict observation type ``base``: its observation as one
    float32 vector in the order of ``base.parts(model)`` (see :func:`layout`)."""

    def __init__(self, base):
        self.base = base

    def layout(self, model) -> list[tuple[str, slice]]:
        return layout(self.base.parts(model))

    def space(self, model) -> spaces.Box:
        return flat_space(self.base.parts(model))

    def observe(self, model, state):
        return flatten(self.base.observe(model, state), self._keys(model))

    def _keys(self, model) -> list:
        """The base's keys in flat order, built once per model (``parts`` builds the boxes)."""
        cache = model.__dict__.setdefault("_flat_keys", {})
        name = f"{self.base.__module__}.{self.base.__qualname__}"
        keys = cache.get(name)
        if keys is None:
            keys = cache[name] = list(self.base.parts(model))
        return keys

    def __repr__(self) -> str:
        return f"FlatObservation({getattr(self.base, '__name__', self.base)!r})"
