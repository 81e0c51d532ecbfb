"""One least-squares fit of a whole track (issue 12, part 3): every measurement at its own uncertainty.

Started from the chosen path, the fit moves every estimated joint of every frame at once to
minimise, each residual whitened by its own 1-sigma (so the sum of squares is a negative
log-likelihood):

- reprojection in every given view that sees a joint: ``(project_v(P_tj) - uv_vtj) / sigma_vj``,
  with a pixel sigma per view and joint (:func:`pixel_scale` measures it on the data);
- bone lengths: ``(|P_a - P_b| - l_ab) / bone_std_m`` (``L * m``, the shoulder width as one bone
  when N is the shoulders' midpoint);
- depth measurements (the wrists from stereo or hand detection, N from the eyes) along one
  camera's axis: ``(depth_cam(P_tj) - z_tj) / std_tj``. Across the ray they are known through
  the reprojection of the same joint, so a stereo point enters with its real, elongated covariance;
- smoothness: the second difference of each joint over three consecutive fitted frames,
  ``(P_t+1 - 2 P_t + P_t-1) / accel_std_m`` (``accel_std_m`` = acceleration 1-sigma * dt^2);
- a weak anchor to the start, ``(P - P_start) / anchor_std_m`` (1 m by default: it only keeps
  joints that nothing else constrains in place).

Parametrisation: a frame's joints with a finite start are free; when both shoulders are, N is
their midpoint (the paper's model) and not a parameter. scipy ``least_squares`` ("trf", "lsmr",
``x_scale="jac"``) with an analytic sparse Jacobian (projection derivative from
``camera.project_views``) and a robust (soft-l1) loss on each point's 2D reprojection residual
(the other terms are Gaussian: a robust loss there would let the smoothness give way exactly
where a depth error needs it). Long tracks are fitted in
overlapping windows; in each overlap the two fits are blended linearly, so the track is
continuous at the seams. Pure: numpy + scipy; world metres, raw pixels.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.optimize import least_squares

from tracker.choose.banded_lm import band_normal_equations, band_width, levenberg_marquardt
from tracker.errors import InputError
from tracker.geometry.camera import Camera, ViewStack
from tracker.geometry.skeleton import BONES, Joint

log = logging.getLogger(__name__)

N_J = 7
#: options of the lsmr trust-region solver (module-level so benchmarks can try others)
_TR_OPTIONS: dict = {}
_RS, _LS, _N = int(Joint.R_SHOULDER), int(Joint.L_SHOULDER), int(Joint.NECK)
#: chi-square(2) median: a 2D residual's squared norm over 2 sigma^2 has median ln 4 / 2 ... (see pixel_scale)
_CHI2_2_MEDIAN = 2.0 * np.log(2.0)


@dataclass(frozen=True)
class FitSettings:
    """The fit's noise levels and solver settings.

    pixel_std_px : (V, 7) or scalar 1-sigma of a keypoint per view and joint, pixels.
    bone_m : (6,) ``skeleton.BONES`` lengths, metres (``refine.bones6(L * m)``).
    bone_std_m : 1-sigma of a bone length, metres. accel_std_m : 1-sigma of a joint's second
    difference over consecutive frames, metres (acceleration 1-sigma * dt^2). anchor_std_m : the
    start anchor's 1-sigma, metres. loss, f_scale : the reprojection's robust loss, per point
    ("soft_l1" on the 2D residual's norm, or "linear"), and its scale in sigma units; the other
    terms are Gaussian. max_nfev : evaluations per window. window, overlap : frames per window and shared
    by consecutive windows. bone_prior_std_m : None: the bones are ``bone_m``; else the bone
    lengths are parameters too (sequence constants, per window), each with a prior
    ``(l - bone_m) / bone_prior_std_m`` metres. solver : "lm" (Levenberg-Marquardt, each step
    solved exactly by a banded Cholesky of the normal equations, :func:`choose.banded_lm.levenberg_marquardt`)
    or "trf" (scipy ``least_squares``, "trf" with "lsmr" and ``x_scale="jac"``), or "lm-band" (the same
    Levenberg-Marquardt with the normal equations' band assembled directly from the Jacobian's entries,
    no scipy.sparse per iteration: the online sliding window's; fixed bones only); max_nfev is the
    iteration budget of each.
    """

    pixel_std_px: np.ndarray | float
    bone_m: np.ndarray
    bone_std_m: float
    accel_std_m: float
    anchor_std_m: float = 1.0
    loss: str = "soft_l1"
    f_scale: float = 3.0
    max_nfev: int = 30
    window: int = 300
    overlap: int = 40
    bone_prior_std_m: float | None = None
    solver: str = "lm"


def _check(x0, valid, cameras, uv_px, depth_m, depth_std_m, s: FitSettings):
    """Validated float arrays (x0 (T, 7, 3), valid (T,), uv (T, V, 7, 2), depth, depth_std (T, 7),
    sigma (V, 7)); InputError naming the argument otherwise."""
    x0 = np.asarray(x0, dtype=np.float64)
    if x0.ndim != 3 or x0.shape[1:] != (N_J, 3):
        raise InputError(f"sequence fit: x0 must have shape (T, 7, 3), got {x0.shape}")
    T, V = x0.shape[0], len(cameras)
    valid = np.asarray(valid, dtype=bool)
    if valid.shape != (T,):
        raise InputError(f"sequence fit: valid must have shape ({T},), got {valid.shape}")
    uv = np.asarray(uv_px, dtype=np.float64)
    if uv.shape != (T, V, N_J, 2):
        raise InputError(f"sequence fit: uv_px must have shape ({T}, {V}, 7, 2) for {V} cameras, got {uv.shape}")
    z = np.full((T, N_J), np.nan) if depth_m is None else np.asarray(depth_m, dtype=np.float64)
    zs = np.full((T, N_J), np.nan) if depth_std_m is None else np.asarray(depth_std_m, dtype=np.float64)
    for name, a in (("depth_m", z), ("depth_std_m", zs)):
        if a.shape != (T, N_J):
            raise InputError(f"sequence fit: {name} must have shape ({T}, 7), got {a.shape}")
    sig = np.broadcast_to(np.asarray(s.pixel_std_px, dtype=np.float64), (V, N_J)).copy() \
        if np.ndim(s.pixel_std_px) == 0 or np.shape(s.pixel_std_px) == (V, N_J) else None
    if sig is None:
        raise InputError(f"sequence fit: pixel_std_px must be a number or ({V}, 7), got {np.shape(s.pixel_std_px)}")
    for name, v in (("pixel_std_px", np.min(sig)), ("bone_std_m", s.bone_std_m), ("accel_std_m", s.accel_std_m),
                    ("anchor_std_m", s.anchor_std_m)):
        if not (np.isfinite(v) and v > 0):
            raise InputError(f"sequence fit: {name} must be positive and finite, got {v!r}")
    bl = np.asarray(s.bone_m, dtype=np.float64)
    if bl.shape != (6,) or not np.all(np.isfinite(bl)):
        raise InputError(f"sequence fit: bone_m must be 6 finite lengths (skeleton.BONES), got shape {bl.shape}")
    if s.window < 3 or not (0 <= s.overlap < s.window):
        raise InputError(f"sequence fit: window must be >= 3 and overlap in [0, window), got {s.window}, {s.overlap}")
    return x0, valid, uv, z, zs, sig


class _Layout:
    """The parameter layout of one window: joints (n, 7, 3) = reshape(M @ theta).

    placed : (n, 7) joints with an estimate; derived : (n,) frames whose N is the shoulders' midpoint;
    M : sparse (21 n, n_th); cmap, cw : (21 n, 2) M's parameter columns per row (-1: none) and
    weights; theta0 : (n_th,) start.
    """

    def __init__(self, x0: np.ndarray, fit: np.ndarray):
        n = x0.shape[0]
        placed = np.isfinite(x0).all(axis=2) & fit[:, None]
        derived = placed[:, _RS] & placed[:, _LS]
        placed[:, _N] |= derived
        free = placed.copy()
        free[derived, _N] = False
        pid = np.full((n, N_J), -1)
        pid[free] = np.arange(int(free.sum()))
        rows, cols, vals = [], [], []
        tf, jf = np.nonzero(free)
        for k in range(3):
            rows.append(3 * (N_J * tf + jf) + k)
            cols.append(3 * pid[tf, jf] + k)
            vals.append(np.ones(tf.size))
        td = np.flatnonzero(derived)
        for s in (_RS, _LS):
            for k in range(3):
                rows.append(3 * (N_J * td + _N) + k)
                cols.append(3 * pid[td, s] + k)
                vals.append(np.full(td.size, 0.5))
        self.n, self.placed, self.derived, self.pid = n, placed, derived, pid
        self.n_th = 3 * int(free.sum())
        rows, cols, vals = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
        self.M = sparse.csr_matrix((vals, (rows, cols)), shape=(3 * N_J * n, self.n_th))
        self.cmap, self.cw = np.full((3 * N_J * n, 2), -1, dtype=np.int64), np.zeros((3 * N_J * n, 2))
        k = np.ones(rows.size, dtype=np.int64)      # a derived N's row holds both shoulders: slots 0, 1
        k[np.unique(rows, return_index=True)[1]] = 0
        self.cmap[rows, k], self.cw[rows, k] = cols, vals
        self.theta0 = x0[free].ravel() if self.n_th else np.zeros(0)

    def joints(self, theta: np.ndarray) -> np.ndarray:
        return (self.M @ theta).reshape(self.n, N_J, 3)


class _Terms:
    """Fixed index structure of every residual block of one window (built once)."""

    def __init__(self, lay: _Layout, views: list[ViewStack], uv, sig, depth_cam, z, zs, s: FitSettings):
        P = lay.placed
        self.views, self.s = views, s
        # reprojection: per view the (t, j) it sees (N only when it is a parameter of its own)
        own = P.copy()
        own[lay.derived, _N] = False
        self.obs = []
        for v in range(len(views)):
            t, j = np.nonzero(own & np.isfinite(uv[:, v]).all(axis=2))
            self.obs.append((t, j, uv[t, v, j], 1.0 / sig[v, j]))
        # bones: (t, a, b, length); with a derived N the shoulder width is one bone
        bt, ba, bb, bk = [], [], [], []
        for k, (a, b) in enumerate(BONES):
            ok = P[:, a] & P[:, b]
            if _N in (a, b):
                ok &= ~lay.derived
            t = np.flatnonzero(ok)
            bt.append(t), ba.append(np.full(t.size, a)), bb.append(np.full(t.size, b)), bk.append(np.full(t.size, k))
        t = np.flatnonzero(lay.derived)
        bt.append(t), ba.append(np.full(t.size, _RS)), bb.append(np.full(t.size, _LS)), bk.append(np.full(t.size, 6))
        self.bone = tuple(np.concatenate(x) for x in (bt, ba, bb, bk))
        #: (7,) metres: the ``skeleton.BONES`` lengths, then the shoulder width (a derived N)
        self.bone0 = np.append(s.bone_m, s.bone_m[2] + s.bone_m[3])
        # depths along depth_cam's axis
        ok = P & np.isfinite(z) & np.isfinite(zs) & (zs > 0)
        dt, dj = np.nonzero(ok)
        self.depth = (dt, dj, z[dt, dj], 1.0 / zs[dt, dj])
        self.depth_R2 = None if depth_cam is None else (depth_cam.R[2], float(depth_cam.t[2]))
        if depth_cam is None:
            self.depth = (dt[:0], dj[:0], z[dt, dj][:0], zs[dt, dj][:0])
        # smoothness: (t, j) with t - 1, t, t + 1 placed
        sm = np.zeros_like(P)
        sm[1:-1] = P[:-2] & P[1:-1] & P[2:]
        self.smooth = np.nonzero(sm)
        self._index(lay)

    def _index(self, lay: _Layout) -> None:
        """Row and column indices of the Jacobian w.r.t. the joints (21 n columns)."""
        rows, cols, r0 = [], [], 0

        def col(t, j, k):
            return 3 * (N_J * t + j) + k

        for t, j, _, _ in self.obs:                       # 2 rows x 3 columns per observation
            n = t.size
            rr = r0 + 2 * np.arange(n)[:, None, None] + np.arange(2)[None, :, None]
            cc = col(t[:, None, None], j[:, None, None], np.arange(3)[None, None, :])
            rows.append(np.broadcast_to(rr, (n, 2, 3)).ravel()), cols.append(np.broadcast_to(cc, (n, 2, 3)).ravel())
            r0 += 2 * n
        t, a, b, _ = self.bone                            # 1 row x (3 + 3) columns per bone
        n = t.size
        rr = np.repeat(r0 + np.arange(n), 6)
        cc = np.concatenate([col(t[:, None], a[:, None], np.arange(3)), col(t[:, None], b[:, None], np.arange(3))], 1)
        rows.append(rr), cols.append(cc.ravel())
        self.bone_rows = r0 + np.arange(n)
        r0 += n
        t, j, _, _ = self.depth                           # 1 row x 3 columns per depth
        n = t.size
        rows.append(np.repeat(r0 + np.arange(n), 3)), cols.append(col(t[:, None], j[:, None], np.arange(3)).ravel())
        r0 += n
        t, j = self.smooth                                # 3 rows x 3 frames per smoothness term
        n = t.size
        rr = r0 + 3 * np.arange(n)[:, None, None] + np.arange(3)[None, :, None]          # (n, 3 coords, 3 frames)
        cc = col(t[:, None, None] + np.array([-1, 0, 1])[None, None, :], j[:, None, None],
                 np.arange(3)[None, :, None])
        rows.append(np.broadcast_to(rr, (n, 3, 3)).ravel()), cols.append(cc.ravel())
        r0 += 3 * n
        self.rows, self.cols, self.n_res = np.concatenate(rows), np.concatenate(cols), r0
        self.n_x = 3 * N_J * lay.n

    def evaluate(self, P: np.ndarray, jacobian: bool, lengths: np.ndarray | None = None):
        """Residuals (n_res,) and, with ``jacobian``, the data of the joint Jacobian at (rows, cols).
        lengths : (7,) bone lengths, metres (None: ``bone0``)."""
        lengths = self.bone0 if lengths is None else lengths
        res, dat = [], []
        for (t, j, uv, inv), vs in zip(self.obs, self.views):
            proj, _, J = vs.project(P[t, j], jacobian=jacobian)
            r = (proj[:, 0] - uv) * inv[:, None]                      # (n, 2) sigma units
            Jr = J[:, 0] * inv[:, None, None] if jacobian else None    # (n, 2, 3) per metre
            r, Jr = _robust(r, Jr, self.s.f_scale) if self.s.loss == "soft_l1" else (r, Jr)
            res.append(r.ravel())
            if jacobian:
                dat.append(Jr.ravel())
        t, a, b, kind = self.bone
        d = P[t, a] - P[t, b]
        nd = np.linalg.norm(d, axis=1)
        inv_b = 1.0 / self.s.bone_std_m
        res.append((nd - lengths[kind]) * inv_b)
        if jacobian:
            u = d / np.maximum(nd, 1e-12)[:, None] * inv_b
            dat.append(np.concatenate([u, -u], axis=1).ravel())
        t, j, z, inv = self.depth
        if t.size:
            r2, t2 = self.depth_R2
            res.append((P[t, j] @ r2 + t2 - z) * inv)
            if jacobian:
                dat.append((r2[None] * inv[:, None]).ravel())
        t, j = self.smooth
        inv_a = 1.0 / self.s.accel_std_m
        res.append(((P[t + 1, j] - 2 * P[t, j] + P[t - 1, j]) * inv_a).ravel())
        if jacobian:
            dat.append(np.broadcast_to(np.array([1.0, -2.0, 1.0]) * inv_a, (t.size, 3, 3)).ravel())
        return np.concatenate(res), (np.concatenate(dat) if jacobian else None)


def _robust(r: np.ndarray, J: np.ndarray | None, c: float):
    """A 2D residual r (n, 2) (sigma units) rescaled so that its squared norm is the soft-l1 cost
    ``2 c^2 (sqrt(1 + |r|^2 / c^2) - 1)`` of the point, with its Jacobian (n, 2, 3) (None: not
    computed). The scale ``w = sqrt(2 / (1 + s))``, ``s = sqrt(1 + |r|^2 / c^2)``, is 1 at r = 0."""
    n2 = np.sum(r * r, axis=1)
    s = np.sqrt(1.0 + n2 / c**2)
    w = np.sqrt(2.0 / (1.0 + s))
    out = r * w[:, None]
    if J is None:
        return out, None
    k = -(1.0 / np.sqrt(2.0)) * (1.0 + s) ** -1.5 / (c**2 * s)          # (dw/dn) / n
    rJ = np.einsum("ni,nij->nj", r, J)
    return out, w[:, None, None] * J + k[:, None, None] * r[:, :, None] * rJ[:, None, :]


def _fit_window(x0: np.ndarray, fit: np.ndarray, views, uv, sig, depth_cam, z, zs, s: FitSettings) -> np.ndarray:
    """(n, 7, 3) the fitted joints of one window (NaN where not placed); x0 the start."""
    lay = _Layout(x0, fit)
    out = np.full(x0.shape, np.nan)
    if lay.n_th == 0:
        return out
    terms = _Terms(lay, views, uv, sig, depth_cam, z, zs, s)
    n_th, free_bones = lay.n_th, s.bone_prior_std_m is not None
    inv_anchor = 1.0 / s.anchor_std_m
    anchor = sparse.identity(n_th, format="csr") * inv_anchor
    if free_bones:
        inv_lp = 1.0 / s.bone_prior_std_m
        kind = terms.bone[3]
        Jl = sparse.csr_matrix((np.full(kind.size, -1.0 / s.bone_std_m), (terms.bone_rows, kind)),
                               shape=(terms.n_res, 7))
        lower = sparse.hstack([sparse.hstack([anchor, sparse.csr_matrix((n_th, 7))]),
                               ], format="csr")
        prior = sparse.hstack([sparse.csr_matrix((7, n_th)), sparse.identity(7) * inv_lp], format="csr")
        lower = sparse.vstack([lower, prior], format="csr")

    def split(x):
        return x[:n_th], (x[n_th:] if free_bones else None)

    def fun(x):
        theta, lengths = split(x)
        r, _ = terms.evaluate(lay.joints(theta), False, lengths)
        out = [r, (theta - lay.theta0) * inv_anchor]
        if free_bones:
            out.append((lengths - terms.bone0) * inv_lp)
        return np.concatenate(out)

    def jac(x):
        theta, lengths = split(x)
        _, data = terms.evaluate(lay.joints(theta), True, lengths)
        Jx = sparse.csr_matrix((data, (terms.rows, terms.cols)), shape=(terms.n_res, terms.n_x)) @ lay.M
        if not free_bones:
            return sparse.vstack([Jx, anchor], format="csr")
        return sparse.vstack([sparse.hstack([Jx, Jl]), lower], format="csr")

    x0w = np.concatenate([lay.theta0, terms.bone0]) if free_bones else lay.theta0
    if s.solver == "lm-band" and not free_bones:
        u = band_width(terms.rows, terms.cols, lay.cmap)
        n_res = terms.n_res

        def normal(theta, r):
            _, data = terms.evaluate(lay.joints(theta), True)
            W, g = band_normal_equations(terms.rows, terms.cols, data, r, lay.cmap, lay.cw, n_th, u)
            W[:, 0] += inv_anchor ** 2
            return W, g + r[n_res:] * inv_anchor

        x = levenberg_marquardt(fun, None, x0w, s.max_nfev, normal=normal)
    elif s.solver in ("lm", "lm-band"):
        x = levenberg_marquardt(fun, jac, x0w, s.max_nfev)
    else:
        x = least_squares(fun, x0w, jac=jac, method="trf", tr_solver="lsmr", x_scale="jac", max_nfev=s.max_nfev,
                          tr_options=_TR_OPTIONS).x
    P = lay.joints(split(x)[0])
    out[lay.placed] = P[lay.placed]
    return out


def window_bounds(T: int, window: int, overlap: int) -> list[tuple[int, int]]:
    """[start, end) frame ranges of the windows covering T frames, consecutive ones sharing ``overlap``."""
    if T <= window:
        return [(0, T)]
    step = window - overlap
    starts = list(range(0, T - window, step)) + [T - window]
    return [(a, a + window) for a in starts]


def fit_sequence(x0: np.ndarray, valid: np.ndarray, cameras: Sequence[Camera], uv_px: np.ndarray,
                 settings: FitSettings, depth_camera: Camera | None = None, depth_m: np.ndarray | None = None,
                 depth_std_m: np.ndarray | None = None) -> np.ndarray:
    """Least-squares fit of a whole track.

    Parameters
    ----------
    x0 : (T, 7, 3) world metres, the start (the chosen path); NaN joints are not estimated.
    valid : (T,) bool, the frames to fit (others come back NaN).
    cameras : V cameras; uv_px : (T, V, 7, 2) raw pixels per frame, view and joint, NaN = unseen.
    settings : :class:`FitSettings` (noise levels, loss, windows).
    depth_camera : the camera whose axis the depth measurements run along (None: no depth terms).
    depth_m, depth_std_m : (T, 7) camera-z depth of a joint and its 1-sigma, metres (NaN = none).

    Returns
    -------
    (T, 7, 3) fitted joints, world metres; N the shoulders' midpoint where both are estimated;
    NaN where not fitted.

    Raises
    ------
    InputError : bad shapes or non-positive sigmas (one line naming the argument).
    """
    x0, valid, uv, z, zs, sig = _check(x0, valid, cameras, uv_px, depth_m, depth_std_m, settings)
    T = x0.shape[0]
    views = [ViewStack([c]) for c in cameras]
    out = np.full((T, N_J, 3), np.nan)
    prev_end = 0
    for a, b in window_bounds(T, settings.window, settings.overlap):
        w = _fit_window(x0[a:b], valid[a:b], views, uv[a:b], sig, depth_camera, z[a:b], zs[a:b], settings)
        ov = max(0, prev_end - a)      # frames shared with the previous window: blend linearly
        if ov:
            wt = ((np.arange(ov) + 1.0) / (ov + 1.0))[:, None, None]
            old, new = out[a:a + ov], w[:ov]
            both = np.isfinite(old) & np.isfinite(new)
            out[a:a + ov] = np.where(both, (1 - wt) * old + wt * new, np.where(np.isfinite(new), new, old))
        out[a + ov:b] = w[ov:]
        prev_end = b
    return out


def pixel_scale(joints: np.ndarray, cameras: Sequence[Camera], uv_px: np.ndarray, *, floor_px: float = 0.5,
                ceil_px: float = 100.0, min_count: int = 10, default_px: float = 2.0,
                dof_views: bool = True) -> np.ndarray:
    """(V, 7) robust 1-sigma per axis of the keypoints' reprojection residuals, pixels.

    joints : (T, 7, 3) world metres (a fitted track); uv_px : (T, V, 7, 2) raw pixels. Per view
    and joint, ``sqrt(median |r|^2 / (2 ln 2))`` (the median of a 2D Gaussian residual's squared norm is
    ``2 ln 2 sigma^2``), over the frames where both are finite; with ``dof_views`` multiplied by
    ``sqrt(2 n / (2 n - 3))`` for a joint seen by n views (a joint fitted to its own n views keeps
    only 2 n - 3 of their 2 n degrees of freedom in its residuals). Clipped to [floor_px, ceil_px];
    ``default_px`` where fewer than ``min_count`` residuals exist.
    """
    P = np.asarray(joints, dtype=np.float64)
    uv = np.asarray(uv_px, dtype=np.float64)
    V = len(cameras)
    out = np.full((V, N_J), float(default_px))
    proj, _, _ = ViewStack(cameras).project(P.reshape(-1, 3))
    proj = proj.reshape(P.shape[0], N_J, V, 2).transpose(0, 2, 1, 3)       # (T, V, 7, 2)
    r2 = np.sum((proj - uv) ** 2, axis=-1)                                  # (T, V, 7)
    n_seen = np.isfinite(uv).all(axis=-1).sum(axis=1)                       # (T, 7)
    for v in range(V):
        for j in range(N_J):
            ok = np.isfinite(r2[:, v, j])
            if ok.sum() < min_count:
                continue
            s = np.sqrt(np.median(r2[ok, v, j]) / _CHI2_2_MEDIAN)
            if dof_views:
                n = max(float(np.median(n_seen[ok, j])), 2.0)
                s *= np.sqrt(2 * n / (2 * n - 3))
            out[v, j] = s
    return np.clip(out, floor_px, ceil_px)


def depth_scale(joints: np.ndarray, camera: Camera, depth_m: np.ndarray, depth_std_m: np.ndarray, *,
                bounds: tuple[float, float] = (0.05, 10.0), min_count: int = 10) -> np.ndarray:
    """(7,) per joint, how far a (fitted) track's depths sit from their measurements, in units of
    the measurements' own 1-sigma: ``1.4826 * median |depth_cam(P_tj) - z_tj| / std_tj`` over the
    frames with both, clipped to ``bounds``; 1 where fewer than ``min_count`` exist.

    joints : (T, 7, 3) world metres; depth_m, depth_std_m : (T, 7) metres (NaN = none). A
    depth model that states 17 cm where the depths scatter by 2 cm gives about 0.12: multiply
    depth_std_m by it to weight the measurement by its real spread.
    """
    P = np.asarray(joints, dtype=np.float64)
    z = camera.depth(P.reshape(-1, 3)).reshape(P.shape[:2])
    u = np.abs(z - depth_m) / depth_std_m
    out = np.ones(N_J)
    for j in range(N_J):
        ok = np.isfinite(u[:, j])
        if ok.sum() >= min_count:
            out[j] = np.clip(1.4826 * np.median(u[ok, j]), *bounds)
    return out


#: one window's fit and the input check, shared with the online tracker's sliding-window fit
#: (``choose.online_fit``), so a change to the terms reaches both
fit_window = _fit_window
check_inputs = _check
