"""Clarity: the information measure of Agrawal & Panagou, Sec. II.

Every function broadcasts over arrays (cells, a leading batch axis, ...) and accepts numpy arrays or
torch tensors. Notation follows the paper: ``gamma = C(x)**2 / R(x)`` is the information rate and ``Q``
the process-noise (decay) intensity of the scalar quantity ``m``.
"""

from __future__ import annotations

import math

import numpy as np

from ._backend import coerce, namespace

__all__ = [
    "clarity_from_entropy",
    "clarity_from_covariance",
    "clarity_of_uniform",
    "error_lower_bound",
    "information_rate",
    "clarity_rate",
    "clarity_step",
    "clarity_decay",
    "clarity_along_path",
    "closed_form_clarity",
    "steady_state_clarity",
    "time_to_clarity",
    "covariance_rate",
    "covariance_step",
    "clarity_rate_vector",
]

_SMALL = 1e-4  # below this |x| the series tanh(x)/x = 1 - x^2/3 is exact to double precision




# --------------------------------------------------------------------------- definitions (eq. clarity)
def clarity_from_entropy(h, n: int = 1):
    """Clarity of an ``n``-dim continuous r.v. with differential entropy ``h`` (eq. clarity).

    ``q = 1 / (1 + exp(2h) / (2 pi e)^n)``; ``h = -inf`` gives 1 and ``h = +inf`` gives 0.
    """
    xp, h = coerce(h)
    # exp(2h - n log(2 pi e)) overflows gracefully to inf -> q = 0.
    return 1.0 / (1.0 + xp.exp(2.0 * h - n * math.log(2.0 * math.pi * math.e)))


def clarity_from_covariance(P):
    """Clarity of a Gaussian with covariance ``P``: ``q = 1 / (1 + det P)`` (Example 1).

    ``P`` is a scalar variance or an array of matrices with the last two axes ``(n, n)``.
    """
    xp, P = coerce(P)
    det = P if P.ndim == 0 else xp.linalg.det(P)
    return 1.0 / (1.0 + det)


def clarity_of_uniform(a, b):
    """Clarity of ``U(a, b)``: ``q = 1 / (1 + (b - a)^2 / (2 pi e))`` (Example 1)."""
    _, a, b = coerce(a, b)
    w = b - a
    return 1.0 / (1.0 + w * w / (2.0 * math.pi * math.e))


def error_lower_bound(q):
    """Lower bound on ``det E[(X - X_hat)(X - X_hat)^T]`` for any estimator: ``1/q - 1`` (Theorem 1)."""
    _, q = coerce(q)
    return 1.0 / q - 1.0


# --------------------------------------------------------------------------- scalar dynamics
def information_rate(C, R):
    """``gamma = C^2 / R``, the rate at which a measurement ``y = C m + v``, ``v ~ N(0, R)`` adds clarity."""
    _, C, R = coerce(C, R)
    return C * C / R


def clarity_rate(q, gamma, Q):
    """Scalar clarity dynamics ``dq/dt = gamma (1 - q)^2 - Q q^2`` (eq. clarity_dynamics)."""
    _, q, gamma, Q = coerce(q, gamma, Q)
    return gamma * (1.0 - q) ** 2 - Q * q * q


def _atanhc(x):
    """``atanh(x) / x`` for ``0 <= x < 1`` with the removable singularity at 0 filled in."""
    xp = namespace(x)
    small = xp.abs(x) < _SMALL
    safe = xp.where(small, xp.full_like(x, 0.5), x)
    return xp.where(small, 1.0 + x * x / 3.0, xp.arctanh(safe) / safe)


def _riccati_tau(gamma, Q, dt):
    """``tau = tanh(s dt) / s`` with ``s = sqrt(gamma Q)``, and ``tau = dt`` at ``s = 0``.

    ``tanh(s dt) / s`` is accurate to rounding for every ``s > 0`` (``tanh(y) = y`` to double precision
    for tiny ``y``), so only ``s = 0`` itself needs the limit.
    """
    xp = namespace(gamma, Q, dt)
    s = xp.sqrt(gamma * Q)
    pos = s > 0
    return xp.where(pos, xp.tanh(s * dt) / xp.where(pos, s, 1.0), dt)


