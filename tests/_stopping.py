"""Stopping a command started by a test: the signal, the wait, and every thread's stack if it hangs."""

from __future__ import annotations

import os
import signal
import subprocess

import pytest


def child_env(**extra) -> dict:
    """The environment of a command a test starts: headless, and ``faulthandler`` on (SIGABRT prints
    every thread's stack)."""
    return {**os.environ, "SDL_VIDEODRIVER": "dummy", "MPLBACKEND": "Agg", "PYTHONFAULTHANDLER": "1", **extra}


def signal_and_wait(proc: subprocess.Popen, sig, timeout: float = 120) -> tuple[str, str]:
    """Send ``sig`` to ``proc`` and wait for it to exit: its ``(stdout, stderr)``. A process still running
    after ``timeout`` seconds is sent SIGABRT and the test fails with the stacks it prints."""
    os.kill(proc.pid, sig)
    try:
        return proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.kill(proc.pid, signal.SIGABRT)
        err = proc.communicate(timeout=60)[1]
        pytest.fail(f"no exit within {timeout:g} s of {signal.Signals(sig).name}; the threads:\n{err[-6000:]}")
