"""Reading and checking the TOML spec files of sweeps and Tune searches: every error is one ``ValueError``
of the form ``"<kind> <where>: <what>"`` (``kind``: ``"sweep spec"``, ``"tune spec"``; ``where``: the
file's path, quoted)."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

__all__ = ["check_keys", "check_range", "check_values", "one_of", "read_toml", "seed_range", "spec_error", "spec_int"]


def spec_error(kind: str, where: str, what: str) -> ValueError:
    """The error of a spec file: ``"<kind> <where>: <what>"``."""
    return ValueError(f"{kind} {where}: {what}")


def read_toml(path: Path | str, kind: str = "sweep spec") -> dict:
    """The TOML file at ``path``; ``ValueError`` naming ``kind`` and the file when it cannot be read or
    parsed."""
    try:
        with Path(path).open("rb") as f:
            return tomllib.load(f)
    except OSError as e:
        raise ValueError(f"{kind} {str(path)!r}: {e.strerror or e}") from None
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{kind} {str(path)!r}: not valid TOML: {e}") from None


def check_keys(kind: str, where: str, d: dict, keys) -> None:
    """``ValueError`` listing the top-level keys of ``d`` that are not in ``keys``."""
    unknown = sorted(set(d) - set(keys))
    if unknown:
        raise spec_error(kind, where, f"unknown keys {unknown}; keys: {sorted(keys)}")


def spec_int(kind: str, where: str, key: str, v, low: int) -> int:
    """``v`` if it is an integer (not a bool) ``>= low``, else ``ValueError``."""
    if isinstance(v, bool) or not isinstance(v, int) or v < low:
        raise spec_error(kind, where, f"{key!r} must be an integer >= {low}, got {v!r}")
    return v


def one_of(kind: str, where: str, key: str, v, options: tuple[str, ...]):
    """``v`` if it is one of ``options``, else ``ValueError``."""
    if v not in options:
        raise spec_error(kind, where, f"{key!r} must be {' or '.join(repr(o) for o in options)}, got {v!r}")
    return v


def seed_range(kind: str, where: str, d: dict, count_key: str, start_key: str, count: int, start: int) -> range:
    """The seeds ``d[start_key]``, ... (``d[count_key]`` of them; defaults ``start`` and ``count``)."""
    n = spec_int(kind, where, count_key, d.get(count_key, count), 1)
    first = spec_int(kind, where, start_key, d.get(start_key, start), 0)
    return range(first, first + n)


def check_range(where: str, key: str, r: dict, table: str = "[sweep]", kind: str = "sweep spec") -> None:
    """``ValueError`` unless ``r`` is a range ``{low, high, log, integer}`` (finite ``low < high``; ``log``
    needs ``low > 0``)."""
    bad = sorted(set(r) - {"low", "high", "log", "integer"})
    if bad or "low" not in r or "high" not in r:
        raise ValueError(f"{kind} {where}: {table} {key}: a range is {{low, high, log, integer}}, got {r!r}")
    lo, hi = r["low"], r["high"]
    if not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in (lo, hi)) or lo >= hi:
        raise ValueError(f"{kind} {where}: {table} {key}: needs finite low < high, got {r!r}")
    if r.get("log") and lo <= 0:
        raise ValueError(f"{kind} {where}: {table} {key}: a log range needs low > 0, got {r!r}")


def check_values(kind: str, where: str, table: str, key: str, v, expected: str) -> None:
    """A searched key's values: a range (:func:`check_range`) or a non-empty list (else ``ValueError``
    saying it must be ``expected``)."""
    if isinstance(v, dict):
        check_range(where, key, v, table, kind)
    elif not isinstance(v, list) or not v:
        raise spec_error(kind, where, f"{table} {key} must be {expected}, got {v!r}")
