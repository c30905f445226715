"""Clarity: the information measure of Agrawal & Panagou, Sec. II.

Every function broadcasts over arrays (cells, a leading batch axis, ...) and accepts numpy arrays or
torch tensors. Notation follows the paper: ``gamma = C(x)**2 / R(x)`` is the information rate and ``Q``
the process-noise (decay) intensity of the scalar quantity ``m``.
"""

from __future__ import annotations

import math

import numpy as np

from ._backend import STEP_BLOCK, clamp_max, clamp_min, coerce, float_limits, in_blocks, namespace
from .integrators import rk4_step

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
    "optimal_dwell_time",
    "covariance_rate",
    "covariance_step",
    "clarity_rate_vector",
    "variance_from_clarity",
]

_SMALL = 1e-4  # below this |x| the series tanh(x)/x = 1 - x^2/3 is exact to double precision
_TANH_EXACT = -66  # tanh(x) = x exactly for 0 <= x <= 2^-66, in float32 and float64
_F32_MAX = float(np.finfo(np.float32).max)


def _host(x):
    """``x`` as a Python float if it is a Python or numpy scalar (or a 0-d numpy array), else ``None``."""
    if type(x) is float:
        return x
    if isinstance(x, (int, float, np.integer, np.floating)) or (isinstance(x, np.ndarray) and x.ndim == 0):
        return float(x)
    return None


def _np_float(x):
    """A numpy scalar as :func:`~clarity_gym._backend.coerce` makes it: float64 unless already a numpy float."""
    if type(x) is not float and isinstance(x, (np.floating, np.ndarray)) and x.dtype.kind == "f":
        return x
    return np.float64(x)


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


def variance_from_clarity(q):
    """Error variance ``P = 1/q - 1`` of a scalar Gaussian estimate with clarity ``q`` (the inverse of
    :func:`clarity_from_covariance` for ``n = 1``)."""
    return 1.0 / q - 1.0


def error_lower_bound(q):
    """Lower bound on ``det E[(X - X_hat)(X - X_hat)^T]`` for any estimator: ``1/q - 1`` (Theorem 1)."""
    _, q = coerce(q)
    return variance_from_clarity(q)


# --------------------------------------------------------------------------- scalar dynamics
def information_rate(C, R):
    """``gamma = C^2 / R``, the rate at which a measurement ``y = C m + v``, ``v ~ N(0, R)`` adds clarity.

    ``C^2`` is formed as ``(m C) 2^e`` with ``C = m 2^e``, ``m`` in ``[1/2, 1)``, so ``gamma`` overflows or
    underflows only where ``C^2 / R`` does; it is bitwise ``C * C / R`` wherever ``C * C`` is normal.
    """
    Ch = _host(C)
    xp, C, R = coerce(C, R)
    if Ch is not None:
        e = math.frexp(Ch)[1]
        if abs(e) < float_limits(C)[2] // 2:  # C * C is a normal number: the plain formula is exact
            return C * C / R
        m = math.ldexp(Ch, -e)
        return (C.dtype.type(m) if xp is np else m) * C / R * math.ldexp(1.0, e)
    m, e = xp.frexp(C)
    return m * C / R * xp.ldexp(xp.ones_like(m), e)


def clarity_rate(q, gamma, Q):
    """Scalar clarity dynamics ``dq/dt = gamma (1 - q)^2 - Q q^2`` (eq. clarity_dynamics).

    An infinite ``gamma`` acts as the largest finite one (so ``q = 1`` gives ``-Q``, not NaN).
    """
    _, q, gamma, Q = coerce(q, gamma, Q)
    gamma = clamp_max(gamma, float_limits(gamma)[0])
    return gamma * (1.0 - q) ** 2 - Q * q * q


def _atanhc(x):
    """``atanh(x) / x`` for ``0 <= x < 1`` with the removable singularity at 0 filled in."""
    xp = namespace(x)
    small = xp.abs(x) < _SMALL
    safe = xp.where(small, xp.full_like(x, 0.5), x)
    return xp.where(small, 1.0 + x * x / 3.0, xp.arctanh(safe) / safe)


def _sqrt_product(xp, gamma, Q, Qh=None, plain=False):
    """``sqrt(gamma Q)`` for finite ``gamma, Q >= 0``, without overflow or (for normal ``gamma``) underflow.

    Formed as ``sqrt(gamma (Q 4^-j)) 2^j`` with ``Q 4^-j`` in ``[1/4, 1)``: bitwise ``sqrt(gamma * Q)``
    wherever ``gamma * Q`` is a normal number. ``Qh`` is ``Q`` as a Python float when ``Q`` is a scalar;
    ``plain`` allows ``sqrt(gamma * Q)`` itself for a scalar ``Q <= 1`` (no overflow) where its underflow
    does not matter.
    """
    if Qh is None:
        j = (xp.frexp(Q)[1] + 1) // 2
        return xp.sqrt(gamma * xp.ldexp(Q, -2 * j)) * xp.ldexp(xp.ones_like(Q), j)
    if plain and Qh <= 1.0:
        return xp.sqrt(gamma * Q)
    j = (math.frexp(Qh)[1] + 1) // 2
    Qm = math.ldexp(Qh, -2 * j)
    if xp is np:
        Qm = Q.dtype.type(Qm)  # promotes like Q
    return xp.sqrt(gamma * Qm) * math.ldexp(1.0, j)


