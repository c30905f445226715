"""Stopping long commands cleanly: SIGTERM handled as Ctrl-C (:func:`sigterm_as_ctrl_c`), records written
whole under Ctrl-C or SIGTERM (:func:`held_signals`), and the exit status of a stop (:data:`EXIT_STATUS`)."""

from __future__ import annotations

import contextlib
import functools
import signal
import sys
import threading

__all__ = ["EXIT_STATUS", "held_signals", "sigterm_as_ctrl_c", "stop_message", "stops_cleanly"]

#: Exit status of a command stopped by a signal: 128 + the signal number.
EXIT_STATUS = {"SIGINT": 130, "SIGTERM": 143}


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextlib.contextmanager
def sigterm_as_ctrl_c(replace: bool = False):
    """While active (main thread, default SIGTERM handling; with ``replace`` over any handler but
    ``SIG_IGN``), SIGTERM raises ``KeyboardInterrupt`` as Ctrl-C does, once, while ``state["armed"]``;
    later ones only mark ``state["got"]``. Restores the handler it found."""
    state = {"armed": True, "got": None}
    before = signal.getsignal(signal.SIGTERM) if _main_thread() else None
    if before is None or before == signal.SIG_IGN or (before != signal.SIG_DFL and not replace):
        yield state
        return

    def handler(signum, frame):
        first = state["got"] is None
        state["got"] = "SIGTERM"
        if first and state["armed"]:
            raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, handler)
    try:
        yield state
    finally:
        signal.signal(signal.SIGTERM, before)


@contextlib.contextmanager
def held_signals():
    """While active (main thread), SIGINT and SIGTERM are recorded, not handled; on leaving, the handlers
    found are back and a recorded signal goes to its handler then (``KeyboardInterrupt`` for Ctrl-C), so
    whatever is written inside is written whole. Nests; elsewhere a no-op."""
    if not _main_thread():
        yield
        return
    got: list[int] = []
    names = [signal.SIGINT, signal.SIGTERM]
    before = {s: signal.getsignal(s) for s in names}

    def record(signum, frame):
        got.append(signum)

    for s in names:
        if before[s] is not None:  # None: a handler not installed from Python, left alone
            signal.signal(s, record)
    try:
        yield
    finally:
        for s in names:
            if before[s] is not None:
                signal.signal(s, before[s])
        for s in dict.fromkeys(got):
            h = before[s]
            if callable(h):
                h(s, None)
            elif h == signal.SIG_DFL:
                signal.raise_signal(s)


def stop_message(stopped_by: str | None) -> str:
    """``"terminated (SIGTERM)"`` or ``"interrupted"``: how a stopped command says it stopped."""
    return "terminated (SIGTERM)" if stopped_by == "SIGTERM" else "interrupted"


def stops_cleanly(run):
    """A command's ``run(args)`` that Ctrl-C and SIGTERM stop with one line on stderr and the status of
    :data:`EXIT_STATUS` (for commands that write their files only at the end, so a stop loses nothing
    written)."""

    @functools.wraps(run)
    def wrapper(args) -> int:
        with sigterm_as_ctrl_c() as state:
            try:
                return run(args)
            except KeyboardInterrupt:
                print(stop_message(state["got"]), file=sys.stderr)
                return EXIT_STATUS[state["got"] or "SIGINT"]

    return wrapper
