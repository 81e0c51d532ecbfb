"""Triangulation of points seen in two or more calibrated views.

Two methods, both on raw (distorted) detector pixels:

- :func:`triangulate_dlt`, the standard linear method: each pixel is undistorted to ideal pixel
  coordinates ``K [x_n, y_n, 1]`` and each view adds the rows ``u P_3 - P_1`` and
  ``v P_3 - P_2`` of ``P = K [R | t]`` (rows not re-normalised) to a homogeneous system whose
  smallest right singular vector is the point. This is what aniposelib's ``triangulate`` and
  Pose2Sim compute.
- :func:`triangulate`, the one the product uses: the point that minimises the sum of squared
  reprojection errors in pixels over the views that see it, through the full distorted camera
  model. It starts from the same DLT solved in a frame centred on the cameras (independent of
  the world origin) and takes Levenberg-Marquardt steps per point,
  vectorised over the points and the views (analytic Jacobian, ``camera.project_views``). A step is kept
  only when it lowers that point's cost and keeps the point valid (in front of every camera
  that sees it, by a tenth of the rig's size: nearer, the cost has degenerate minima);
  otherwise the damping grows (down to a short gradient step), so the result is never worse in
  reprojection error than the DLT start. Where the DLT is not valid (nearly parallel rays, large
  pixel errors), it is also started from valid points along a view's ray and the cheapest valid
  minimum is kept. Under independent Gaussian pixel noise of one sigma in every view this is the
  maximum-likelihood point.
  For views with the (k1, k2, p1, p2[, k3]) model the DLT and the steps run compiled, one point
  at a time (``tracker.geometry.triangulation_kernels``, numba; the same algorithm, equal to
  rounding); the numpy functions here stay the reference and serve the other models.

Shapes and frames
- ``cameras``: a sequence of C ``tracker.geometry.camera.Camera``.
- ``uv_px``: (C, N, 2) raw pixels per camera, NaN = not seen in that view (extra leading point
  dimensions (C, ..., 2) are kept). Only the views that see a point are used; a point seen in
  fewer than two views is NaN.
- returns (N, 3) (or (..., 3)) world points in metres, the calibration's frame.
Pure: numpy and the camera model only.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from tracker.errors import InputError
from tracker.geometry import triangulation_kernels as _kernels
from tracker.geometry.camera import Camera, ViewStack, project_views

#: Levenberg-Marquardt settings: at most this many steps per point and the first damping
#: (relative to the Gauss-Newton matrix's diagonal). A point has converged when the gradient
#: is orthogonal to every Jacobian column to GRAD_TOL (the cosine of scipy's ``gtol``), when its
#: step falls below STEP_TOL_M * (1 + |X| / 1 m) metres (rounding), or when no damping finds a
#: cheaper point.
MAX_STEPS = 50
DAMPING_START = 1e-3
GRAD_TOL = 1e-8
STEP_TOL_M = 1e-10
#: A triangulated point must lie at least this fraction of max(1 m, the rig's size) in front of
#: every view that sees it (see :func:`triangulate`).
MIN_DEPTH_FRACTION = 0.1
_DAMPING_MAX = 1e12


def _as_views(cameras: Sequence[Camera], uv_px) -> tuple[np.ndarray, tuple[int, ...]]:
    """(C, ..., 2) pixels -> (C, N, 2) and the leading point shape."""
    uv = np.asarray(uv_px, dtype=np.float64)
    if uv.ndim < 2 or uv.shape[0] != len(cameras) or uv.shape[-1] != 2:
        raise InputError(f"uv_px must have shape ({len(cameras)}, N, 2), got {uv.shape}")
    lead = uv.shape[1:-1]
    n = int(np.prod(lead)) if lead else 1
    return uv.reshape(len(cameras), n, 2), lead


def _seen(uv: np.ndarray) -> np.ndarray:
    """(C, N, 2) pixels -> (C, N) True where both coordinates are finite."""
    return np.all(np.isfinite(uv), axis=-1)


def _dlt(cameras: Sequence[Camera], uv: np.ndarray, seen: np.ndarray, *, centred: bool = False) -> np.ndarray:
    """(C, N, 2) raw pixels, (C, N) seen -> (N, 3) DLT points (NaN where < 2 views).

    ``centred``: solve each point in a world frame centred on the mean centre of the views that
    see it and scaled by their RMS spread (X = c + s X'), which makes the result independent of
    where the calibration put the world origin, of its orientation and unit, and of the views
    that do not see the point (the start of :func:`triangulate`); else in the calibration's
    frame, as aniposelib and Pose2Sim do.
    """
    C, N = seen.shape
    A = np.zeros((N, 2 * C, 4))
    for c, cam in enumerate(cameras):
        ideal = cam.undistort_px(uv[c])  # (N, 2) ideal pixels K [x_n, 1]
        ideal = np.where(seen[c][:, None], ideal, 0.0)
        P = cam.projection_matrix()
        w = seen[c][:, None].astype(np.float64)
        A[:, 2 * c] = (ideal[:, 0:1] * P[2] - P[0]) * w
        A[:, 2 * c + 1] = (ideal[:, 1:2] * P[2] - P[1]) * w
    count = seen.sum(axis=0)
    if centred:  # per point: X_h = T X'_h with T = [[s I, c], [0, 1]]
        centres = np.stack([cam.center for cam in cameras])               # (C, 3)
        wts = seen.T / np.maximum(count, 1)[:, None]                      # (N, C)
        c0 = wts @ centres                                                # (N, 3)
        spread = np.sqrt(np.einsum("nc,nc->n", wts, np.sum((centres[None] - c0[:, None]) ** 2, axis=2)))
        T = np.zeros((N, 4, 4))
        T[:, [0, 1, 2], [0, 1, 2]] = np.maximum(spread, 1e-3)[:, None]
        T[:, :3, 3] = c0
        T[:, 3, 3] = 1.0
        A = A @ T
    _, _, vt = np.linalg.svd(A)
    Xh = vt[:, -1, :]
    if centred:
        Xh = np.einsum("nij,nj->ni", T, Xh)
    with np.errstate(divide="ignore", invalid="ignore"):
        pts = Xh[:, :3] / Xh[:, 3:4]
    pts[(count < 2) | ~np.all(np.isfinite(pts), axis=1)] = np.nan  # < 2 views, or at infinity
    return pts


def triangulate_dlt(cameras: Sequence[Camera], uv_px, *, centred: bool = False) -> np.ndarray:
    """Plain pixel DLT: the linear N-view triangulation of ideal (undistorted) pixels.

    Parameters
    ----------
    cameras : C cameras.
    uv_px : (C, N, 2) raw pixels; NaN = not seen in that view.
    centred : solve each point in a frame centred on the mean centre of the views that see it and
        scaled by their spread, so that the result does not depend on the world origin (the start
        of :func:`triangulate`);
        by default in the calibration's frame, as aniposelib's ``triangulate`` and Pose2Sim (an
        algebraic error is not invariant: moving the origin moves the point by up to a
        millimetre or so on the shared recording).

    Returns
    -------
    (N, 3) world metres; NaN where fewer than two views see the point (or the rays meet at
    infinity). It minimises an algebraic error, not the reprojection error: :func:`triangulate`
    refines it.
    """
    uv, lead = _as_views(cameras, uv_px)
    return _dlt(cameras, uv, _seen(uv), centred=centred).reshape(lead + (3,))


def _residuals(views: ViewStack, uv: np.ndarray, seen: np.ndarray, X: np.ndarray, *, jacobian: bool = False):
    """Reprojection residuals of (n, 3) world points against (C, n, 2) pixels, seen (C, n).

    Returns r (n, C, 2) pixels (0 where unseen), the depths z (n, C) in metres, and with
    ``jacobian`` J (n, C, 2, 3) = d r / d X in pixels per metre (0 where unseen), else None.
    """
    s = seen.T  # (n, C)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        proj, z, J = views.project(X, jacobian=jacobian)
        r = np.where(s[..., None], proj - np.where(s[..., None], uv.transpose(1, 0, 2), 0.0), 0.0)
        if J is not None:
            J = np.where(s[..., None, None], J, 0.0)
    return r, z, J


def reprojection_cost(cameras: Sequence[Camera], uv_px, points_world) -> np.ndarray:
    """Sum over the views that see each point of its squared reprojection error.

    Parameters
    ----------
    cameras : C cameras. uv_px : (C, N, 2) raw pixels, NaN = unseen.
    points_world : (N, 3) world metres.

    Returns
    -------
    (N,) squared pixels; NaN where the point is NaN.
    """
    uv, lead = _as_views(cameras, uv_px)
    X = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
    if X.shape[0] != uv.shape[1]:
        raise InputError(f"points_world must hold {uv.shape[1]} points, got {X.shape[0]}")
    seen = _seen(uv)
    r, _, _ = _residuals(ViewStack(cameras), uv, seen, X)
    cost = np.sum(r * r, axis=(1, 2))
    cost[~np.all(np.isfinite(X), axis=1)] = np.nan
    return cost.reshape(lead)


#: id(camera) tuple -> (the cameras, their ViewStack, (C, C) distances between their centres, m);
#: an entry holds its cameras, so their ids cannot be reused while it is cached
_VIEWS: dict[tuple[int, ...], tuple[tuple[Camera, ...], ViewStack, np.ndarray]] = {}


def _views_of(cameras: Sequence[Camera]) -> tuple[ViewStack, np.ndarray]:
    """(ViewStack, (C, C) centre distances in metres) of these cameras, built once per camera tuple."""
    key = tuple(map(id, cameras))
    hit = _VIEWS.get(key)
    if hit is None:
        cams = tuple(cameras)
        centres = np.stack([cam.center for cam in cams])
        hit = (cams, ViewStack(cams), np.linalg.norm(centres[:, None] - centres[None], axis=-1))
        if len(_VIEWS) >= 32:
            _VIEWS.pop(next(iter(_VIEWS)), None)
        _VIEWS[key] = hit
    return hit[1], hit[2]


def _rig_size(cameras: Sequence[Camera], seen: np.ndarray) -> np.ndarray:
    """(N,) D = max(1 m, largest distance between the centres of the views that see each point)."""
    dist = _views_of(cameras)[1]                                            # (C, C)
    both = seen.T[:, :, None] & seen.T[:, None, :]                          # (N, C, C)
    return np.maximum(np.max(np.where(both, dist[None], 0.0), axis=(1, 2)), 1.0)


def refine_reprojection(cameras: Sequence[Camera], uv_px, start_world, *, max_steps: int = MAX_STEPS) -> np.ndarray:
    """Minimise each point's pixel reprojection error from a start (Levenberg-Marquardt).

    Parameters
    ----------
    cameras : C cameras. uv_px : (C, N, 2) raw pixels, NaN = unseen.
    start_world : (N, 3) world metres, e.g. :func:`triangulate_dlt`; NaN rows stay NaN.
    max_steps : at most this many damped Gauss-Newton steps per point.

    Returns
    -------
    (N, 3) world metres: a local minimum of the sum of squared pixel errors over the views
    that see the point, never costlier than the start. A start in front of every view that sees
    it, at least ``MIN_DEPTH_FRACTION`` * D from each (D: :func:`_rig_size`), stays there; any
    other start stays on its side of every view. NaN where fewer than two views see the point.
    """
    uv, lead = _as_views(cameras, uv_px)
    X = np.array(start_world, dtype=np.float64).reshape(-1, 3)
    if X.shape[0] != uv.shape[1]:
        raise InputError(f"start_world must hold {uv.shape[1]} points, got {X.shape[0]}")
    seen = _seen(uv)
    z_min = MIN_DEPTH_FRACTION * _rig_size(cameras, seen)
    return _refine_any(ViewStack(cameras), uv, seen, X, z_min, max_steps)[0].reshape(lead + (3,))


def _refine_any(views: ViewStack, uv: np.ndarray, seen: np.ndarray, X: np.ndarray, z_min: np.ndarray,
                max_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_refine`, compiled (``triangulation_kernels.refine_points``) for (k1, k2, p1, p2, k3) views."""
    if not views.brown:
        return _refine(views, uv, seen, X, z_min, max_steps)
    X = np.ascontiguousarray(X, dtype=np.float64)
    valid = _kernels.refine_points(views.R, views.t, views.K2, views.pp, views.dist, np.ascontiguousarray(uv),
                                   np.ascontiguousarray(seen), X, np.ascontiguousarray(z_min, dtype=np.float64),
                                   int(max_steps))
    return X, valid


def _dlt_start(cameras: Sequence[Camera], views: ViewStack, uv: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """``_dlt(..., centred=True)``, compiled (``triangulation_kernels.dlt_centred``) for (k1, k2, p1, p2, k3) views."""
    if not views.brown:
        return _dlt(cameras, uv, seen, centred=True)
    ideal = np.stack([cam.undistort_px(uv[c]) for c, cam in enumerate(cameras)])
    return _kernels.dlt_centred(views.P, views.centres, ideal, np.ascontiguousarray(seen))


def _refine(views: ViewStack, uv: np.ndarray, seen: np.ndarray, X: np.ndarray, z_min: np.ndarray,
            max_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Levenberg-Marquardt per point: (C, N, 2) pixels, (C, N) seen, (N, 3) starts (overwritten),
    (N,) smallest depth (m) of a valid point in any view that sees it.

    Returns the (N, 3) refined points and the (N,) mask of the starts that were valid (in front
    of every seen view by ``z_min``); a valid start's steps must stay valid, any other start's
    must keep its side of every seen view's plane.
    """
    enough = seen.sum(axis=0) >= 2
    X[~enough] = np.nan
    active = np.flatnonzero(enough & np.all(np.isfinite(X), axis=1))
    valid = np.zeros(X.shape[0], dtype=bool)
    if active.size == 0:
        return X, valid
    seen_a = seen[:, active]
    uv_a = uv[:, active]
    Xa = X[active]
    zmin_a = z_min[active][:, None]
    r, z, J = _residuals(views, uv_a, seen_a, Xa, jacobian=True)
    side = np.sign(z)  # (n, C)
    ok_start = np.all((z >= zmin_a) | ~seen_a.T, axis=1)
    valid[active] = ok_start
    cost = np.sum(r * r, axis=(1, 2))
    lam = np.full(active.size, DAMPING_START)
    live = np.isfinite(cost) & np.all(np.isfinite(J), axis=(1, 2, 3))
    eye = np.eye(3)
    for _ in range(max_steps):
        k = np.flatnonzero(live)
        if k.size == 0:
            break
        sk = seen_a[:, k]
        H = np.einsum("ncij,ncik->njk", J[k], J[k])
        g = np.einsum("ncij,nci->nj", J[k], r[k])
        d = np.einsum("njj->nj", H)
        # stationary: |g_j| <= GRAD_TOL |J_j| |r| for every coordinate j (or r = 0)
        r_norm = np.sqrt(cost[k])
        stationary = np.all(np.abs(g) <= GRAD_TOL * np.sqrt(d) * r_norm[:, None], axis=1)
        live[k[stationary]] = False
        if stationary.all():
            break
        k, sk, H, g, d = k[~stationary], sk[:, ~stationary], H[~stationary], g[~stationary], d[~stationary]
        A = H + (lam[k][:, None] * np.maximum(d, 1e-12 * np.max(d, axis=1, keepdims=True)))[:, :, None] * eye
        try:
            step = -np.linalg.solve(A, g[:, :, None])[:, :, 0]
        except np.linalg.LinAlgError:  # a singular system in the batch: solve point by point
            step = np.stack([-np.linalg.lstsq(a, b, rcond=None)[0] for a, b in zip(A, g)])
        Xn = Xa[k] + step
        rn, zn, Jn = _residuals(views, uv_a[:, k], sk, Xn, jacobian=True)
        cn = np.sum(rn * rn, axis=(1, 2))
        in_front = np.all((zn >= zmin_a[k]) | ~sk.T, axis=1)
        same_side = np.all((np.sign(zn) == side[k]) | ~sk.T, axis=1)
        allowed = np.where(ok_start[k], in_front, same_side)
        better = (np.isfinite(cn) & (cn < cost[k]) & allowed & np.all(np.isfinite(Xn), axis=1)
                  & np.all(np.isfinite(Jn), axis=(1, 2, 3)))
        ok = k[better]
        Xa[ok], r[ok], J[ok], cost[ok] = Xn[better], rn[better], Jn[better], cn[better]
        lam[ok] = np.maximum(lam[ok] / 10.0, 1e-12)
        lam[k[~better]] *= 10.0
        small = np.linalg.norm(step, axis=1) <= STEP_TOL_M * (1.0 + np.linalg.norm(Xa[k], axis=1))
        live[k[small | (lam[k] > _DAMPING_MAX) | ~np.all(np.isfinite(step), axis=1)]] = False
    X[active] = Xa
    return X, valid


def _front_starts(cameras: Sequence[Camera], uv: np.ndarray, seen: np.ndarray, idx: np.ndarray,
                  z_min: np.ndarray):
    """Valid starts for the points ``idx`` whose DLT is not valid (behind a view, or nearer than z_min).

    Each point gets the points on the ray of its first seen view at depths D * 2**k, k = -2..8
    (D: :func:`_rig_size`; a narrow pair's rays diverge within a few hundred baselines); the starts
    nearer than z_min to, or behind, any seen view are dropped. Returns the (M,) point index (a
    value of ``idx``) of each start and the (M, 3) starts, world metres.
    """
    owner, starts = [], []
    factors = 2.0 ** np.arange(-2, 9)
    D = _rig_size(cameras, seen)
    for i in idx:
        vs = np.flatnonzero(seen[:, i])
        c0 = cameras[vs[0]]
        pts = c0.point_at_depth(np.broadcast_to(uv[vs[0], i], (factors.size, 2)), D[i] * factors)
        z = project_views([cameras[v] for v in vs], pts)[1]
        ok = np.all(z >= z_min[i], axis=1)
        owner += [i] * int(ok.sum())
        starts.append(pts[ok])
    return np.asarray(owner, dtype=int), (np.concatenate(starts) if starts else np.zeros((0, 3)))


def triangulate(cameras: Sequence[Camera], uv_px, *, max_steps: int = MAX_STEPS) -> np.ndarray:
    """The reprojection-minimising triangulation: DLT start, then Levenberg-Marquardt per point.

    Parameters
    ----------
    cameras : C cameras.
    uv_px : (C, N, 2) raw pixels; NaN = not seen in that view (extra leading point dims kept).
    max_steps : at most this many damped Gauss-Newton steps per point (3 or 4 on the shared
        recording's detections).

    Returns
    -------
    (N, 3) world metres; NaN where fewer than two views see the point. A point is *valid* when
    it lies in front of every view that sees it, at least ``MIN_DEPTH_FRACTION`` * D from each
    (D = max(1 m, the largest distance between those views' centres)): nearer than that, the
    reprojection error has degenerate minima (a point next to a camera fits any disparity).
    Where the DLT (solved in a frame centred on the seeing views, so the result does not depend
    on the world origin) is valid, the result is its :func:`refine_reprojection`: a valid local
    minimum, never costlier than the DLT. Where the DLT is not valid (nearly parallel rays with
    large pixel errors: the homogeneous solution does not know which side is in front), the
    minimisation also starts from valid points along the first seen view's ray
    (:func:`_front_starts`), and the cheapest valid minimum replaces the refined DLT if that one
    is too near a camera, or behind one and costlier. Otherwise (no valid minimum, or a match
    that fits better behind the cameras) the refined DLT is returned: callers check the side
    (e.g. ``measure.stereo.stereo_depth`` rejects a point behind a camera).
    """
    uv, lead = _as_views(cameras, uv_px)
    seen = _seen(uv)
    views = _views_of(cameras)[0]
    z_min = MIN_DEPTH_FRACTION * _rig_size(cameras, seen)
    start = _dlt_start(cameras, views, uv, seen)
    X, valid = _refine_any(views, uv, seen, start, z_min, max_steps)
    redo = np.flatnonzero(~valid & np.all(np.isfinite(X), axis=1))
    if redo.size:
        owner, starts = _front_starts(cameras, uv, seen, redo, z_min)
        if owner.size:
            uv_f, seen_f = uv[:, owner], seen[:, owner]
            Xf = _refine_any(views, uv_f, seen_f, starts, z_min[owner], max_steps)[0]
            cf = np.sum(_residuals(views, uv_f, seen_f, Xf)[0] ** 2, axis=(1, 2))
            r_own, z_own, _ = _residuals(views, uv[:, redo], seen[:, redo], X[redo])
            own_cost = dict(zip(redo.tolist(), np.sum(r_own ** 2, axis=(1, 2))))
            own_behind = dict(zip(redo.tolist(), np.any((z_own <= 0) & seen[:, redo].T, axis=1)))
            done: set[int] = set()
            for k in np.argsort(cf, kind="stable"):  # each point's cheapest valid minimum
                i = int(owner[k])
                if i in done or not np.isfinite(cf[k]):
                    continue
                done.add(i)
                # a valid point beats one too near a camera; against one behind a camera, the
                # cheaper wins (a match that fits only behind the cameras stays there: a wrong match)
                if not own_behind[i] or cf[k] < own_cost[i]:
                    X[i] = Xf[k]
    return X.reshape(lead + (3,))
