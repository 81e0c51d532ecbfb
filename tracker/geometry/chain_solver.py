"""The end-determined articulated chain (Ren & Xu 2002, eq. 9): every root of every sign branch.

Owns the closed-form chain solve; pure (numpy + numba only: no cv2, filterpy, rerun, logging
side effects or IO).

Model (world frame, metres)
---------------------------
Fixed ends ``P_A`` (start) and ``P_B`` (end); inner joints ``P_i = o_i + k_i d_i``
(i = 1..n), ``o_i`` the centre of the camera that sees joint i, ``d_i`` a unit direction.
Bones ``|P_{i-1} P_i| = L m_{i-1}`` (``P_0 = P_A``) and the closing bone
``|P_n P_B| = L m_n``. With ``w_i = o_i - P_{i-1}`` (offset from the previous joint to the
ray's own origin) each bone is a quadratic in ``k_i``::

    k_i = -(d_i . w_i) +/- sqrt(D_i),   D_i = (L m_{i-1})^2 - |w_i - (d_i . w_i) d_i|^2

(``+``: far root, ``-``: near root). Given L and one sign per joint, the k_i follow in turn:
2^n branches. A branch exists at L where every ``D_i >= 0`` and every ``k_i > 0`` (the joint
in front of its camera). The one unknown left is L, a root of the signed closing residual

    f(L) = |P_n(L) - P_B| - L m_n.

Search (per frame, per branch)
------------------------------
1. Evaluate the branch tree on a uniform grid of L over ``[L_min, L_max]``; the k_1 pair is
   shared by all branches, the k_2 quadruple by half of them, ... (2 + 4 + ... + 2^n nodes
   instead of n 2^n), each node written in its parent's k only, so the loops vectorise.
2. Where a joint appears or disappears between two grid points, locate the edge of its
   domain to machine precision (Illinois regula falsi on the domain margin
   ``min_i(D_i, k_i L m_{i-1})``, a continuous function that changes sign exactly there;
   one edge per node and grid step, shared by every branch below it) and add the edge,
   where the + and - branches of a vanishing square root meet, as a sample (f there is
   evaluated with that square root snapped to 0).
3. Islands: every branch below a node born inside a grid step is also tested at the node's
   edge; a branch that exists there but at neither grid point (near-tangent bones: the
   shoulder line of a subject facing the camera) gets its own short sample run.
4. Every sign change of f between consecutive samples is refined by Brent's method to
   machine precision (if f jumps instead, the branch has a gap inside the step: the step is
   rescanned on 32 sub-samples with their edges).
5. Every local minimum of ``|f|`` over the samples (without a sign change next to it) is
   refined by Brent's minimiser on ``sign(f) f``: if the minimum crosses zero, both roots
   are bracketed and refined; if it only touches zero (``|f| <= root_tol``, a double or
   near-double root, e.g. a tangency) the minimiser's point is reported as a root. The
   smallest ``|f|`` found on the branch's domain is reported as ``best_L, best_residual``.

Limits: a branch piece that is born and dies again inside one grid step without being alive
at its parent joint's edge, and pairs of roots closer than a grid step whose dip does not
show as a local minimum of the samples, can be missed. On random upper-limb poses this
loses the true pose in ~0.05-0.25 % of frames, all within ~1e-5 in L of a double tangency
(benchmarks/README.md). Roots within ~sqrt(eps) of a domain edge (where f has an infinite
slope) are located to ~1e-8 relative only. The default grid (64 points over 150-200 cm:
0.8 cm of height) only has to separate roots; they are refined exactly.

Why numba: each frame is 2^n branches x grid evaluations plus a few dozen scalar
refinements; vectorised numpy spends its time in temporaries and Python-level loops over the
refinements (see benchmarks/README.md, "## Solver"). The kernels are ``@njit(cache=True)``;
the batch kernel runs frames in parallel (``prange``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import product

import numba
import numpy as np
from numba import njit, prange

from tracker.errors import InputError

__all__ = [
    "ChainRoots",
    "branch_labels",
    "closing_residual",
    "solve_chain",
    "solve_open_chain",
    "validate_chain_inputs",
    "DEFAULT_GRID",
    "DEFAULT_ROOT_TOL_M",
]

#: Grid points over [L_min, L_max] used to bracket roots (they are then refined exactly).
DEFAULT_GRID = 64
#: A local minimum of |f| at most this far from zero (metres) counts as a (double) root.
DEFAULT_ROOT_TOL_M = 1e-9
#: Tolerance on |d| - 1 for a direction to count as unit.
UNIT_TOL = 1e-6
#: Frames per call from which the batch kernel runs frames in parallel.
_PARALLEL_MIN_FRAMES = 64

_EPS = 2.220446049250313e-16
_NAN = math.nan
_INF = math.inf


# ----------------------------------------------------------------------------- results
@dataclass(frozen=True, eq=False)
class ChainRoots:
    """Every root of every sign branch of an end-determined chain.

    Leading dimensions ``...`` are the frames of the input; B = 2**n branches, R = max_roots.

    Attributes
    ----------
    branches : (B,) str labels; character i is the sign of inner joint i ("+" far, "-" near),
        in ``itertools.product("+-", repeat=n)`` order (branch 0 is all "+").
    L : (..., B, R) float64, roots in L (dimensionless, height / 180 cm), increasing,
        NaN-padded after ``n_roots``.
    joints : (..., B, R, n, 3) float64, world metres, the inner joints at each root; NaN-padded.
    residual : (..., B, R) float64, metres, ``|f(L)|`` at each root (~1e-15 for a simple root,
        up to ``root_tol`` for a double root); NaN-padded.
    n_roots : (..., B) int64, roots stored for the branch (at most R; extra roots, in
        increasing L, are dropped).
    best_L : (..., B) float64, L of the smallest ``|f|`` on the branch's domain within the
        range (a root if there is one); NaN if the branch never exists in the range.
    best_residual : (..., B) float64, metres, that smallest ``|f|``; inf if the branch never
        exists in the range.
    """

    branches: tuple[str, ...]
    L: np.ndarray
    joints: np.ndarray
    residual: np.ndarray
    n_roots: np.ndarray
    best_L: np.ndarray
    best_residual: np.ndarray

    @property
    def n_inner(self) -> int:
        """n, the number of inner joints."""
        return int(self.joints.shape[-2])

    def total_roots(self) -> np.ndarray:
        """(...) int, roots over all branches."""
        return self.n_roots.sum(axis=-1)


def branch_labels(n: int) -> tuple[str, ...]:
    """(2**n,) branch labels in the solver's order: ``branch_labels(2) == ("++", "+-", "-+", "--")``."""
    return tuple("".join(p) for p in product("+-", repeat=n))