def clarity_step(q, gamma, Q, dt):
    """Exact clarity after ``dt`` for constant ``gamma`` and ``Q`` (solution of eq. clarity_dynamics).

    With ``s = sqrt(gamma Q)`` and ``tau = tanh(s dt) / s``::

        q+ = (q + gamma tau (1 - q)) / (1 + gamma tau (1 - q) + Q tau q)

    This is the Moebius form of the paper's closed form (eq. closed_form_clarity): it has no singular
    case (``gamma = 0``, ``Q = 0`` or ``q0 = q_inf``), the denominator is >= 1, the result stays in
    ``[0, 1]`` for any ``dt >= 0``, and two steps of ``dt`` compose to one step of ``2 dt``.
    """
    _, q, gamma, Q, dt = coerce(q, gamma, Q, dt)
    tau = _riccati_tau(gamma, Q, dt)
    gain = gamma * tau * (1.0 - q)
    return (q + gain) / (1.0 + gain + Q * tau * q)


def clarity_decay(q, Q, dt):
    """Clarity after ``dt`` with no measurement: ``q+ = q / (1 + Q q dt)``.

    This is :func:`clarity_step` at ``gamma = 0`` (then ``tau = dt``), written out because it is the
    update applied to every cell outside a sensor footprint at every step.
    """
    den = (Q * dt) * q
    den += 1.0
    return q / den


def clarity_along_path(q, rates, Q, h):
    """Clarity after ``h`` seconds along a path whose information rate is ``rates[..., j]`` on the j-th of
    ``k = rates.shape[-1]`` equal sub-steps: :func:`clarity_step` composed sub-step by sub-step, so exact
    for a rate that is constant on each sub-step. ``q`` broadcasts against ``rates[..., 0]``."""
    k = rates.shape[-1]
    h = h / k
    for j in range(k):
        q = clarity_step(q, rates[..., j], Q, h)
    return q


def closed_form_clarity(t, q0, C, R, Q):
    """The paper's closed form (eq. closed_form_clarity) for constant ``C, R, Q > 0``::

        q(t) = q_inf (1 + 2 g1 / (g2 + g3 exp(2 k Q t))),
        k = C / sqrt(Q R), q_inf = k / (k + 1), g1 = q_inf - q0, g2 = g1 (k - 1), g3 = (k - 1) q0 - k.

    Kept verbatim as the reference the exact step is tested against; simulation code uses
    :func:`clarity_step`, which has no singular cases.
    """
    xp, t, q0, C, R, Q = coerce(t, q0, C, R, Q)
    k = C / xp.sqrt(Q * R)
    q_inf = k / (k + 1.0)
    g1 = q_inf - q0
    g2 = g1 * (k - 1.0)
    g3 = (k - 1.0) * q0 - k
    with np.errstate(over="ignore"):  # exp overflows to inf for large t: the limit q_inf is right
        return q_inf * (1.0 + 2.0 * g1 / (g2 + g3 * xp.exp(2.0 * k * Q * t)))


def steady_state_clarity(gamma, Q):
    """``q_inf = sqrt(gamma) / (sqrt(gamma) + sqrt(Q))``, i.e. ``k / (k + 1)`` with ``k = C / sqrt(Q R)``.

    The clarity every trajectory that keeps sensing at rate ``gamma`` converges to. ``Q = 0`` gives 1;
    ``gamma = 0`` gives 0 (no information is gained, clarity can only decay).
    """
    xp, gamma, Q = coerce(gamma, Q)
    sg = xp.sqrt(gamma)
    den = sg + xp.sqrt(Q)
    return xp.where(den > 0, sg / xp.where(den > 0, den, xp.ones_like(den)), xp.zeros_like(den))


