"""Ergodic coverage by spectral multiscale coverage (SMC; Mathew & Mezic, Physica D 240, 2011), first-order
dynamics, with the paper's clarity-based target density (Fig. 2, controllers B and C).

* Basis: ``f_k(x) = prod_i cos(k_i (x_i - lo_i)) / h_k`` with wave numbers ``k_i = K_i pi / L_i``,
  ``K_i = 0 .. modes_i - 1``, and ``h_k`` making each ``f_k`` unit-norm on the rectangle.
* Ergodic metric: ``Phi(t) = sum_k Lambda_k (c_k(t) - mu_k)^2`` with time averages
  ``c_k(t) = (1/t) int_0^t f_k(x(s)) ds``, target coefficients ``mu_k = <mu, f_k>`` and Sobolev weights
  ``Lambda_k = (1 + |k|^2)^(-s)``, ``s = (n + 1) / 2 = 3/2``.
* Feedback: ``S_k = t (c_k - mu_k)``, ``B = sum_k Lambda_k S_k grad f_k(x)``, ``u = -u_max B / |B|``.
* A fixed small rotation of ``u`` (``twist``) breaks the mirror symmetry of a square (see ErgodicPolicy).
* Walls: the cosine basis is the even extension of the rectangle, so a trajectory reflected at a wall has
  the same coefficients as the unconstrained one; a step that would leave the domain is reflected back in
  (``wall="reflect"``). ``wall="clip"`` is the naive law (the env clips the position, and with a very uneven
  target the robot can stay pinned at a wall where the normal component of ``grad f_k`` vanishes).
* Target density: ``uniform`` (controller B) or ``clarity`` (controller C): ``mu(p)`` proportional to the
  time a cell under the sensor needs to rise from its clarity to its target,
  :func:`clarity_gym.clarity.time_to_clarity` (the inverse of eq. closed_form_clarity), per cell with that
  cell's decay ``Q(p)`` (a number, the config's map, or a per-episode map read from ``observation["decay"]``).
"""

from __future__ import annotations

import math

import numpy as np

from clarity_gym.clarity import steady_state_clarity, time_to_clarity
from clarity_gym.envs.coverage import obs_maps
from clarity_gym.grid import Grid

from ._coverage import CoverageSetup, require_coverage_dict
from .base import Policy
from .options import option_number, parse_options

__all__ = [
    "CosineBasis",
    "ErgodicPolicy",
    "clarity_time_density",
    "ergodic_metric",
    "make_ergodic_clarity",
    "make_ergodic_uniform",
]


def ergodic_metric(c, mu, weights):
    """``Phi = sum_k Lambda_k (c_k - mu_k)^2`` over the last two (mode) axes."""
    d = c - mu
    return (weights * d * d).sum((-2, -1))


def clarity_time_density(q, q_target, gamma, Q, cap: float = 0.99):
    """Time each cell needs under the sensor to rise from ``q`` to ``q_T`` (the paper's time allocation).

    ``time_to_clarity(q, min(q_T, cap * q_inf), gamma, Q)`` with ``q_inf`` the steady-state clarity: cells
    already at or above target get 0; targets at or above what the sensor can reach are capped at
    ``cap * q_inf``, so every weight is finite. ``Q`` is a number or a per-cell map broadcasting against
    ``q`` (each cell inverts eq. closed_form_clarity with its own decay). Broadcasts over leading batch axes.
    """
    if not 0 < cap < 1:
        raise ValueError(f"cap must lie in (0, 1), got {cap!r}")
    q_inf = steady_state_clarity(gamma, Q)
    goal = np.minimum(np.asarray(q_target, dtype=np.float64), cap * q_inf)
    return np.asarray(time_to_clarity(np.asarray(q, dtype=np.float64), goal, gamma, Q))


