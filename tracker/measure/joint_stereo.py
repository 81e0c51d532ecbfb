"""The inner joints' own two-view depths (primary mode): points, and a branch cost from them.

Primary mode places the elbows and shoulders on their primary rays and leaves their depth to the
chain. The stereo view sees them too, and their two-view depth, however poor on a narrow rig,
tells the near and far branch of a joint apart where it is good: on a wide pair the two
branches' depths differ by 10-40 cm and the keypoints' stereo depth is a few cm off. The cost
weighs each joint by its own depth 1-sigma (the pair's geometry at a detector-like pixel error),
so on a narrow rig, where that 1-sigma is tens of centimetres, it fades out by itself; it is
capped per joint, so a biased keypoint cannot decide a path alone.

Pure numpy. World metres; depths along the primary camera's optical axis.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from tracker.geometry.camera import Camera
from tracker.geometry.skeleton import Joint
from tracker.measure.stereo import stereo_depths
from tracker.types import FrameCandidates

#: the joints scored by :func:`joint_depth_costs`
INNER_JOINTS = (int(Joint.R_ELBOW), int(Joint.R_SHOULDER), int(Joint.L_SHOULDER), int(Joint.L_ELBOW))
#: the pixel 1-sigma of a detector's keypoint behind the depth 1-sigma of the cost (the shared
#: recording's errors are 5 to 45 px; benchmarks/primary_bound.py)
DEPTH_COST_PX = 10.0
#: per joint, the cost is at most this (squared sigmas)
DEPTH_COST_CAP = 9.0


def stereo_points(uv_px: Sequence[np.ndarray], primary: Camera, stereo: Camera, ip: int, is_: int,
                  joints: Sequence[int], *, pixel_std_px: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """Each joint's keypoint on its primary ray at its two-view depth.

    uv_px : per frame (V, 7, 2) raw pixels of the skeleton joints (``Measurement.uv_px``), NaN unseen.
    primary, stereo : the pair's cameras; ip, is_ : their indices in V; joints : J joint indices.
    Returns (points (T, J, 3) world metres, depth_std (T, J) metres at ``pixel_std_px``), NaN where
    a view misses the joint or the depth is not valid.
    """
    T, J = len(uv_px), len(joints)
    pts, std = np.full((T, J, 3), np.nan), np.full((T, J), np.nan)
    rows, up, us = [], [], []
    for t, uv in enumerate(uv_px):
        for k, j in enumerate(joints):
            a, b = uv[ip, j], uv[is_, j]
            if np.all(np.isfinite(a)) and np.all(np.isfinite(b)):
                rows.append((t, k))
                up.append(a)
                us.append(b)
    if rows:
        ms = stereo_depths(primary, stereo, np.array(up), np.array(us), pixel_std_px=pixel_std_px)
        for (t, k), m in zip(rows, ms):
            if m.valid:
                pts[t, k] = m.point_world
                std[t, k] = m.depth_std_m
    return pts, std


def joint_depth_costs(cands: Sequence[FrameCandidates], points: np.ndarray, depth_std: np.ndarray, camera: Camera,
                      joints: Sequence[int] = INNER_JOINTS, cap: float = DEPTH_COST_CAP) -> list[np.ndarray]:
    """Per frame (K,) unary cost of the candidates' joint depths against the joints' stereo depths.

    cands : per frame the candidates; points, depth_std : (T, J, 3) and (T, J) from
    :func:`stereo_points` for ``joints``; camera : the primary camera.
    Cost per candidate: the sum over the measured joints the candidate estimates of
    ``min((depth difference / depth_std)^2, cap)``; 0 where nothing is measured.
    """
    out = []
    zm = camera.depth(points)   # (T, J)
    for t, c in enumerate(cands):
        if len(c) == 0:
            out.append(np.zeros(0))
            continue
        zc = camera.depth(np.asarray(c.joints, dtype=np.float64)[:, list(joints)])   # (K, J)
        sd = depth_std[t]
        d = (zc - zm[t][None, :]) / np.where(np.isfinite(sd) & (sd > 0), sd, np.nan)[None, :]
        out.append(np.sum(np.where(np.isfinite(d), np.minimum(d * d, cap), 0.0), axis=1))
    return out
