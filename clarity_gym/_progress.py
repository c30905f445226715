"""One switch for every progress bar: ``--no-progress`` hides the command's own bars and those its parts
draw (an HJB policy's solve, a beam plan), here and in the worker processes it starts."""

from __future__ import annotations

import contextlib
import os

__all__ = ["NO_PROGRESS", "bars_shown", "no_progress"]

#: Environment variable that hides every bar when set to ``1`` (inherited by worker processes).
NO_PROGRESS = "CLARITY_GYM_NO_PROGRESS"


def bars_shown(asked: bool = True) -> bool:
    """Whether a bar that its caller ``asked`` for is drawn: not while :func:`no_progress` holds."""
    return bool(asked) and os.environ.get(NO_PROGRESS, "") in ("", "0")


@contextlib.contextmanager
def no_progress(active: bool = True):
    """Hide every bar while the block runs (nothing changes when ``active`` is false)."""
    if not active:
        yield
        return
    old = os.environ.get(NO_PROGRESS)
    os.environ[NO_PROGRESS] = "1"
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(NO_PROGRESS, None)
        else:
            os.environ[NO_PROGRESS] = old
