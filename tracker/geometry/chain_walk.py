"""Chain-walk kernels: one sign branch at one L, the edges of its domain, Brent's root and minimum of f.

The model is :mod:`tracker.geometry.chain_solver`'s (world frame, metres): inner joint
``P_i = o_i + k_i d_i`` with ``k_i = -(d_i . w_i) +/- sqrt(D_i)``, ``w_i = o_i - P_{i-1}``; the
sign of joint i in branch b is bit n-1-i of b (0: ``+``, the far root; 1: ``-``, the near one).
All kernels are scalar ``@njit(cache=True)`` functions on one frame's arrays, allocating nothing:
A, Bp (3,) the fixed ends, O, D (n, 3) ray origins and unit directions, m (n + 1,) bone lengths
at L = 1 (metres), P (n, 3) a caller-owned buffer for the joints; L is dimensionless.

- :func:`_descend` / :func:`_walk` / :func:`_walk_prefix`: place the joints of a branch (or of a
  node: its first ``depth`` joints) at L; the closing residual ``f = |P_n - Bp| - L m_n`` and
  the domain margin ``min_i(D_i, k_i L m_{i-1})`` (>= 0 iff the joints exist).
- :func:`_edge`: a domain edge to a few ulps (Illinois regula falsi on the margin; step 2).
- :func:`_brent_root`, :func:`_brent_min`: Brent's zeroin and localmin on f (steps 4 and 5).

numba's on-disk cache (``cache=True``) does not see a change in a kernel imported from another
file (numba issue #1833): after editing this module, delete
``tracker/geometry/__pycache__/chain_*.nb[ic]``, else the cached callers in ``chain_branch`` and
``chain_grid`` keep running the old code.
"""

from __future__ import annotations

import math

from numba import njit

_EPS = 2.220446049250313e-16
_NAN = math.nan
_INF = math.inf


@njit(cache=True)
def _descend(L, b, depth, A, O, D, m, P, snap, store):
    """Place the first ``depth`` joints of sign pattern b (level i: bit depth-1-i) at L, from A.

    Returns (px, py, pz, margin, valid): the last joint placed and
    margin = min_i(D_i, k_i L m_{i-1}) over the levels reached (>= 0 iff they exist). With
    ``store`` the joints are written to P (depth, 3). snap: treat a square-root argument below
    1e-12 (L m)^2 as 0 (evaluating exactly at a domain edge located to a few ulps, where sqrt
    would amplify the ulps to ~1e-8).
    """
    px = A[0]
    py = A[1]
    pz = A[2]
    margin = _INF
    for i in range(depth):
        dx = D[i, 0]
        dy = D[i, 1]
        dz = D[i, 2]
        wx = O[i, 0] - px
        wy = O[i, 1] - py
        wz = O[i, 2] - pz
        dw = dx * wx + dy * wy + dz * wz
        ux = wx - dw * dx
        uy = wy - dw * dy
        uz = wz - dw * dz
        r = L * m[i]
        disc = r * r - (ux * ux + uy * uy + uz * uz)
        if disc < margin:
            margin = disc
        if disc < 0.0:
            return px, py, pz, margin, False
        if snap and disc < 1e-12 * r * r:
            disc = 0.0
        root = math.sqrt(disc)
        if (b >> (depth - 1 - i)) & 1:
            k = -dw - root
        else:
            k = -dw + root
        t = k * r
        if t < margin:
            margin = t
        if not k > 0.0:
            return px, py, pz, margin, False
        px = O[i, 0] + k * dx
        py = O[i, 1] + k * dy
        pz = O[i, 2] + k * dz
        if store:
            P[i, 0] = px
            P[i, 1] = py
            P[i, 2] = pz
    return px, py, pz, margin, True


@njit(cache=True)
def _walk(L, b, n, A, Bp, O, D, m, P, snap):
    """Follow branch b at L (:func:`_descend` over all n joints, stored in P (n, 3)) and close
    the chain on Bp. Returns (f, margin, valid); f = |P_n - Bp| - L m_n, NaN when invalid."""
    px, py, pz, margin, ok = _descend(L, b, n, A, O, D, m, P, snap, True)
    if not ok:
        return _NAN, margin, False
    ex = px - Bp[0]
    ey = py - Bp[1]
    ez = pz - Bp[2]
    f = math.sqrt(ex * ex + ey * ey + ez * ez) - L * m[n]
    return f, margin, True


