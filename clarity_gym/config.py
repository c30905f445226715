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

    Raises :class:`ConfigError` naming any key that is not a field of ``cls`` (and the key that replaced
    it, for a key in ``cls.RENAMED_KEYS``); the dataclass's own ``__post_init__`` validates the values.
    """
    overrides = dict(overrides or {})
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(overrides) - names, key=str)
    if unknown:
        more = f" (and {', '.join(map(repr, unknown[1:]))})" if len(unknown) > 1 else ""
        renamed = getattr(cls, "RENAMED_KEYS", {})
        hints = "".join(f"; {k!r} is now {renamed[k]!r}" for k in unknown if k in renamed)
        raise ConfigError(
            f"{where or cls.__name__} got an unexpected keyword argument {unknown[0]!r}{more}: not a config key{hints}; "
            f"valid keys: {sorted(names)}"
        )
    if base is None:
        return cls(**overrides)
    return dataclasses.replace(base, **overrides)


#: Limits every config checks before anything is allocated or looped over (docs/envs.md, "Limits"):
#: the smallest positive and the largest magnitude of a physical number (a length, speed, time, rate,
#: noise level, decay, variance or cost), so that its squares, reciprocals and products stay finite in
#: float32 observations and rewards;
MIN_SCALE, MAX_SCALE = 1e-9, 1e9
#: the most steps in an episode (``horizon / dt``) and in a rendered trail;
MAX_STEPS = 10**7
#: the most cells of a grid (with per-robot maps, robots times cells);
MAX_CELLS = 2**22
#: the largest rendered frame's side (pixels).
MAX_RENDER_SIZE = 4096
#: ``check_number(key, v, **SCALE)``: a positive physical scale in ``[MIN_SCALE, MAX_SCALE]``.
SCALE = {"low": MIN_SCALE, "high": MAX_SCALE}
#: ``check_number(key, v, **MAGNITUDE)``: a signed physical number in ``[-MAX_SCALE, MAX_SCALE]``.
MAGNITUDE = {"low": -MAX_SCALE, "high": MAX_SCALE}


def check_number(key: str, value, *, low=None, high=None, low_open=False, high_open=False, integer=False,
                 allow_inf=False):
    """``value`` as a plain ``int`` (an integer type) or ``float``; ``ValueError`` naming ``key`` unless it is
    a finite real number (Python or numpy; not a bool, not complex) in the given range. ``allow_inf``: ``+inf``
    passes too (whatever ``high``)."""
    if type(value) is float or type(value) is int:  # the common case, without the abstract-class checks
        v = value
    else:
        if isinstance(value, numbers.Complex) and not isinstance(value, numbers.Real):
            raise ValueError(f"config key {key!r} must be a real number, got the complex number {value!r}")
        v = None
        if isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_)):
            try:
                v = int(value) if isinstance(value, numbers.Integral) else float(value)
            except (OverflowError, ValueError):
                v = None
    if allow_inf and v == math.inf:
        return v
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
        raise ValueError(f"config key {key!r} must be {kind}{' ' + rng if rng else ''}{' (or inf)' if allow_inf else ''}, "
                         f"got {_short(value)}")
    return v


def _short(value) -> str:
    """``repr(value)``, cut to 200 characters (a huge array or string stays readable)."""
    r = repr(value)
    return r if len(r) <= 200 else r[:200] + "..."


def check_bool(key: str, value) -> bool:
    """``value`` as a ``bool`` (Python or numpy); ``ValueError`` naming ``key`` for anything else."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"config key {key!r} must be a bool, got {_short(value)}")
    return bool(value)


def set_number(config, key: str, **limits):
    """Check a frozen dataclass's numeric field ``key`` with :func:`check_number` and store the plain
    ``int`` / ``float`` it returns (so a numpy scalar never lingers in a config)."""
    object.__setattr__(config, key, check_number(key, getattr(config, key), **limits))


def set_time_steps(config) -> None:
    """Check a config's ``horizon`` and ``dt`` (each a scale, ``dt <= horizon``) and its step count
    ``round(horizon / dt)`` (at most :data:`MAX_STEPS`), storing plain floats."""
    set_number(config, "horizon", **SCALE)
    set_number(config, "dt", **SCALE)
    if config.dt > config.horizon:
        raise ValueError(f"config key 'dt' must be <= horizon ({config.horizon!r}), got {config.dt!r}")
    steps = config.horizon / config.dt
    if steps > MAX_STEPS + 0.5:
        raise ValueError(
            f"config keys 'horizon'/'dt' give {steps:.3g} steps per episode (horizon={config.horizon!r}, "
            f"dt={config.dt!r}); at most {MAX_STEPS} are allowed")


def check_choice(key: str, value, choices):
    """``value`` if it is one of ``choices`` (strings), else ``ValueError`` naming ``key``."""
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"config key {key!r} must be one of {sorted(choices)}, got {_short(value)}")
    return value


def is_name(value, name: str) -> bool:
    """Whether ``value`` is the string ``name`` (an array or other object is not, without comparing it)."""
    return isinstance(value, str) and value == name


def check_pair(key: str, value, *, low=None, high=None):
    """A length-2 tuple of finite floats (each a real number as :func:`check_number` takes it, not a string
    or a bool), each in ``[low, high]``."""
    try:
        items = None if isinstance(value, (str, bytes)) else tuple(value)
    except TypeError:
        items = None
    if items is None or len(items) != 2:
        raise ValueError(f"config key {key!r} must be a pair of numbers, got {_short(value)}")
    try:
        pair = tuple(float(check_number(key, v)) for v in items)
    except ValueError:
        raise ValueError(f"config key {key!r} must be a pair of finite numbers, got {_short(value)}") from None
    for v in pair:
        if (low is not None and v < low) or (high is not None and v > high):
            raise ValueError(f"config key {key!r} must lie in [{low}, {high}], got {_short(value)}")
    return pair


#: Disjoint ranges ``[lo, hi)`` of the episode seeds from which a split's random instances are drawn
#: (:func:`split_seed`): a training run never meets a validation or test instance, whatever its seed.
SPLITS = {"train": (0, 10**12), "val": (10**12, 10**12 + 10**9), "test": (10**12 + 10**9, 10**12 + 2 * 10**9)}


def split_seed(rng, split: str, size: int = 1) -> np.ndarray:
    """``size`` episode seeds drawn from ``rng``, uniform over ``split``'s range of :data:`SPLITS`."""
    lo, hi = SPLITS[split]
    return lo + rng.integers(0, hi - lo, size)
