"""One switch for every progress bar: ``--no-progress`` hides the command's own bars and those its parts
draw (an HJB policy's solve, a beam plan), here and in the worker processes it starts."""

from __future__ import annotations

import contextlib
import os

__all__ = ["NO_PROGRESS", "bars_shown", "no_progress", "progress_bar"]

#: Environment variable that hides every bar when set to ``1`` (inherited by worker processes).
NO_PROGRESS = "CLARITY_GYM_NO_PROGRESS"


_BAR = None


def progress_bar(*args, **kwargs):
    """A ``tqdm.auto`` bar (same arguments) without tqdm's monitor thread, whose exit hook joins it and
    can wait forever at interpreter shutdown (a command stopped by Ctrl-C or SIGTERM must exit)."""
    global _BAR
    if _BAR is None:
        from tqdm.auto import tqdm

        _BAR = type("ProgressBar", (tqdm,), {"monitor_interval": 0})
    return _BAR(*args, **kwargs)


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