@njit(cache=True)
def _brent_root(a, b, fa, fb, br, n, A, Bp, O, D, m, P):
    """Brent's zeroin on f of branch br in [a, b] with fa * fb < 0, to machine precision."""
    c = a
    fc = fa
    d = b - a
    e = d
    for _ in range(200):
        if (fb > 0.0) == (fc > 0.0):
            c = a
            fc = fa
            d = b - a
            e = d
        if abs(fc) < abs(fb):
            a = b
            b = c
            c = a
            fa = fb
            fb = fc
            fc = fa
        tol = 2.0 * _EPS * abs(b) + 1e-300
        xm = 0.5 * (c - b)
        if abs(xm) <= tol or fb == 0.0:
            return b
        if abs(e) >= tol and abs(fa) > abs(fb):
            s = fb / fa
            if a == c:
                p = 2.0 * xm * s
                q = 1.0 - s
            else:
                q = fa / fc
                r = fb / fc
                p = s * (2.0 * xm * q * (q - r) - (b - a) * (r - 1.0))
                q = (q - 1.0) * (r - 1.0) * (s - 1.0)
            if p > 0.0:
                q = -q
            else:
                p = -p
            if 2.0 * p < min(3.0 * xm * q - abs(tol * q), abs(e * q)):
                e = d
                d = p / q
            else:
                d = xm
                e = d
        else:
            d = xm
            e = d
        a = b
        fa = fb
        if abs(d) > tol:
            b = b + d
        else:
            b = b + (tol if xm > 0.0 else -tol)
        fnew, _mg, ok = _walk(b, br, n, A, Bp, O, D, m, P, False)
        if not ok:  # cannot happen inside a valid segment; fall back to the bracket midpoint
            b = 0.5 * (a + c)
            fnew, _mg, ok = _walk(b, br, n, A, Bp, O, D, m, P, False)
            if not ok:
                return a
        fb = fnew
    return b


@njit(cache=True)
def _brent_min(lo, hi, x, fx, w, fw, v, fv, sgn, br, n, A, Bp, O, D, m, P):
    """Brent's localmin of g = sgn * f on [lo, hi], started from x (best), w, v with known g.

    Returns (x, g(x)); stops early at the first point with g <= 0 (f crosses zero there).
    Points where the branch does not exist count as +inf.
    """
    cgold = 0.3819660112501051
    a = lo
    b = hi
    d = 0.0
    e = b - a  # allow a parabolic first step through the three samples
    for _ in range(100):
        xm = 0.5 * (a + b)
        tol1 = 1e-9 * abs(x) + 1e-12
        tol2 = 2.0 * tol1
        if abs(x - xm) <= tol2 - 0.5 * (b - a):
            break
        use_golden = True
        if abs(e) > tol1 and w != x and v != x and v != w:
            r = (x - w) * (fx - fv)
            q = (x - v) * (fx - fw)
            p = (x - v) * q - (x - w) * r
            q = 2.0 * (q - r)
            if q > 0.0:
                p = -p
            q = abs(q)
            etemp = e
            e = d
            if not (abs(p) >= abs(0.5 * q * etemp) or p <= q * (a - x) or p >= q * (b - x)):
                d = p / q
                u = x + d
                if u - a < tol2 or b - u < tol2:
                    d = tol1 if xm - x >= 0.0 else -tol1
                use_golden = False
        if use_golden:
            e = (a - x) if x >= xm else (b - x)
            d = cgold * e
        if abs(d) >= tol1:
            u = x + d
        else:
            u = x + (tol1 if d > 0.0 else -tol1)
        fu, _mg, ok = _walk(u, br, n, A, Bp, O, D, m, P, False)
        fu = sgn * fu if ok else _INF
        if fu <= 0.0:
            return u, fu
        if fu <= fx:
            if u >= x:
                a = x
            else:
                b = x
            v = w
            fv = fw
            w = x
            fw = fx
            x = u
            fx = fu
        else:
            if u < x:
                a = u
            else:
                b = u
            if fu <= fw or w == x:
                v = w
                fv = fw
                w = u
                fw = fu
            elif fu <= fv or v == x or v == w:
                v = u
                fv = fu
    return x, fx


@njit(cache=True)
def _walk_prefix(L, p, depth, A, O, D, m):
    """Existence of the first ``depth`` joints with sign bits p (level i: bit depth-1-i).

    Returns (margin, exists) of :func:`_descend` (nothing stored: O stands in for P).
    """
    _px, _py, _pz, margin, ok = _descend(L, p, depth, A, O, D, m, O, False, False)
    return margin, ok


@njit(cache=True)
def _edge(a, c, p, depth, A, O, D, m):
    """Domain edge of node (p, depth) between a (it exists) and c (it does not).

    Illinois regula falsi on the margin, the bracket kept by existence; returns the last L
    where the node exists (within a few ulps of the edge).
    """
    fa, _ok = _walk_prefix(a, p, depth, A, O, D, m)
    fc, _ok = _walk_prefix(c, p, depth, A, O, D, m)
    fa = max(fa, 0.0)
    fc = min(fc, 0.0)
    side = 0
    for it in range(200):
        if abs(c - a) <= 4.0 * _EPS * max(abs(a), abs(c)) + 1e-300:
            break
        x = 0.5 * (a + c)
        if it < 60 and fa - fc > 0.0:
            xi = a + (c - a) * (fa / (fa - fc))
            if min(a, c) < xi < max(a, c):
                x = xi
        if x == a or x == c:
            x = 0.5 * (a + c)
            if x == a or x == c:
                break
        fx, ok = _walk_prefix(x, p, depth, A, O, D, m)
        if ok:
            a = x
            fa = max(fx, 0.0)
            if side == 1:
                fc *= 0.5
            side = 1
        else:
            c = x
            fc = min(fx, 0.0)
            if fc == 0.0:
                fc = -1e-300
            if side == -1:
                fa *= 0.5
            side = -1
    return a
