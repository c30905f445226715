"""Ray for scale-out (the optional extra ``clarity-gym[ray]``): the connection to a local instance or a
running cluster (:func:`connect`) and evaluation chunks as Ray tasks (:class:`RayExecutor`).

A task gets a :class:`~clarity_gym.evaluation.chunks.Chunk` (policy spec, env id and config, seeds) and
runs :func:`~clarity_gym.evaluation.chunks.run_chunk`, the function the local path runs, so its episodes
are the local ones bit for bit. A task whose worker process or node dies is run again (``max_retries``);
results are taken once per task, so no seed is lost or counted twice. docs/scale.md has the set-up.
"""

from __future__ import annotations

import contextlib
import logging
import os
from typing import Iterator, Sequence

__all__ = ["INSTALL", "RayExecutor", "connect", "environ", "ray_executor", "require_ray"]

#: How to install the extra.
INSTALL = "pip install 'clarity-gym[ray]'"


def require_ray(what: str = "--ray"):
    """The ``ray`` module; ``ValueError`` saying how to install it otherwise (one line)."""
    try:
        import ray
    except ImportError:
        raise ValueError(f"{what} needs Ray, which is not installed: {INSTALL}") from None
    return ray


@contextlib.contextmanager
def environ(**values):
    """Environment variables set (``None``: left alone) for the duration, then restored."""
    before = {k: os.environ.get(k) for k, v in values.items() if v is not None}
    os.environ.update({k: v for k, v in values.items() if v is not None})
    try:
        yield
    finally:
        for k, v in before.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@contextlib.contextmanager
def connect(address: str | None = None, num_cpus: int | None = None, what: str = "--ray", log_to_driver: bool = True):
    """Ray for the duration: ``address`` ``None`` or ``"local"`` starts a local instance (``num_cpus``,
    default all cores; its workers at this process's priority, not Ray's default niceness 15, under which
    a busy machine starves them; ``RAY_worker_niceness`` overrides); ``"auto"`` joins the cluster started
    on this machine by ``ray start``, and ``host:port`` (or ``ray://host:port``) joins that one. Already
    connected (``ray.init`` called before): that connection is used and left open. A failed connection is
    a ``ValueError`` naming ``what`` and the address. ``log_to_driver=False``: the workers' output is not
    printed in this process. Yields the ``ray`` module."""
    ray = require_ray(what)
    if ray.is_initialized():
        yield ray
        return
    local = address in (None, "local")
    kwargs = dict(num_cpus=num_cpus, include_dashboard=False) if local else {}
    where = "a local Ray instance" if local else f"the Ray cluster at {address!r}"
    try:
        if not local and address != "auto" and not address.startswith("ray://"):
            _reachable(address)
        with environ(RAY_worker_niceness=os.environ.get("RAY_worker_niceness", "0") if local else None):
            ray.init(address="local" if local else address, logging_level=logging.WARNING, log_to_driver=log_to_driver,
                     **kwargs)
    except Exception as e:  # noqa: BLE001  (Ray raises ConnectionError, RuntimeError, ValueError, ...)
        text = (str(e).strip().splitlines() or [repr(e)])[0]
        if len(text) > 1 and text[0] == text[-1] and text[0] in "'\"":  # Ray quotes some of its messages
            text = text[1:-1]
        raise ValueError(f"{what}: could not start or join {where}: {text}") from None
    try:
        yield ray
    finally:
        ray.shutdown()


def _chunk_task(chunk, index):
    import ray

    from .evaluation.chunks import run_chunk

    res = run_chunk(chunk, index)
    res.node = ray.get_runtime_context().get_node_id()
    return res


def _reachable(address: str, timeout: float = 5.0) -> None:
    """``ValueError`` unless a TCP connection to ``host:port`` opens (Ray itself retries for a minute)."""
    import socket

    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit():
        raise ValueError(f"not host:port, 'auto' or ray://host:port: {address!r}")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as e:
        raise ValueError(f"cannot reach {address}: {e.strerror or e}") from None


@contextlib.contextmanager
def ray_executor(address: str | None, what: str = "--ray"):
    """``None`` for ``address`` ``None`` (run here); else :func:`connect` to ``address`` and yield a
    :class:`RayExecutor` for the duration."""
    if address is None:
        yield None
        return
    with connect(address, what=what):
        yield RayExecutor()


class RayExecutor:
    """Runs chunks as Ray tasks of ``num_cpus`` CPUs each (one vector env run a task), yielding each
    :class:`~clarity_gym.evaluation.chunks.ChunkResult` as it finishes. A task whose worker or node dies
    is retried up to ``max_retries`` times (an exception raised by the chunk itself is not retried).
    Closing the generator (Ctrl-C, an error) cancels the tasks still pending or running."""

    def __init__(self, max_retries: int = 3, num_cpus: float = 1):
        self.ray = require_ray()
        self.remote = self.ray.remote(max_retries=max_retries, num_cpus=num_cpus)(_chunk_task)

    def __call__(self, chunks: Sequence) -> Iterator:
        ray = self.ray
        pending = {self.remote.remote(c, i): i for i, c in enumerate(chunks)}
        try:
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    pending.pop(ref)
                    yield ray.get(ref)
        finally:
            for ref in pending:
                with contextlib.suppress(Exception):
                    ray.cancel(ref, force=True)
