"""Roots and minima of the closing residual f along one sign branch (steps 4 and 5 of the chain solver).

The search is :mod:`tracker.geometry.chain_solver`'s. Given the samples ``xs, fs`` (L
dimensionless, f in metres) of one connected piece of a branch's domain (grid points, domain
edges, island samples), :func:`_segment` refines every sign change of f by Brent's method;
every local minimum of ``|f|`` without a sign change next to it goes to :func:`_dip` (Brent's
minimiser on ``sign(f) f``: a dip that crosses zero gives its two roots, one that only touches
zero within ``root_tol`` a double root); a step where f jumps instead (the branch vanishes
inside it) is rescanned by :func:`_gap_scan` on 32 sub-samples with their edges. Roots go to the
caller-owned buffers ``roots, resid`` (R,) through :func:`_add_root` (duplicates merged, beyond
R counted but dropped); ``best`` (2,) is the running (best_L, best_|f|). Kernels are
``@njit(cache=True)`` and allocate nothing; the frame's arrays are as in
:mod:`tracker.geometry.chain_walk`.

numba's on-disk cache (``cache=True``) does not see a change in a kernel imported from another
file (numba issue #1833): after editing this module or ``chain_walk``, delete
``tracker/geometry/__pycache__/chain_*.nb[ic]``, else the cached callers (here and in
``chain_grid``) keep running the old code.
"""

from __future__ import annotations

from numba import njit

from tracker.geometry.chain_walk import _INF, _brent_min, _brent_root, _edge, _walk


@njit(cache=True)
def _add_root(x, res, roots, resid, cnt, cap):
    """Append root x with |f| = res unless already known; returns the new count (beyond cap: dropped)."""
    for j in range(min(cnt, cap)):
        if abs(roots[j] - x) <= 1e-12 * max(1.0, abs(x)):
            if res < resid[j]:
                resid[j] = res
            return cnt
    if cnt < cap:
        roots[cnt] = x
        resid[cnt] = res
    return cnt + 1


@njit(cache=True)
def _dip(j, lo, hi, xs, fs, cnt_s, br, n, A, Bp, O, D, m, P, root_tol, roots, resid, cnt, cap, best):
    """Refine a local minimum of |f| at sample j over [lo, hi] (no sign change among the samples)."""
    fj = fs[j]
    sgn = 1.0 if fj > 0.0 else -1.0
    gj = sgn * fj
    if j == 0 or j == cnt_s - 1:
        # end of a domain piece: the minimum is at the end unless g first decreases inwards
        inward = hi if j == 0 else lo
        probe = xs[j] + 1e-3 * (inward - xs[j])
        fp, _mg, ok = _walk(probe, br, n, A, Bp, O, D, m, P, False)
        gp = sgn * fp if ok else _INF
        if gp >= gj:
            xm = xs[j]
            vm = gj
        elif gp <= 0.0:
            xm = probe
            vm = gp
        else:
            x0 = lo + 0.3819660112501051 * (hi - lo)
            f0, _mg, ok = _walk(x0, br, n, A, Bp, O, D, m, P, False)
            g0 = sgn * f0 if ok else _INF
            if g0 <= 0.0:
                xm = x0
                vm = g0
            elif g0 < gp:
                xm, vm = _brent_min(lo, hi, x0, g0, probe, gp, xs[j], gj, sgn, br, n, A, Bp, O, D, m, P)
            else:
                xm, vm = _brent_min(lo, hi, probe, gp, x0, g0, xs[j], gj, sgn, br, n, A, Bp, O, D, m, P)
    else:
        if sgn * fs[j - 1] <= sgn * fs[j + 1]:
            xm, vm = _brent_min(lo, hi, xs[j], gj, xs[j - 1], sgn * fs[j - 1], xs[j + 1], sgn * fs[j + 1],
                                sgn, br, n, A, Bp, O, D, m, P)
        else:
            xm, vm = _brent_min(lo, hi, xs[j], gj, xs[j + 1], sgn * fs[j + 1], xs[j - 1], sgn * fs[j - 1],
                                sgn, br, n, A, Bp, O, D, m, P)
    if vm < 0.0:  # crossed: two roots around xm (one when xm is the end of the piece)
        # a sign change bracketed by Brent is a root only if f is continuous there: where the
        # branch has a gap (a domain edge) inside the bracket, Brent converges on the jump, so
        # the result is kept only if |f| is tiny, else the bracket is scanned for its real roots
        cnt0 = cnt
        if xm > lo:
            flo, _mg, _ok = _walk(lo, br, n, A, Bp, O, D, m, P, True)
            r1 = _brent_root(lo, xm, flo, sgn * vm, br, n, A, Bp, O, D, m, P)
            f1, _mg, ok1 = _walk(r1, br, n, A, Bp, O, D, m, P, False)
            if ok1 and abs(f1) <= 1e-6 * (abs(flo) + abs(vm)) + root_tol:
                cnt = _add_root(r1, abs(f1), roots, resid, cnt, cap)
            else:
                cnt = _gap_scan(lo, xm, br, n, A, Bp, O, D, m, P, root_tol, roots, resid, cnt, cap, best)
        if xm < hi:
            fhi, _mg, _ok = _walk(hi, br, n, A, Bp, O, D, m, P, True)
            r2 = _brent_root(xm, hi, sgn * vm, fhi, br, n, A, Bp, O, D, m, P)
            f2, _mg, ok2 = _walk(r2, br, n, A, Bp, O, D, m, P, False)
            if ok2 and abs(f2) <= 1e-6 * (abs(fhi) + abs(vm)) + root_tol:
                cnt = _add_root(r2, abs(f2), roots, resid, cnt, cap)
            else:
                cnt = _gap_scan(xm, hi, br, n, A, Bp, O, D, m, P, root_tol, roots, resid, cnt, cap, best)
        if cnt > cnt0:   # a root was found (else best stays the closest approach: no false near-miss)
            best[1] = 0.0
    else:
        if vm < best[1]:
            best[0] = xm
            best[1] = vm
        if vm <= root_tol:  # touches zero: a double (or near-double) root
            cnt = _add_root(xm, vm, roots, resid, cnt, cap)
    return cnt


