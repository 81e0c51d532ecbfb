"""Compiled kernels of :mod:`tracker.geometry.triangulation` for the (k1, k2, p1, p2, k3) camera model.

The same algorithms as the numpy functions ``triangulation._dlt`` (centred) and
``triangulation._refine``, one point at a time in loops (numba): the streaming pass triangulates
a few dozen points per frame (hands and eyes, each with its 8 perturbed copies), where numpy's
per-call overheads on (n, C, 2, 3) arrays cost far more than the arithmetic
(benchmarks/README.md, Pipeline, "Compiled triangulation"). They agree with the numpy
versions to rounding (``tests/test_triangulation.py``), not bit for bit: the sums run in
another order and the 3x3 systems are solved by Gaussian elimination with partial pivoting.

Arrays (float64, C views, N points; world metres, raw pixels as ``tracker.geometry.camera``):
R (C, 3, 3), t (C, 3) world -> camera; K2 (C, 2, 2) the intrinsics' upper-left block, pp (C, 2)
the principal point; dist (C, 5) (k1, k2, p1, p2, k3); uv (C, N, 2) raw pixels; seen (C, N) bool.
Pure: numba and math only.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# keep in step with tracker.geometry.triangulation (the tests compare the two)
_GRAD_TOL = 1e-8
_STEP_TOL_M = 1e-10
_DAMPING_START = 1e-3
_DAMPING_MAX = 1e12


@njit(cache=True)
def _n_seen(seen, i):
    """How many views see point i (``seen`` (C, N) bool)."""
    n = 0
    for c in range(seen.shape[0]):
        if seen[c, i]:
            n += 1
    return n


@njit(cache=True)
def _project(R, t, K2, pp, dist, c, X, out_uv, out_J):
    """Pixels of world point X (3,) in view c into out_uv (2,), d uv / d X into out_J (2, 3); returns z (m)."""
    px = R[c, 0, 0] * X[0] + R[c, 0, 1] * X[1] + R[c, 0, 2] * X[2] + t[c, 0]
    py = R[c, 1, 0] * X[0] + R[c, 1, 1] * X[1] + R[c, 1, 2] * X[2] + t[c, 1]
    z = R[c, 2, 0] * X[0] + R[c, 2, 1] * X[1] + R[c, 2, 2] * X[2] + t[c, 2]
    x = px / z
    y = py / z
    k1, k2, p1, p2, k3 = dist[c, 0], dist[c, 1], dist[c, 2], dist[c, 3], dist[c, 4]
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    out_uv[0] = K2[c, 0, 0] * xd + K2[c, 0, 1] * yd + pp[c, 0]
    out_uv[1] = K2[c, 1, 0] * xd + K2[c, 1, 1] * yd + pp[c, 1]
    d_rad = k1 + r2 * (2 * k2 + 3 * k3 * r2)
    a00 = radial + 2 * x * x * d_rad + 2 * p1 * y + 6 * p2 * x
    a01 = 2 * x * y * d_rad + 2 * p1 * x + 2 * p2 * y
    a11 = radial + 2 * y * y * d_rad + 6 * p1 * y + 2 * p2 * x
    # K2 @ dd, then times d(x, y) / dX = (R_row_i - x_i R_row_3) / z
    m00 = K2[c, 0, 0] * a00 + K2[c, 0, 1] * a01
    m01 = K2[c, 0, 0] * a01 + K2[c, 0, 1] * a11
    m10 = K2[c, 1, 0] * a00 + K2[c, 1, 1] * a01
    m11 = K2[c, 1, 0] * a01 + K2[c, 1, 1] * a11
    for k in range(3):
        dx = (R[c, 0, k] - x * R[c, 2, k]) / z
        dy = (R[c, 1, k] - y * R[c, 2, k]) / z
        out_J[0, k] = m00 * dx + m01 * dy
        out_J[1, k] = m10 * dx + m11 * dy
    return z


@njit(cache=True)
def _evaluate(R, t, K2, pp, dist, uv, seen, i, X, r, J, z):
    """Residuals r (C, 2), Jacobian J (C, 2, 3) (0 where unseen) and depths z (C,) of point i at X.

    Returns (cost = sum of squared residuals, every seen view's J finite)."""
    C = R.shape[0]
    cost = 0.0
    finite = True
    for c in range(C):
        z[c] = _project(R, t, K2, pp, dist, c, X, r[c], J[c])
        if seen[c, i]:
            r[c, 0] -= uv[c, i, 0]
            r[c, 1] -= uv[c, i, 1]
            cost += r[c, 0] * r[c, 0] + r[c, 1] * r[c, 1]
            for a in range(2):
                for k in range(3):
                    if not math.isfinite(J[c, a, k]):
                        finite = False
        else:
            r[c, 0] = 0.0
            r[c, 1] = 0.0
            for a in range(2):
                for k in range(3):
                    J[c, a, k] = 0.0
    return cost, finite


@njit(cache=True)
def _solve3(A, b, out):
    """out = A^-1 b for a (3, 3) system by Gaussian elimination with partial pivoting (A, b overwritten).

    Returns False when a pivot is 0 or not finite (a singular system)."""
    for col in range(3):
        p = col
        for row in range(col + 1, 3):
            if abs(A[row, col]) > abs(A[p, col]):
                p = row
        if not (A[p, col] != 0.0 and math.isfinite(A[p, col])):
            return False
        if p != col:
            for k in range(3):
                A[col, k], A[p, k] = A[p, k], A[col, k]
            b[col], b[p] = b[p], b[col]
        for row in range(col + 1, 3):
            f = A[row, col] / A[col, col]
            for k in range(col, 3):
                A[row, k] -= f * A[col, k]
            b[row] -= f * b[col]
    for row in range(2, -1, -1):
        s = b[row]
        for k in range(row + 1, 3):
            s -= A[row, k] * out[k]
        out[row] = s / A[row, row]
    return True


@njit(cache=True)
def refine_points(R, t, K2, pp, dist, uv, seen, X, z_min, max_steps):
    """``triangulation._refine`` for Brown-model views: Levenberg-Marquardt per point, X (N, 3) overwritten.

    z_min : (N,) smallest depth (m) of a valid point in any view that sees it. Returns the (N,)
    mask of the starts that were valid (in front of every seen view by z_min); a valid start's
    steps stay valid, any other start's keep their side of every seen view. Points seen in fewer
    than two views become NaN; a singular damped system ends that point (numpy falls back to a
    least-squares step there).
    """
    C, N = seen.shape
    valid = np.zeros(N, dtype=np.bool_)
    r = np.empty((C, 2))
    J = np.empty((C, 2, 3))
    z = np.empty(C)
    rn = np.empty((C, 2))
    Jn = np.empty((C, 2, 3))
    zn = np.empty(C)
    side = np.empty(C)
    H = np.empty((3, 3))
    A = np.empty((3, 3))
    g = np.empty(3)
    b = np.empty(3)
    step = np.empty(3)
    Xn = np.empty(3)
    for i in range(N):
        if _n_seen(seen, i) < 2:
            X[i, 0] = X[i, 1] = X[i, 2] = np.nan
            continue
        if not (math.isfinite(X[i, 0]) and math.isfinite(X[i, 1]) and math.isfinite(X[i, 2])):
            continue
        cost, live = _evaluate(R, t, K2, pp, dist, uv, seen, i, X[i], r, J, z)
        ok_start = True
        for c in range(C):
            side[c] = 1.0 if z[c] > 0 else (-1.0 if z[c] < 0 else (0.0 if z[c] == 0 else np.nan))
            if seen[c, i] and not z[c] >= z_min[i]:
                ok_start = False
        valid[i] = ok_start
        live = live and math.isfinite(cost)
        lam = _DAMPING_START
        for _ in range(max_steps):
            if not live:
                break
            for j in range(3):
                g[j] = 0.0
                for k in range(3):
                    H[j, k] = 0.0
            for c in range(C):
                for a in range(2):
                    for j in range(3):
                        g[j] += J[c, a, j] * r[c, a]
                        for k in range(3):
                            H[j, k] += J[c, a, j] * J[c, a, k]
            r_norm = math.sqrt(cost)
            stationary = True
            dmax = max(H[0, 0], H[1, 1], H[2, 2])
            for j in range(3):
                if not abs(g[j]) <= _GRAD_TOL * math.sqrt(H[j, j]) * r_norm:
                    stationary = False
            if stationary:
                break
            for j in range(3):
                for k in range(3):
                    A[j, k] = H[j, k]
                A[j, j] += lam * max(H[j, j], 1e-12 * dmax)
                b[j] = -g[j]
            if not _solve3(A, b, step):
                break
            for j in range(3):
                Xn[j] = X[i, j] + step[j]
            cn, jn_ok = _evaluate(R, t, K2, pp, dist, uv, seen, i, Xn, rn, Jn, zn)
            allowed = True
            for c in range(C):
                if seen[c, i]:
                    if ok_start:
                        if not zn[c] >= z_min[i]:
                            allowed = False
                    else:
                        s = 1.0 if zn[c] > 0 else (-1.0 if zn[c] < 0 else (0.0 if zn[c] == 0 else np.nan))
                        if s != side[c]:
                            allowed = False
            better = (math.isfinite(cn) and cn < cost and allowed and math.isfinite(Xn[0])
                      and math.isfinite(Xn[1]) and math.isfinite(Xn[2]) and jn_ok)
            if better:
                for j in range(3):
                    X[i, j] = Xn[j]
                r, rn = rn, r
                J, Jn = Jn, J
                cost = cn
                lam = max(lam / 10.0, 1e-12)
            else:
                lam *= 10.0
            s_norm = math.sqrt(step[0] ** 2 + step[1] ** 2 + step[2] ** 2)
            x_norm = math.sqrt(X[i, 0] ** 2 + X[i, 1] ** 2 + X[i, 2] ** 2)
            if s_norm <= _STEP_TOL_M * (1.0 + x_norm) or lam > _DAMPING_MAX or not math.isfinite(s_norm):
                break
    return valid


@njit(cache=True)
def dlt_centred(P, centres, ideal, seen):
    """``triangulation._dlt(..., centred=True)`` from ideal (undistorted) pixels: (N, 3) world metres.

    P (C, 3, 4) ``K [R | t]``; centres (C, 3) camera centres; ideal (C, N, 2) undistorted pixels.
    Each point is solved in a frame centred on the mean centre of the views that see it and
    scaled by their RMS spread; NaN where fewer than two views see it or the rays meet at infinity.
    """
    C, N = seen.shape
    out = np.full((N, 3), np.nan)
    A = np.zeros((2 * C, 4))
    T = np.zeros((4, 4))
    for i in range(N):
        count = _n_seen(seen, i)
        if count < 2:
            continue
        c0 = np.zeros(3)
        for c in range(C):
            if seen[c, i]:
                for k in range(3):
                    c0[k] += centres[c, k] / count
        spread2 = 0.0
        for c in range(C):
            if seen[c, i]:
                for k in range(3):
                    spread2 += (centres[c, k] - c0[k]) ** 2 / count
        s = max(math.sqrt(spread2), 1e-3)
        T[:, :] = 0.0
        for k in range(3):
            T[k, k] = s
            T[k, 3] = c0[k]
        T[3, 3] = 1.0
        for c in range(C):
            for a in range(2):
                row = 2 * c + a
                for k in range(4):
                    v = 0.0
                    if seen[c, i]:
                        # (ideal_a P_3 - P_a) @ T, column k
                        for m in range(4):
                            v += (ideal[c, i, a] * P[c, 2, m] - P[c, a, m]) * T[m, k]
                    A[row, k] = v
        _, _, vt = np.linalg.svd(A)
        h = np.zeros(4)
        for m in range(4):
            for k in range(4):
                h[m] += T[m, k] * vt[3, k]
        ok = True
        for k in range(3):
            out[i, k] = h[k] / h[3]
            if not math.isfinite(out[i, k]):
                ok = False
        if not ok:
            out[i, 0] = out[i, 1] = out[i, 2] = np.nan
    return out
