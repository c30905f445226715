"""The perceivability task's functional core: :class:`PerceiveModel` (``reset`` / ``step`` / ``observe``
over a leading batch axis), shared by the single env and the native vector env."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from gymnasium import spaces

from ..._backend import Backend, numpy_backend
from ...clarity import clarity_along_path
from ...sensing import rates_along_step
from ..base import BatchState, reset_each
from .config import PerceiveConfig, split_seed
from .observations import OBS_TYPES

__all__ = ["PerceiveModel", "PerceiveState"]


@dataclass
class PerceiveState(BatchState):
    """Batched env state: robot states ``x (B, n)``, clarities ``q (B,)``, step counters ``(B,)``."""

    x: np.ndarray
    q: np.ndarray
    step: np.ndarray


class PerceiveModel:
    """Pure functions of the perceivability task for a config; arrays have a leading batch axis ``B``."""

    def __init__(self, config: PerceiveConfig, device=None, dtype=None):
        self.device, self.dtype = numpy_backend(device, dtype, "ClarityPerceive")
        self.config = config
        self.dynamics = config.make_dynamics()
        self.sensor = config.make_sensor()
        lo = np.array([b[0] for b in config.bounds])
        hi = np.array([b[1] for b in config.bounds])
        self._pos_low, self._pos_high = lo, hi
        if config.dynamics == "dubins":
            lo, hi = np.append(lo, -math.pi), np.append(hi, math.pi)
        self.state_low, self.state_high = lo, hi

    def action_space(self) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, (self.dynamics.control_dim,), np.float32)

    def observation_space(self) -> spaces.Space:
        return OBS_TYPES[self.config.obs_type].space(self)

    def flat_layout(self) -> list[tuple[str, slice]]:
        """``[(key, slice)]`` of the flat observation (``obs_type="flat"``): where each key of the dict lies."""
        return OBS_TYPES["flat"].layout(self)

    def reset(self, rng: np.random.Generator, batch: int = 1, config: PerceiveConfig | None = None) -> PerceiveState:
        """``batch`` initial states under ``config`` (default: the model's). Random keys (``start`` uniform
        over the domain, ``heading`` over ``[-pi, pi)``, ``q0`` over ``q0_range``, in that order) draw from
        ``rng``; with a ``split``, each row draws them from a generator seeded by :func:`split_seed`."""
        cfg = config or self.config
        if cfg.split is None:
            return self._draw(rng, batch, cfg)
        parts = [self._draw(np.random.default_rng(int(k)), 1, cfg) for k in split_seed(rng, cfg.split, batch)]
        return PerceiveState.concat(parts, Backend())

    def _draw(self, rng, batch: int, cfg: PerceiveConfig) -> PerceiveState:
        x = np.zeros((batch, self.dynamics.state_dim))
        x[:, :2] = rng.uniform(self._pos_low, self._pos_high, (batch, 2)) if cfg.start == "random" else cfg.start
        if cfg.dynamics == "dubins":
            x[:, 2] = rng.uniform(-math.pi, math.pi, batch) if cfg.heading == "random" else cfg.heading
        q = rng.uniform(*cfg.q0_range, batch) if cfg.q0 == "random" else np.full(batch, float(cfg.q0))
        return PerceiveState(x, q, np.zeros(batch, dtype=np.int64))

    def reset_many(self, rngs, configs=None) -> PerceiveState:
        """One initial state per generator; row ``i`` equals ``reset(rngs[i], 1, configs[i])``."""
        return reset_each(self.reset, rngs, configs or [self.config] * len(rngs))

    def _keep_inside(self, x):
        x[:, :2] = np.minimum(np.maximum(x[:, :2], self._pos_low), self._pos_high)
        return x

    def control(self, action: np.ndarray) -> np.ndarray:
        """Normalised action in ``[-1, 1]^m`` (clipped) to physical control: velocity ``max_speed * a``
        per axis (single integrator) or turn rate ``max_turn_rate * a`` (Dubins)."""
        a = np.minimum(np.maximum(action, -1.0), 1.0)
        return self.dynamics.clip_control(a * self.dynamics.u_high)

    def step(self, state: PerceiveState, action: np.ndarray, rngs=None):
        """Advance every env by ``dt``; returns ``(state, reward, terminated, truncated, metrics)``.

        The information rate ``gamma = C^2 / R`` is sampled at the midpoints of ``rate_samples`` equal
        sub-steps of the robot's motion (``dynamics.step``, RK4 through the current, kept inside the
        domain) and the clarity advanced exactly sub-step by sub-step (``clarity_along_path``): the same
        model of a step as the oracle's, so the env's clarity and the oracle's value agree. The step draws
        no noise (``rngs`` is not read).
        """
        cfg = self.config
        u = self.control(action)
        rates = rates_along_step(self.sensor.information_rate, self.dynamics, state.x, u, cfg.dt, int(cfg.rate_samples), self._keep_inside)
        q = clarity_along_path(state.q, rates, cfg.Q, cfg.dt)
        x = self._keep_inside(self.dynamics.step(state.x.copy(), u, cfg.dt))
        step = state.step + 1
        terminated = step >= cfg.n_steps
        if cfg.reward == "gain":
            reward = q - state.q
        else:
            reward = np.where(terminated, q, 0.0)
        truncated = np.zeros_like(terminated)
        return PerceiveState(x, q, step), reward, terminated, truncated, self.metrics(PerceiveState(x, q, step))

    def observe(self, state: PerceiveState):
        return OBS_TYPES[self.config.obs_type].observe(self, state)

    def metrics(self, state: PerceiveState) -> dict:
        cfg = self.config
        return {
            "q": state.q.copy(),
            "t": state.step * cfg.dt,
            "in_region": np.asarray(self.sensor.inside(state.x), dtype=bool),
            "reached": state.q >= cfg.q_star,
        }
