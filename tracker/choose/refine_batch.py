"""The per-frame refinement of many frames at once: the cost of ``refine.refine_frame``, one
batched Levenberg-Marquardt in numpy instead of one ``scipy.optimize.least_squares`` per frame.

Each frame is its own problem (nothing couples frames); the frames are stacked with their
residual blocks padded to one layout and masked, so every iteration is a few numpy calls over
all frames. The cost is refine_frame's, robust loss included: ``0.5 f^2 sum rho((r / f)^2)``
over the residuals r in sigma units (reprojection per view and joint, bones, depths, the
whitened prior), ``rho(z) = 2 (sqrt(1 + z) - 1)`` for ``"soft_l1"`` and ``z`` for
``"linear"``. The step solves the normal equations of the robust cost's Gauss-Newton model
``(J^T c J + lam diag(J^T c J)) d = -J^T w r`` with ``w = rho'(z)``, ``c = rho' + 2 z rho''``
(the curvature scipy's trust-region method uses too); a step is taken when it lowers the cost,
else ``lam`` grows. Its stationary points are those of the robust cost, so it
ends where scipy's trust-region method ends (``tests/test_refine_batch.py`` checks both on the
same problems), without scipy's per-call overhead. World metres, raw pixels.
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from tracker.choose import refine as R
from tracker.choose.hand_segment import hand_depth_terms
from tracker.errors import InputError
from tracker.geometry.camera import Camera
from tracker.geometry.skeleton import BONES, Joint

N_J = R.N_J
#: frames per half from which ``refine_frames`` splits its iterations through ``map_fn``
SPLIT_MIN_FRAMES = 50
#: bone slots: the six ``skeleton.BONES``, then the shoulder width (when N is the shoulders' midpoint)
_BONE_A = np.array([a for a, _ in BONES] + [Joint.R_SHOULDER])
_BONE_B = np.array([b for _, b in BONES] + [Joint.L_SHOULDER])


def _frame_layout(t, x0, cameras, uv_px, pixel_std_px, bone_m, bone_std_m, depth_meas, prior_mean, prior_cov,
                  depth_cams) -> tuple:
    """Frame ``t``'s part of :func:`_layout`, built with refine_frame's own helpers: ("none",) without
    a free joint; ("kept", out (7, 3), placed (7,)) when under-determined; else ("solve", placed, rows)
    with rows = (theta0 (21,), M (21, 21), free (21,), obs (V, 7), bone_len (7,), bone_on (7,), depth
    terms [(joint, index into ``depth_cams``, z, sd)], W (21, 21), mu (21,), prior_on (21,))."""
    V = len(cameras)
    pm_t = None if prior_mean is None else prior_mean[t]
    x, uv, bl, pm = R._checked_inputs(x0[t], cameras, uv_px[t], pixel_std_px, bone_m, bone_std_m, pm_t, prior_cov)
    start = R._start_of(x, pm)
    avail = np.isfinite(start).all(axis=1)
    derived_neck = bool(avail[Joint.R_SHOULDER] and avail[Joint.L_SHOULDER])
    free = [j for j in range(N_J) if avail[j] and not (derived_neck and j == Joint.NECK)]
    if not free:
        return ("none",)
    n_th = 3 * len(free)
    Mt, placed = R._theta_map(free, avail, derived_neck)
    seen = placed[None] & np.isfinite(uv).all(axis=2)                  # (V, 7)
    bones = R._bone_terms(bl, placed, derived_neck)
    depths = R._depth_terms(depth_meas[t], placed)
    Wt, rows, mut = R._prior_whitening(pm, prior_cov, placed)
    n_res = 2 * int(seen.sum()) + len(bones) + len(depths) + (0 if Wt is None else Wt.shape[0])
    if n_res < n_th:
        return ("kept", R._start_kept(start, derived_neck, placed), placed)
    theta0, M = np.zeros(3 * N_J), np.zeros((3 * N_J, 3 * N_J))
    free_cols = np.zeros(3 * N_J, dtype=bool)
    bone_len, bone_on = np.ones(7), np.zeros(7, dtype=bool)
    W, mu, prior_on = np.zeros((3 * N_J, 3 * N_J)), np.zeros(3 * N_J), np.zeros(3 * N_J, dtype=bool)
    obs = np.zeros((V, N_J), dtype=bool)
    cols = np.concatenate([np.arange(3 * j, 3 * j + 3) for j in free])
    M[:, cols] = Mt
    free_cols[cols] = True
    theta0[cols] = start[free].ravel()
    obs[:] = seen
    # the bone slots refine_frame's list fills (same lengths: BONES order, then the width)
    for k, (a, b) in enumerate(BONES):
        if not (derived_neck and Joint.NECK in (a, b)) and placed[a] and placed[b]:
            bone_on[k], bone_len[k] = True, bl[k]
    if derived_neck:
        bone_on[6], bone_len[6] = True, bl[2] + bl[3]
    assert int(bone_on.sum()) == len(bones)
    terms = [(j, next(i for i, c in enumerate(depth_cams) if c is cam), z, sd) for j, cam, z, sd in depths]
    if Wt is not None:
        W[np.ix_(rows, rows)] = Wt
        mu[rows] = mut
        prior_on[rows] = True
    return ("solve", placed, (theta0, M, free_cols, obs, bone_len, bone_on, terms, W, mu, prior_on))


def _layout(x0, cameras, uv_px, pixel_std_px, bone_m, bone_std_m, depth_meas, prior_mean, prior_cov, map_fn=None):
    """Per-frame structure of the stacked problem (:func:`_frame_layout` per frame; with ``map_fn``
    from ``2 * SPLIT_MIN_FRAMES`` frames on, the frames' two halves through it, then put together
    in frame order: the same arrays).

    Returns (theta0 (T, 21), M (T, 21, 21), free (T, 21) bool, obs (T, V, 7) bool, bone_len (T, 7),
    bone_on (T, 7) bool, depth slots (jidx, cidx, z, sd, on) (T, D), depth cameras (every camera a
    frame's depth terms name, in order of first appearance: cidx indexes them), W (T, 21, 21),
    mu (T, 21), prior_on (T, 21) bool, solve (T,) bool: frames to solve, out (T, 7, 3): the result
    of the frames not solved (NaN without a free joint; the start when under-determined), placed
    (T, 7) bool).
    """
    T = len(x0)
    V = len(cameras)
    depth_cams: list[Camera] = []   # every camera a depth term names, in order (identity, not equality)
    for terms in depth_meas:
        for _, cam, _, _ in terms:
            if not any(c is cam for c in depth_cams):
                depth_cams.append(cam)
    args = (x0, cameras, uv_px, pixel_std_px, bone_m, bone_std_m, depth_meas, prior_mean, prior_cov, depth_cams)

    def part(frames: range) -> list:
        return [_frame_layout(t, *args) for t in frames]

    if map_fn is None or T < 2 * SPLIT_MIN_FRAMES:
        recs = part(range(T))
    else:
        recs = [r for half in map_fn(part, [range(T // 2), range(T // 2, T)]) for r in half]
    theta0 = np.zeros((T, 3 * N_J))
    M = np.zeros((T, 3 * N_J, 3 * N_J))
    free_cols = np.zeros((T, 3 * N_J), dtype=bool)
    obs = np.zeros((T, V, N_J), dtype=bool)
    bone_len = np.ones((T, 7))
    bone_on = np.zeros((T, 7), dtype=bool)
    W = np.zeros((T, 3 * N_J, 3 * N_J))
    mu = np.zeros((T, 3 * N_J))
    prior_on = np.zeros((T, 3 * N_J), dtype=bool)
    solve = np.zeros(T, dtype=bool)
    out = np.full((T, N_J, 3), np.nan)
    placed_all = np.zeros((T, N_J), dtype=bool)
    dterms: list[list] = []
    for t, rec in enumerate(recs):
        dterms.append([])
        if rec[0] == "none":
            continue
        placed_all[t] = rec[1] if rec[0] == "solve" else rec[2]
        if rec[0] == "kept":
            out[t] = rec[1]
            continue
        solve[t] = True
        (theta0[t], M[t], free_cols[t], obs[t], bone_len[t], bone_on[t], dterms[t], W[t], mu[t],
         prior_on[t]) = rec[2]
    D = max([len(d) for d in dterms] + [1])
    jidx, cidx = np.zeros((T, D), dtype=int), np.zeros((T, D), dtype=int)
    z, sd, on = np.zeros((T, D)), np.ones((T, D)), np.zeros((T, D), dtype=bool)
    for t, terms in enumerate(dterms):
        for k, (j, ci, zz, s) in enumerate(terms):
            jidx[t, k], cidx[t, k], z[t, k], sd[t, k], on[t, k] = j, ci, zz, s, True
    return (theta0, M, free_cols, obs, bone_len, bone_on, (jidx, cidx, z, sd, on), depth_cams, W, mu, prior_on,
            solve, out, placed_all)


class _Stacked:
    """The stacked problem of the frames being solved: residuals (T, n_r) and Jacobian (T, n_r, 21)
    in sigma units, masked entries 0."""

    def __init__(self, cameras, uv, inv_px, M, obs, bone_len, bone_on, bone_std, depth, dcams, W, mu, prior_on):
        self.cameras, self.uv, self.inv_px, self.M, self.obs = cameras, uv, inv_px, M, obs
        self.bone_len, self.bone_on, self.bone_std = bone_len, bone_on, bone_std
        self.jidx, self.cidx, self.z, self.sd, self.don = depth
        self.dcams, self.W, self.mu, self.prior_on = dcams, W, mu, prior_on
        self.rows = np.arange(len(M))[:, None]

    def joints(self, theta: np.ndarray) -> np.ndarray:
        return (self.M @ theta[..., None]).reshape(-1, N_J, 3)

    def _depths(self, P: np.ndarray) -> np.ndarray:
        """(T, D) camera-z depth of each depth slot's joint."""
        if not self.dcams:
            return np.zeros(self.z.shape)
        dep = np.stack([c.depth(P) for c in self.dcams], axis=1)           # (T, C, 7)
        return dep[self.rows, self.cidx, self.jidx]

    def residuals(self, theta: np.ndarray) -> np.ndarray:
        P = self.joints(theta)
        r = []
        for v, cam in enumerate(self.cameras):
            e = (cam.project(P) - self.uv[:, v]) * self.inv_px            # (T, 7, 2)
            r.append(np.where(self.obs[:, v, :, None], e, 0.0).reshape(len(P), -1))
        d = P[:, _BONE_A] - P[:, _BONE_B]
        rb = (np.sqrt(np.einsum("tki,tki->tk", d, d)) - self.bone_len) / self.bone_std
        r.append(np.where(self.bone_on, rb, 0.0))
        r.append(np.where(self.don, (self._depths(P) - self.z) / self.sd, 0.0))
        dp = np.where(self.prior_on, P.reshape(len(P), -1) - self.mu, 0.0)
        r.append((self.W @ dp[..., None])[..., 0])
        return np.concatenate(r, axis=1)

    def jacobian(self, theta: np.ndarray) -> np.ndarray:
        """Projection by central differences (refine's ``_FD_STEPS``), the other blocks analytic."""
        P = self.joints(theta)
        T = len(P)
        M7 = self.M.reshape(T, N_J, 3, -1)
        blocks = []
        for v, cam in enumerate(self.cameras):
            uvp = cam.project(P[:, :, None, :] + R._FD_STEPS)               # (T, 7, 7, 2)
            dproj = (uvp[:, :, 1:4] - uvp[:, :, 4:7]) / (2 * R._H_FD)      # (T, 7, 3 coords, 2)
            Jv = np.swapaxes(dproj * self.inv_px, 2, 3) @ M7              # (T, 7, 2, n)
            blocks.append(np.where(self.obs[:, v, :, None, None], Jv, 0.0).reshape(T, -1, Jv.shape[-1]))
        d = P[:, _BONE_A] - P[:, _BONE_B]
        u = d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-12)
        Jb = (u[:, :, None, :] @ (M7[:, _BONE_A] - M7[:, _BONE_B]))[:, :, 0]
        blocks.append(np.where(self.bone_on[..., None], Jb / self.bone_std, 0.0))
        if self.dcams:
            axes = np.stack([c.R[2] for c in self.dcams])                   # (C, 3)
            Jd = (axes[self.cidx][:, :, None, :] @ M7[self.rows, self.jidx])[:, :, 0] / self.sd[..., None]
            blocks.append(np.where(self.don[..., None], Jd, 0.0))
        else:
            blocks.append(np.zeros((T, self.z.shape[1], M7.shape[-1])))
        blocks.append((self.W * self.prior_on[:, None, :]) @ self.M)
        return np.concatenate(blocks, axis=1)

    def take(self, keep: np.ndarray) -> "_Stacked":
        """The same problem on the frames ``keep`` (bool (T,))."""
        return _Stacked(self.cameras, self.uv[keep], self.inv_px, self.M[keep], self.obs[keep],
                        self.bone_len[keep], self.bone_on[keep], self.bone_std,
                        tuple(a[keep] for a in (self.jidx, self.cidx, self.z, self.sd, self.don)),
                        self.dcams, self.W[keep], self.mu[keep], self.prior_on[keep])


