"""Stationary isotropic correlation kernels over the plane: one implementation of the Matérn family,
shared by the spatiotemporal-GP truth (:mod:`clarity_gym.field.stgp`) and the correlated filter
(:mod:`clarity_gym.field.gp`)."""

from __future__ import annotations

import math

import numpy as np

from ..config import MAX_SCALE, check_number

__all__ = ["MATERN_NU", "matern", "cell_correlation", "check_kernel", "check_positive"]

#: Smoothness values with a closed form: 0.5 (exponential / OU), 1.5, 2.5 and ``inf`` (squared exponential).
MATERN_NU = (0.5, 1.5, 2.5, math.inf)
_FAR = 1e4  # distances in length scales beyond which every kernel is 0 in float64


def check_positive(value, name: str) -> float:
    """``value`` as a float; ``ValueError`` naming ``name`` unless it is a finite number > 0
    (:func:`clarity_gym.config.check_number`: not a bool or a string)."""
    return float(check_number(name, value, low=0, low_open=True))


def check_kernel(length_scale, nu, names=("length_scale", "nu")) -> tuple[float, float]:
    """``(length_scale, nu)`` as floats; ``ValueError`` naming (``names``) a length scale that is not a
    number in ``[0, MAX_SCALE]`` or a smoothness not in :data:`MATERN_NU` (bools and strings are not
    numbers)."""
    ell = float(check_number(names[0], length_scale, low=0, high=MAX_SCALE))
    try:
        v = float(check_number(names[1], nu, allow_inf=True))
    except ValueError:
        v = math.nan
    if v not in MATERN_NU:
        raise ValueError(f"config key {names[1]!r} must be one of {MATERN_NU}, got {nu!r}")
    return ell, v


def matern(r, length_scale: float, nu: float = 1.5):
    """Matérn correlation ``k(r)`` at distances ``r >= 0`` (``k(0) = 1``), for ``nu`` in :data:`MATERN_NU`.

    ``length_scale = 0`` is the white-noise limit: ``k(0) = 1`` and ``k(r) = 0`` for ``r > 0``.
    """
    ell, nu = check_kernel(length_scale, nu)
    r = np.asarray(r, dtype=np.float64)
    if ell == 0.0:
        return (r == 0).astype(np.float64)
    with np.errstate(over="ignore"):
        d = r / ell
    d = np.minimum(d, _FAR)  # a tiny length scale: k = 0 beyond the cell itself, not inf * 0
    if nu == 0.5:
        return np.exp(-d)
    if nu == 1.5:
        s = math.sqrt(3.0) * d
        return (1.0 + s) * np.exp(-s)
    if nu == 2.5:
        s = math.sqrt(5.0) * d
        return (1.0 + s + s * s / 3.0) * np.exp(-s)
    return np.exp(-0.5 * d * d)


def cell_correlation(grid, length_scale: float, nu: float = 1.5) -> np.ndarray:
    """``(n, n)`` correlation matrix of the cell centres of ``grid`` (``n = nx * ny``, C order of ``[ix, iy]``)."""
    c = grid.centers().reshape(-1, 2)
    r = np.sqrt(((c[:, None, :] - c[None, :, :]) ** 2).sum(-1))
    return matern(r, length_scale, nu)
