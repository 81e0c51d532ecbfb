"""The sequence fit: one least-squares fit of a whole track, every measurement at its own uncertainty.

From the chosen path, every estimated joint of every frame moves at once to minimise
``choose.track_fit``'s cost with the second-difference form of its time term (soft-l1 on each 2D
reprojection point, the other terms Gaussian; a weak anchor to the start). The pixel sigma per view
and joint is measured on the data (:func:`pixel_scale`). Long tracks are fitted in overlapping
windows, blended linearly in each overlap. :class:`OnlineFit` is its causal counterpart: at each
frame the last ``window`` frames, a few iterations from the previous window's solution, the new
frame's estimate the window's last frame. Pure: numpy; world metres, raw pixels.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from tracker.choose.track_fit import N_J, FitSettings, check_inputs, fit_window
from tracker.errors import InputError
from tracker.geometry.camera import Camera, ViewStack

#: chi-square(2) median: a 2D residual's squared norm over 2 sigma^2 has median ln 4 / 2 ... (see pixel_scale)
_CHI2_2_MEDIAN = 2.0 * np.log(2.0)
#: frames per window (the new frame and the 24 before it)
ONLINE_FIT_WINDOW = 25
#: Levenberg-Marquardt iterations per frame (warm-started: the window moves by one frame)
ONLINE_FIT_ITERS = 3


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
    settings : ``track_fit.FitSettings`` (noise levels, loss, the second differences' ``accel_std_m``,
        windows).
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
    x0, valid, uv, z, zs, sig, _ = check_inputs(x0, valid, cameras, uv_px, depth_m, depth_std_m, settings,
                                                what="sequence fit")
    T = x0.shape[0]
    views = [ViewStack([c]) for c in cameras]
    out = np.full((T, N_J, 3), np.nan)
    prev_end = 0
    for a, b in window_bounds(T, settings.window, settings.overlap):
        w = fit_window(x0[a:b], valid[a:b], views, uv[a:b], sig, settings, depth_camera, z[a:b], zs[a:b])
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


class OnlineFit:
    """Sliding-window sequence fit over the frames seen so far (the module docstring's causal counterpart).

    cameras : the V views of ``uv_px``; settings : the fit's :class:`FitSettings` (its ``window``,
    ``overlap`` and ``max_nfev`` are replaced by ``window`` and ``iters``); depth_camera : the camera
    whose axis the depth measurements run along (None: no depth terms).
    """

    def __init__(self, cameras: Sequence[Camera], settings: FitSettings, depth_camera: Camera | None = None,
                 window: int = ONLINE_FIT_WINDOW, iters: int = ONLINE_FIT_ITERS):
        if window < 3 or iters < 1:
            raise InputError(f"online fit: window must be >= 3 and iters >= 1, got {window}, {iters}")
        self.cameras = list(cameras)
        self.views = [ViewStack([c]) for c in self.cameras]
        self.settings = replace(settings, window=window, overlap=0, max_nfev=iters)
        self.depth_camera = depth_camera
        self.window = window
        self._x: deque = deque(maxlen=window)     # (7, 3) each: the latest solution (the next start)
        self._obs: deque = deque(maxlen=window)   # (uv (V, 7, 2), z (7,), zs (7,)) each

    def reset(self) -> None:
        """Forget the frames seen (a new track: its past belongs to another hypothesis)."""
        self._x.clear()
        self._obs.clear()

    def step(self, joints: np.ndarray, uv_px: np.ndarray, depth_m: np.ndarray | None = None,
             depth_std_m: np.ndarray | None = None, bone_m: np.ndarray | None = None,
             bone_std_m: float | None = None) -> np.ndarray:
        """The fitted joints (7, 3) world metres of the new frame (NaN where ``joints`` is NaN).

        joints : (7, 3) the online tracker's estimate of the new frame (the fit's start there);
        uv_px : (V, 7, 2) its raw pixels per view (NaN = unseen); depth_m, depth_std_m : (7,)
        camera-z depth of a joint along ``depth_camera``'s axis and its 1-sigma, metres (NaN = none).
        bone_m, bone_std_m : (6,) ``skeleton.BONES`` lengths learned so far and their 1-sigma, metres,
        for this window's bone term (a NaN bone takes its other side's; None, or both sides NaN: the
        settings' bones).
        """
        x = np.asarray(joints, dtype=np.float64)
        if x.shape != (N_J, 3):
            raise InputError(f"online fit: joints must have shape (7, 3), got {x.shape}")
        z = np.full(N_J, np.nan) if depth_m is None else np.asarray(depth_m, dtype=np.float64)
        zs = np.full(N_J, np.nan) if depth_std_m is None else np.asarray(depth_std_m, dtype=np.float64)
        self._x.append(x.copy())
        self._obs.append((np.asarray(uv_px, dtype=np.float64), z, zs))
        if not np.isfinite(x).any():
            return x.copy()
        x0 = np.stack(self._x)
        uv = np.stack([o[0] for o in self._obs])
        zz = np.stack([o[1] for o in self._obs])
        zzs = np.stack([o[2] for o in self._obs])
        valid = np.isfinite(x0).any(axis=(1, 2))
        s = self.settings
        if bone_m is not None and bone_std_m is not None:
            b = np.asarray(bone_m, dtype=np.float64)
            b = np.where(np.isfinite(b), b, b[::-1])   # a bone not learned yet: its other side's
            if np.all(np.isfinite(b)):
                s = replace(s, bone_m=b, bone_std_m=float(bone_std_m))
        x0, valid, uv, zz, zzs, sig, _ = check_inputs(x0, valid, self.cameras, uv, zz, zzs, s, what="online fit")
        fit = fit_window(x0, valid, self.views, uv, sig, s, self.depth_camera, zz, zzs)
        ok = np.isfinite(fit).all(axis=2)
        for k in range(len(self._x)):              # the next window's start
            self._x[k] = np.where(ok[k][:, None], fit[k], self._x[k])
        out = fit[-1]
        out = np.where(np.isfinite(x), np.where(np.isfinite(out), out, x), np.nan)
        return out