def _riccati_tau(xp, gamma, Q, dt, Qh=None, dth=None):
    """``tau = tanh(s dt) / s`` with ``s = sqrt(gamma Q)``, and ``tau = dt`` at ``s = 0``, for finite
    ``gamma, Q, dt >= 0`` (``Qh``, ``dth``: ``Q``, ``dt`` as Python floats when they are scalars).

    ``s`` is floored at the power of two ``c = 2^k <= 2^-66 / dt``: ``c dt`` is then exact and
    ``tanh(c dt) = c dt``, so ``tau = dt`` exactly for ``s < c``, where ``tanh(s dt) / s = dt`` to rounding.
    """
    # an underflowed gamma Q (s < 1e-19) changes tau = dt (1 - (s dt)^2 / 3) only for dt > 1e14
    s = _sqrt_product(xp, gamma, Q, Qh, plain=dth is not None and dth <= 1e14)
    _, emin, emax = float_limits(s)
    if dth is None:
        k = xp.clip(_TANH_EXACT - xp.frexp(dt)[1], emin, emax)
        one = np.ones(k.shape, s.dtype) if xp is np else xp.ones(k.shape, dtype=s.dtype, device=s.device)
        s = xp.maximum(s, xp.ldexp(one, k))
    else:
        s = clamp_min(s, math.ldexp(1.0, min(max(_TANH_EXACT - math.frexp(dth)[1], emin), emax)))
    return xp.tanh(s * dt) / s


def clarity_step(q, gamma, Q, dt, levels=None):
    """Exact clarity after ``dt`` for constant ``gamma`` and ``Q`` (solution of eq. clarity_dynamics).

    With ``s = sqrt(gamma Q)`` and ``tau = tanh(s dt) / s``::

        q+ = (q + gamma tau (1 - q)) / (1 + gamma tau (1 - q) + Q tau q)

    This is the Moebius form of the paper's closed form (eq. closed_form_clarity): it has no singular
    case (``gamma = 0``, ``Q = 0`` or ``q0 = q_inf``), the denominator is >= 1, the result stays in
    ``[0, 1]`` for any ``dt >= 0``, and two steps of ``dt`` compose to one step of ``2 dt``.

    An infinite (or overflowed) ``gamma`` acts as the largest finite rate, whose step is the limit
    ``gamma -> inf``, ``q+ = 1``, to rounding (for ``dt >= 1e-290`` and ``Q <= 1e270``; float32:
    ``dt >= 1e-30``, ``Q <= 1e23``). ``gamma tau`` and ``Q tau`` are capped at the largest finite value,
    so ``q+`` is a number in ``[0, 1]`` for all finite ``q, Q, dt`` in the arrays' dtype.

    ``levels``: ``(values, which)``, a promise that ``gamma == values[which]`` (a few rates, integer
    indices into them), as for sensors with one :attr:`~clarity_gym.sensing.Sensor.rate_level`; with
    scalar ``Q`` and ``dt`` on numpy ``tau`` is then evaluated at ``values`` only (the same numbers: every
    operation of ``tau`` is elementwise).

    On numpy, a ``q`` of more than :data:`~clarity_gym._backend.STEP_BLOCK` elements is stepped block by
    block (:func:`~clarity_gym._backend.in_blocks`: the same numbers, as the step is elementwise), so that its
    temporaries stay small.
    """
    if type(q) is np.ndarray and q.size > STEP_BLOCK:
        def step(q, gamma, Q, dt, which):  # the indices into the levels are cut with the cells
            return _clarity_step(q, gamma, Q, dt, None if which is None else (levels[0], which))

        return in_blocks(step, q, gamma, Q, dt, None if levels is None else levels[1])
    return _clarity_step(q, gamma, Q, dt, levels)


def _clarity_step(q, gamma, Q, dt, levels):
    """:func:`clarity_step` in one call."""
    Qh, dth = _host(Q), _host(dt)
    if Qh is None or dth is None:
        xp, q, gamma, Q, dt = coerce(q, gamma, Q, dt)
    else:  # scalars stay scalars (numpy ones promote like coerce's 0-d arrays): no tensor round trips
        xp, q, gamma = coerce(q, gamma)
        if xp is np:
            Q, dt = _np_float(Q), _np_float(dt)
        else:  # a Python float beyond the tensors' range cannot enter torch arithmetic: cap it there
            big = float_limits(q if q.dtype.itemsize >= gamma.dtype.itemsize else gamma)[0]
            Q = Qh = min(Qh, big)
            dt = dth = min(dth, big)
    gamma = clamp_max(gamma, float_limits(gamma)[0])
    if levels is not None and xp is np and Qh is not None and dth is not None:
        values = clamp_max(np.asarray(levels[0], dtype=gamma.dtype), float_limits(gamma)[0])
        tau = _riccati_tau(xp, values, Q, dt, Qh, dth).take(levels[1])
    else:
        tau = _riccati_tau(xp, gamma, Q, dt, Qh, dth)
    # gamma tau <= largest * dt and Q tau <= Q dt: capped only where that bound can overflow
    if dth is not None and dth <= 0.25:
        gain = gamma * tau * (1.0 - q)
    else:
        a = gamma * tau
        gain = clamp_max(a, float_limits(a)[0]) * (1.0 - q)
    if Qh is not None and dth is not None and Qh * dth <= 0.5 * float_limits(tau)[0]:
        loss = Q * tau * q
    else:
        b = Q * tau
        loss = clamp_max(b, float_limits(b)[0]) * q
    return (q + gain) / (1.0 + gain + loss)


