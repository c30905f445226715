"""Evaluation work in chunks: one policy on a run of seeds of one env config, run as one vector env
(:func:`run_chunk`). The local path (:func:`run_local`) and the Ray backend
(:mod:`clarity_gym.distributed`) run the same function on the same chunks, so their episodes agree bit
for bit: a chunk's result depends only on its policy spec, env id, env config, seeds and step limit.
"""

from __future__ import annotations

import contextlib
import os
import socket
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Iterator, Sequence

import numpy as np

from .runner import Episode, iter_episodes

__all__ = ["DEFAULT_CHUNK", "Chunk", "ChunkResult", "RunRecord", "plan_chunks", "run_chunk", "run_local"]

#: Seeds per chunk unless told (``clarity-gym evaluate --chunk``; docs/scale.md has the measurements).
DEFAULT_CHUNK = 100


@dataclass
class RunRecord:
    """One episode of one policy: per-step metrics (index 0 = after reset), steps actually run."""

    policy: str
    seed: int
    metrics: dict[str, np.ndarray]
    steps: int
    terminated: bool
    wall_time: float

    @classmethod
    def from_episode(cls, policy: str, ep: Episode) -> "RunRecord":
        return cls(policy, ep.seed, {**ep.info, "return": ep.returns}, ep.steps, ep.terminated, ep.wall_time)


@dataclass
class Chunk:
    """One unit of work. ``policy``: a factory ``env -> policy`` (what a Ray task ships: a picklable spec
    such as ``functools.partial(agents.make_policy, "greedy")``) or, in-process only, a policy object.
    ``key``: the caller's tag, handed back with the result."""

    label: str
    policy: Any
    env_id: str
    seeds: tuple[int, ...]
    env_kwargs: dict = field(default_factory=dict)
    max_steps: int | None = None
    key: Any = None


@dataclass
class ChunkResult:
    """The episodes of chunk number ``index`` of a plan, how long it took (``wall`` and ``cpu`` seconds:
    the process's CPU time) and where it ran (``node``: the host name, or the Ray node id; ``pid``: the
    process)."""

    index: int
    records: list[RunRecord]
    wall: float
    node: str
    pid: int
    cpu: float = 0.0


def plan_chunks(policies, env_id: str, seeds: Sequence[int], size: int, env_kwargs: dict | None = None,
                max_steps: int | None = None, key: Any = None) -> list[Chunk]:
    """Every ``(label, policy)`` of the mapping ``policies`` on consecutive runs of at most ``size`` of
    ``seeds``, policy by policy."""
    if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 1:
        raise ValueError(f"chunk size must be an integer >= 1, got {size!r}")
    seeds = [int(s) for s in seeds]
    return [
        Chunk(label, policy, env_id, tuple(seeds[i : i + size]), dict(env_kwargs or {}), max_steps, key)
        for label, policy in policies.items()
        for i in range(0, len(seeds), size)
    ]


@contextlib.contextmanager
def _one_torch_thread():
    """torch on one thread while a chunk runs (as in a one-CPU worker), restored after; a no-op when
    torch was never imported."""
    torch = sys.modules.get("torch")
    if torch is None:
        yield
        return
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)


def run_chunk(chunk: Chunk, index: int = 0, bar=None) -> ChunkResult:
    """Build the policy on ``gym.make(env_id, **env_kwargs)`` (an object with ``predict`` is used as it
    is), then run all the chunk's seeds at once in ``gym.make_vec`` (the env's native vector env where it
    registers one, else a ``SyncVectorEnv``), torch on one thread (as in a one-CPU Ray worker, so
    that parallel chunks do not contend for cores). ``bar.update(n)`` after each step."""
    import gymnasium as gym

    import clarity_gym  # noqa: F401  (registers the env ids)

    t0, c0 = time.perf_counter(), time.process_time()
    native = gym.spec(chunk.env_id).vector_entry_point is not None
    with _one_torch_thread():
        p = chunk.policy
        if not hasattr(p, "predict"):
            env = gym.make(chunk.env_id, **chunk.env_kwargs)
            try:
                p = p(env)
            finally:
                env.close()
        venv = gym.make_vec(chunk.env_id, num_envs=len(chunk.seeds),
                            vectorization_mode="vector_entry_point" if native else "sync", **chunk.env_kwargs)
        try:
            with _one_torch_thread():  # torch may have been imported by the policy
                episodes = list(iter_episodes(p, venv, list(chunk.seeds), max_steps=chunk.max_steps, bar=bar))
        finally:
            venv.close()
    records = [RunRecord.from_episode(chunk.label, ep) for ep in episodes]
    return ChunkResult(index, records, time.perf_counter() - t0, socket.gethostname(), os.getpid(),
                       time.process_time() - c0)


def run_local(chunks: Sequence[Chunk], bar=None) -> Iterator[ChunkResult]:
    """:func:`run_chunk` on each chunk in turn, in this process."""
    for i, chunk in enumerate(chunks):
        yield run_chunk(chunk, i, bar)
