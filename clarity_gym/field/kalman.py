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

from .._backend import float_limits, namespace

__all__ = ["split_parameters", "kalman_gain", "filter_variance_step", "measure", "estimate_step"]

_SINH_MAX = 80.0  # sinh(x)/x is finite here in float32 and float64; beyond it g is huge (K = 1 to rounding)
_FMAX = float(np.finfo(np.float64).max)
_GMIN = 1e-300  # the information of an unmeasured cell in measure(): a finite noise scale


def split_parameters(gamma, Q, dt):
    """``(a, g)``: half-step process variance and mid-step measurement information of the discrete
    filter whose variance step equals :func:`~clarity_gym.clarity.clarity_step` (see the module).

    Broadcasts ``gamma >= 0`` (an infinite rate acts as the largest finite one: ``a = 0``, ``g`` huge or
    ``inf``, an exact measurement), ``Q >= 0`` and ``dt >= 0``; numpy arrays or torch tensors.
    """
    xp = namespace(gamma, Q)
    if xp is np:
        gamma = np.asarray(gamma)
        gamma = np.minimum(gamma, np.finfo(gamma.dtype).max if gamma.dtype.kind == "f" else _FMAX)
        x = np.sqrt(gamma * Q) * dt
        x = np.maximum(x, _tiny(x.dtype))  # tanh(x/2)/(x/2) and sinh(x)/x are exactly 1 below it
        h = 0.5 * x
        xs = np.minimum(x, _SINH_MAX)
        return (0.5 * dt) * Q * (np.tanh(h) / h), (gamma * dt) * (np.sinh(xs) / xs)
    gamma = gamma.clamp(max=float_limits(gamma)[0])
    x = (xp.sqrt(gamma * Q) * dt).clamp(min=_tiny(np.dtype(str(gamma.dtype).split(".")[-1])))
    h = 0.5 * x
    xs = x.clamp(max=_SINH_MAX)
    return (0.5 * dt) * Q * (xp.tanh(h) / h), (gamma * dt) * (xp.sinh(xs) / xs)


def _tiny(dtype) -> float:
    """The square root of the smallest normal number of ``dtype``: below it ``tanh(x)/x = sinh(x)/x = 1``."""
    return float(np.sqrt(np.finfo(dtype if np.dtype(dtype).kind == "f" else np.float64).tiny))


def kalman_gain(P_prior, g):
    """Gain ``K = g P / (1 + g P)`` of a measurement with information ``g`` of a prior variance ``P``
    (``0`` for ``g = 0`` and finite ``P``, ``1`` for ``g P = inf``)."""
    gP = g * P_prior
    K = gP / (1.0 + gP)
    if namespace(K) is np:
        return K if np.isfinite(K).all() else np.where(np.isinf(gP), 1.0, K)
    return K.where(~K.isnan() | ~gP.isinf(), K.new_ones(()))


def filter_variance_step(P, gamma, Q, dt):
    """Variance after one step of the split filter: ``((P + a)^-1 + g)^-1 + a``; equals
    ``1 / clarity_step(1 / (1 + P), gamma, Q, dt) - 1`` (the test of the split)."""
    a, g = split_parameters(gamma, Q, dt)
    Pm = P + a
    return Pm * (1.0 - kalman_gain(Pm, g)) + a


def measure(m_mid, g, noise, mid_var=0.0):
    """Mid-step measurements ``z = m_mid + sqrt(mid_var + 1/g) noise`` (standard ``noise``); ``mid_var``
    is any variance of ``m_mid`` left to draw (a Brownian bridge's). Cells with ``g = 0`` are not
    measured: their ``z`` is finite but meaningless, and their gain is 0."""
    xp = namespace(m_mid, g, noise)
    g = np.maximum(g, _GMIN) if xp is np else g.clamp(min=_GMIN)
    return m_mid + xp.sqrt(mid_var + 1.0 / g) * noise


def estimate_step(mu, P, z, a, g):
    """The per-cell filter's mean after one step: ``mu + K (z - mu)``, ``K = kalman_gain(P + a, g)``
    (``P`` the variance at the step's start, ``a, g`` from :func:`split_parameters`); cells with
    ``g = 0`` keep their mean."""
    return mu + kalman_gain(P + a, g) * (z - mu)
