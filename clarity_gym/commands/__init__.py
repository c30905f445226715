"""Subcommands of the ``clarity-gym`` command line (see :mod:`clarity_gym.cli`), and the checks they
share: every argument and output path is checked before any episode, solve or training step runs, and a
bad one is a single ``error:`` line with exit status 2 (:func:`fail`)."""

from __future__ import annotations

import re
import sys
from pathlib import Path

#: What ``gym.make`` appends to a ``TypeError`` of an env's constructor (e.g. an unknown config key).
_GYM_MAKE_TAIL = re.compile(r" was raised from the environment creator for \S+ with kwargs \(.*\)$", re.S)


def error_line(message) -> str:
    """``message`` (an exception or text) as one line, without the tail that ``gym.make`` adds."""
    return " ".join(_GYM_MAKE_TAIL.sub("", str(message)).split())


def fail(message) -> int:
    """Print ``error: message`` (:func:`error_line`) on stderr; the exit status of a usage error, 2."""
    print(f"error: {error_line(message)}", file=sys.stderr)
    return 2


def check_env_id(env_id: str) -> None:
    """``ValueError`` unless ``env_id`` is a registered env id (listing the project's)."""
    import gymnasium as gym

    import clarity_gym

    if env_id not in gym.registry:
        raise ValueError(f"--env: unknown env id {env_id!r}; registered: {sorted(clarity_gym.ENV_IDS)}")


def check_at_least(flag: str, value, low: int) -> None:
    """``ValueError`` naming ``flag`` unless ``value`` (when given) is ``>= low``."""
    if value is not None and value < low:
        raise ValueError(f"{flag} must be >= {low}, got {value}")


def policy_specs(text: str) -> list[str]:
    """The policy specs of ``--policies`` (comma-separated); ``ValueError`` when it names none or a name
    that is not registered."""
    from agents import POLICIES
    from agents.options import split_policy_specs

    try:
        specs = split_policy_specs(text)
    except ValueError:
        raise ValueError(f"--policies names no policy: {text!r}") from None
    unknown = [s for s in specs if s.partition(":")[0] not in POLICIES]
    if unknown:
        raise ValueError(f"unknown policies {unknown}; registered: {sorted(POLICIES)}")
    return specs


def check_out_dir(path: Path, flag: str = "--out") -> Path:
    """Check that ``path`` is a folder a file can be written in, or can be made one (its nearest existing
    parent is such a folder); ``ValueError`` naming ``flag`` and the path otherwise (an existing file, a
    read-only folder, ...). Creates nothing: :func:`make_out_dir` makes the folder once every check passed."""
    import tempfile

    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{flag} {str(path)!r} is a file, not a folder")
    base = path
    while not base.exists() and base != base.parent:
        base = base.parent
    if not base.is_dir():
        raise ValueError(f"{flag} {str(path)!r} cannot be made: {str(base)!r} is a file, not a folder")
    try:
        with tempfile.TemporaryFile(dir=base):
            pass
    except OSError as e:
        raise ValueError(f"{flag} {str(path)!r} is not a writable folder: {e.strerror or e}") from None
    return path


def make_out_dir(path: Path, flag: str = "--out") -> Path:
    """Make the folder ``path`` (checked by :func:`check_out_dir`) with its parents; ``ValueError`` naming
    ``flag`` when that fails."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(f"{flag} {str(path)!r} is not a writable folder: {e.strerror or e}") from None
    return path
