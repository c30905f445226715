"""Validated configuration dataclasses: unknown keys and bad values fail loudly, naming the key."""

from __future__ import annotations

import dataclasses
import math
import numbers
from typing import Any, Mapping

import numpy as np


class ConfigError(ValueError, TypeError):
    """An unknown config key. A ``ValueError`` like every config error, and a ``TypeError`` worded like
    Python's for an unexpected keyword argument, which wrappers (TorchRL's ``GymEnv`` with ``frameskip``)
    catch to retry without that keyword."""


def from_overrides(cls, base=None, overrides: Mapping[str, Any] | None = None, *, where: str = ""):
    """``cls`` built from ``base`` (or the defaults) with ``overrides`` applied.

    Raises :class:`ConfigError` naming any key that is not a field of ``cls``; the dataclass's own
    ``__post_init__`` validates the values.
    """
    overrides = dict(overrides or {})
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(overrides) - names, key=str)
    if unknown:
        more = f" (and {', '.join(map(repr, unknown[1:]))})" if len(unknown) > 1 else ""
        raise ConfigError(
            f"{where or cls.__name__} got an unexpected keyword argument {unknown[0]!r}{more}: not a config key; "
            f"valid keys: {sorted(names)}"
        )
    if base is None:
        return cls(**overrides)
    return dataclasses.replace(base, **overrides)


def check_number(key: str, value, *, low=None, high=None, low_open=False, high_open=False, integer=False):
    """``value`` as a plain ``int`` (an integer type) or ``float``; ``ValueError`` naming ``key`` unless it is
    a finite real number (Python or numpy; not a bool, not complex) in the given range."""
    if isinstance(value, numbers.Complex) and not isinstance(value, numbers.Real):
        raise ValueError(f"config key {key!r} must be a real number, got the complex number {value!r}")
    v = None
    if isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_)):
        try:
            v = int(value) if isinstance(value, numbers.Integral) else float(value)
        except (OverflowError, ValueError):
            v = None
    ok = v is not None and (isinstance(v, int) or math.isfinite(v))
    if ok and integer:
        ok = isinstance(v, int) or v.is_integer()
    if ok and low is not None:
        ok = v > low if low_open else v >= low
    if ok and high is not None:
        ok = v < high if high_open else v <= high
    if not ok:
        lo = "" if low is None else (f"> {low}" if low_open else f">= {low}")
        hi = "" if high is None else (f"< {high}" if high_open else f"<= {high}")
        rng = " and ".join(s for s in (lo, hi) if s)
        kind = "an integer" if integer else "a finite number"
        raise ValueError(f"config key {key!r} must be {kind}{' ' + rng if rng else ''}, got {value!r}")
    return v


def set_number(config, key: str, **limits):
    """Check a frozen dataclass's numeric field ``key`` with :func:`check_number` and store the plain
    ``int`` / ``float`` it returns (so a numpy scalar never lingers in a config)."""
    object.__setattr__(config, key, check_number(key, getattr(config, key), **limits))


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


#: Disjoint ranges ``[lo, hi)`` of the episode seeds from which a split's random instances are drawn
#: (:func:`split_seed`): a training run never meets a validation or test instance, whatever its seed.
SPLITS = {"train": (0, 10**12), "val": (10**12, 10**12 + 10**9), "test": (10**12 + 10**9, 10**12 + 2 * 10**9)}


def split_seed(rng, split: str, size: int = 1) -> np.ndarray:
    """``size`` episode seeds drawn from ``rng``, uniform over ``split``'s range of :data:`SPLITS`."""
    lo, hi = SPLITS[split]
    return lo + rng.integers(0, hi - lo, size)
