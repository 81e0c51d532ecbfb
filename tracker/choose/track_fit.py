"""The track's least squares: one problem builder and one banded solver.

Every least-squares estimate of the track is :func:`fit_window` on some frames: the per-frame
refinement (``choose.refine``), the sequence fit (``choose.sequence_fit``) and the online sliding
window (``sequence_fit.OnlineFit``). Parameters: every placed joint of every fitted frame, world metres
(N the shoulders' midpoint where both are placed, not a parameter). Residuals, each in units of its
own 1-sigma (so the sum of squares is a negative log-likelihood):

- reprojection in every view that sees a joint: ``(project_v(P_tj) - uv_vtj) / sigma_vj``, raw
  pixels, a 1-sigma per view and joint (a derived N's own keypoint only with ``neck_seen``);
- bones: ``(|P_a - P_b| - l_ab) / bone_std_m`` (the shoulder width as one bone where N is derived);
- depths along one camera's axis: ``(depth_cam(P_tj) - z_tj) / std_tj``;
- one time term in one of two forms: the second differences ``(P_t+1 - 2 P_t + P_t-1) /
  accel_std_m`` (the sequence fit), or a prior towards a given track with its covariance per joint,
  ``C_j^(-1/2) (P_tj - mu_tj)`` (the per-frame refinement);
- the weak anchor ``(theta - theta_start) / anchor_std_m`` (optional).

The robust loss (soft-l1 at ``f_scale`` sigma) rescales the residuals so that their squared norm
is the robust cost ``2 c^2 (sqrt(1 + |r|^2 / c^2) - 1)``: per 2D reprojection point with the other
terms Gaussian (``loss="soft_l1"``), or on every scalar residual (``"soft_l1_each"``, scipy's
``least_squares`` soft-l1 loss). The solver is Levenberg-Marquardt, each damped Gauss-Newton step
solved exactly by a banded Cholesky of the normal equations, assembled from the Jacobian's entries
(``choose.banded_lm``, numba); their Gauss-Newton model is the rescaled residuals' Jacobian, except
for "soft_l1_each", where it is scipy's, the loss's own curvature (:func:`_soft_l1_model`). Without
second differences the frames are independent problems, each with its own damping and stop. Pure:
numpy, numba; world metres, raw pixels.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import sparse

from tracker.choose.banded_lm import band_normal_equations, band_solve, band_width
from tracker.errors import InputError
from tracker.geometry.camera import Camera, ViewStack
from tracker.geometry.skeleton import BONES, Joint

N_J = 7
_RS, _LS, _N = int(Joint.R_SHOULDER), int(Joint.L_SHOULDER), int(Joint.NECK)
#: the robust losses: none, soft-l1 per 2D reprojection point (the rest Gaussian), soft-l1 on every residual
LOSSES = ("linear", "soft_l1", "soft_l1_each")


@dataclass(frozen=True)
class FitSettings:
    """The fit's noise levels and solver settings.

    pixel_std_px : (V, 7) or scalar 1-sigma of a keypoint per view and joint, pixels.
    bone_m : (6,) ``skeleton.BONES`` lengths, metres (``refine.bones6(L * m)``). bone_std_m : 1-sigma
    of a bone length, metres. accel_std_m : 1-sigma of a joint's second difference over consecutive
    frames, metres (acceleration 1-sigma * dt^2); None: no second differences (the frames are then
    independent problems). anchor_std_m : the start anchor's 1-sigma, metres (None: no anchor).
    loss, f_scale : one of :data:`LOSSES` and its scale in sigma units. neck_seen : a derived N's
    own keypoint is reprojected too. max_nfev, rtol, xtol : Levenberg-Marquardt iterations
    (Jacobians) per window; a problem stops when its cost falls by at most ``rtol`` relatively or
    its step is below ``xtol`` metres in every coordinate. window, overlap : frames per window and
    shared by consecutive windows (the sequence fit's).
    """

    pixel_std_px: np.ndarray | float
    bone_m: np.ndarray
    bone_std_m: float
    accel_std_m: float | None = None
    anchor_std_m: float | None = 1.0
    loss: str = "soft_l1"
    f_scale: float = 3.0
    neck_seen: bool = False
    max_nfev: int = 30
    rtol: float = 1e-6
    xtol: float = 0.0
    window: int = 300
    overlap: int = 40


def _shapes(x0, valid, cameras, uv_px, depth_m, depth_std_m, what: str):
    """x0 (T, 7, 3), valid (T,), uv (T, V, 7, 2), depth and depth_std (T, 7) as float arrays."""
    x0 = np.asarray(x0, dtype=np.float64)
    if x0.ndim != 3 or x0.shape[1:] != (N_J, 3):
        raise InputError(f"{what}: x0 must have shape (T, 7, 3), got {x0.shape}")
    T, V = x0.shape[0], len(cameras)
    valid = np.asarray(valid, dtype=bool)
    if valid.shape != (T,):
        raise InputError(f"{what}: valid must have shape ({T},), got {valid.shape}")
    uv = np.asarray(uv_px, dtype=np.float64)
    if uv.shape != (T, V, N_J, 2):
        raise InputError(f"{what}: uv_px must have shape ({T}, {V}, 7, 2) for {V} cameras, got {uv.shape}")
    z = np.full((T, N_J), np.nan) if depth_m is None else np.asarray(depth_m, dtype=np.float64)
    zs = np.full((T, N_J), np.nan) if depth_std_m is None else np.asarray(depth_std_m, dtype=np.float64)
    for name, a in (("depth_m", z), ("depth_std_m", zs)):
        if a.shape != (T, N_J):
            raise InputError(f"{what}: {name} must have shape ({T}, 7), got {a.shape}")
    return x0, valid, uv, z, zs


def _sigma(s: FitSettings, V: int, what: str) -> np.ndarray:
    """(V, 7) pixel sigma of the settings; InputError on a bad setting (one line naming it)."""
    ok_shape = np.ndim(s.pixel_std_px) == 0 or np.shape(s.pixel_std_px) == (V, N_J)
    if not ok_shape:
        raise InputError(f"{what}: pixel_std_px must be a number or ({V}, 7), got {np.shape(s.pixel_std_px)}")
    sig = np.broadcast_to(np.asarray(s.pixel_std_px, dtype=np.float64), (V, N_J)).copy()
    for name, v in (("pixel_std_px", np.min(sig)), ("bone_std_m", s.bone_std_m), ("accel_std_m", s.accel_std_m),
                    ("anchor_std_m", s.anchor_std_m), ("f_scale", s.f_scale)):
        if name in ("accel_std_m", "anchor_std_m") and v is None:
            continue
        if not (np.isfinite(v) and v > 0):
            raise InputError(f"{what}: {name} must be positive and finite, got {v!r}")
    bl = np.asarray(s.bone_m, dtype=np.float64)
    if bl.shape != (6,) or not np.all(np.isfinite(bl)):
        raise InputError(f"{what}: bone_m must be 6 finite lengths (skeleton.BONES), got shape {bl.shape}")
    if s.loss not in LOSSES:
        raise InputError(f"{what}: loss must be one of {', '.join(LOSSES)}, got {s.loss!r}")
    if s.window < 3 or not (0 <= s.overlap < s.window):
        raise InputError(f"{what}: window must be >= 3 and overlap in [0, window), got {s.window}, {s.overlap}")
    return sig


def _prior(prior_mean, prior_cov, T: int, what: str):
    """(mean (T, 7, 3) world metres, whitening (7, 3, 3) 1/metres: the inverse Cholesky factor of each
    joint's covariance ``prior_cov`` (7, 3, 3) m^2), or None without a prior mean."""
    if prior_mean is None:
        return None
    pm = np.asarray(prior_mean, dtype=np.float64)
    if pm.shape != (T, N_J, 3):
        raise InputError(f"{what}: prior_mean must have shape ({T}, 7, 3), got {pm.shape}")
    if prior_cov is None:
        raise InputError(f"{what}: prior_cov is required with prior_mean")
    cov = np.asarray(prior_cov, dtype=np.float64)
    if cov.shape != (N_J, 3, 3):
        raise InputError(f"{what}: prior_cov must have shape (7, 3, 3) (m^2 per joint), got {cov.shape}")
    try:
        return pm, np.linalg.inv(np.linalg.cholesky(cov))   # r = W (P - mu): r^T r = (P - mu)^T C^-1 (P - mu)
    except np.linalg.LinAlgError:
        raise InputError(f"{what}: prior_cov is not positive definite") from None


def check_inputs(x0, valid, cameras: Sequence[Camera], uv_px, depth_m, depth_std_m, s: FitSettings,
                 prior_mean=None, prior_cov=None, what: str = "fit"):
    """Validated inputs of :func:`fit_window`: x0 (T, 7, 3), valid (T,), uv (T, V, 7, 2), depth and
    depth_std (T, 7), sigma (V, 7) and the prior (mean (T, 7, 3), whitening (7, 3, 3)) or None.
    InputError naming the argument (prefixed by ``what``) otherwise."""
    x0, valid, uv, z, zs = _shapes(x0, valid, cameras, uv_px, depth_m, depth_std_m, what)
    sig = _sigma(s, len(cameras), what)
    return x0, valid, uv, z, zs, sig, _prior(prior_mean, prior_cov, x0.shape[0], what)


class Layout:
    """The parameter layout of one window: joints (n, 7, 3) = reshape(M @ theta).

    placed : (n, 7) joints with an estimate; derived : (n,) frames whose N is the shoulders' midpoint;
    free : (n, 7) the joints that are parameters; M : sparse (21 n, n_th); cmap, cw : (21 n, 2) M's
    parameter columns per row (-1: none) and weights; theta0 : (n_th,) start, world metres;
    pframe : (n_th,) the frame of each parameter.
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
        self.n, self.placed, self.derived, self.free, self.pid = n, placed, derived, free, pid
        self.n_th = 3 * int(free.sum())
        self.pframe = np.repeat(tf, 3)
        rows, cols, vals = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
        self.M = sparse.csr_matrix((vals, (rows, cols)), shape=(3 * N_J * n, self.n_th))
        self.cmap, self.cw = np.full((3 * N_J * n, 2), -1, dtype=np.int64), np.zeros((3 * N_J * n, 2))
        k = np.ones(rows.size, dtype=np.int64)      # a derived N's row holds both shoulders: slots 0, 1
        k[np.unique(rows, return_index=True)[1]] = 0
        self.cmap[rows, k], self.cw[rows, k] = cols, vals
        self.theta0 = x0[free].ravel() if self.n_th else np.zeros(0)

    def joints(self, theta: np.ndarray) -> np.ndarray:
        return (self.M @ theta).reshape(self.n, N_J, 3)


def _bone_slots(lay: Layout) -> tuple:
    """(t, a, b, kind) of every bone term: kind indexes ``skeleton.BONES``, 6 the shoulder width
    (frames whose N is derived, where the two half shoulder bones are not terms)."""
    P = lay.placed
    bt, ba, bb, bk = [], [], [], []
    for k, (a, b) in enumerate(BONES):
        ok = P[:, a] & P[:, b]
        if _N in (a, b):
            ok &= ~lay.derived
        t = np.flatnonzero(ok)
        bt.append(t), ba.append(np.full(t.size, a)), bb.append(np.full(t.size, b)), bk.append(np.full(t.size, k))
    t = np.flatnonzero(lay.derived)
    bt.append(t), ba.append(np.full(t.size, _RS)), bb.append(np.full(t.size, _LS)), bk.append(np.full(t.size, 6))
    return tuple(np.concatenate(x) for x in (bt, ba, bb, bk))


def _robust(r: np.ndarray, J: np.ndarray | None, c: float):
    """Residual groups r (n, k) (sigma units) rescaled so that each group's squared norm is its
    soft-l1 cost ``2 c^2 (sqrt(1 + |r|^2 / c^2) - 1)``, with the Jacobian (n, k, m) (None: not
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


def _soft_l1_model(r: np.ndarray, J: np.ndarray, c: float):
    """scipy's Gauss-Newton model of the soft-l1 cost of every scalar residual r (n, k) (sigma
    units), Jacobian J (n, k, m): ``(r', J')`` with ``J'^T J' = J^T diag(rho'') J`` and ``J'^T r' =
    J^T rho'`` (rho the cost of :func:`_robust` halved: rho' = r / s, rho'' = 1 / s^3 at least 1e-12,
    s = sqrt(1 + r^2 / c^2)): the loss's own curvature. The rescaled residuals' Jacobian overstates it
    for large residuals, so that a step falls short and the minimum is reached only linearly (50
    iterations left frames of tests/test_refine.py's problems 10 um short; this model: 25 at most)."""
    s = np.sqrt(1.0 + (r / c) ** 2)
    sq = np.sqrt(np.maximum(1.0 / (s * s * s), 1e-12))
    return r / s / sq, J * sq[..., None]


class Terms:
    """Fixed index structure of every residual block of one window (built once).

    obs : per view (t, j, uv (n, 2) px, 1/sigma (n,)); bone : :func:`_bone_slots`; depth : (t, j,
    z, 1/std); smooth : (t, j) centres of second differences; prior : (t, j, mu (n, 3), W (n, 3, 3)).
    rows, cols : the joint Jacobian's entries (21 n columns); row_t : (n_res,) each row's frame.
    """

    def __init__(self, lay: Layout, views: list[ViewStack], uv, sig, depth_cam, z, zs, s: FitSettings, prior):
        P = lay.placed
        self.views, self.s = views, s
        own = P.copy()                      # reprojection: N only where it is a parameter (or neck_seen)
        if not s.neck_seen:
            own[lay.derived, _N] = False
        self.obs = []
        for v in range(len(views)):
            t, j = np.nonzero(own & np.isfinite(uv[:, v]).all(axis=2))
            self.obs.append((t, j, uv[t, v, j], 1.0 / sig[v, j]))
        self.bone = _bone_slots(lay)
        #: (7,) metres: the ``skeleton.BONES`` lengths, then the shoulder width (a derived N)
        self.bone0 = np.append(s.bone_m, s.bone_m[2] + s.bone_m[3])
        dt, dj = np.nonzero(P & np.isfinite(z) & np.isfinite(zs) & (zs > 0))
        if depth_cam is None:
            dt, dj = dt[:0], dj[:0]
        self.depth = (dt, dj, z[dt, dj], 1.0 / zs[dt, dj])
        self.depth_R2 = None if depth_cam is None else (depth_cam.R[2], float(depth_cam.t[2]))
        sm = np.zeros_like(P)               # second differences: (t, j) with t - 1, t, t + 1 placed
        if s.accel_std_m is not None:
            sm[1:-1] = P[:-2] & P[1:-1] & P[2:]
        self.smooth = np.nonzero(sm)
        self.prior = None                   # the prior's terms: placed joints with a finite mean
        if prior is not None:
            pt, pj = np.nonzero(P & np.isfinite(prior[0]).all(axis=2))
            self.prior = (pt, pj, prior[0][pt, pj], prior[1][pj])
        self._index(lay)

    def _index(self, lay: Layout) -> None:
        """Row and column indices of the Jacobian w.r.t. the joints (21 n columns), each row's frame."""
        rows, cols, rt, r0 = [], [], [], 0

        def col(t, j, k):
            return 3 * (N_J * t + j) + k

        def block(t, cc, per):               # per rows per term, cc (n, per, entries) columns
            nonlocal r0
            n = t.size
            rr = r0 + per * np.arange(n)[:, None, None] + np.arange(per)[None, :, None]
            rows.append(np.broadcast_to(rr, cc.shape).ravel()), cols.append(cc.ravel()), rt.append(np.repeat(t, per))
            r0 += per * n

        for t, j, _, _ in self.obs:                       # 2 rows x 3 columns per observation
            block(t, np.broadcast_to(col(t[:, None, None], j[:, None, None], np.arange(3)), (t.size, 2, 3)), 2)
        t, a, b, _ = self.bone                            # 1 row x (3 + 3) columns per bone
        block(t, np.concatenate([col(t[:, None], a[:, None], np.arange(3)),
                                 col(t[:, None], b[:, None], np.arange(3))], 1)[:, None, :], 1)
        t, j, _, _ = self.depth                           # 1 row x 3 columns per depth
        block(t, col(t[:, None, None], j[:, None, None], np.arange(3)), 1)
        t, j = self.smooth                                # 3 rows (coordinates) x 3 frames per term
        block(t, col(t[:, None, None] + np.array([-1, 0, 1]), j[:, None, None], np.arange(3)[None, :, None]), 3)
        if self.prior is not None:                        # 3 rows (whitened coordinates) x 3 columns
            t, j = self.prior[:2]
            block(t, np.broadcast_to(col(t[:, None, None], j[:, None, None], np.arange(3)), (t.size, 3, 3)), 3)
        self.rows, self.cols, self.row_t, self.n_res = np.concatenate(rows), np.concatenate(cols), np.concatenate(rt), r0
        self.n_x = 3 * N_J * lay.n

    def evaluate(self, P: np.ndarray, jacobian: bool, robust: bool = True, model: bool = False):
        """Residuals (n_res,) and, with ``jacobian``, the data of the joint Jacobian at (rows, cols),
        at the joints P (n, 7, 3) world metres; ``robust=False``: without the robust loss. ``model``
        (with ``jacobian``, "soft_l1_each"): instead the Gauss-Newton model of the normal equations
        (:func:`_soft_l1_model`)."""
        s = self.s
        each = robust and s.loss == "soft_l1_each"
        res, dat = [], []

        def add(r, J):                      # r (n, k), J (n, k, m) or None; "soft_l1_each": per scalar
            if each and model and J is not None:
                r, J = _soft_l1_model(r, J, s.f_scale)
            elif each:
                n, k = r.shape
                rs, Js = _robust(r.reshape(-1, 1), None if J is None else J.reshape(n * k, 1, -1), s.f_scale)
                r, J = rs.reshape(n, k), (None if J is None else Js.reshape(n, k, -1))
            res.append(r.ravel())
            if jacobian:
                dat.append(J.ravel())

        for (t, j, uv, inv), vs in zip(self.obs, self.views):
            proj, _, J = vs.project(P[t, j], jacobian=jacobian)
            r = (proj[:, 0] - uv) * inv[:, None]                      # (n, 2) sigma units
            Jr = J[:, 0] * inv[:, None, None] if jacobian else None    # (n, 2, 3) per metre
            if robust and s.loss == "soft_l1":
                r, Jr = _robust(r, Jr, s.f_scale)
            add(r, Jr)
        t, a, b, kind = self.bone
        d = P[t, a] - P[t, b]
        nd = np.linalg.norm(d, axis=1)
        inv_b = 1.0 / s.bone_std_m
        u = d / np.maximum(nd, 1e-12)[:, None] * inv_b if jacobian else None
        add(((nd - self.bone0[kind]) * inv_b)[:, None], np.concatenate([u, -u], axis=1)[:, None] if jacobian else None)
        self._rest(P, jacobian, add)
        return np.concatenate(res), (np.concatenate(dat) if jacobian else None)

    def _rest(self, P: np.ndarray, jacobian: bool, add) -> None:
        """:meth:`evaluate`'s depth, second-difference and prior blocks, through ``add(r, J)``."""
        t, j, z, inv = self.depth
        if t.size:
            r2, t2 = self.depth_R2
            add(((P[t, j] @ r2 + t2 - z) * inv)[:, None], (r2[None] * inv[:, None])[:, None] if jacobian else None)
        t, j = self.smooth
        if t.size:
            inv_a = 1.0 / self.s.accel_std_m
            J = np.broadcast_to(np.array([1.0, -2.0, 1.0]) * inv_a, (t.size, 3, 3)) if jacobian else None
            add((P[t + 1, j] - 2 * P[t, j] + P[t - 1, j]) * inv_a, J)
        if self.prior is not None and self.prior[0].size:
            t, j, mu, W = self.prior
            add(np.einsum("nij,nj->ni", W, P[t, j] - mu), W if jacobian else None)


class Problem:
    """One window's least squares (the module docstring's terms), built once and read by the solver.

    x0 : (n, 7, 3) world metres, the start (NaN: not estimated; with a prior, a NaN joint takes the
    prior's mean where that is finite); fit : (n,) frames to fit; views : one ``ViewStack`` per view;
    uv : (n, V, 7, 2) raw pixels; sig : (V, 7) pixels; depth_cam, z, zs : the depths' camera and
    (n, 7) metres (None: no depth terms); prior : (mean (n, 7, 3), whitening (7, 3, 3)) or None.
    The components: C independent problems (frames without second differences, else one), pcomp
    (n_th,) and rcomp (rows,) each parameter's and residual's, starts (C + 1,) their parameter
    ranges, solvable (C,) those with at least as many residuals as parameters (others keep the start).
    """

    def __init__(self, x0: np.ndarray, fit: np.ndarray, views: list[ViewStack], uv: np.ndarray, sig: np.ndarray,
                 s: FitSettings, depth_cam: Camera | None = None, z=None, zs=None, prior=None):
        if prior is not None:
            fill = ~np.isfinite(x0).all(axis=2) & np.isfinite(prior[0]).all(axis=2)
            x0 = np.where(fill[..., None], prior[0], x0)
        n = x0.shape[0]
        z = np.full((n, N_J), np.nan) if z is None else z
        zs = np.full((n, N_J), np.nan) if zs is None else zs
        self.s, self.lay = s, Layout(x0, fit)
        self.n_th, self.theta0 = self.lay.n_th, self.lay.theta0
        self.terms = Terms(self.lay, views, uv, sig, depth_cam, z, zs, s, prior)
        self.inv_anchor = None if s.anchor_std_m is None else 1.0 / s.anchor_std_m
        self.u = band_width(self.terms.rows, self.terms.cols, self.lay.cmap)
        of_frame = np.zeros(n, dtype=np.int64)
        if s.accel_std_m is None:                 # nothing couples the frames: each is its own problem
            frames = np.unique(self.lay.pframe)
            of_frame[frames] = np.arange(frames.size)
        self.pcomp = of_frame[self.lay.pframe]
        self.C = int(self.pcomp.max()) + 1 if self.n_th else 0
        self.starts = np.append(np.flatnonzero(np.diff(self.pcomp, prepend=-1)), self.n_th)
        self.rcomp = of_frame[self.terms.row_t]
        if self.inv_anchor is not None:
            self.rcomp = np.concatenate([self.rcomp, self.pcomp])
        self.solvable = np.bincount(self.rcomp, minlength=self.C) >= np.bincount(self.pcomp, minlength=self.C)

    def residuals(self, theta: np.ndarray, robust: bool = True) -> np.ndarray:
        """(rows,) residuals in sigma units at the parameters theta (n_th,), the anchor's last."""
        r, _ = self.terms.evaluate(self.lay.joints(theta), False, robust)
        if self.inv_anchor is None:
            return r
        return np.concatenate([r, (theta - self.theta0) * self.inv_anchor])

    def jacobian(self, theta: np.ndarray, robust: bool = True):
        """Sparse (rows, n_th) Jacobian of :meth:`residuals`, per metre."""
        t = self.terms
        _, data = t.evaluate(self.lay.joints(theta), True, robust)
        J = sparse.csr_matrix((data, (t.rows, t.cols)), shape=(t.n_res, t.n_x)) @ self.lay.M
        if self.inv_anchor is None:
            return J.tocsr()
        return sparse.vstack([J, sparse.identity(self.n_th, format="csr") * self.inv_anchor], format="csr")

    def normal(self, theta: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The lower band (n_th, u + 1) of ``J^T J`` and ``J^T r`` (n_th,) at theta, r its residuals."""
        t = self.terms
        rm, data = t.evaluate(self.lay.joints(theta), True, model=True)
        if self.s.loss == "soft_l1_each":          # the model's own residuals (:func:`_soft_l1_model`)
            r = np.concatenate([rm, r[t.n_res:]])
        W, g = band_normal_equations(t.rows, t.cols, data, r, self.lay.cmap, self.lay.cw, self.n_th, self.u)
        if self.inv_anchor is not None:
            W[:, 0] += self.inv_anchor ** 2
            g = g + r[t.n_res:] * self.inv_anchor
        return W, g

    def costs(self, r: np.ndarray) -> np.ndarray:
        """(C,) each component's sum of squared residuals r (rows,)."""
        if self.C == 1:
            return np.array([r @ r])
        return np.bincount(self.rcomp, weights=r * r, minlength=self.C)

    def theta_of(self, joints: np.ndarray) -> np.ndarray:
        """(n_th,) the parameters of joints (n, 7, 3) world metres."""
        return np.asarray(joints, dtype=np.float64)[self.lay.free].ravel()

    def joints(self, theta: np.ndarray) -> np.ndarray:
        """(n, 7, 3) world metres of the parameters theta, NaN where not placed."""
        P = self.lay.joints(theta)
        out = np.full(P.shape, np.nan)
        out[self.lay.placed] = P[self.lay.placed]
        return out


def _trials(pb, x, r, cost, lam, active, W, g, xtol: float, rtol: float):
    """One Levenberg-Marquardt iteration of every active component: damped steps ``(W + lam D) dx =
    -g`` (D the diagonal of W), lam x 4 until the cost falls (then lam / 3), a component whose lam
    reaches 1e10 stops. Returns (x, r, cost, active) after the accepted steps (lam in place)."""
    dW = np.maximum(W[:, 0], 1e-12)
    pending = active.copy()
    x_new, r_new = x.copy(), r.copy()
    done = np.zeros(active.size, dtype=bool)
    while True:
        over = pending & ~(lam < 1e10)
        active, pending = active & ~over, pending & ~over
        if not pending.any():
            break
        Wl = W.copy()
        Wl[:, 0] += lam[pb.pcomp] * dW
        dx, ok = band_solve(Wl, -g, pb.starts, pending)
        lam[pending & ~ok] *= 4.0                   # not positive definite in floating point: damp more
        tried = pending & ok
        if not tried.any():
            continue
        trial = np.where(tried[pb.pcomp], x + dx, x_new)
        r_t = pb.residuals(trial)
        c_t = pb.costs(r_t)
        acc = tried & (c_t < cost)
        lam[tried & ~acc] *= 4.0
        if acc.any():
            x_new = np.where(acc[pb.pcomp], trial, x_new)
            r_new = np.where(acc[pb.rcomp], r_t, r_new)
            small = (cost - c_t) <= rtol * cost
            if xtol > 0:
                small |= np.maximum.reduceat(np.abs(dx), pb.starts[:-1]) < xtol
            done |= acc & small
            cost = np.where(acc, c_t, cost)
            lam[acc] = np.maximum(lam[acc] / 3.0, 1e-9)
            pending &= ~acc
    return x_new, r_new, cost, active & ~done


def solve(pb, max_iter: int, rtol: float = 1e-6, xtol: float = 0.0) -> np.ndarray:
    """Minimise every component's sum of squares ``|r|^2`` from ``pb.theta0`` (n,): Levenberg-Marquardt
    with a damping per component, each step solved exactly by the banded Cholesky (see
    :func:`_trials`); at most max_iter Jacobians; a component stops when its cost falls by at most
    ``rtol`` relatively or its step is below ``xtol`` in every coordinate. ``pb``: a :class:`Problem`
    (or any object with its ``residuals``, ``normal``, ``costs``, ``theta0``, ``pcomp``, ``rcomp``,
    ``starts``, ``C``, ``solvable``). Returns theta (n,); components not solvable keep their start."""
    x = pb.theta0.copy()
    r = pb.residuals(x)
    cost = pb.costs(r)
    lam = np.full(pb.C, 1e-3)
    active = np.asarray(pb.solvable, dtype=bool).copy()
    for _ in range(max_iter):
        if not active.any():
            break
        W, g = pb.normal(x, r)
        x, r, cost, active = _trials(pb, x, r, cost, lam, active, W, g, xtol, rtol)
    return x


def fit_window(x0: np.ndarray, fit: np.ndarray, views: list[ViewStack], uv: np.ndarray, sig: np.ndarray,
               s: FitSettings, depth_cam: Camera | None = None, z=None, zs=None, prior=None) -> np.ndarray:
    """(n, 7, 3) the fitted joints of one window, world metres (NaN where not placed): the
    :class:`Problem` of these inputs (validated ones: :func:`check_inputs`) solved by :func:`solve`
    with ``s.max_nfev`` iterations, ``s.rtol`` and ``s.xtol``."""
    pb = Problem(x0, fit, views, uv, sig, s, depth_cam, z, zs, prior)
    if pb.n_th == 0:
        return np.full(x0.shape, np.nan)
    return pb.joints(solve(pb, s.max_nfev, s.rtol, s.xtol))
