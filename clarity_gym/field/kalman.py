"""The per-cell Kalman filter behind the clarity map (paper Sec. II: ``dm/dt = w``, ``w ~ N(0, Q)``;
``y = C m + v``, ``v ~ N(0, R)``).

Over one step of ``dt`` with the information rate ``gamma = C^2 / R`` held constant, the discrete filter
*predict ``a`` -- update with information ``g`` -- predict ``a``* has exactly the variance of the
continuous-time filter, i.e. the clarity step of eq. clarity_dynamics, if (``s = sqrt(gamma Q)``)::

    a = sqrt(Q / gamma) tanh(s dt / 2)      (-> Q dt / 2 as gamma -> 0)
    g = sqrt(gamma / Q) sinh(s dt)          (-> gamma dt as Q -> 0)

(the Riccati flow over ``dt`` is the Moebius map ``[[cosh, sqrt(Q/gamma) sinh], [sqrt(gamma/Q) sinh, cosh]]``,
which factors as predict ``a``, update ``g``, predict ``a``). The measurement is taken at the middle of the
step: ``z = m(t + dt/2) + N(0, 1 / g)`` (``y / C`` of the integrated sensor, whose noise variance is about
``R / (C^2 dt)``). numpy arrays or torch tensors.
"""

from __future__ import annotations

import numpy as np

from .._backend import coerce

__all__ = ["split_parameters", "kalman_gain", "filter_variance_step"]

_SMALL = 1e-4  # below this x the two-term series of tanh(x/2)/(x/2) and sinh(x)/x are exact in float64


def split_parameters(gamma, Q, dt):
    """``(a, g)``: half-step process variance and mid-step measurement information of the discrete
    filter whose variance step equals :func:`~clarity_gym.clarity.clarity_step` (see the module).

    Broadcasts ``gamma >= 0`` (``inf``: an exact measurement, ``g = inf``), ``Q >= 0`` and ``dt >= 0``.
    """
    xp, gamma, Q, dt = coerce(gamma, Q, dt)
    with np.errstate(over="ignore", invalid="ignore"):
        x = xp.sqrt(gamma * Q) * dt
        small = x < _SMALL
        xs = xp.where(small, xp.ones_like(x), x)
        th = xp.where(small, 1.0 - x * x / 12.0, xp.tanh(xs / 2.0) / (xs / 2.0))  # tanh(x/2) / (x/2)
        sh = xp.where(small, 1.0 + x * x / 6.0, xp.sinh(xs) / xs)  # sinh(x) / x
        a = Q * dt / 2.0 * th
        g = gamma * dt * sh
        inf = xp.isinf(gamma)
        if bool(inf.any()):
            g = xp.where(inf, xp.full_like(g, np.inf), g)
            a = xp.where(inf & (Q > 0), xp.zeros_like(a), a)  # sqrt(Q / gamma) -> 0
    return a, g


def kalman_gain(P_prior, g):
    """Gain ``K = g P / (1 + g P)`` of a measurement with information ``g`` of a prior variance ``P``
    (``1`` for ``P = inf`` or ``g = inf``, ``0`` for ``g P = 0``)."""
    xp, P_prior, g = coerce(P_prior, g)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return 1.0 / (1.0 + 1.0 / (g * P_prior))


def filter_variance_step(P, gamma, Q, dt):
    """Variance after one step of the split filter: ``((P + a)^-1 + g)^-1 + a``; equals
    ``1 / clarity_step(1 / (1 + P), gamma, Q, dt) - 1`` (the test of the split)."""
    a, g = split_parameters(gamma, Q, dt)
    Pm = P + a
    return Pm * (1.0 - kalman_gain(Pm, g)) + a
