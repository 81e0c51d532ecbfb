"""The numba kernels of the track fit's banded solver (``choose.track_fit.solve``).

A track's normal equations couple only frames within the smoothness term's reach, so they are a
band a few frames' parameters wide whatever the length, and without the smoothness term a set of
independent per-frame blocks: each damped Gauss-Newton step is solved exactly by a banded Cholesky
per block (numba, O(n u^2), no BLAS threads: LAPACK's ``solveh_banded`` took 540 ms a solve on the
shared 2-core machine against 5 ms single-threaded), with the band assembled directly from the
Jacobian's entries. Pure: numpy, numba.
"""

from __future__ import annotations

import numpy as np
from numba import njit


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


@njit(cache=True)
def band_solve(W: np.ndarray, b: np.ndarray, starts: np.ndarray, which: np.ndarray):
    """Solve A x = b block by block: A (n, n) symmetric given by its lower band W (n, u + 1)
    (``W[i, k] = A[i, i - k]``), block c the rows ``starts[c]:starts[c + 1]`` (no entry couples two
    blocks), only the blocks with ``which[c]``. Returns x (n,) (0 in the blocks not solved, NaN in
    a block that is not positive definite) and ok (C,) bool, the blocks solved with a finite x."""
    x = np.zeros(b.size)
    ok = np.zeros(which.size, np.bool_)
    for c in range(which.size):
        if not which[c]:
            continue
        a, e = starts[c], starts[c + 1]
        y = _band_cholesky_solve(W[a:e], b[a:e])
        x[a:e] = y
        ok[c] = np.all(np.isfinite(y))
    return x, ok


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
