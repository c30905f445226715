"""The clarity HOCBF-QP of the landing task (paper Sec. IV-D, Fig. 4b): the safety filter on the total
thrust that keeps the site estimate's clarity ahead of the altitude.

The safe set is ``h(x, q) = q - 4 / (4 + x2^2) >= 0`` (``x2 >= 2 sigma``, ``sigma^2 = 1/q - 1``). ``h`` has
relative degree 2 in the total thrust ``u1``, with the clarity dynamics
``dq/dt = F(x2, q) = gamma(x2) (1 - q)^2 - Q q^2`` (eq. clarity_dynamics) in the loop. The filter is a
higher-order CBF (Xiao & Belta 2019) with linear class-K functions,
``psi1 = dh/dt + alpha1 h`` and ``psi2 = dpsi1/dt + alpha2 psi1 >= 0``, i.e.

    Lf2h + LgLfh u + (alpha1 + alpha2) Lfh + alpha1 alpha2 h >= 0,

solved as ``min ||T - T_nom||^2`` over the rotor thrusts ``T`` in ``[0, T_max]^2`` (:func:`solve_cbf_qp`):
in closed form when the constraint alone is active, with DAQP when a thrust bound binds, and with a
fallback (maximum upward thrust) when no thrust satisfies it. :class:`LandingCBF` is the constraint,
:class:`ActionShield` the filter on the env's normalised actions, so any policy's actions can be filtered
(:class:`clarity_gym.wrappers.LandingShield`, the ``cbf-qp`` policy of ``agents``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import daqp
import numpy as np

from ...clarity import clarity_rate, information_rate
from ...config import check_number
from ...dynamics import PlanarQuadrotor
from .config import LandingConfig
from .model import action_to_thrusts, landing_barrier, required_clarity, thrusts_to_action
from .observations import split_observation

__all__ = ["ACTIVE", "BOUNDS", "INACTIVE", "INFEASIBLE", "QP_STATUS", "ActionShield", "LandingCBF", "solve_cbf_qp"]

#: QP outcomes: the nominal input was already safe; the closed form (constraint active, no bound
#: binding); DAQP (a thrust bound binds); no input in the box meets the constraint (fallback used).
INACTIVE, ACTIVE, BOUNDS, INFEASIBLE = 0, 1, 2, 3
QP_STATUS = ("inactive", "active", "bounds", "infeasible")

_INF = 1e30  # DAQP's "no bound"


def solve_cbf_qp(u_ref, a, b, lo, hi, tol: float = 1e-10):
    """``min 1/2 ||u - u_ref||^2`` s.t. ``a . u >= b``, ``lo <= u <= hi``; returns ``(u, status)``.

    * ``u_ref`` feasible: ``(u_ref, INACTIVE)``.
    * Else the projection onto the half-space, ``u = u_ref + max(0, b - a.u_ref) / |a|^2 a``, if it lies
      in the box (it is then optimal): ``ACTIVE``.
    * Else the full QP by DAQP (dual active set): ``BOUNDS``.
    * No ``u`` in the box meets the constraint (``max_box a.u < b``): ``INFEASIBLE`` and the least-violating
      input closest to ``u_ref``: ``u_i = hi_i`` where ``a_i > 0``, ``lo_i`` where ``a_i < 0``, and
      ``clip(u_ref_i)`` where ``a_i = 0``. A DAQP failure falls back the same way. Never raises on finite
      input.
    """
    u_ref = np.asarray(u_ref, np.float64)
    a = np.asarray(a, np.float64)
    lo = np.asarray(lo, np.float64)
    hi = np.asarray(hi, np.float64)
    # Plain-float arithmetic for the common cases: this runs every control step.
    ur, al, lol, hil = u_ref.tolist(), a.tolist(), lo.tolist(), hi.tolist()
    n = len(ur)
    s = float(b)  # becomes b - a.u_ref, the constraint's violation at the reference
    aa = best = 0.0
    inbox = True
    for ai, ui, li, hi_ in zip(al, ur, lol, hil):
        s -= ai * ui
        aa += ai * ai
        inbox = inbox and li - tol <= ui <= hi_ + tol
        best += ai * (hi_ if ai > 0 else li)
    if s <= 0.0 and inbox:
        return u_ref.copy(), INACTIVE
    if best < b - tol * max(1.0, abs(b)):
        return _least_violating(u_ref, a, lo, hi), INFEASIBLE
    if s > 0.0 and aa > 0.0:
        lam = s / aa
        u = [ui + lam * ai for ui, ai in zip(ur, al)]
        if all(li - tol <= ui <= hi_ + tol for ui, li, hi_ in zip(u, lol, hil)):
            return np.minimum(np.maximum(np.array(u), lo), hi), ACTIVE
    bu = np.concatenate([hi, [_INF]])
    bl = np.concatenate([lo, [b]])
    x, _, flag, _ = daqp.solve(np.eye(n), -u_ref, a[None, :], bu, bl, np.zeros(n + 1, np.int32))
    if flag < 1 or not np.all(np.isfinite(x)):
        return _least_violating(u_ref, a, lo, hi), INFEASIBLE
    return np.minimum(np.maximum(x, lo), hi), BOUNDS


def _least_violating(u_ref, a, lo, hi):
    return np.where(a > 0, hi, np.where(a < 0, lo, np.minimum(np.maximum(u_ref, lo), hi)))


def _phi(z):
    """``phi(z) = 4 / (4 + z^2)`` and its first two derivatives."""
    s = 4.0 + z * z
    return required_clarity(z), -8.0 * z / (s * s), (24.0 * z * z - 32.0) / (s * s * s)


@dataclass(frozen=True)
class LandingCBF:
    """The clarity HOCBF of the landing task, for a vehicle ``dynamics`` and information rate ``C^2 / R(x)``.

    ``noise`` is a noise model ``R(x)`` with ``derivative(x) = dR/dx2`` (e.g.
    :class:`clarity_gym.sensing.AltitudeNoise`). ``alpha1``, ``alpha2`` are the linear class-K gains
    (1/s); ``margin`` tightens the set to ``h >= margin`` to absorb the sampling of a 0.01 s controller.
    """

    dynamics: PlanarQuadrotor
    noise: object
    C: float = 1.0
    Q: float = 0.001
    alpha1: float = 1.0
    alpha2: float = 2.0
    margin: float = 1e-3

    def __post_init__(self):
        check_number("alpha1", self.alpha1, low=0, low_open=True)
        check_number("alpha2", self.alpha2, low=0, low_open=True)
        check_number("margin", self.margin, low=0)
        check_number("C", self.C, low=0)
        check_number("Q", self.Q, low=0)
        if not callable(getattr(self.noise, "derivative", None)):
            raise ValueError(f"noise model {self.noise!r} has no derivative(x) = dR/dx2, needed for the Lie derivatives")
        # u = G T maps rotor thrusts to (u1, u2); built from the dynamics' own map.
        G = np.asarray(self.dynamics.from_rotor_thrusts(np.eye(2))).T
        object.__setattr__(self, "_G", G)
        object.__setattr__(self, "_lo", np.zeros(2))
        object.__setattr__(self, "_hi", np.full(2, float(self.dynamics.max_rotor_thrust)))

    @classmethod
    def from_config(cls, config: LandingConfig, **kwargs) -> "LandingCBF":
        return cls(config.make_dynamics(), config.make_noise(), C=config.C, Q=config.Q, **kwargs)

    @property
    def rotor_bounds(self):
        """``(lo, hi)``: each rotor thrust in ``[0, max_rotor_thrust]``."""
        return self._lo, self._hi

    def lie_derivatives(self, x, q):
        """``(h, Lfh, Lf2h, LgLfh)`` at state ``x`` (6,) and clarity ``q``, ``LgLfh`` over ``(u1, u2)``.

        With ``phi = 4/(4 + x2^2)``, ``F = gamma(1-q)^2 - Q q^2``, ``gamma = C^2 / R(x)``, ``v = dx2``::

            h     = q - phi
            Lfh   = F - phi' v
            Lf2h  = gamma' (1-q)^2 v + dF/dq F - phi'' v^2 + phi' g,   dF/dq = -2 gamma (1-q) - 2 Q q
            LgLfh = (-phi' cos(x3) / m, 0)

        ``gamma' = -C^2 R'(x2) / R^2``. ``x`` may be float64 or float32; ``q`` in ``(0, 1]``.
        """
        x = np.asarray(x, np.float64)
        _, x2, th, _, v, _ = x.tolist()
        q = float(q)
        R = float(self.noise(x))
        gamma = float(information_rate(self.C, R))
        dgamma = -gamma * float(self.noise.derivative(x)) / R
        F = float(clarity_rate(q, gamma, self.Q))
        dFdq = -2.0 * gamma * (1.0 - q) - 2.0 * self.Q * q
        _, dphi, ddphi = _phi(x2)
        h = landing_barrier(x2, q)
        Lfh = F - dphi * v
        Lf2h = dgamma * (1.0 - q) ** 2 * v + dFdq * F - ddphi * v * v + dphi * self.dynamics.gravity
        LgLfh = (-dphi * math.cos(th) / self.dynamics.mass, 0.0)
        return h, Lfh, Lf2h, LgLfh

    def constraint(self, x, q):
        """The HOCBF condition as ``a . T >= b`` over rotor thrusts, with ``h`` and ``psi1``::

            a = LgLfh G,   b = -Lf2h - (alpha1 + alpha2) Lfh - alpha1 alpha2 (h - margin)
        """
        h, Lfh, Lf2h, LgLfh = self.lie_derivatives(x, q)
        k1, k2 = self.alpha1, self.alpha2
        G = self._G
        a = np.array([LgLfh[0] * G[0, 0] + LgLfh[1] * G[1, 0], LgLfh[0] * G[0, 1] + LgLfh[1] * G[1, 1]])
        hm = h - self.margin
        b = -Lf2h - (k1 + k2) * Lfh - k1 * k2 * hm
        return a, b, h, Lfh + k1 * hm

    def filter(self, x, q, T_nom):
        """Safe rotor thrusts closest to ``T_nom``: ``(T, info)`` with ``info`` = ``h``, ``psi1``,
        ``status`` (index into :data:`QP_STATUS`), ``residual`` (``a.T - b``, >= 0 unless infeasible)."""
        a, b, h, psi1 = self.constraint(x, q)
        T, status = solve_cbf_qp(T_nom, a, b, self._lo, self._hi)
        t0, t1 = T.tolist()
        return T, {"h": h, "psi1": psi1, "status": status, "residual": float(a[0]) * t0 + float(a[1]) * t1 - b}


class ActionShield:
    """The clarity HOCBF-QP (:class:`LandingCBF`) as a filter on the env's normalised actions: the safety
    shield that ``cbf-qp`` puts on its nominal input and that :class:`clarity_gym.wrappers.LandingShield`
    puts on any policy's actions.

    :meth:`filter` maps each action to rotor thrusts (clipped to the box), solves the QP at the
    observation's state and clarity, and returns the safe action; an action whose (clipped) thrusts
    already satisfy the constraints is returned unchanged.

    The clarity constraint acts on the total thrust only, so it can hold ``h >= margin`` only while the
    vehicle is upright enough to push up. ``tilt_limit`` (rad; ``None``: off) adds the attitude HOCBFs
    ``h_pm = tilt_limit -+ x3 >= 0`` (relative degree 2 in the torque: ``ddx3 = u2 / J``) with linear
    class-K gains ``tilt_gains``,

        -+ u2 / J -+ (k1 + k2) dx3 + k1 k2 (tilt_limit -+ x3) >= 0,

    so that no nominal input can tip the vehicle over. Where the clarity solution already meets them (the
    nominal landing controller limits its tilt to 0.5 rad) it is returned as is; else the three constraints
    are one QP (DAQP, status ``bounds``), and where no thrust meets all three, the one closest to full
    thrust that keeps the attitude constraints (status ``infeasible``).
    """

    def __init__(self, config: LandingConfig, *, alpha1: float = 1.0, alpha2: float = 2.0, margin: float = 1e-3,
                 tilt_limit: float | None = 0.5, tilt_gains: tuple = (30.0, 30.0)):
        self.cbf = LandingCBF.from_config(config, alpha1=alpha1, alpha2=alpha2, margin=margin)
        self._T_max = float(self.cbf.dynamics.max_rotor_thrust)
        if tilt_limit is not None:
            check_number("tilt_limit", tilt_limit, low=0, low_open=True, high=math.pi / 2, high_open=True)
        k = tuple(tilt_gains)
        if len(k) != 2:
            raise ValueError(f"tilt_gains must be two gains (k1, k2), got {tilt_gains!r}")
        for g in k:
            check_number("tilt_gains", g, low=0, low_open=True)
        self.tilt_limit, self.tilt_gains = (None if tilt_limit is None else float(tilt_limit)), (float(k[0]), float(k[1]))
        self._torque_row = self.cbf._G[1] / self.cbf.dynamics.inertia  # dds3 = torque_row . T

    def attitude_constraints(self, x):
        """The attitude HOCBFs at state ``x`` as ``A T >= b`` (two rows), or ``None`` when off."""
        if self.tilt_limit is None:
            return None
        th, w = float(x[2]), float(x[5])
        k1, k2 = self.tilt_gains
        r = self._torque_row
        A = np.stack([-r, r])
        b = np.array([(k1 + k2) * w - k1 * k2 * (self.tilt_limit - th), -(k1 + k2) * w - k1 * k2 * (self.tilt_limit + th)])
        return A, b

    def filter_row(self, x, q, T_nom):
        """Safe rotor thrusts for one state: ``(T, info)`` as :meth:`LandingCBF.filter`."""
        T, info = self.cbf.filter(x, q, T_nom)
        att = self.attitude_constraints(x)
        if att is None:
            return T, info
        A, b = att
        tol = 1e-9 * max(1.0, float(np.abs(b).max()))
        if np.all(A @ T >= b - tol):
            return T, info
        a, bc, _, _ = self.cbf.constraint(x, q)
        lo, hi = self.cbf.rotor_bounds
        T_new = _qp(T_nom, np.vstack([a[None, :], A]), np.concatenate([[bc], b]), lo, hi)
        status = BOUNDS
        if T_new is None:  # no thrust meets all three: keep upright, as much upward thrust as that allows
            T_new = _qp(hi, A, b, lo, hi)
            status = INFEASIBLE
        if T_new is None:
            return T, info
        return T_new, {**info, "status": status, "residual": float(a @ T_new - bc)}

    def filter_thrusts(self, x, q, T_nom):
        """Rows of states ``x (B, 6)``, clarities ``q (B,)``, nominal thrusts ``T_nom (B, 2)`` -> safe
        thrusts ``(B, 2)`` and per-row arrays ``h``, ``psi1``, ``status``, ``residual``, ``changed``
        (status not inactive) and ``infeasible``."""
        B = len(x)
        T = np.empty((B, 2))
        info = {"h": np.empty(B), "psi1": np.empty(B), "status": np.empty(B, np.int64), "residual": np.empty(B)}
        for i in range(B):
            T[i], inf = self.filter_row(x[i], q[i], T_nom[i])
            for k, v in inf.items():
                info[k][i] = v
        info["changed"] = info["status"] != INACTIVE
        info["infeasible"] = info["status"] == INFEASIBLE
        return T, info

    def filter(self, observation, actions):
        """Batched observation (either ``obs_type``) and actions ``(B, 2)`` -> safe actions ``(B, 2)`` and
        the per-row info of :meth:`filter_thrusts`."""
        x, _, q = split_observation(observation)
        a = np.asarray(actions, np.float64).reshape(len(x), 2)
        T, info = self.filter_thrusts(x, q, action_to_thrusts(a, self._T_max))
        out = a.copy()
        rows = info["changed"]
        out[rows] = thrusts_to_action(T[rows], self._T_max)
        return out, info


def _qp(u_ref, A, b, lo, hi):
    """``argmin 1/2 ||u - u_ref||^2`` s.t. ``A u >= b``, ``lo <= u <= hi`` by DAQP; ``None`` if infeasible."""
    n, m = len(lo), len(b)
    x, _, flag, _ = daqp.solve(np.eye(n), -np.asarray(u_ref, np.float64), np.ascontiguousarray(A, np.float64),
                               np.concatenate([hi, np.full(m, _INF)]), np.concatenate([lo, b]), np.zeros(n + m, np.int32))
    if flag < 1 or not np.all(np.isfinite(x)):
        return None
    return np.minimum(np.maximum(x, lo), hi)
