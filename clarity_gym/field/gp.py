"""The correlated (GP) Kalman filter over the cells of a grid: the joint Gaussian of all ``n = nx * ny``
cell values instead of ``n`` independent scalars (paper Sec. II; the vector filter of eq. dotP with
``A = 0`` and ``C`` selecting the measured cells).

State: mean ``mu (B, n)`` and covariance ``S (B, n, n)`` (cells in the C order of ``[ix, iy]``), prior
``N(0, P0 K)`` with ``K = cell_correlation(grid, length_scale, nu)`` and ``P0 = 1/q0 - 1``. One step of
``dt`` is the split of :mod:`~clarity_gym.field.kalman` applied to every cell at once: predict -- update
-- predict, where each half-step predict adds the process covariance ``D^1/2 K D^1/2``, ``D = diag(a)``
(``a = Q dt / 2`` off the footprint, the split parameter ``a`` on it: Brownian in time, correlated in
space), and the update takes one independent measurement ``z_j = m_{idx_j}(t + dt/2) + N(0, 1/g_j)`` of
each measured cell. The per-cell clarity is ``q = 1 / (1 + S_ii)`` (eq. clarity of the marginal, the
normalisation of the independent map).

The update of the mid-step covariance ``S`` (after the first predict) is the rank-``k`` form
``S+ = S - S_:I (S_II + diag(1/g))^-1 S_I:``, written with the unit-diagonal matrix
``M = E + D_w S_II D_w``, ``D_w = diag((S_jj + 1/g_j)^-1/2)``, ``E = diag(1/(1 + g_j S_jj))`` over the
measured cells ``j``: ``M`` is well conditioned, ``g = 0`` gives a unit row (no update) and ``g = inf``
gives ``E_jj = 0`` (an exact measurement). With ``M = L L^T`` and ``G = L^-1 D_w S_I:`` the whole step is
``S <- S + 2 P0 + 2 (F + F^T) - G^T G`` with ``P0 = D0^1/2 K D0^1/2``, ``D0 = diag(Q dt / 2)``, and
``F = diag(sqrt a - sqrt a0) K diag((sqrt a + sqrt a0) / 2)`` nonzero on the footprint's rows only (so
that ``P0 + F + F^T`` is the half-step noise with the footprint's ``a``): two passes over the ``n^2``
entries, each adding a symmetric term.

Cost per step and row: ``O(n^2 k)`` time (one rank-``k`` BLAS update and one pass ``S += Q dt K``),
``O(n k + k^3)`` besides; memory ``B n^2`` floats for ``S`` (8 bytes each in float64, 4 in float32)
plus ``n^2`` for ``K`` (and ``n^2`` or ``B n^2`` more for the scaled kernel of a per-cell ``Q`` map).
``length_scale = 0`` makes ``K`` the identity: the filter keeps the diagonal ``S (B, n)`` only,
``O(n)`` per step, and equals the independent per-cell filter (:func:`~clarity_gym.grid.update_clarity_map`).
In float32 a nearly singular ``K`` (a long length scale with ``nu = inf``) can leave ``S`` slightly
indefinite.
"""

from __future__ import annotations

import functools
import math
import numbers

import numpy as np

from .._backend import OnDevice
from .kalman import kalman_gain, split_parameters
from .kernels import cell_correlation, check_kernel

__all__ = ["CorrelatedFilter"]


def _float_dtype(dtype, torch_mode: bool):
    """The filter's float dtype (float64 default, float32 allowed) as a numpy or torch dtype."""
    name = "float64" if dtype is None else str(dtype).replace("torch.", "")
    if name in ("float64", "double", "<class 'numpy.float64'>"):
        name = "float64"
    elif name in ("float32", "float", "single", "<class 'numpy.float32'>"):
        name = "float32"
    else:
        raise ValueError(f"dtype must be float64 or float32, got {dtype!r}")
    if torch_mode:
        import torch

        return getattr(torch, name)
    return np.dtype(name)


@functools.lru_cache(maxsize=None)
def _blas(name: str, dtype):
    """SciPy's BLAS routine ``name`` for ``dtype`` (looked up once; a Fortran routine does not pickle, so
    the filter never holds one)."""
    from scipy.linalg import blas

    return blas.get_blas_funcs(name, dtype=dtype)


def _host_float(v, name: str) -> float:
    """A Python or numpy scalar (or 0-d array / tensor) as a float; ``ValueError`` naming it otherwise."""
    try:
        return float(None if isinstance(v, (bool, np.bool_)) else v)
    except (TypeError, ValueError, RuntimeError):
        raise ValueError(f"{name} must be a number, got {v!r}") from None


