"""The sequence fit's causal counterpart for the online tracker: a sliding-window fit.

At each frame t the last ``window`` frames ending at t (past frames only) are fitted with the
sequence fit's own terms and solver (:func:`tracker.choose.track_fit.fit_window`: reprojection
with the robust loss, bones, the wrist/N depths, the second differences, the weak anchor; the
banded Levenberg-Marquardt), a few iterations from the previous window's solution (the new frame
starts at the online tracker's estimate). The online estimate of frame t is the window's last
frame; the earlier frames' solutions are only the next window's start. Pure: numpy; world metres,
raw pixels.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from tracker.choose.track_fit import N_J, FitSettings, check_inputs, fit_window
from tracker.errors import InputError
from tracker.geometry.camera import Camera, ViewStack

#: frames per window (the new frame and the 24 before it)
ONLINE_FIT_WINDOW = 25
#: Levenberg-Marquardt iterations per frame (warm-started: the window moves by one frame)
ONLINE_FIT_ITERS = 3


class OnlineFit:
    """Sliding-window sequence fit over the frames seen so far (see the module docstring).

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