class CosineBasis:
    """The SMC cosine basis on the rectangle of ``grid``, ``modes = (K1, K2)`` wave numbers per axis."""

    def __init__(self, grid: Grid, modes, s: float = 1.5):
        K = (int(modes), int(modes)) if np.ndim(modes) == 0 else tuple(int(m) for m in modes)
        if len(K) != 2 or min(K) < 1 or any(k != m for k, m in zip(K, np.broadcast_to(modes, 2))):
            raise ValueError(f"modes must be a positive integer or a pair of them, got {modes!r}")
        if not s > 0:
            raise ValueError(f"Sobolev exponent s must be > 0, got {s!r}")
        self.grid, self.modes, self.s = grid, K, float(s)
        self.low = grid.low
        L = grid.high - grid.low
        self.wx = np.arange(K[0]) * math.pi / L[0]
        self.wy = np.arange(K[1]) * math.pi / L[1]
        # ||prod cos(k_i x_i)||^2 = prod L_i (1/2 if k_i > 0 else 1)
        hx = np.where(np.arange(K[0]) > 0, L[0] / 2, L[0])
        hy = np.where(np.arange(K[1]) > 0, L[1] / 2, L[1])
        self.h = np.sqrt(hx[:, None] * hy[None, :])
        self.weights = (1.0 + self.wx[:, None] ** 2 + self.wy[None, :] ** 2) ** (-self.s)

    def __call__(self, p):
        """``f_k(p)`` for points ``(..., 2)`` -> ``(..., K1, K2)``."""
        p = np.asarray(p, dtype=np.float64) - self.low
        return np.cos(p[..., 0, None] * self.wx)[..., :, None] * np.cos(p[..., 1, None] * self.wy)[..., None, :] / self.h

    def coefficients(self, density):
        """``mu_k = int mu f_k`` of a density that is constant on each cell (``(..., nx, ny)``, any scale;
        normalised here to integrate to 1; an all-zero map counts as uniform). Exact cell integrals."""
        d = np.asarray(density, dtype=np.float64)
        total = d.sum((-2, -1), keepdims=True)
        d = np.where(total > 0, d / np.where(total > 0, total, 1.0), 1.0 / (d.shape[-1] * d.shape[-2]))
        (x0, _), (y0, _) = self.grid.bounds
        xs, ys = self.grid.axes()
        dx, dy = self.grid.cell_size
        # cell average of cos(w (x - x0)) = cos(w (xc - x0)) sinc(w dx / 2)
        ex = np.cos(np.outer(xs - x0, self.wx)) * np.sinc(self.wx * dx / (2 * math.pi))  # (nx, K1)
        ey = np.cos(np.outer(ys - y0, self.wy)) * np.sinc(self.wy * dy / (2 * math.pi))  # (ny, K2)
        return np.einsum("...ij,ik,jl->...kl", d, ex, ey) / self.h

    def uniform_coefficients(self):
        """Coefficients of the uniform density: ``1 / sqrt(area)`` at ``k = 0``, zero elsewhere."""
        mu = np.zeros(self.modes)
        mu[0, 0] = 1.0 / self.h[0, 0]
        return mu