@njit(cache=True)
def _segment(xs, fs, cnt_s, br, n, A, Bp, O, D, m, P, root_tol, roots, resid, cnt, cap, best):
    """Roots and minima of f on one connected piece of a branch's domain (samples xs, fs).

    best : (2,) running (best_L, best_|f|). Returns the new root count.
    """
    last = cnt_s - 1
    for j in range(cnt_s):
        fj = fs[j]
        afj = abs(fj)
        if afj < best[1]:
            best[0] = xs[j]
            best[1] = afj
        if 0 < j < last:  # fast path: an interior sample between two of the same sign
            fl = fs[j - 1]
            fr = fs[j + 1]
            if fl * fj > 0.0 and fr * fj > 0.0:
                if abs(fl) > afj and abs(fr) >= afj:
                    cnt = _dip(j, xs[j - 1], xs[j + 1], xs, fs, cnt_s, br, n, A, Bp, O, D, m, P, root_tol,
                               roots, resid, cnt, cap, best)
                continue
        if afj <= root_tol and (j == 0 or j == last):
            # a root at a domain edge (f there is evaluated with the square root snapped to 0)
            cnt = _add_root(xs[j], afj, roots, resid, cnt, cap)
        elif fj == 0.0:
            cnt = _add_root(xs[j], 0.0, roots, resid, cnt, cap)
        elif cnt_s > 1:
            # local minimum of |f| with no sign change next to it: a dip that may touch or cross 0
            left_ok = True
            right_ok = True
            if j > 0:
                left_ok = (fs[j - 1] > 0.0) == (fj > 0.0) and fs[j - 1] != 0.0 and abs(fs[j - 1]) > afj
            if j < cnt_s - 1:
                right_ok = (fs[j + 1] > 0.0) == (fj > 0.0) and fs[j + 1] != 0.0 and abs(fs[j + 1]) >= afj
            if left_ok and right_ok:
                lo = xs[j - 1] if j > 0 else xs[j]
                hi = xs[j + 1] if j < cnt_s - 1 else xs[j]
                cnt = _dip(j, lo, hi, xs, fs, cnt_s, br, n, A, Bp, O, D, m, P, root_tol,
                           roots, resid, cnt, cap, best)
        if j < cnt_s - 1:
            fn = fs[j + 1]
            if fn != 0.0 and fj != 0.0 and (fn > 0.0) != (fj > 0.0):
                x = _brent_root(xs[j], xs[j + 1], fj, fn, br, n, A, Bp, O, D, m, P)
                fx, _mg, okx = _walk(x, br, n, A, Bp, O, D, m, P, False)
                if okx and abs(fx) <= 1e-6 * (abs(fj) + abs(fn)) + root_tol:
                    cnt = _add_root(x, abs(fx), roots, resid, cnt, cap)
                    best[1] = 0.0
                else:  # f jumped: the branch has a gap inside this step; scan it finely
                    cnt = _gap_scan(xs[j], xs[j + 1], br, n, A, Bp, O, D, m, P, root_tol, roots, resid, cnt, cap, best)
                    # the samples next to the gap are ends of their pieces: look for dips beyond them
                    if j > 0 and fs[j - 1] * fj > 0.0 and abs(fs[j - 1]) >= afj:
                        cnt = _dip(1, xs[j - 1], xs[j], xs[j - 1:j + 1], fs[j - 1:j + 1], 2, br, n, A, Bp, O, D, m, P,
                                   root_tol, roots, resid, cnt, cap, best)
                    if j + 2 < cnt_s and fs[j + 2] * fn > 0.0 and abs(fs[j + 2]) >= abs(fn):
                        cnt = _dip(0, xs[j + 1], xs[j + 2], xs[j + 1:j + 3], fs[j + 1:j + 3], 2, br, n, A, Bp, O, D, m,
                                   P, root_tol, roots, resid, cnt, cap, best)
    return cnt


