"""The Gauss-Newton iterations of ``online_refine.project_bones`` in one numba call.

Unknowns theta (3 F,) world metres: the F estimated joints, flattened joint-major. Cost
``(theta - mu)^T Ci (theta - mu) + sum_q r_q^2`` with bone residuals
``r_q = (max(|P_a - P_b|, 1e-9) - l_q) w`` (sigma units) for the bones q = (a, b) given as positions
``ia, ib`` (F-indexed) with lengths ``lb`` (metres); Ci (3 F, 3 F) 1/m^2 the inverse covariance.
Each step solves ``(Ci + Jb^T Jb) s = Ci (theta - mu) + Jb^T r`` by Cholesky (the matrix is
symmetric positive definite) and halves s up to 6 times until the cost does not rise.

Its plain-numpy reference, ``bone_gn_numpy`` in ``tests/oracles.py`` (tests/test_online_refine.py
compares ``project_bones`` with it), solves with LAPACK's LU; the two agree to rounding (~1e-15 m).
The result is only reported (the filter keeps its own posterior), so no choice depends on those
last bits. Where a Cholesky pivot is not positive (a covariance that is not positive
semi-definite), it returns ``ok = False`` and ``project_bones`` keeps the estimate as it is.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _terms(t, mu, Ci, ia, ib, lb, w, r, u):
    """Fill r (nb,) and u (nb, 3) (d r / d P_a); return the cost."""
    for q in range(lb.shape[0]):
        a, b = 3 * ia[q], 3 * ib[q]
        dx, dy, dz = t[a] - t[b], t[a + 1] - t[b + 1], t[a + 2] - t[b + 2]
        n = max(math.sqrt(dx * dx + dy * dy + dz * dz), 1e-9)
        r[q] = (n - lb[q]) * w
        u[q, 0], u[q, 1], u[q, 2] = dx / n * w, dy / n * w, dz / n * w
    m = t.shape[0]
    cost = 0.0
    for i in range(m):
        ci = 0.0
        for j in range(m):
            ci += Ci[i, j] * (t[j] - mu[j])
        cost += (t[i] - mu[i]) * ci
    for q in range(lb.shape[0]):
        cost += r[q] * r[q]
    return cost


@njit(cache=True)
def bone_gn(mu, Ci, ia, ib, lb, w, steps):
    """theta (3 F,) after ``steps`` damped Gauss-Newton steps from mu, and ok (False: a Cholesky
    pivot was not positive, the caller falls back to LU)."""
    m, nb = mu.shape[0], lb.shape[0]
    th = mu.copy()
    r, u = np.empty(nb), np.empty((nb, 3))
    r2, u2 = np.empty(nb), np.empty((nb, 3))
    A, g, s, trial = np.empty((m, m)), np.empty(m), np.empty(m), np.empty(m)
    cost = _terms(th, mu, Ci, ia, ib, lb, w, r, u)
    for _ in range(steps):
        for i in range(m):
            acc = 0.0
            for j in range(m):
                A[i, j] = Ci[i, j]
                acc += Ci[i, j] * (th[j] - mu[j])
            g[i] = acc
        for q in range(nb):   # Jb has +u at P_a's columns, -u at P_b's (a != b)
            a, b = 3 * ia[q], 3 * ib[q]
            for c in range(3):
                g[a + c] += u[q, c] * r[q]
                g[b + c] -= u[q, c] * r[q]
                for c2 in range(3):
                    uu = u[q, c] * u[q, c2]
                    A[a + c, a + c2] += uu
                    A[b + c, b + c2] += uu
                    A[a + c, b + c2] -= uu
                    A[b + c, a + c2] -= uu
        # Cholesky A = L L^T in place (lower triangle), then two triangular solves
        for j in range(m):
            d = A[j, j]
            for k in range(j):
                d -= A[j, k] * A[j, k]
            if not d > 0.0:
                return th, False
            d = math.sqrt(d)
            A[j, j] = d
            for i in range(j + 1, m):
                v = A[i, j]
                for k in range(j):
                    v -= A[i, k] * A[j, k]
                A[i, j] = v / d
        for i in range(m):
            v = g[i]
            for k in range(i):
                v -= A[i, k] * s[k]
            s[i] = v / A[i, i]
        for i in range(m - 1, -1, -1):
            v = s[i]
            for k in range(i + 1, m):
                v -= A[k, i] * s[k]
            s[i] = v / A[i, i]
        accepted = False
        for _h in range(6):   # backtracking: the cost never rises
            for i in range(m):
                trial[i] = th[i] - s[i]
            c2 = _terms(trial, mu, Ci, ia, ib, lb, w, r2, u2)
            if c2 <= cost:
                th[:] = trial
                r[:] = r2
                u[:, :] = u2
                cost = c2
                accepted = True
                break
            for i in range(m):
                s[i] = 0.5 * s[i]
        if not accepted:
            break
    return th, True
