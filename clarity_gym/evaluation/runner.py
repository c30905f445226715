"""The one rollout loop: run any object with Stable-Baselines3's
``predict(observation, state, episode_start, deterministic) -> (action, state)`` (a baseline of
``agents``, a loaded SB3 model, ...) on a single env or a Gymnasium vector env, recording per step what
is asked, and return the episodes.

A vector env runs one episode per sub-env at once, the policy predicting on the batch; a sub-env's
episode ends at its first ``terminated``/``truncated`` (or ``max_steps``), its later (auto-reset) steps
are not recorded, and the loop runs until every sub-env has ended.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Callable, Iterator

import numpy as np

__all__ = ["Episode", "iter_episodes", "rollout", "run_episodes", "scalar_entries"]


@dataclass
class Episode:
    """One episode. Per-step records have index 0 = after ``reset`` (``steps + 1`` entries)."""

    seed: int | None
    steps: int
    terminated: bool
    truncated: bool
    rewards: np.ndarray  #: ``(steps,)`` float64
    info: dict[str, np.ndarray]  #: the recorded ``info`` entries, per step
    final_info: dict  #: the ``info`` of the last step (a vector env: this sub-env's entries)
    predict_ns: np.ndarray  #: ``(steps,)`` time of each step's ``predict`` call (a vector env: the batch's)
    wall_time: float  #: seconds (a vector env: the batch's, divided by the number of sub-envs)
    states: np.ndarray | None = None  #: ``env.unwrapped.state.x`` rows (the robot state; coverage: ``(N, n)``) when asked
    observations: list | None = None  #: copies of the observations when asked

    @property
    def returns(self) -> np.ndarray:
        """Running return, ``(steps + 1,)``, starting at 0."""
        return np.concatenate([[0.0], np.cumsum(self.rewards)])

    @property
    def episode_return(self) -> float:
        return float(self.returns[-1])


def scalar_entries(info: dict) -> dict[str, float]:
    """The numeric scalar entries of an ``info`` dict as floats, bools as 0.0 / 1.0 (so a flag's mean over
    seeds is its share); nested dicts and arrays left out."""
    out = {}
    for k, v in info.items():
        if isinstance(v, (bool, np.bool_, int, float, np.integer, np.floating)) or (
                isinstance(v, np.ndarray) and v.size == 1 and v.dtype.kind in "biuf"):
            out[k] = float(v)
    return out


def _copy(obs):
    if isinstance(obs, dict):
        return {k: np.array(v, copy=True) for k, v in obs.items()}
    return np.array(obs, copy=True)


class _Trace:
    """The per-step records of one episode."""

    def __init__(self, info, states: bool, observations: bool):
        self.keys = info
        self.infos: list[dict] = []
        self.states = [] if states else None
        self.observations = [] if observations else None
        self.rewards: list[float] = []
        self.ns: list[int] = []

    def add(self, obs, info: dict, x, reward=None, ns=None):
        if self.keys == "scalars":
            self.infos.append(scalar_entries(info))
        elif self.keys:
            missing = [k for k in self.keys if k not in info]
            if missing:
                raise ValueError(f"info has no {missing}; it has {sorted(info)}")
            self.infos.append({k: info[k] for k in self.keys})
        if self.states is not None:
            self.states.append(np.array(x, copy=True))
        if self.observations is not None:
            self.observations.append(_copy(obs))
        if reward is not None:
            self.rewards.append(float(reward))
            self.ns.append(ns)

    def episode(self, seed, terminated, truncated, final_info, wall) -> Episode:
        rows = self.infos
        keys = [k for k in rows[-1] if all(k in r for r in rows)] if rows else []
        return Episode(
            seed=seed,
            steps=len(self.rewards),
            terminated=bool(terminated),
            truncated=bool(truncated),
            rewards=np.array(self.rewards, dtype=np.float64),
            info={k: np.asarray([r[k] for r in rows]) for k in keys},
            final_info=final_info,
            predict_ns=np.array(self.ns, dtype=np.int64),
            wall_time=wall,
            states=None if self.states is None else np.array(self.states),
            observations=self.observations,
        )


def _robot_state(env, states: bool):
    """``i -> env.unwrapped.state.x[i]`` (``None`` when not asked); an env without a public ``state``
    raises ``ValueError``."""
    if not states:
        return lambda i: None
    if not hasattr(env.unwrapped, "state"):
        raise ValueError(f"{env.unwrapped!r} has no public 'state' to record")
    return lambda i: env.unwrapped.state.x[i]


def _is_vector(env) -> bool:
    from gymnasium.vector import VectorEnv

    return isinstance(env, VectorEnv) or isinstance(getattr(env, "unwrapped", None), VectorEnv)


def _row(info: dict, i: int, B: int) -> dict:
    """Sub-env ``i``'s entries of a vector env's ``info`` (per-env arrays; ``_key`` masks and nested
    dicts left out)."""
    out = {}
    for k, v in info.items():
        if k.startswith("_") or isinstance(v, dict):
            continue
        a = np.asarray(v)
        if a.shape[:1] == (B,):
            out[k] = a[i]
    return out


def _reset_policy(policy) -> None:
    reset = getattr(policy, "reset", None)
    if callable(reset):
        reset()


def iter_episodes(
    policy,
    env,
    seeds=None,
    *,
    max_steps: int | None = None,
    deterministic: bool = True,
    info="scalars",
    states: bool = False,
    observations: bool = False,
    callback: Callable[[Any, Any], None] | None = None,
    bar=None,
) -> Iterator[Episode]:
    """Run ``policy`` on ``env`` and yield each :class:`Episode` as it ends.

    Single env: one episode per seed of ``seeds`` (an int or ``None``: one episode), one after the other.
    Vector env: one batch, ``seeds`` one per sub-env (an int ``s``: ``s, s + 1, ...``; ``None``: unseeded);
    its episodes are yielded together, in sub-env order. Before each episode (batch) ``policy.reset()`` is
    called where the policy has one; the recurrent ``state`` is passed back in and ``episode_start`` is
    set at the first step.

    Records: ``info="scalars"`` every numeric scalar ``info`` entry (as float64, the keys present at every
    step), a sequence of keys those entries as they are, ``None`` none; ``states`` the robot state
    ``env.unwrapped.state.x``; ``observations`` copies of the observations. ``callback(obs, action)`` is
    called after each ``predict`` with what the policy saw and answered (a vector env: the batch);
    ``bar.update(n)`` after each step with the number of sub-envs still running.
    """
    if max_steps is not None and max_steps < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps!r}")
    opts = dict(max_steps=max_steps, deterministic=deterministic, info=info, states=states,
                observations=observations, callback=callback, bar=bar)
    if _is_vector(env):
        yield from _vector_batch(policy, env, seeds, **opts)
        return
    for seed in [seeds] if seeds is None or isinstance(seeds, (int, np.integer)) else list(seeds):
        yield _single(policy, env, None if seed is None else int(seed), **opts)


def run_episodes(policy, env, seeds=None, **kwargs) -> list[Episode]:
    """``list(iter_episodes(policy, env, seeds, **kwargs))``."""
    return list(iter_episodes(policy, env, seeds, **kwargs))


def rollout(policy, env, seed: int | None = None, **kwargs) -> Episode:
    """One episode of ``policy`` on a single env (keyword arguments of :func:`iter_episodes`)."""
    if _is_vector(env):
        raise ValueError("rollout runs one episode on a single env; use run_episodes for a vector env")
    return next(iter_episodes(policy, env, seed, **kwargs))


def _act(policy, obs, state, start, deterministic, callback):
    """One ``predict`` call: ``(action, state, ns)``; then ``callback(obs, action)``."""
    t = time.perf_counter_ns()
    action, state = policy.predict(obs, state=state, episode_start=start, deterministic=deterministic)
    ns = time.perf_counter_ns() - t
    if callback is not None:
        callback(obs, action)
    return action, state, ns


def _single(policy, env, seed, *, max_steps, deterministic, info, states, observations, callback, bar) -> Episode:
    x_of = _robot_state(env, states)
    t0 = time.perf_counter()
    _reset_policy(policy)
    obs, inf = env.reset(seed=seed)
    trace = _Trace(info, states, observations)
    trace.add(obs, inf, x_of(0))
    state, start = None, np.ones(1, dtype=bool)
    n, terminated, truncated = 0, False, False
    while True:
        action, state, ns = _act(policy, obs, state, start, deterministic, callback)
        start = np.zeros(1, dtype=bool)
        obs, reward, terminated, truncated, inf = env.step(action)
        n += 1
        trace.add(obs, inf, x_of(0), reward, ns)
        if bar is not None:
            bar.update(1)
        if terminated or truncated or (max_steps is not None and n >= max_steps):
            break
    return trace.episode(seed, terminated, truncated, inf, time.perf_counter() - t0)


def _vector_batch(policy, venv, seeds, *, max_steps, deterministic, info, states, observations, callback, bar):
    from .._backend import to_numpy

    B = venv.num_envs
    if seeds is None or isinstance(seeds, (int, np.integer)):
        seeds = [None if seeds is None else int(seeds) + i for i in range(B)]
    seeds = [None if s is None else int(s) for s in seeds]
    if len(seeds) != B:
        raise ValueError(f"a vector env of {B} envs runs {B} episodes at once, got {len(seeds)} seeds")
    x_of = _robot_state(venv, states)
    t0 = time.perf_counter()
    _reset_policy(policy)
    obs, inf = venv.reset(seed=None if all(s is None for s in seeds) else seeds)
    traces = [_Trace(info, states, observations) for _ in range(B)]
    for i, tr in enumerate(traces):
        tr.add(_sub(obs, i), _row(inf, i, B), x_of(i))
    final = [None] * B
    steps = np.zeros(B, dtype=np.int64)
    done, terminated, truncated = np.zeros(B, bool), np.zeros(B, bool), np.zeros(B, bool)
    state, start = None, np.ones(B, dtype=bool)
    while not done.all():
        action, state, ns = _act(policy, obs, state, start, deterministic, callback)
        start = np.zeros(B, dtype=bool)
        obs, reward, term, trunc, inf = venv.step(action)
        reward, term, trunc = (to_numpy(a).reshape(B) for a in (reward, term, trunc))
        live = np.flatnonzero(~done)
        for i in live:
            steps[i] += 1
            final[i] = _row(inf, i, B)
            traces[i].add(_sub(obs, i), final[i], x_of(i), reward[i], ns)
        if bar is not None:
            bar.update(len(live))
        ended = ~done & (term | trunc | ((steps >= max_steps) if max_steps is not None else False))
        terminated |= ended & term
        truncated |= ended & trunc
        done |= ended
    wall = (time.perf_counter() - t0) / B
    for i, tr in enumerate(traces):
        yield tr.episode(seeds[i], terminated[i], truncated[i], final[i], wall)


def _sub(obs, i: int):
    """Sub-env ``i``'s observation of a batch (dicts of arrays too)."""
    if isinstance(obs, dict):
        return {k: v[i] for k, v in obs.items()}
    return obs[i]
