"""Grid stage and frame drivers of the chain solver (steps 1 to 3 of the search; numba).

The search is :mod:`tracker.geometry.chain_solver`'s. Per frame (A, Bp (3,), O, D (n, 3), world
metres; m (n + 1,) metres at L = 1):

- ``_grid_*`` evaluate the branch tree on a uniform grid Ls (G,) of L over ``[L_min, L_max]``:
  the k of node (level i, prefix p) in row ``2**(i+1) - 2 + p`` of Kt (2**(n+1) - 2, G), NaN
  where the joint is absent, each node written in its parent's k only (the loops vectorise);
  F (2**n, G) the closing residual f of every branch, metres.
- :func:`_node_edge` locates a node's domain edge inside a grid step (cached per frame, shared
  by every branch below the node); islands (branches alive only inside a step) are tested at it.
- :func:`_solve_frame` runs one frame: grid, edges, islands, then per branch the roots and
  minima (:mod:`tracker.geometry.chain_branch`), writing the outputs of ``ChainRoots`` for
  that frame: L, residual (2**n, R), joints (2**n, R, n, 3), n_roots, best_L, best_residual (2**n,).
- :func:`_solve_range`, :func:`_solve_serial`, :func:`_solve_parallel`: frames (T, ...) with one
  set of work buffers per chunk; the parallel kernel runs chunks with ``prange``.

numba's on-disk cache (``cache=True``) does not see a change in a kernel imported from another
file (numba issue #1833): after editing ``chain_walk`` or ``chain_branch``, delete
``tracker/geometry/__pycache__/chain_*.nb[ic]``, else the cached kernels of this module keep
running the old code.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from tracker.geometry.chain_branch import _segment
from tracker.geometry.chain_walk import _INF, _NAN, _edge, _walk


@njit(cache=True)
def _k_pair(dw, perp2, r):
    """Far and near k of one joint, ``-dw +/- sqrt(r^2 - perp2)`` (metres); NaN where absent.

    dw = d . w, perp2 = |w - (d . w) d|^2 (m^2) with w the offset from the parent joint to the
    ray origin, r = L m the bone (m). Absent: a negative square-root argument, or k <= 0.
    """
    disc = r * r - perp2
    root = math.sqrt(max(disc, 0.0))
    kp = -dw + root
    km = -dw - root
    return (kp if (disc >= 0.0) & (kp > 0.0) else _NAN), (km if (disc >= 0.0) & (km > 0.0) else _NAN)


@njit(cache=True)
def _grid_root_level(k_plus, k_minus, w_dot_d, perp2, mi, Ls):
    """Level 1 (parent = the fixed end P_A) over the grid; NaN marks an absent joint."""
    for g in range(Ls.shape[0]):
        k_plus[g], k_minus[g] = _k_pair(w_dot_d, perp2, Ls[g] * mi)


@njit(cache=True)
def _grid_level(k_parent, k_plus, k_minus, a, c, uu, uv, vv, mi, Ls):
    """One parent node over the grid, written in the parent's k only (no aliasing, SIMD-able).

    With the parent at O_{i-1} + k d_{i-1}: w = dO - k d_{i-1} (dO = O_i - O_{i-1}), so
    d_i . w = a - k c and |w x d_i|^2 = uu - 2 k uv + k^2 vv (U = dO x d_i, V = d_{i-1} x d_i).
    NaN parents give NaN children.
    """
    for g in range(Ls.shape[0]):
        k = k_parent[g]
        k_plus[g], k_minus[g] = _k_pair(a - k * c, uu + k * (k * vv - 2.0 * uv), Ls[g] * mi)


@njit(cache=True)
def _grid_close(k_leaf, f, bx, by, bz, dx, dy, dz, mn, Ls):
    """f over the grid for one leaf: |dB + k d_n| - L m_n with dB = O_n - P_B (NaN stays NaN)."""
    for g in range(Ls.shape[0]):
        k = k_leaf[g]
        ex = bx + k * dx
        ey = by + k * dy
        ez = bz + k * dz
        f[g] = math.sqrt(ex * ex + ey * ey + ez * ez) - Ls[g] * mn


@njit(cache=True)
def _changes(k):
    """Whether the NaN-ness of k (G,) changes anywhere (a branch-free, vectorisable count)."""
    c = 0
    for g in range(1, k.shape[0]):
        c += (k[g] == k[g]) != (k[g - 1] == k[g - 1])
    return c > 0


@njit(cache=True)
def _parent_disc(lev, q, gc, Kt, A, O, D, m, Ls):
    """Square-root argument of joint ``lev`` of node prefix q (its parent present) at grid point gc."""
    if lev == 0:
        qx = A[0]
        qy = A[1]
        qz = A[2]
    else:
        k = Kt[(1 << lev) - 2 + (q >> 1), gc]
        qx = O[lev - 1, 0] + k * D[lev - 1, 0]
        qy = O[lev - 1, 1] + k * D[lev - 1, 1]
        qz = O[lev - 1, 2] + k * D[lev - 1, 2]
    wx = O[lev, 0] - qx
    wy = O[lev, 1] - qy
    wz = O[lev, 2] - qz
    dw = D[lev, 0] * wx + D[lev, 1] * wy + D[lev, 2] * wz
    ux = wx - dw * D[lev, 0]
    uy = wy - dw * D[lev, 1]
    uz = wz - dw * D[lev, 2]
    r = Ls[gc] * m[lev]
    return r * r - (ux * ux + uy * uy + uz * uz)


@njit(cache=True)
def _node_edge(lev, q, g, ok_right, Kt, A, O, D, m, Ls, ecache, estamp, stamp):
    """Edge in grid interval (g-1, g) of node (level lev, prefix q), its parent present there.

    ok_right: the node exists at g (else at g - 1). Cached: a negative square-root argument
    removes both children of the parent at once, so such an edge is keyed by the parent
    (rows after the nodes) and shared by both; an edge where k reaches 0 is the node's own.
    """
    nodes = Kt.shape[0]
    gc = g - 1 if ok_right else g
    row = (1 << (lev + 1)) - 2 + q
    if _parent_disc(lev, q, gc, Kt, A, O, D, m, Ls) < 0.0:
        row = nodes + (1 << lev) - 1 + (q >> 1)
    if estamp[row, g] == stamp:
        return ecache[row, g]
    xa = Ls[g] if ok_right else Ls[g - 1]
    xc = Ls[g - 1] if ok_right else Ls[g]
    xe = _edge(xa, xc, q, lev + 1, A, O, D, m)
    ecache[row, g] = xe
    estamp[row, g] = stamp
    return xe


@njit(cache=True)
def _solve_frame(A, Bp, O, D, m, Lmin, Lmax, root_tol, Ls, Kt, F, ecache, estamp, island, istamp, stamp,
                 P, xs, fs, roots, resid, best,
                 outL, outJ, outR, outN, bestL, bestR):
    """One frame, with caller-owned work buffers.

    Ls (G,), Kt (2**(n+1) - 2, G), F (2**n, G), ecache (2 (2**(n+1) - 2), G) with estamp (same
    shape, int64; an entry is valid when estamp == stamp, a per-frame number > 0), island (2**n, G)
    with istamp (likewise), P (n, 3),
    xs, fs (G + 2,), roots, resid (R,), best (2,). Outputs are pre-filled with padding
    (NaN / 0 / inf) by the caller.
    """
    n = O.shape[0]
    G = Ls.shape[0]
    for q in range(3):
        if not (math.isfinite(A[q]) and math.isfinite(Bp[q])):
            return
    for i in range(n):
        for q in range(3):
            if not (math.isfinite(O[i, q]) and math.isfinite(D[i, q])):
                return
    nb = 1 << n
    for g in range(G):
        Ls[g] = Lmin + (Lmax - Lmin) * (g / (G - 1.0))
    Ls[G - 1] = Lmax
    # --- tree over the grid: k of node (level i, prefix p) in row (2**(i+1) - 2) + p
    wx = O[0, 0] - A[0]
    wy = O[0, 1] - A[1]
    wz = O[0, 2] - A[2]
    dw = D[0, 0] * wx + D[0, 1] * wy + D[0, 2] * wz
    ux = wx - dw * D[0, 0]
    uy = wy - dw * D[0, 1]
    uz = wz - dw * D[0, 2]
    _grid_root_level(Kt[0], Kt[1], dw, ux * ux + uy * uy + uz * uz, m[0], Ls)
    for i in range(1, n):
        ox = O[i, 0] - O[i - 1, 0]
        oy = O[i, 1] - O[i - 1, 1]
        oz = O[i, 2] - O[i - 1, 2]
        d0x = D[i - 1, 0]
        d0y = D[i - 1, 1]
        d0z = D[i - 1, 2]
        d1x = D[i, 0]
        d1y = D[i, 1]
        d1z = D[i, 2]
        a = d1x * ox + d1y * oy + d1z * oz
        c = d1x * d0x + d1y * d0y + d1z * d0z
        Ux = oy * d1z - oz * d1y
        Uy = oz * d1x - ox * d1z
        Uz = ox * d1y - oy * d1x
        Vx = d0y * d1z - d0z * d1y
        Vy = d0z * d1x - d0x * d1z
        Vz = d0x * d1y - d0y * d1x
        uu = Ux * Ux + Uy * Uy + Uz * Uz
        uv = Ux * Vx + Uy * Vy + Uz * Vz
        vv = Vx * Vx + Vy * Vy + Vz * Vz
        base_c = (1 << (i + 1)) - 2
        base_p = (1 << i) - 2
        for p in range(1 << i):
            c0 = base_c + 2 * p
            _grid_level(Kt[base_p + p], Kt[c0], Kt[c0 + 1], a, c, uu, uv, vv, m[i], Ls)
    leaf = nb - 2
    for b in range(nb):
        _grid_close(Kt[leaf + b], F[b], O[n - 1, 0] - Bp[0], O[n - 1, 1] - Bp[1], O[n - 1, 2] - Bp[2],
                    D[n - 1, 0], D[n - 1, 1], D[n - 1, 2], m[n], Ls)
    # --- islands: a joint born (or dying) between two grid points, where + and - meet, can carry
    # branches that exist only inside that grid step; test every such node's descendants at
    # its edge
    for i in range(n):
        base = (1 << (i + 1)) - 2
        for q in range(1 << (i + 1)):
            row = base + q
            if not _changes(Kt[row]):
                continue
            prow = (1 << i) - 2 + (q >> 1)
            prev_ex = Kt[row, 0] == Kt[row, 0]
            for g in range(1, G):
                ex = Kt[row, g] == Kt[row, g]
                if ex != prev_ex and (i == 0 or (Kt[prow, g - 1] == Kt[prow, g - 1] and Kt[prow, g] == Kt[prow, g])):
                    xe = -1.0
                    for b in range(q << (n - 1 - i), (q + 1) << (n - 1 - i)):
                        if F[b, g - 1] != F[b, g - 1] and F[b, g] != F[b, g]:
                            if xe < 0.0:
                                xe = _node_edge(i, q, g, ex, Kt, A, O, D, m, Ls, ecache, estamp, stamp)
                            _fi, _mg, oki = _walk(xe, b, n, A, Bp, O, D, m, P, True)
                            if oki:
                                island[b, g] = xe
                                istamp[b, g] = stamp
                prev_ex = ex
    # --- per branch: edges, roots, minima
    cap = roots.shape[0]
    for b in range(nb):
        best[0] = _NAN
        best[1] = _INF
        cnt = 0
        cnt_s = 0
        prev_ok = False
        for g in range(G):
            fg = F[b, g]
            ok = fg == fg
            if g > 0 and ok != prev_ok:
                xa = Ls[g] if ok else Ls[g - 1]  # the branch exists here
                gc = g - 1 if ok else g  # ... and not here
                # the shallowest absent joint on the branch's path decides; its edge is shared by
                # every branch below it
                lev = n - 1
                for i in range(n):
                    kk = Kt[(1 << (i + 1)) - 2 + (b >> (n - 1 - i)), gc]
                    if kk != kk:
                        lev = i
                        break
                xe = _node_edge(lev, b >> (n - 1 - lev), g, ok, Kt, A, O, D, m, Ls, ecache, estamp, stamp)
                fe, _mg, oke = _walk(xe, b, n, A, Bp, O, D, m, P, True)
                if not oke:  # a deeper joint vanished first, within the same grid step
                    xe = _edge(xa, xe, b, n, A, O, D, m)
                    fe, _mg, oke = _walk(xe, b, n, A, Bp, O, D, m, P, True)
                if ok:
                    cnt_s = 0
                    if oke:
                        xs[0] = xe
                        fs[0] = fe
                        cnt_s = 1
                else:
                    if oke:
                        xs[cnt_s] = xe
                        fs[cnt_s] = fe
                        cnt_s += 1
                    cnt = _segment(xs, fs, cnt_s, b, n, A, Bp, O, D, m, P, root_tol,
                                   roots, resid, cnt, cap, best)
                    cnt_s = 0
            elif g > 0 and not ok and istamp[b, g] == stamp:
                # an island of the branch inside this grid step (cnt_s == 0 here)
                xi = island[b, g]
                xl = _edge(xi, Ls[g - 1], b, n, A, O, D, m)
                xr = _edge(xi, Ls[g], b, n, A, O, D, m)
                if xl > xi:
                    xl = xi
                if xr < xi:
                    xr = xi
                cnt_i = 0
                for xv in (xl, 0.5 * (xl + xr), xr):
                    if cnt_i == 0 or xv > xs[cnt_i - 1]:
                        fv, _mg, okv = _walk(xv, b, n, A, Bp, O, D, m, P, True)
                        if okv:
                            xs[cnt_i] = xv
                            fs[cnt_i] = fv
                            cnt_i += 1
                if cnt_i > 0:
                    cnt = _segment(xs, fs, cnt_i, b, n, A, Bp, O, D, m, P, root_tol,
                                   roots, resid, cnt, cap, best)
            if ok:
                xs[cnt_s] = Ls[g]
                fs[cnt_s] = fg
                cnt_s += 1
            prev_ok = ok
        if cnt_s > 0:
            cnt = _segment(xs, fs, cnt_s, b, n, A, Bp, O, D, m, P, root_tol,
                           roots, resid, cnt, cap, best)
        stored = min(cnt, cap)
        for j in range(1, stored):  # insertion sort by L
            xv = roots[j]
            rv = resid[j]
            k = j - 1
            while k >= 0 and roots[k] > xv:
                roots[k + 1] = roots[k]
                resid[k + 1] = resid[k]
                k -= 1
            roots[k + 1] = xv
            resid[k + 1] = rv
        outN[b] = stored
        for j in range(stored):
            outL[b, j] = roots[j]
            outR[b, j] = resid[j]
            _walk(roots[j], b, n, A, Bp, O, D, m, P, True)
            for i in range(n):
                for q in range(3):
                    outJ[b, j, i, q] = P[i, q]
        if stored > 0:
            jbest = 0
            for j in range(1, stored):
                if resid[j] < resid[jbest]:
                    jbest = j
            bestL[b] = roots[jbest]
            bestR[b] = resid[jbest]
        else:
            bestL[b] = best[0]
            bestR[b] = best[1]


@njit(cache=True)
def _solve_range(lo, hi, A, Bp, O, D, m, Lmin, Lmax, G, root_tol, outL, outJ, outR, outN, bestL, bestR):
    """Frames lo..hi-1 with one set of work buffers."""
    n = O.shape[1]
    nb = 1 << n
    nodes = 2 * nb - 2
    R = outL.shape[2]
    Ls = np.empty(G)
    Kt = np.empty((nodes, G))
    F = np.empty((nb, G))
    ecache = np.empty((2 * nodes, G))
    estamp = np.zeros((2 * nodes, G), dtype=np.int64)
    island = np.empty((nb, G))
    istamp = np.zeros((nb, G), dtype=np.int64)
    P = np.empty((n, 3))
    xs = np.empty(G + 2)
    fs = np.empty(G + 2)
    roots = np.empty(R)
    resid = np.empty(R)
    best = np.empty(2)
    for t in range(lo, hi):
        _solve_frame(A[t], Bp[t], O[t], D[t], m, Lmin, Lmax, root_tol, Ls, Kt, F, ecache, estamp, island, istamp,
                     t + 1, P, xs, fs,
                     roots, resid, best, outL[t], outJ[t], outR[t], outN[t], bestL[t], bestR[t])


@njit(cache=True)
def _solve_serial(A, Bp, O, D, m, Lmin, Lmax, G, root_tol, outL, outJ, outR, outN, bestL, bestR):
    _solve_range(0, A.shape[0], A, Bp, O, D, m, Lmin, Lmax, G, root_tol, outL, outJ, outR, outN, bestL, bestR)


@njit(cache=True, parallel=True)
def _solve_parallel(A, Bp, O, D, m, Lmin, Lmax, G, root_tol, nchunks,
                    outL, outJ, outR, outN, bestL, bestR):
    T = A.shape[0]
    step = (T + nchunks - 1) // nchunks
    for c in prange(nchunks):
        lo = c * step
        hi = min(T, lo + step)
        if lo < hi:
            _solve_range(lo, hi, A, Bp, O, D, m, Lmin, Lmax, G, root_tol, outL, outJ, outR, outN, bestL, bestR)
