"""Validated configuration dataclasses: unknown keys and bad values fail loudly, naming the key."""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping


def from_overrides(cls, base=None, overrides: Mapping[str, Any] | None = None, *, where: str = ""):
    """``cls`` built from ``base`` (or the defaults) with ``overrides`` applied.

    Raises ``ValueError`` naming any key that is not a field of ``cls``; the dataclass's own
    ``__post_init__`` validates the values.
    """
    overrides = dict(overrides or {})
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        ctx = f" for {where}" if where else ""
        raise ValueError(f"unknown config key(s) {unknown}{ctx}; valid keys: {sorted(names)}")
    if base is None:
        return cls(**overrides)
    return dataclasses.replace(base, **overrides)


def check_number(key: str, value, *, low=None, high=None, low_open=False, high_open=False, integer=False):
    """Raise ``ValueError`` naming ``key`` unless ``value`` is a finite real in the given range."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if ok and integer:
        ok = float(value).is_integer()
    if ok and low is not None:
        ok = value > low if low_open else value >= low
    if ok and high is not None:
        ok = value < high if high_open else value <= high
    if not ok:
        lo = "" if low is None else (f"> {low}" if low_open else f">= {low}")
        hi = "" if high is None else (f"< {high}" if high_open else f"<= {high}")
        rng = " and ".join(s for s in (lo, hi) if s)
        kind = "an integer" if integer else "a finite number"
        raise ValueError(f"config key {key!r} must be {kind}{' ' + rng if rng else ''}, got {value!r}")
    return value


def check_choice(key: str, value, choices):
    if value not in choices:
        raise ValueError(f"config key {key!r} must be one of {sorted(choices)}, got {value!r}")
    return value


def check_pair(key: str, value, *, low=None, high=None):
    """A length-2 tuple of finite numbers, each in ``[low, high]``."""
    try:
        pair = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"config key {key!r} must be a pair of numbers, got {value!r}") from None
    if len(pair) != 2 or not all(math.isfinite(v) for v in pair):
        raise ValueError(f"config key {key!r} must be a pair of finite numbers, got {value!r}")
    for v in pair:
        if (low is not None and v < low) or (high is not None and v > high):
            raise ValueError(f"config key {key!r} must lie in [{low}, {high}], got {value!r}")
    return pair
