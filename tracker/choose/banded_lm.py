"""Levenberg-Marquardt for long banded least squares (the sequence fit's solver).

A track's normal equations couple only frames within the smoothness term's reach, so they are a
band a few frames' parameters wide whatever the length: each damped Gauss-Newton step is solved
exactly by a banded Cholesky (numba, O(n u^2), no BLAS threads: LAPACK's ``solveh_banded`` took
540 ms a solve on the shared 2-core machine against 5 ms single-threaded). Pure: numpy, scipy.sparse,
numba.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy import sparse


@njit(cache=True)
def _band_cholesky_solve(W: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve A x = b, A (n, n) symmetric positive definite given by its lower band W (n, u + 1),
    ``W[i, k] = A[i, i - k]``. Cholesky in place (O(n u^2)); NaN x when A is not positive definite."""
    n, w = W.shape
    u = w - 1
    L = W.copy()
    for j in range(n):
        s = L[j, 0]
        for k in range(1, min(u, j) + 1):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return np.full(n, np.nan)
        d = np.sqrt(s)
        L[j, 0] = d
        for i in range(j + 1, min(n, j + u + 1)):
            s = L[i, i - j]
            for m in range(max(0, i - u), j):      # L[i, m] L[j, m]
                s -= L[i, i - m] * L[j, j - m]
            L[i, i - j] = s / d
    y = b.copy()
    for i in range(n):                             # L y = b
        s = y[i]
        for m in range(max(0, i - u), i):
            s -= L[i, i - m] * y[m]
        y[i] = s / L[i, 0]
    for i in range(n - 1, -1, -1):                 # L^T x = y
        s = y[i]
        for m in range(i + 1, min(n, i + u + 1)):
            s -= L[m, m - i] * y[m]
        y[i] = s / L[i, 0]
    return y


def _band_of(A) -> np.ndarray:
    """The lower band W (n, u + 1), ``W[i, k] = A[i, i - k]``, of a sparse symmetric (n, n) A."""
    Lo = sparse.tril(A, format="coo")
    u = int((Lo.row - Lo.col).max()) if Lo.nnz else 0
    W = np.zeros((A.shape[0], u + 1))
    W[Lo.row, Lo.row - Lo.col] = Lo.data
    return W


def _solve_spd_banded(A, b: np.ndarray) -> np.ndarray:
    """Solve A x = b for a sparse symmetric positive definite (n, n) A through its band
    (:func:`_band_cholesky_solve`; numba, no BLAS threads): a track's normal equations couple only
    frames within the smoothness term's reach, so the band is a few frames' parameters wide whatever
    the length. Raises LinAlgError when A is not positive definite."""
    x = _band_cholesky_solve(_band_of(A), np.ascontiguousarray(b, dtype=np.float64))
    if not np.all(np.isfinite(x)):
        raise np.linalg.LinAlgError("not positive definite")
    return x


@njit(cache=True)
def band_normal_equations(rows: np.ndarray, cols: np.ndarray, data: np.ndarray, r: np.ndarray,
                          cmap: np.ndarray, cw: np.ndarray, n: int, u: int):
    """The lower band W (n, u + 1) of ``J^T J`` and ``g = J^T r`` (n,) for ``J = Jx @ M``, without
    forming either: Jx given by its entries (rows, cols, data), each row's entries contiguous and
    rows ascending; M by ``cmap`` (n_x, 2) parameter columns (-1: none) and their weights ``cw``
    (n_x, 2) per column of Jx; r the residuals of Jx's rows. ``u`` bounds the band (entries beyond
    it are dropped: the caller measures it, :func:`band_width`)."""
    W = np.zeros((n, u + 1))
    g = np.zeros(n)
    nnz = rows.size
    ci = np.empty(64, np.int64)
    cv = np.empty(64)
    i = 0
    while i < nnz:
        row = rows[i]
        m = 0
        j = i
        while j < nnz and rows[j] == row:
            c = cols[j]
            for s in range(2):
                th = cmap[c, s]
                if th >= 0 and m < 64:
                    ci[m] = th
                    cv[m] = data[j] * cw[c, s]
                    m += 1
            j += 1
        rr = r[row]
        for a in range(m):
            g[ci[a]] += cv[a] * rr
            for b in range(m):
                d = ci[a] - ci[b]
                if 0 <= d <= u:
                    W[ci[a], d] += cv[a] * cv[b]
        i = j
    return W, g


@njit(cache=True)
def band_width(rows: np.ndarray, cols: np.ndarray, cmap: np.ndarray) -> int:
    """The half bandwidth u of ``J^T J`` for :func:`band_normal_equations`' J (same arguments)."""
    u = 0
    nnz = rows.size
    i = 0
    while i < nnz:
        lo, hi = np.iinfo(np.int64).max, -1
        j = i
        while j < nnz and rows[j] == rows[i]:
            for s in range(2):
                th = cmap[cols[j], s]
                if th >= 0:
                    lo = min(lo, th)
                    hi = max(hi, th)
            j += 1
        if hi >= 0:
            u = max(u, hi - lo)
        i = j
    return u


def levenberg_marquardt(fun, jac, x0: np.ndarray, max_iter: int, rtol: float = 1e-6, normal=None) -> np.ndarray:
    """Minimise ``|fun(x)|^2`` from x0 (n,): damped Gauss-Newton steps ``(J^T J + lam D) dx = -J^T r``
    (D the diagonal of J^T J), each solved exactly by a banded Cholesky. A step is taken
    when it lowers the cost (lam / 3), else lam x 4; stops after max_iter Jacobians or a relative
    decrease below rtol. ``jac(x)`` gives the sparse J; or ``normal(x, r)`` gives the lower band
    (n, u + 1) of ``J^T J`` and ``J^T r`` directly (:func:`band_normal_equations`; jac unused)."""
    x = x0.copy()
    r = fun(x)
    cost, lam = float(r @ r), 1e-3
    for _ in range(max_iter):
        if normal is None:
            J = jac(x)
            g = J.T @ r
            A = (J.T @ J).tocsc()
            D = sparse.diags(np.maximum(A.diagonal(), 1e-12))
        else:
            W, g = normal(x, r)
            dW = np.maximum(W[:, 0], 1e-12)
        while lam < 1e10:
            if normal is None:
                try:
                    dx = _solve_spd_banded(A + lam * D, -g)
                except np.linalg.LinAlgError:       # not positive definite in floating point: damp more
                    lam *= 4.0
                    continue
            else:
                Wl = W.copy()
                Wl[:, 0] += lam * dW
                dx = _band_cholesky_solve(Wl, -g)
                if not np.all(np.isfinite(dx)):
                    lam *= 4.0
                    continue
            r_new = fun(x + dx)
            c_new = float(r_new @ r_new)
            if c_new < cost:
                break
            lam *= 4.0
        else:
            return x
        x, r, done = x + dx, r_new, (cost - c_new) <= rtol * cost
        cost, lam = c_new, max(lam / 3.0, 1e-9)
        if done:
            break
    return x