def time_to_clarity(q0, q_target, gamma, Q):
    """Time for clarity to rise from ``q0`` to ``q_target`` at constant ``gamma, Q``.

    The inverse of :func:`clarity_step` in ``dt``: solving the Moebius form for ``tau`` gives
    ``tau = (q* - q0) / (gamma (1 - q0)(1 - q*) - Q q0 q*)`` and then ``dt = atanh(s tau) / s``.
    Returns 0 where ``q_target <= q0`` (already reached) and ``+inf`` where ``q_target >= q_inf``
    (never reached, since clarity approaches ``q_inf`` only asymptotically).
    """
    xp, q0, q_target, gamma, Q = coerce(q0, q_target, gamma, Q)
    bcast = np.broadcast_arrays if xp is np else xp.broadcast_tensors
    q0, q_target, gamma, Q = bcast(q0, q_target, gamma, Q)
    q_inf = steady_state_clarity(gamma, Q)
    reached = q_target <= q0
    reachable = (q_target < q_inf) & ~reached
    den = gamma * (1.0 - q0) * (1.0 - q_target) - Q * q0 * q_target
    den = xp.where(reachable, den, xp.ones_like(den))
    tau = xp.where(reachable, (q_target - q0) / den, xp.zeros_like(den))
    s = xp.sqrt(gamma * Q)
    st = xp.clip(s * tau, 0.0, 1.0 - 1e-16)
    t = tau * _atanhc(st)
    inf = xp.full_like(t, math.inf)
    return xp.where(reached, xp.zeros_like(t), xp.where(reachable, t, inf))


# --------------------------------------------------------------------------- vector case (Theorem 2)
def covariance_rate(P, A, C, R, Q):
    """Kalman covariance dynamics ``dP/dt = A P + P A^T + Q - P C^T R^{-1} C P`` (eq. dotP).

    Shapes: ``P, A, Q`` are ``(..., n, n)``, ``C`` is ``(..., p, n)``, ``R`` is ``(..., p, p)``.
    """
    xp, P, A, C, R, Q = coerce(P, A, C, R, Q)
    Ct = xp.swapaxes(C, -1, -2) if xp is np else C.transpose(-1, -2)
    At = xp.swapaxes(A, -1, -2) if xp is np else A.transpose(-1, -2)
    info = Ct @ xp.linalg.solve(R, C)
    return A @ P + P @ At + Q - P @ info @ P


def covariance_step(P, A, C, R, Q, dt, substeps: int = 4):
    """Covariance after ``dt`` for constant ``A, C, R, Q``: RK4 on eq. dotP, symmetrised each substep.

    For ``n = 1``, ``A = 0`` this agrees with :func:`clarity_step` through ``q = 1 / (1 + P)``.
    """
    xp, P, A, C, R, Q = coerce(P, A, C, R, Q)
    h = dt / substeps

    def sym(M):
        return 0.5 * (M + (xp.swapaxes(M, -1, -2) if xp is np else M.transpose(-1, -2)))

    for _ in range(substeps):
        k1 = covariance_rate(P, A, C, R, Q)
        k2 = covariance_rate(P + 0.5 * h * k1, A, C, R, Q)
        k3 = covariance_rate(P + 0.5 * h * k2, A, C, R, Q)
        k4 = covariance_rate(P + h * k3, A, C, R, Q)
        P = sym(P + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4))
    return P


def clarity_rate_vector(P, A, C, R, Q):
    """Clarity dynamics of a Gaussian vector estimate (eq. dotq_mv)::

        dq/dt = q (1 - q) (tr(C^T R^{-1} C P) - tr(2 A + P^{-1} Q)),  q = 1 / (1 + det P).
    """
    xp, P, A, C, R, Q = coerce(P, A, C, R, Q)
    Ct = xp.swapaxes(C, -1, -2) if xp is np else C.transpose(-1, -2)
    q = clarity_from_covariance(P)

    def tr(M):
        return xp.diagonal(M, axis1=-2, axis2=-1).sum(-1) if xp is np else xp.diagonal(M, dim1=-2, dim2=-1).sum(-1)

    gain = tr(Ct @ xp.linalg.solve(R, C) @ P)
    loss = tr(2.0 * A + xp.linalg.solve(P, Q))
    return q * (1.0 - q) * (gain - loss)