class CorrelatedFilter(OnDevice):
    """Kalman filter of the joint Gaussian of the cell values of ``grid`` under a Matérn correlation
    ``K`` (see the module): numpy arrays when ``device`` is ``None``, else torch tensors on ``device``;
    ``dtype`` float64 (default) or float32.

    :meth:`step` updates ``mu`` and ``S`` **in place** and returns them. With ``length_scale == 0`` ``S``
    is the diagonal ``(B, n)`` of the covariance (:attr:`diagonal` is then ``True``); :meth:`variance`,
    :meth:`clarity` and :meth:`covariance` read either form.
    """

    def __init__(self, grid, length_scale, nu=1.5, device=None, dtype=None):
        ell, nu = check_kernel(length_scale, nu)
        self.grid = grid
        self.length_scale, self.nu = ell, nu
        self.shape = tuple(grid.shape)
        self.n = self.shape[0] * self.shape[1]
        self.diagonal = ell == 0.0
        self.torch = device is not None
        self.dtype = _float_dtype(dtype, self.torch)
        if self.torch:
            import torch

            self.device = torch.empty(0, device=device).device  # "cuda" -> "cuda:0"
        else:
            self.device = None
        self.K = None if self.diagonal else self._asarray(cell_correlation(grid, ell, nu))
        self._q_cache = None  # (Q map, dt, 2 D0^1/2 K D0^1/2) of the last per-cell Q map

    # ------------------------------------------------------------------ helpers
    def _asarray(self, x, dtype=None):
        dtype = self.dtype if dtype is None else dtype
        if self.torch:
            import torch

            if isinstance(x, np.ndarray) and not x.flags.writeable:
                x = x.copy()  # a broadcast view: torch wants writable memory
            return torch.as_tensor(x, dtype=dtype, device=self.device)
        return np.asarray(x, dtype=dtype)

    def _index(self, idx, B: int):
        """``idx`` as an int64 ``(B, k)`` array of this backend; ``ValueError`` for a non-integer or
        misshapen index or one outside ``[0, n)``."""
        xp = self.xp
        if self.torch:
            import torch

            if isinstance(idx, torch.Tensor):
                ok = not idx.is_floating_point() and not idx.is_complex() and idx.dtype != torch.bool
                idx = idx.to(device=self.device, dtype=torch.int64)
            else:
                a = np.asarray(idx)
                ok = a.dtype.kind in "iu" or a.size == 0
                idx = torch.as_tensor(a.astype(np.int64) if ok else np.zeros(a.shape, np.int64), device=self.device)
        else:
            idx = np.asarray(idx)
            ok = idx.dtype.kind in "iu" or idx.size == 0
            idx = idx.astype(np.int64)
        if not ok:
            raise ValueError("idx must hold integer cell indices")
        if idx.ndim != 2 or idx.shape[0] != B:
            raise ValueError(f"idx must have shape (B, k) = ({B}, k), got {tuple(idx.shape)}")
        if idx.numel() if self.torch else idx.size:
            lo, hi = int(idx.min()), int(idx.max())
            if lo < 0 or hi >= self.n:
                raise ValueError(f"idx must lie in [0, {self.n}) (the grid's n = nx * ny cells), got values in [{lo}, {hi}]")
        return idx if self.torch else xp.ascontiguousarray(idx)

    def _check_state(self, mu, S):
        """``(B, n)``: the batch size of a state of this filter; ``ValueError`` naming what does not match."""
        kind = "tensor" if self.torch else "array"
        for name, a in (("mu", mu), ("S", S)):
            is_torch = type(a).__module__.startswith("torch")
            if is_torch != self.torch or (not self.torch and not isinstance(a, np.ndarray)):
                raise ValueError(f"{name} must be a {'torch tensor' if self.torch else 'numpy array'} of this filter")
            if a.dtype != self.dtype:
                raise ValueError(f"{name} must be a {self.dtype} {kind}, got {a.dtype}")
            if self.torch and a.device != self.device:
                raise ValueError(f"{name} must be on {self.device}, got {a.device}")
        if mu.ndim != 2 or mu.shape[1] != self.n:
            raise ValueError(f"mu must have shape (B, n) with n = {self.n}, got {tuple(mu.shape)}")
        B = mu.shape[0]
        want = (B, self.n) if self.diagonal else (B, self.n, self.n)
        if tuple(S.shape) != want:
            raise ValueError(f"S must have shape {want} for this filter, got {tuple(S.shape)}")
        return B

    def _rates(self, name, v, B: int, k: int):
        a = self._asarray(v)
        if tuple(a.shape) != (B, k):
            raise ValueError(f"{name} must have shape (B, k) = ({B}, {k}) like idx, got {tuple(a.shape)}")
        return a

    def _decay_map(self, Q, B: int):
        """``Q`` as a Python float (scalar) or a ``(1 | B, n)`` array; ``ValueError`` unless finite, >= 0 and
        of shape ``()``, ``(n,)``, ``(nx, ny)``, ``(B', n)`` or ``(B', nx, ny)`` with ``B'`` 1 or ``B``."""
        if isinstance(Q, numbers.Real) or getattr(Q, "ndim", None) == 0:
            q = _host_float(Q, "Q")
            if not math.isfinite(q) or q < 0:
                raise ValueError(f"Q must be finite and >= 0, got {Q!r}")
            return q
        a = self._asarray(Q)
        shp = tuple(a.shape)
        if shp in ((self.n,), self.shape):
            a = a.reshape(1, self.n)
        elif len(shp) in (2, 3) and shp[0] in (1, B) and shp[1:] in ((self.n,), self.shape):
            a = a.reshape(shp[0], self.n)
        else:
            raise ValueError(f"Q must be a scalar or a per-cell map of shape (n,), (nx, ny), (B, n) or (B, nx, ny) with n = {self.n}, B = {B}, got {shp}")
        bad = ~(a >= 0) | ~(a < math.inf)
        if bool(bad.any()):
            raise ValueError("Q must be finite and >= 0 in every cell")
        if a.shape[0] > 1 and bool((a == a[:1]).all()):
            a = a[:1]
        return a

    # ------------------------------------------------------------------ API
    def prior(self, q0, batch):
        """``(mu, S)``: zero mean and ``S = P0 K`` with ``P0 = 1/q0 - 1`` (the variance of clarity ``q0``,
        eq. clarity) for ``batch`` rows; ``q0`` a scalar or ``(batch,)`` in ``(0, 1]``. New arrays."""
        if isinstance(batch, (bool, np.bool_)) or not isinstance(batch, numbers.Integral) or batch < 1:
            raise ValueError(f"batch must be an integer >= 1, got {batch!r}")
        B = int(batch)
        q = q0.detach().cpu().numpy() if type(q0).__module__.startswith("torch") else q0
        try:
            q = np.asarray(q, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"q0 must be a number or a (batch,) array in (0, 1], got {q0!r}") from None
        if q.shape not in ((), (B,)):
            raise ValueError(f"q0 must be a scalar or have shape (batch,) = ({B},), got {q.shape}")
        if not np.all((q > 0) & (q <= 1)):
            raise ValueError(f"q0 must lie in (0, 1], got {q0!r}")
        P0 = np.broadcast_to(1.0 / q - 1.0, (B,))
        xp = self.xp
        if self.torch:
            mu = xp.zeros((B, self.n), dtype=self.dtype, device=self.device)
        else:
            mu = np.zeros((B, self.n), dtype=self.dtype)
        P0 = self._asarray(P0)
        if self.diagonal:
            S = P0[:, None] * (xp.ones((B, self.n), dtype=self.dtype, device=self.device) if self.torch else np.ones((B, self.n), self.dtype))
        else:
            S = P0[:, None, None] * self.K[None]
        return mu, S

    def step(self, mu, S, Q, gamma_cells, idx, z, dt):
        """Advance ``(mu, S)`` by ``dt``: predict ``a`` -- update -- predict ``a`` (see the module), **in
        place**; returns ``(mu, S)``.

        ``Q``: the process-noise intensity (eq. mdot), a scalar or a per-cell map ``(n,)``, ``(nx, ny)``,
        ``(B, n)`` or ``(B, nx, ny)``; ``idx (B, k)``: the measured cells (flat ``ix * ny + iy``);
        ``gamma_cells (B, k)``: their information rates ``C^2 / R`` (``>= 0``), which give
        ``(a, g) = split_parameters(gamma, Q, dt)`` there (``gamma = inf``: ``a = 0``, ``g = inf``, an
        exact measurement), every other cell having ``a = Q dt / 2``; ``z (B, k)``: the measurements
        ``m(t + dt/2) + N(0, 1/g)``; ``dt >= 0``. Entries with ``gamma = 0`` pad rows to a common ``k``
        and change nothing (their ``idx`` and ``z`` are ignored); the cells with ``gamma > 0`` must be
        distinct within a row. ``ValueError`` names an argument of the wrong shape, type or range.
        """
        B = self._check_state(mu, S)
        xp = self.xp
        idx = self._index(idx, B)
        k = idx.shape[1]
        gamma = self._rates("gamma_cells", gamma_cells, B, k)
        z = self._rates("z", z, B, k)
        if bool((~(gamma >= 0)).any()):
            raise ValueError("gamma_cells must be >= 0 (inf allowed), got a negative or NaN rate")
        dt = _host_float(dt, "dt")
        if not math.isfinite(dt) or dt < 0:
            raise ValueError(f"dt must be finite and >= 0, got {dt!r}")
        Q = self._decay_map(Q, B)
        measured = gamma > 0
        if k > 1:
            ar = xp.arange(k, device=self.device) if self.torch else np.arange(k)
            key = xp.where(measured, idx, -1 - ar)
            key = xp.sort(key, 1)[0] if self.torch else np.sort(key, 1)
            if bool((key[:, 1:] == key[:, :-1]).any()):
                raise ValueError("idx: the measured cells (gamma_cells > 0) must be distinct within a row")

        scalar_Q = isinstance(Q, float)
        rows = xp.arange(B, device=self.device)[:, None] if self.torch else np.arange(B)[:, None]
        if scalar_Q:
            a0 = Q * dt / 2.0
            Q_I = Q
            a0_I = a0
        else:
            a0 = Q * dt / 2.0  # (1 | B, n)
            Qb = Q.expand(B, self.n) if self.torch else np.broadcast_to(Q, (B, self.n))
            Q_I = xp.gather(Qb, 1, idx) if self.torch else np.take_along_axis(Qb, idx, 1)
            a0_I = Q_I * dt / 2.0
        if k == 0:
            if self.diagonal:
                S += a0
                S += a0
            else:
                noise = self._process_noise(Q, dt)
                for b in [None] if self.torch else range(B):
                    self._add_process(S, noise, b)
            return mu, S
        a, g = self._split(gamma, Q_I, dt, measured, a0_I)
        mu_I = xp.gather(mu, 1, idx) if self.torch else np.take_along_axis(mu, idx, 1)
        if self.diagonal:
            return self._step_diagonal(mu, S, a0, a0_I, a, g, idx, z, mu_I, measured)
        return self._step_dense(mu, S, Q, dt, a0, a0_I, a, g, idx, z, mu_I, measured, rows)

    def _split(self, gamma, Q_I, dt, measured, a0_I):
        """``(a, g) = split_parameters(gamma, Q, dt)`` at the measured entries, evaluated in float64 and
        rounded to the filter's dtype, with ``(0, inf)`` for ``gamma = inf`` (an exact measurement);
        ``(Q dt / 2, 0)`` at the padding."""
        xp = self.xp
        if self.torch:
            import torch

            g64 = gamma.to(torch.float64)
            Q64 = Q_I if isinstance(Q_I, float) else Q_I.to(torch.float64)
        else:
            g64 = gamma.astype(np.float64, copy=False)
            Q64 = Q_I if isinstance(Q_I, float) else Q_I.astype(np.float64, copy=False)
        exact = xp.isinf(g64)
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            a, g = split_parameters(xp.where(exact, xp.ones_like(g64), g64), Q64, dt)
        a = xp.where(exact, xp.zeros_like(a), a)
        g = xp.where(exact, xp.full_like(g, math.inf), g)
        a = a.to(self.dtype) if self.torch else a.astype(self.dtype, copy=False)
        g = g.to(self.dtype) if self.torch else g.astype(self.dtype, copy=False)
        zero = xp.zeros_like(g)
        return xp.where(measured, a, zero + a0_I), xp.where(measured, g, zero)

    def _step_diagonal(self, mu, S, a0, a0_I, a, g, idx, z, mu_I, measured):
        """Independent cells: ``P <- ((P + a)^-1 + g)^-1 + a`` at ``idx``, ``P + 2 a0`` elsewhere, and
        ``mu <- mu + K_gain (z - mu)`` with ``K_gain = kalman_gain(P + a, g)``."""
        xp = self.xp
        P_I = xp.gather(S, 1, idx) if self.torch else np.take_along_axis(S, idx, 1)
        Pm = P_I + a
        with np.errstate(invalid="ignore", over="ignore"):
            gain = kalman_gain(Pm, g)
        gain = xp.where(xp.isnan(gain), xp.ones_like(gain), gain)  # g P = inf: an exact measurement
        gain = xp.where(measured & (Pm > 0), gain, xp.zeros_like(gain))
        new = Pm * (1.0 - gain) + a
        decayed = (P_I + a0_I) + a0_I
        zero = xp.zeros_like(new)
        dS = xp.where(measured, new - decayed, zero)
        dmu = xp.where(measured & (gain > 0), gain * (z - mu_I), zero)
        S += a0
        S += a0
        if self.torch:
            S.scatter_add_(1, idx, dS)
            mu.scatter_add_(1, idx, dmu)
        else:
            rows = np.arange(S.shape[0])[:, None]
            np.add.at(S, (rows, idx), dS)
            np.add.at(mu, (rows, idx), dmu)
        return mu, S

    def _step_dense(self, mu, S, Q, dt, a0, a0_I, a, g, idx, z, mu_I, measured, rows):
        """The correlated step (see the module): ``S <- S + 2 P0 + 2 (F + F^T) - G^T G``,
        ``mu <- mu + G^T L^-1 D_w (z - mu_I)``."""
        xp = self.xp
        B, k = idx.shape
        n = self.n
        s_I = xp.sqrt(a)
        s0_I = math.sqrt(a0_I) if isinstance(a0_I, float) else xp.sqrt(a0_I)
        dl_I = xp.where(measured, s_I - s0_I, xp.zeros_like(s_I))  # sqrt(a) - sqrt(a0): 0 off the footprint
        if self.torch:
            dl = xp.zeros((B, n), dtype=self.dtype, device=self.device).scatter_add_(1, idx, dl_I)
        else:
            dl = np.zeros((B, n), dtype=self.dtype)
            np.add.at(dl, (rows, idx), dl_I)
        s0 = math.sqrt(a0) if isinstance(a0, float) else xp.sqrt(a0)
        KI = self.K[idx]  # (B, k, n): rows I of K
        # rows I of the covariance after the first half-step predict: S_I: + (s_I s^T) o K_I:
        C = S[rows, idx] + s_I[:, :, None] * KI * (s0 + dl)[:, None, :]
        ix = idx[:, None, :].expand(B, k, k) if self.torch else np.broadcast_to(idx[:, None, :], (B, k, k))
        SII = xp.gather(C, 2, ix) if self.torch else np.take_along_axis(C, ix, 2)
        sd = xp.diagonal(SII, 0, 1, 2)
        info = measured & (g > 0) & (sd > 0)
        one, zero = xp.ones_like(sd), xp.zeros_like(sd)
        with np.errstate(divide="ignore", invalid="ignore"):
            r = 1.0 / xp.where(info, g, one)  # 1/g (0 for g = inf)
            w2 = xp.where(info, 1.0 / (xp.where(info, sd, one) + r), zero)  # 1 / (S_ii + 1/g)
            e = xp.where(info, r * w2, one)  # 1 / (1 + g S_ii)
        w = xp.sqrt(w2)
        M = w[:, :, None] * SII * w[:, None, :]  # + diag(e): unit diagonal
        rhs = xp.empty((B, k, n + 1), dtype=self.dtype, **({"device": self.device} if self.torch else {}))
        rhs[:, :, :n] = w[:, :, None] * C
        rhs[:, :, n] = xp.where(info, w * (z - mu_I), zero)
        F = (2.0 * dl_I)[:, :, None] * KI * (s0 + 0.5 * dl)[:, None, :]  # 2 F: 2 (F + F^T) = 2 (s s^T - s0 s0^T) o K
        if self.torch:
            import torch

            noise = self._process_noise(Q, dt)
            M = M + torch.diag_embed(e)
            L = torch.linalg.cholesky(M)
            eye = torch.eye(k, dtype=self.dtype, device=self.device).expand(B, k, k)
            Gt = torch.linalg.solve_triangular(L, eye, upper=False) @ rhs  # L^-1 [D_w C | D_w (z - mu_I)]
            mu += (Gt[:, None, :, n] @ Gt[:, :, :n])[:, 0]
            Gt = Gt[:, :, :n]
            self._add_process(S, noise)
            S.view(B * n, n).index_add_(0, (rows * n + idx).reshape(-1), F.reshape(B * k, n))
            S.scatter_add_(2, idx[:, None, :].expand(B, n, k), F.transpose(1, 2))
            if B == 1:  # the 2-D kernel is faster than a batch of one
                S[0].addmm_(Gt[0].T, Gt[0], alpha=-1.0)
            else:
                S.baddbmm_(Gt.transpose(1, 2), Gt, alpha=-1.0)
            return mu, S
        noise = self._process_noise(Q, dt)
        diag = np.arange(k)
        M[:, diag, diag] += e
        Gt_all = np.linalg.inv(np.linalg.cholesky(M)) @ rhs  # L^-1 [D_w C | D_w (z - mu_I)]
        for b in range(B):
            Sb = S[b]
            self._add_process(S, noise, b)
            m = measured[b]
            Im, Fb = idx[b, m], F[b, m]  # distinct cells: plain fancy indexing adds once per cell
            Sb[Im] += Fb
            for j, c in enumerate(Im.tolist()):
                Sb[:, c] += Fb[j]
            keep = info[b]
            if not keep.any():
                continue
            Gt = Gt_all[b, keep]
            mu[b] += Gt[:, n] @ Gt[:, :n]
            G = Gt[:, :n].T  # (n, k'), Fortran order
            Sf = Sb.T  # Fortran-ordered view of the symmetric S
            out = _blas("gemm", self.dtype)(-1.0, G, G, beta=1.0, c=Sf, trans_b=1, overwrite_c=1)
            if not np.shares_memory(out, Sf):
                Sb[...] = out.T
        return mu, S

    def _process_noise(self, Q, dt):
        """``2 P0``, the two half steps of process noise ``D0^1/2 K D0^1/2`` (``D0 = diag(Q dt / 2)``): the
        factor ``Q dt`` of ``K`` for a scalar ``Q``, else the matrices ``(1 | B, n, n)`` (kept for the
        next step while ``Q`` and ``dt`` stay the same)."""
        if isinstance(Q, float):
            return Q * dt
        cache = self._q_cache
        same = (
            cache is not None
            and cache[1] == dt
            and tuple(cache[0].shape) == tuple(Q.shape)
            and bool((cache[0] == Q).all())
        )
        if not same:
            s0 = self.xp.sqrt(Q * dt / 2.0)  # (1 | B, n)
            N = 2.0 * (s0[:, :, None] * self.K[None] * s0[:, None, :])
            cache = self._q_cache = (Q.clone() if self.torch else Q.copy(), dt, N)
        return cache[2]

    def _add_process(self, S, noise, b=None):
        """``S += 2 P0`` (``noise`` from :meth:`_process_noise`), or only ``S[b]`` (numpy)."""
        if isinstance(noise, float):
            if noise == 0.0:
                return
            if self.torch:
                Kf, Sf = self.K.view(-1), S.view(S.shape[0], -1)
                if self.device.type == "cpu":
                    for Sb in Sf:  # flat rows: faster than a broadcast on a CPU
                        Sb.add_(Kf, alpha=noise)
                else:
                    Sf.add_(Kf, alpha=noise)
                return
            Sb = S[b].reshape(-1)
            out = _blas("axpy", self.dtype)(self.K.reshape(-1), Sb, a=noise)
            if not np.shares_memory(out, Sb):
                S[b] = out.reshape(self.n, self.n)
        elif self.torch:
            S += noise
        else:
            S[b] += noise[min(b, noise.shape[0] - 1)]

    def variance(self, S):
        """Per-cell variance ``S_ii`` ``(B, n)`` (a new array; rounding below 0 clipped to 0)."""
        d = S if self.diagonal else (S.diagonal(0, 1, 2) if self.torch else np.diagonal(S, 0, 1, 2))
        return d.clamp(min=0.0) if self.torch else np.maximum(d, 0.0)

    def clarity(self, S):
        """Per-cell clarity ``q = 1 / (1 + S_ii)`` as a map ``(B, nx, ny)``."""
        v = self.variance(S)
        return (1.0 / (1.0 + v)).reshape(v.shape[0], *self.shape)

    def covariance(self, S):
        """The full covariance ``(B, n, n)`` (a new array; ``diag(S)`` for ``length_scale = 0``)."""
        if not self.diagonal:
            return S.clone() if self.torch else S.copy()
        if self.torch:
            return self.xp.diag_embed(S)
        out = np.zeros((S.shape[0], self.n, self.n), dtype=S.dtype)
        out[:, np.arange(self.n), np.arange(self.n)] = S
        return out