class ErgodicPolicy(Policy):
    """SMC ergodic coverage (controllers B and C of the paper's Fig. 2).

    Recurrent state per row: ``C`` (time integrals ``int f_k(x) dt``), ``t``, ``mu`` (target
    coefficients), ``last`` (previous velocity, used when ``B`` vanishes) and ``since`` (time since the
    target was computed). The target is computed from the first observation of an episode (the prior map)
    and, with ``refresh > 0``, recomputed every ``refresh`` seconds from the current map; each refresh
    restarts the time averages, so the robot then covers what is still missing.

    Options (spec ``"ergodic-clarity:modes=10,refresh=5"``): ``modes`` (per axis, default 5, docs/api.md's policy table;
    ``10x8`` for different counts per axis),
    ``s`` (Sobolev exponent, 1.5), ``wall`` (``reflect`` or ``clip``), ``refresh`` (seconds, ``None``: once),
    ``cap`` (clarity target cap as a fraction of ``q_inf``), ``twist`` (radians, 0.01).

    ``twist`` rotates the feedback direction by a fixed small angle. On a square with a uniform target and
    a start on the diagonal (the paper's setup), SMC is mirror-symmetric and its trajectory never leaves
    the diagonal; the rotation breaks that symmetry and keeps ``cos(twist)`` (0.99995) of the descent rate
    of ``sum Lambda_k S_k^2``.
    """

    OPTIONS = {"modes": 5, "s": 1.5, "wall": "reflect", "refresh": None, "cap": 0.99, "twist": 0.01}

    def __init__(
        self,
        observation_space,
        action_space,
        config=None,
        target: str = "clarity",
        modes=5,
        s: float = 1.5,
        wall: str = "reflect",
        refresh: float | None = None,
        cap: float = 0.99,
        twist: float = 0.01,
    ):
        super().__init__(observation_space, action_space, config)
        if target not in ("uniform", "clarity"):
            raise ValueError(f"ergodic target must be 'uniform' or 'clarity', got {target!r}")
        if wall not in ("reflect", "clip"):
            raise ValueError(f"ergodic option 'wall' must be 'reflect' or 'clip', got {wall!r}")
        where = f"ergodic-{target}"
        if refresh is not None:
            refresh = option_number(where, "refresh", refresh, low=0)
        cap = option_number(where, "cap", cap, low=0, low_open=True, high=1, high_open=True)
        s = option_number(where, "s", s, low=0, low_open=True)
        twist = option_number(where, "twist", twist)
        self.setup = CoverageSetup.from_config(config, where)
        require_coverage_dict(observation_space, where)
        if target == "clarity":  # the uniform target does not depend on the decay
            self.setup.require_decay(observation_space, where)
        self.target, self.wall, self.cap = target, wall, float(cap)
        self.refresh = float(refresh) if refresh else None
        self.basis = CosineBasis(self.setup.grid, _modes(modes, where), s)
        b = self.basis
        self._lam_h = b.weights / b.h  # Lambda_k / h_k
        self._dt_h = self.setup.dt / b.h
        self._w2 = np.zeros((2, max(b.modes)))  # wave numbers per axis, zero-padded to a common length
        self._w2[0, : b.modes[0]], self._w2[1, : b.modes[1]] = b.wx, b.wy
        self._low, self._high = self.setup.grid.low, self.setup.grid.high
        # b @ _u_rot = u_max * (b rotated by +twist), as one matrix product
        c, sn = math.cos(twist), math.sin(twist)
        self._u_rot_m = self.setup.max_speed * np.array([[c, sn], [-sn, c]])

    # -- target ---------------------------------------------------------------------------------
    def decay_maps(self, observation, rows):
        """``observation["decay"]`` of batch ``rows`` as ``(len, nx, ny)`` when ``Q`` is drawn per episode, else
        ``None`` (the config's number or map, which :meth:`target_density` reads itself)."""
        if self.target == "uniform" or not self.setup.decay_per_episode:
            return None
        return self.setup.decay(observation)[rows].reshape(-1, *self.setup.grid.shape)

    def target_density(self, q, q_target, Q=None):
        """The (unnormalised) target density on the cells for maps ``(B, nx, ny)``; ``Q`` (``None``: the
        config's) is the decay, a number or maps broadcasting against ``q``."""
        if self.target == "uniform":
            return np.ones(np.shape(q))
        Q = self.setup.Q if Q is None else Q
        if isinstance(Q, str):
            raise ValueError(f"Q={Q!r} draws a decay map per episode: pass the maps (observation['decay']) as Q")
        return clarity_time_density(q, q_target, self.setup.gamma, Q, self.cap)

    def target_coefficients(self, q, q_target, Q=None):
        """Target coefficients ``mu_k`` for maps ``(B, nx, ny)``; ``Q`` as :meth:`target_density`."""
        if self.target == "uniform":
            return np.broadcast_to(self.basis.uniform_coefficients(), (len(q), *self.basis.modes)).copy()
        density = self.target_density(q, q_target) if Q is None else self.target_density(q, q_target, Q)
        return self.basis.coefficients(density)

    # -- contract -------------------------------------------------------------------------------
    def initial_state(self, batch_size: int):
        K = self.basis.modes
        return {
            "C": np.zeros((batch_size, *K)),
            "t": np.zeros(batch_size),
            "mu": np.zeros((batch_size, *K)),
            "last": np.zeros((batch_size, 2)),
            "since": np.full(batch_size, np.inf),
        }

    def ergodic_metric(self, state) -> np.ndarray:
        """``Phi(t)`` of each row's trajectory so far (``inf`` before the first step)."""
        t = state["t"]
        c = state["C"] / np.where(t > 0, t, 1.0)[:, None, None]
        return np.where(t > 0, ergodic_metric(c, state["mu"], self.basis.weights), np.inf)

    def act(self, observation, state, deterministic: bool = True):
        x = np.asarray(observation["state"], dtype=np.float64)
        st = {k: v.copy() for k, v in state.items()}
        new = (st["t"] == 0) | (st["since"] >= self.refresh if self.refresh else st["t"] == 0)
        if np.any(new):
            q, qt = obs_maps(observation, self.setup.grid.shape)
            q, qt = q[new].astype(np.float64), qt[new].astype(np.float64)
            st["mu"][new] = self.target_coefficients(q, qt, self.decay_maps(observation, new))
            st["C"][new] = 0.0
            st["t"][new] = 0.0
            st["since"][new] = 0.0
        u = self.smc_step(x[:, :2], st)
        return self.setup.velocity_to_action(u, x), st

    def smc_step(self, pos, st):
        """One SMC update in place on ``st`` for robot positions ``pos (B, 2)``; returns velocities ``(B, 2)``.

        Adds ``f_k(x) dt`` to the time integrals (the env senses at ``x`` for the coming step) and returns
        ``-u_max B / |B|`` with the wall rule applied.
        """
        dt = self.setup.dt
        K1, K2 = self.basis.modes
        ang = (pos - self._low)[:, :, None] * self._w2  # (B, 2, K): k_i (x_i - lo_i)
        c, sn = np.cos(ang), np.sin(ang)
        cx, cy = c[:, 0, :K1], c[:, 1, :K2]
        C = st["C"]
        C += self._dt_h * (cx[:, :, None] * cy[:, None, :])
        t = st["t"]
        t += dt
        st["since"] += dt
        W = self._lam_h * (C - t[:, None, None] * st["mu"])  # Lambda_k S_k / h_k
        # grad f_k = -(k_1 sin cos, k_2 cos sin) / h_k; B = sum_k Lambda_k S_k grad f_k
        dsn = sn * self._w2  # k_i sin(k_i x_i)
        M = np.matmul(W, np.stack([cy, dsn[:, 1, :K2]], 2))  # (B, K1, 2)
        b = (M * np.stack([dsn[:, 0, :K1], cx], 2)).sum(1)  # = -B
        nb = np.sqrt((b * b).sum(1, keepdims=True))
        u = (b / np.maximum(nb, 1e-300)) @ self._u_rot_m  # u_max (-B / |B|), turned by the twist
        stall = nb[:, 0] <= 1e-12
        if stall.any():  # B vanishes: keep the previous velocity
            u[stall] = st["last"][stall]
        if self.wall == "reflect":
            y = pos + u * dt
            y = self._low + np.abs(y - self._low)  # mirror at the low walls ...
            y = self._high - np.abs(self._high - y)  # ... and at the high walls
            u = (y - pos) / dt
        st["last"] = u
        return u