# ----------------------------------------------------------------------------- validation
_FIELDS = ("", "end_a", "end_b", "origins", "directions", "directions", "directions", "bone_m", "bone_m")


@njit(cache=True)
def _check_numeric(A, Bf, O, D, m, allow_nan, unit_tol):
    """Flat float64 arrays -> (code, value); code 0 = fine (see validate_chain_inputs)."""
    for v in A:
        if math.isinf(v) or (not allow_nan and v != v):
            return 1, v
    for v in Bf:
        if math.isinf(v) or (not allow_nan and v != v):
            return 2, v
    for v in O:
        if math.isinf(v) or (not allow_nan and v != v):
            return 3, v
    for j in range(D.shape[0] // 3):
        x = D[3 * j]
        y = D[3 * j + 1]
        z = D[3 * j + 2]
        if math.isinf(x) or math.isinf(y) or math.isinf(z):
            return 4, x
        nrm = math.sqrt(x * x + y * y + z * z)
        if nrm != nrm:
            if not allow_nan:
                return 4, nrm
            continue
        if nrm < 1e-12:
            return 5, nrm
        if abs(nrm - 1.0) > unit_tol:
            return 6, nrm
    for v in m:
        if not math.isfinite(v):
            return 7, v
        if v <= 0.0:
            return 8, v
    return 0, 0.0


def _as_f64(name: str, value) -> np.ndarray:
    """float64, C-contiguous and writeable (read-only views would compile other kernels)."""
    try:
        arr = np.ascontiguousarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError("must be an array of numbers", field=name) from None
    return arr if arr.flags.writeable else arr.copy()


def validate_chain_inputs(end_a, end_b, origins, directions, bone_m, L_range=None, *,
                          allow_nan: bool = False, n_bones: str = "closed"):
    """Check and normalise the solver's inputs; raise :class:`InputError` naming the field.

    Parameters
    ----------
    end_a : (..., 3) world metres, the fixed start P_A.
    end_b : (..., 3) world metres, the fixed end P_B, or None (open chain).
    origins : (..., n, 3) world metres, ray origins (camera centres).
    directions : (..., n, 3) unit ray directions, world frame (``| |d| - 1 | <= 1e-6``).
    bone_m : (n + 1,) (closed) or (n,) / (n + 1,) (open) bone lengths at L = 1, metres, > 0.
    L_range : (L_min, L_max) with ``0 < L_min < L_max``, finite; or None (not checked).
    allow_nan : if True, NaN in the per-frame arrays is accepted (such frames get no roots).
    n_bones : "closed" (bone_m must be (n + 1,)) or "open" ((n,) or (n + 1,)).

    Returns
    -------
    end_a, end_b, origins, directions : float64 C-contiguous, broadcast to common leading
        dims ``(..., 3)`` and ``(..., n, 3)`` (end_b None if given None).
    bone_m : (n + 1,) or (n,) float64.
    L_range : (float, float) or None.

    Raises
    ------
    InputError : wrong shapes, NaN or infinite values, zero or non-unit directions,
        non-positive or NaN proportions, empty or inverted L range.
    """
    A = _as_f64("end_a", end_a)
    O = _as_f64("origins", origins)
    D = _as_f64("directions", directions)
    if A.ndim < 1 or A.shape[-1] != 3:
        raise InputError(f"must have shape (..., 3), got {A.shape}", field="end_a")
    if O.ndim < 2 or O.shape[-1] != 3:
        raise InputError(f"must have shape (..., n, 3), got {O.shape}", field="origins")
    if D.ndim < 2 or D.shape[-1] != 3:
        raise InputError(f"must have shape (..., n, 3), got {D.shape}", field="directions")
    n = D.shape[-2]
    if n < 1:
        raise InputError("must hold at least one inner joint (n >= 1)", field="directions")
    if n > 16:
        raise InputError(f"at most 16 inner joints are supported (2**n branches), got {n}", field="directions")
    if O.shape[-2] != n:
        raise InputError(f"has {O.shape[-2]} joints but directions has {n}", field="origins")
    B_ = None
    if end_b is not None:
        B_ = _as_f64("end_b", end_b)
        if B_.ndim < 1 or B_.shape[-1] != 3:
            raise InputError(f"must have shape (..., 3), got {B_.shape}", field="end_b")
    m = _as_f64("bone_m", bone_m)
    if m.ndim != 1 or not (m.shape[0] == n + 1 or (n_bones == "open" and m.shape[0] == n)):
        expect = f"({n + 1},)" if n_bones == "closed" else f"({n},) or ({n + 1},)"
        raise InputError(f"must have shape {expect} for n = {n} inner joints, got {m.shape}", field="bone_m")
    flat_b = B_.reshape(-1) if B_ is not None else A.reshape(-1)
    code, val = _check_numeric(A.reshape(-1), flat_b, O.reshape(-1), D.reshape(-1), m, bool(allow_nan), UNIT_TOL)
    if code:
        field = _FIELDS[code]
        if code <= 4:
            raise InputError(f"contains {'infinite' if math.isinf(val) else 'NaN'} values", field=field)
        if code == 5:
            raise InputError("a ray direction has zero length", field=field)
        if code == 6:
            raise InputError(f"must be unit vectors (found a norm of {val:.6g})", field=field)
        if code == 7:
            raise InputError(f"bone proportions must be finite, got {m.tolist()}", field=field)
        raise InputError(f"bone proportions must be positive, got {m.tolist()}", field=field)
    rng = None
    if L_range is not None:
        try:
            lo, hi = (float(v) for v in L_range)
        except (TypeError, ValueError):
            raise InputError(f"must be two numbers (L_min, L_max), got {L_range!r}", field="L_range") from None
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise InputError(f"must be finite, got ({lo}, {hi})", field="L_range")
        if not (0.0 < lo < hi):
            raise InputError(f"must satisfy 0 < L_min < L_max (empty or inverted), got ({lo}, {hi})",
                             field="L_range")
        rng = (lo, hi)
    lead = A.shape[:-1]
    same = O.shape[:-2] == lead and D.shape[:-2] == lead and (B_ is None or B_.shape[:-1] == lead)
    if not same:
        shapes = [A.shape[:-1], O.shape[:-2], D.shape[:-2]] + ([B_.shape[:-1]] if B_ is not None else [])
        try:
            lead = np.broadcast_shapes(*shapes)
        except ValueError:
            raise InputError(f"leading (frame) dimensions do not broadcast: {shapes}", field="end_a") from None
        A = np.broadcast_to(A, lead + (3,))
        O = np.broadcast_to(O, lead + (n, 3))
        D = np.broadcast_to(D, lead + (n, 3))
        if B_ is not None:
            B_ = np.broadcast_to(B_, lead + (3,))
        A, O, D = (_as_f64(k, v) for k, v in (("end_a", A), ("origins", O), ("directions", D)))
        if B_ is not None:
            B_ = _as_f64("end_b", B_)
    return A, B_, O, D, m, rng


# ----------------------------------------------------------------------------- kernels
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


@njit(cache=True)
def _grid_root_level(k_plus, k_minus, w_dot_d, perp2, mi, Ls):
    """Level 1 (parent = the fixed end P_A) over the grid; NaN marks an absent joint."""
    for g in range(Ls.shape[0]):
        r = Ls[g] * mi
        disc = r * r - perp2
        root = math.sqrt(max(disc, 0.0))
        kp = -w_dot_d + root
        km = -w_dot_d - root
        k_plus[g] = kp if (disc >= 0.0) & (kp > 0.0) else _NAN
        k_minus[g] = km if (disc >= 0.0) & (km > 0.0) else _NAN


@njit(cache=True)
def _grid_level(k_parent, k_plus, k_minus, a, c, uu, uv, vv, mi, Ls):
    """One parent node over the grid, written in the parent's k only (no aliasing, SIMD-able).

    With the parent at O_{i-1} + k d_{i-1}: w = dO - k d_{i-1} (dO = O_i - O_{i-1}), so
    d_i . w = a - k c and |w x d_i|^2 = uu - 2 k uv + k^2 vv (U = dO x d_i, V = d_{i-1} x d_i).
    NaN parents give NaN children.
    """
    for g in range(Ls.shape[0]):
        k = k_parent[g]
        dw = a - k * c
        perp2 = uu + k * (k * vv - 2.0 * uv)
        r = Ls[g] * mi
        disc = r * r - perp2
        root = math.sqrt(max(disc, 0.0))
        kp = -dw + root
        km = -dw - root
        k_plus[g] = kp if (disc >= 0.0) & (kp > 0.0) else _NAN
        k_minus[g] = km if (disc >= 0.0) & (km > 0.0) else _NAN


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


# ----------------------------------------------------------------------------- public API
def solve_chain(end_a, end_b, origins, directions, bone_m, L_range, *, grid: int = DEFAULT_GRID,
                max_roots: int = 4, root_tol: float = DEFAULT_ROOT_TOL_M, allow_nan: bool = False,
                parallel: bool | None = None) -> ChainRoots:
    """All roots in L of every sign branch of an end-determined chain.

    Parameters
    ----------
    end_a, end_b : (..., 3) float, world metres: the fixed ends P_A and P_B.
    origins : (..., n, 3) float, world metres: origin of each inner joint's ray (its camera
        centre). Rays of one chain may come from different cameras.
    directions : (..., n, 3) float, unit ray directions, world frame.
    bone_m : (n + 1,) float, metres: bone lengths at L = 1, ``P_A P_1, ..., P_n P_B``.
    L_range : (L_min, L_max), ``0 < L_min < L_max``: the searched scale (height / 180 cm).
    grid : int >= 2, grid points bracketing roots (each root is then refined to machine
        precision; the grid only has to separate roots).
    max_roots : int >= 1, roots stored per branch (R).
    root_tol : metres; a local minimum of |f| at most this far from 0 counts as a double root.
    allow_nan : accept NaN inputs; frames with any NaN get no roots (else InputError).
    parallel : run frames on all cores (default: when there are >= 64 frames).

    Returns
    -------
    ChainRoots with leading dims ``...``; see its docstring.

    Raises
    ------
    InputError : bad shapes, NaN, non-unit or zero rays, non-positive proportions, empty or
        inverted L range, bad grid/max_roots.
    """
    A, Bp, O, D, m, rng = validate_chain_inputs(end_a, end_b, origins, directions, bone_m, L_range,
                                                allow_nan=allow_nan)
    if isinstance(grid, bool) or not isinstance(grid, (int, np.integer)) or grid < 2:
        raise InputError(f"grid must be an integer >= 2, got {grid!r}", field="grid")
    if isinstance(max_roots, bool) or not isinstance(max_roots, (int, np.integer)) or max_roots < 1:
        raise InputError(f"max_roots must be an integer >= 1, got {max_roots!r}", field="max_roots")
    if not (isinstance(root_tol, (int, float)) and math.isfinite(root_tol) and root_tol >= 0):
        raise InputError(f"root_tol must be a finite number >= 0, got {root_tol!r}", field="root_tol")
    lead = A.shape[:-1]
    n = D.shape[-2]
    nb = 1 << n
    F = int(np.prod(lead)) if lead else 1
    R = int(max_roots)
    A2 = A.reshape(F, 3)
    B2 = Bp.reshape(F, 3)
    O2 = O.reshape(F, n, 3)
    D2 = D.reshape(F, n, 3)
    outL = np.full((F, nb, R), np.nan)
    outJ = np.full((F, nb, R, n, 3), np.nan)
    outR = np.full((F, nb, R), np.nan)
    outN = np.zeros((F, nb), dtype=np.int64)
    bestL = np.full((F, nb), np.nan)
    bestR = np.full((F, nb), np.inf)
    if parallel is None:
        parallel = F >= _PARALLEL_MIN_FRAMES
    if parallel:
        nchunks = min(F, 8 * numba.get_num_threads())
        _solve_parallel(A2, B2, O2, D2, m, rng[0], rng[1], int(grid), float(root_tol), nchunks,
                        outL, outJ, outR, outN, bestL, bestR)
    else:
        _solve_serial(A2, B2, O2, D2, m, rng[0], rng[1], int(grid), float(root_tol),
                      outL, outJ, outR, outN, bestL, bestR)
    return ChainRoots(
        branches=branch_labels(n),
        L=outL.reshape(lead + (nb, R)),
        joints=outJ.reshape(lead + (nb, R, n, 3)),
        residual=outR.reshape(lead + (nb, R)),
        n_roots=outN.reshape(lead + (nb,)),
        best_L=bestL.reshape(lead + (nb,)),
        best_residual=bestR.reshape(lead + (nb,)),
    )


def _signs_array(signs, n: int) -> np.ndarray:
    if isinstance(signs, str):
        if len(signs) != n or any(c not in "+-" for c in signs):
            raise InputError(f"signs must be {n} characters of '+'/'-', got {signs!r}", field="signs")
        return np.array([1.0 if c == "+" else -1.0 for c in signs])
    s = np.asarray(signs, dtype=np.float64)
    if s.shape != (n,) or not np.all(np.abs(s) == 1.0):
        raise InputError(f"signs must be ({n},) of +1/-1, got {s.tolist()}", field="signs")
    return s


def _chain_forward(A, O, D, m, L, s):
    """numpy: joints (..., n, 3) for scale L (...) and signs s (n,); NaN where the branch is absent."""
    n = D.shape[-2]
    P = A
    out = []
    alive = np.ones(np.shape(L), dtype=bool)
    for i in range(n):
        w = O[..., i, :] - P
        dw = np.einsum("...j,...j->...", D[..., i, :], w)
        u = w - dw[..., None] * D[..., i, :]
        r = L * m[i]
        disc = r * r - np.einsum("...j,...j->...", u, u)
        k = -dw + s[i] * np.sqrt(np.maximum(disc, 0.0))
        alive = alive & (disc >= 0.0) & (k > 0.0)
        P = O[..., i, :] + k[..., None] * D[..., i, :]
        out.append(P)
    J = np.stack(out, axis=-2)
    return np.where(alive[..., None, None], J, np.nan), alive


def closing_residual(end_a, end_b, origins, directions, bone_m, L, signs) -> np.ndarray:
    """Signed closing residual f(L) = |P_n(L) - P_B| - L m_n of one sign branch (numpy).

    Parameters
    ----------
    end_a, end_b : (..., 3) world metres; origins, directions : (..., n, 3); bone_m : (n + 1,) m.
    L : scalar or array broadcasting against the leading dims ``...``.
    signs : str like ``"+-++"`` or (n,) of +1/-1 (+1 far root).

    Returns
    -------
    (...) float64 metres; NaN where the branch does not exist at L (a square-root argument
    < 0 or some k_i <= 0).
    """
    A, Bp, O, D, m, _ = validate_chain_inputs(end_a, end_b, origins, directions, bone_m, None)
    s = _signs_array(signs, D.shape[-2])
    L = np.asarray(L, dtype=np.float64)
    lead = np.broadcast_shapes(A.shape[:-1], L.shape)
    A = np.broadcast_to(A, lead + (3,))
    Bp = np.broadcast_to(Bp, lead + (3,))
    O = np.broadcast_to(O, lead + O.shape[-2:])
    D = np.broadcast_to(D, lead + D.shape[-2:])
    L = np.broadcast_to(L, lead)
    J, alive = _chain_forward(A, O, D, m, L, s)
    f = np.linalg.norm(J[..., -1, :] - Bp, axis=-1) - L * m[-1]
    return np.where(alive, f, np.nan)


def solve_open_chain(end_a, origins, directions, bone_m, L) -> tuple[np.ndarray, np.ndarray]:
    """Chain with one fixed end and L known (occlusion mode): every branch's joints.

    Parameters
    ----------
    end_a : (..., 3) world metres, the fixed end.
    origins, directions : (..., n, 3) world metres / unit vectors, the inner joints' rays.
    bone_m : (n,) or (n + 1,) metres at L = 1 (a last closing bone, if given, is ignored).
    L : scalar or (...) body scale, > 0.

    Returns
    -------
    joints : (..., B, n, 3) world metres, B = 2**n in ``branch_labels(n)`` order; NaN where the
        branch does not exist.
    valid : (..., B) bool.
    """
    A, _, O, D, m, _ = validate_chain_inputs(end_a, None, origins, directions, bone_m, None, n_bones="open")
    L = np.asarray(L, dtype=np.float64)
    if not np.all(np.isfinite(L)) or np.any(L <= 0):
        raise InputError(f"L must be finite and > 0, got {L.tolist()}", field="L")
    n = D.shape[-2]
    lead = np.broadcast_shapes(A.shape[:-1], L.shape)
    signs = np.array([[1.0 if c == "+" else -1.0 for c in lab] for lab in branch_labels(n)])  # (B, n)
    A = np.broadcast_to(A, lead + (3,))[..., None, :]
    O = np.broadcast_to(O, lead + (n, 3))[..., None, :, :]
    D = np.broadcast_to(D, lead + (n, 3))[..., None, :, :]
    L = np.broadcast_to(L, lead)[..., None]
    P = A
    alive = np.ones(lead + (len(signs),), dtype=bool)
    out = []
    for i in range(n):
        w = O[..., i, :] - P
        dw = np.einsum("...j,...j->...", D[..., i, :], w)
        u = w - dw[..., None] * D[..., i, :]
        r = L * m[i]
        disc = r * r - np.einsum("...j,...j->...", u, u)
        k = -dw + signs[:, i] * np.sqrt(np.maximum(disc, 0.0))
        alive = alive & (disc >= 0.0) & (k > 0.0)
        P = O[..., i, :] + k[..., None] * D[..., i, :]
        out.append(P)
    J = np.stack(out, axis=-2)
    J = np.where(alive[..., None, None], J, np.nan)
    return J, alive