def _loss(r: np.ndarray, loss: str, f_scale: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T,) cost ``0.5 f^2 sum rho((r / f)^2)``, (T, n_r) ``rho'`` (the gradient's weights) and
    ``rho' + 2 z rho''`` (the curvature's, at least 1e-12: the Gauss-Newton model of the robust cost)."""
    if loss == "linear":
        one = np.ones_like(r)
        return 0.5 * np.sum(r * r, axis=1), one, one
    if loss == "soft_l1":
        z = (r / f_scale) ** 2
        s = np.sqrt(1.0 + z)
        return f_scale ** 2 * np.sum(s - 1.0, axis=1), 1.0 / s, np.maximum(1.0 / (s * s * s), 1e-12)
    raise InputError(f"loss must be 'linear' or 'soft_l1', got {loss!r}")


def _lm(pb: _Stacked, theta: np.ndarray, free: np.ndarray, loss: str, f_scale: float, max_iter: int,
        xtol: float, ftol: float) -> np.ndarray:
    """Batched Levenberg-Marquardt on the robust cost from theta (T, 21); columns not ``free`` stay."""
    T, n = theta.shape
    lam = np.full(T, 1e-3)
    r = pb.residuals(theta)
    cost, w, wc = _loss(r, loss, f_scale)
    J = pb.jacobian(theta)
    active = np.ones(T, dtype=bool)
    fixed = ~free
    eye = np.eye(n)
    for _ in range(max_iter):
        if not active.any():
            break
        a = np.flatnonzero(active)
        Ja, wa, ra = J[a], w[a], r[a]
        Jw = Ja * np.sqrt(wc[a])[..., None]
        H = np.swapaxes(Jw, 1, 2) @ Jw
        g = (np.swapaxes(Ja, 1, 2) @ (wa * ra)[..., None])[..., 0]
        dg = np.diagonal(H, axis1=1, axis2=2)
        H = H + (lam[a, None] * np.maximum(dg, 1e-12))[:, :, None] * eye
        fa = fixed[a]
        # columns of joints that are not parameters: an identity row, no gradient (their step is 0)
        H = np.where(fa[:, :, None] | fa[:, None, :], 0.0, H) + fa[:, :, None] * eye
        g = np.where(fa, 0.0, g)
        step = -np.linalg.solve(H, g[..., None])[..., 0]
        trial = theta[a] + step
        sub = pb.take(active)
        r_new = sub.residuals(trial)
        c_new, w_new, wc_new = _loss(r_new, loss, f_scale)
        ok = np.isfinite(c_new) & (c_new <= cost[a])
        acc = a[ok]
        if acc.size:
            theta[acc], r[acc], cost_old = trial[ok], r_new[ok], cost[acc]
            cost[acc], w[acc], wc[acc] = c_new[ok], w_new[ok], wc_new[ok]
            J[acc] = sub.take(ok).jacobian(trial[ok])
            small = (np.max(np.abs(step[ok]), axis=1) < xtol) | (cost_old - c_new[ok] <= ftol * np.maximum(cost_old, 1e-300))
            active[acc[small]] = False
        lam[acc] = np.maximum(lam[acc] / 3.0, 1e-12)
        rej = a[~ok]
        lam[rej] *= 4.0
        # no step lowers the cost: at the minimum (to the cost's rounding) or no way down
        flat = np.abs(c_new[~ok] - cost[rej]) <= ftol * np.maximum(cost[rej], 1e-300)
        active[rej[flat | (lam[rej] > 1e8) | ~np.isfinite(c_new[~ok])]] = False
    return theta


def refine_frames(x0: np.ndarray, cameras: Sequence[Camera], uv_px: np.ndarray, pixel_std_px: float,
                  bone_m: np.ndarray, bone_std_m: float, depth_meas: Sequence[Sequence[tuple]] | None = None,
                  prior_mean: np.ndarray | None = None, prior_cov: np.ndarray | None = None, *,
                  loss: str = "linear", f_scale: float = 3.0, max_iter: int = 50, xtol: float = 1e-9,
                  ftol: float = 1e-12, map_fn: Callable | None = None) -> np.ndarray:
    """:func:`refine.refine_frame` on T frames at once, iterated to convergence.

    x0 : (T, 7, 3) world metres; uv_px : (T, V, 7, 2) raw pixels; depth_meas : per frame the
    ``(joint, camera, depth_m, std_m)`` tuples (None: none); prior_mean : (T, 7, 3) world metres or
    None; prior_cov : (21, 21) or (7, 3, 3) m^2, every frame's. The other parameters as in
    refine_frame. max_iter : iterations; a frame stops when its step is below ``xtol`` metres in
    every coordinate or its cost falls by less than ``ftol`` relatively.
    map_fn : ``map_fn(fn, items) -> [fn(x) for x in items]``, perhaps in parallel: from
    ``2 * SPLIT_MIN_FRAMES`` frames on, the iterations run on two halves of the frames through it
    (each frame's iterations are its own, so the result is the one batch's; None: one batch).
    Returns (T, 7, 3) world metres, NaN where a joint could not be placed; a frame with fewer
    residuals than unknowns keeps its start, as in refine_frame.
    """
    if loss not in ("linear", "soft_l1"):
        raise InputError(f"loss must be 'linear' or 'soft_l1', got {loss!r}")
    x0 = np.asarray(x0, dtype=np.float64)
    uv_px = np.asarray(uv_px, dtype=np.float64)
    T = len(x0)
    if x0.shape != (T, N_J, 3) or uv_px.shape != (T, len(cameras), N_J, 2):
        raise InputError(f"x0 must be (T, 7, 3) and uv_px (T, {len(cameras)}, 7, 2), got {x0.shape}, {uv_px.shape}")
    if depth_meas is None:
        depth_meas = [()] * T
    if prior_mean is not None:
        prior_mean = np.asarray(prior_mean, dtype=np.float64)
    (theta0, M, free, obs, bone_len, bone_on, depth, dcams, W, mu, prior_on, solve, out,
     placed) = _layout(x0, cameras, uv_px, pixel_std_px, bone_m, bone_std_m, depth_meas, prior_mean, prior_cov,
                       map_fn)
    if not solve.any():
        return out
    s = solve
    pb = _Stacked(cameras, uv_px[s], 1.0 / pixel_std_px, M[s], obs[s], bone_len[s], bone_on[s], float(bone_std_m),
                  tuple(a[s] for a in depth), dcams, W[s], mu[s], prior_on[s])
    theta, fr = theta0[s].copy(), free[s]
    n = len(theta)
    if map_fn is None or n < 2 * SPLIT_MIN_FRAMES:
        theta = _lm(pb, theta, fr, loss, f_scale, max_iter, xtol, ftol)
    else:
        halves = [np.arange(n) < n // 2, np.arange(n) >= n // 2]
        got = map_fn(lambda h: _lm(pb.take(h), theta[h], fr[h], loss, f_scale, max_iter, xtol, ftol), halves)
        theta = np.concatenate(got, axis=0)
    res = pb.joints(theta)
    res[~placed[s]] = np.nan
    out[s] = res
    return out


def refine_costs(joints: np.ndarray, x0: np.ndarray, cameras: Sequence[Camera], uv_px: np.ndarray, pixel_std_px: float,
                 bone_m: np.ndarray, bone_std_m: float, depth_meas: Sequence[Sequence[tuple]] | None = None,
                 prior_mean: np.ndarray | None = None, prior_cov: np.ndarray | None = None, *,
                 loss: str = "linear", f_scale: float = 3.0) -> np.ndarray:
    """(T,) the robust cost ``0.5 f^2 sum rho((r / f)^2)`` of the problems :func:`refine_frames`
    builds from ``x0`` and the rest, at ``joints`` (T, 7, 3) world metres (NaN: frames not solved)."""
    T = len(x0)
    depth_meas = [()] * T if depth_meas is None else depth_meas
    pm = None if prior_mean is None else np.asarray(prior_mean, dtype=np.float64)
    (_, M, free, obs, bone_len, bone_on, depth, dcams, W, mu, prior_on, solve, _,
     _) = _layout(np.asarray(x0, dtype=np.float64), cameras, np.asarray(uv_px, dtype=np.float64), pixel_std_px,
                  bone_m, bone_std_m, depth_meas, pm, prior_cov)
    out = np.full(T, np.nan)
    if not solve.any():
        return out
    s = solve
    pb = _Stacked(cameras, np.asarray(uv_px, dtype=np.float64)[s], 1.0 / pixel_std_px, M[s], obs[s], bone_len[s],
                  bone_on[s], float(bone_std_m), tuple(a[s] for a in depth), dcams, W[s], mu[s], prior_on[s])
    theta = np.where(free[s], np.nan_to_num(np.asarray(joints, dtype=np.float64)[s].reshape(-1, 3 * N_J)), 0.0)
    out[s] = _loss(pb.residuals(theta), loss, f_scale)[0]
    return out


def refine_track(joints: np.ndarray, prior: np.ndarray, valid: np.ndarray, measurements: Sequence,
                 cameras: Sequence[Camera], view_index: Sequence[int], primary: Camera, bone_m: np.ndarray,
                 pixel_std_px: float, prior_std_m: float, neck_offset_std_m: float | None = None,
                 map_fn: Callable | None = None) -> np.ndarray:
    """Least-squares refinement of each chosen frame (``refine.refine_frame``'s cost, every frame in one
    batched solve: :func:`refine_frames`): reprojection in
    ``cameras`` (the views the mode allows; ``view_index`` picks their rows of each measurement's
    ``uv_px``), bone lengths ``bone_m`` (5,) metres with the spread ``refine.bone_rel_std`` measures
    on ``joints``, the wrist depths along ``primary``'s axis, and ``prior`` as the prior (isotropic
    1-sigma ``prior_std_m``); with ``neck_offset_std_m`` (metres) also the measured N's depth
    (``refine.neck_depth_term``; primary mode, where N is a measured end).

    joints, prior : (T, 7, 3) world metres (the chosen and the smoothed track); valid : (T,) frames
    to refine (others keep ``prior``). measurements : per frame ``Measurement``.
    map_fn : passed to :func:`refine_frames` (its halves perhaps in parallel; None: one batch).
    Returns the refined (T, 7, 3) track.
    """
    bone = bone_m
    bone_std = R.bone_rel_std(joints) * float(np.mean(bone))
    prior_std = prior_std_m
    prior_cov = np.tile(np.eye(3) * prior_std**2, (7, 1, 1))
    vidx = list(view_index)
    out = np.array(prior, copy=True)
    frames = np.flatnonzero(np.asarray(valid, dtype=bool)[:len(measurements)])
    if frames.size == 0:
        return out
    depth = []
    for t in frames:
        m = measurements[t]
        # the hand segment (issue 13): the depths are the hands', not the wrists'
        d = hand_depth_terms(m, joints[t], primary) if m.hands is not None else R.wrist_depth_terms(m, primary)
        if neck_offset_std_m is not None:
            d = d + R.neck_depth_term(m, primary, neck_offset_std_m)
        depth.append(d)
    out[frames] = refine_frames(joints[frames], cameras, np.stack([measurements[t].uv_px[vidx] for t in frames]),
                                pixel_std_px, bone, bone_std, depth, prior_mean=prior[frames], prior_cov=prior_cov,
                                loss=R.REFINE_LOSS[0], f_scale=R.REFINE_LOSS[1], map_fn=map_fn)
    return out