def _modes(modes, where: str) -> tuple[int, int]:
    """``modes`` (an integer, a pair, or ``"K1xK2"`` from a spec) as a pair of integers >= 1, else
    ``ValueError`` naming the option."""
    pair = modes
    if isinstance(modes, str):
        try:
            pair = tuple(int(m) for m in modes.lower().split("x"))
        except ValueError:
            pair = None
    elif np.ndim(modes) == 0:
        pair = (modes, modes)
    elif np.ndim(modes) == 1:
        pair = tuple(modes)
    ok = isinstance(pair, (tuple, list)) and len(pair) == 2 and all(
        isinstance(k, (int, np.integer)) and not isinstance(k, bool) and k >= 1 for k in pair
    )
    if not ok:
        raise ValueError(f"{where} option 'modes' must be an integer >= 1 or 'K1xK2' of them, got {modes!r}")
    return int(pair[0]), int(pair[1])


def make_ergodic_uniform(env, arg=None, **kwargs) -> ErgodicPolicy:
    """Registry factory for controller B: ``"ergodic-uniform"`` or ``"ergodic-uniform:modes=10"``."""
    opts = {**parse_options(arg, ErgodicPolicy.OPTIONS, "ergodic-uniform"), **kwargs}
    return ErgodicPolicy.from_env(env, target="uniform", **opts)


def make_ergodic_clarity(env, arg=None, **kwargs) -> ErgodicPolicy:
    """Registry factory for controller C: ``"ergodic-clarity"`` or ``"ergodic-clarity:refresh=5"``."""
    opts = {**parse_options(arg, ErgodicPolicy.OPTIONS, "ergodic-clarity"), **kwargs}
    return ErgodicPolicy.from_env(env, target="clarity", **opts)