def clarity_decay(q, Q, dt):
    """Clarity after ``dt`` with no measurement: ``q+ = q / (1 + Q q dt)``.

    This is :func:`clarity_step` at ``gamma = 0`` (then ``tau = dt``), written out because it is the
    update applied to every cell outside a sensor footprint at every step. ``Q dt`` is capped at the
    largest finite value (``inf * 0`` would make ``q = 0`` NaN).
    """
    k = Q * dt
    if type(k) is float or isinstance(k, np.floating):
        if k > _F32_MAX:  # k q has q's dtype, but at least k's for a numpy scalar k and numpy q
            strong = isinstance(k, np.floating) and namespace(q) is np
            k = type(k)(min(k, float_limits(k)[0], math.inf if strong else float_limits(q)[0]))
    else:
        k = clamp_max(k, float_limits(k)[0])
    den = k * q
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
    gamma = clamp_max(gamma, float_limits(gamma)[0])  # an infinite rate acts as the largest finite one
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
    gamma = clamp_max(gamma, float_limits(gamma)[0])  # an infinite rate acts as the largest finite one
    q_inf = steady_state_clarity(gamma, Q)
    reached = q_target <= q0
    reachable = (q_target < q_inf) & ~reached
    den = gamma * (1.0 - q0) * (1.0 - q_target) - Q * q0 * q_target
    den = xp.where(reachable, den, xp.ones_like(den))
    tau = xp.where(reachable, (q_target - q0) / den, xp.zeros_like(den))
    s = _sqrt_product(xp, gamma, Q)
    st = xp.clip(s * tau, 0.0, 1.0 - 1e-16)
    t = tau * _atanhc(st)
    inf = xp.full_like(t, math.inf)
    return xp.where(reached, xp.zeros_like(t), xp.where(reachable, t, inf))


# --------------------------------------------------------------------------- vector case (Theorem 2)
def optimal_dwell_time(q0, gamma, Q, p0, p1, t_max: float = 1e4, iters: int = 90):
    """The dwell time ``T* = argmax_T q(T) / E(T)`` over ``[0, t_max]`` (the paper's Fig. 1): clarity per
    energy for a robot that spends ``E(T) = p0 + p1 T`` to reach a site (``p0 >= 0``) and hover there ``T``
    seconds (``p1 > 0``) while clarity rises from ``q0`` by the exact step ``q(T) = clarity_step(q0, gamma,
    Q, T)``. ``q`` is concave in ``T`` and ``E`` affine and positive, so ``q / E`` is unimodal; a golden-section
    search finds ``T*`` to ``t_max * 0.618**iters`` (numpy; broadcasts over ``q0, gamma, Q, p0, p1``). ``T* = 0``
    where hovering never pays (``q0 / p0`` is the maximum)."""
    q0, gamma, Q, p0, p1 = np.broadcast_arrays(*(np.asarray(v, np.float64) for v in (q0, gamma, Q, p0, p1)))
    if np.any(p0 < 0) or np.any(~(p1 > 0)) or not t_max > 0:
        raise ValueError(f"optimal_dwell_time needs p0 >= 0, p1 > 0 and t_max > 0, got p0={p0!r}, p1={p1!r}, "
                         f"t_max={t_max!r}")

    def ratio(t):
        with np.errstate(divide="ignore", invalid="ignore"):
            return clarity_step(q0, gamma, Q, t) / (p0 + p1 * t)

    g = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = np.zeros(q0.shape), np.full(q0.shape, float(t_max))
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = ratio(c), ratio(d)
    for _ in range(iters):
        left = fc >= fd  # the maximum lies in [a, d]
        a, b = np.where(left, a, c), np.where(left, d, b)
        c_new, d_new = b - g * (b - a), a + g * (b - a)
        fc, fd = np.where(left, ratio(c_new), fd), np.where(left, fc, ratio(d_new))
        c, d = np.where(left, c_new, d), np.where(left, c, d_new)
    t = 0.5 * (a + b)
    return float(t) if t.ndim == 0 else t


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

    def rate(P, _):
        return covariance_rate(P, A, C, R, Q)

    for _ in range(substeps):
        P = sym(rk4_step(rate, P, None, h))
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