@njit(cache=True)
def _gap_scan(lo, hi, br, n, A, Bp, O, D, m, P, root_tol, roots, resid, cnt, cap, best):
    """Roots of f on [lo, hi] when the branch vanishes somewhere inside: 32 sub-samples, the
    domain edges between them located, sign changes refined on each connected piece."""
    S = 32
    px = lo
    pf, _mg, pok = _walk(lo, br, n, A, Bp, O, D, m, P, False)
    for s in range(1, S + 1):
        x = lo + (hi - lo) * (s / S)
        f, _mg, ok = _walk(x, br, n, A, Bp, O, D, m, P, False)
        if ok != pok:  # an edge between px and x: compare f on the existing side with f at the edge
            xa = x if ok else px
            xe = _edge(xa, px if ok else x, br, n, A, O, D, m)
            fe, _mg, _oke = _walk(xe, br, n, A, Bp, O, D, m, P, True)
            fa = f if ok else pf
            if abs(fe) <= root_tol:
                cnt = _add_root(xe, abs(fe), roots, resid, cnt, cap)
                best[1] = 0.0
            elif fe != 0.0 and (fe > 0.0) != (fa > 0.0) and xe != xa:
                a, b, f1, f2 = (xe, xa, fe, fa) if xe < xa else (xa, xe, fa, fe)
                r = _brent_root(a, b, f1, f2, br, n, A, Bp, O, D, m, P)
                fr, _mg, okr = _walk(r, br, n, A, Bp, O, D, m, P, False)
                if okr and abs(fr) <= 1e-6 * (abs(f1) + abs(f2)) + root_tol:  # else a jump, not a root
                    cnt = _add_root(r, abs(fr), roots, resid, cnt, cap)
                    best[1] = 0.0
        elif ok and pf != 0.0 and f != 0.0 and (pf > 0.0) != (f > 0.0):
            r = _brent_root(px, x, pf, f, br, n, A, Bp, O, D, m, P)
            fr, _mg, okr = _walk(r, br, n, A, Bp, O, D, m, P, False)
            if okr and abs(fr) <= 1e-6 * (abs(pf) + abs(f)) + root_tol:
                cnt = _add_root(r, abs(fr), roots, resid, cnt, cap)
                best[1] = 0.0
        if ok and abs(f) < best[1]:
            best[0] = x
            best[1] = abs(f)
        px = x
        pf = f
        pok = ok
    return cnt
