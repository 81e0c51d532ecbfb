"""Stereo depth of matched image points: hands (for the wrists) and eyes (for N).

Owns the two-view depth measurements of the method (paper 1.2 and 1.5): a point matched in a
primary and a stereo view is triangulated (``tracker.geometry.triangulation.triangulate``: the
point that minimises the reprojection error in pixels), its depth taken along the PRIMARY
camera's optical axis, and the 3D point re-placed on the primary view's ray
through a chosen pixel (the wrist keypoint for a hand, the shoulders' mean for N) at that
depth. The 1-sigma depth uncertainty comes from first-order propagation of the pixel noise
through the triangulation (central differences of the depth in the four pixel coordinates).

Frames and units: world = the calibration's frame, metres; pixels raw (distorted) as in
``tracker.geometry.camera``. NaN = missing. All camera geometry goes through ``tracker.geometry.camera``; this
module imports no OpenCV, no IO, no rerun.

For a rectified parallel rig (focal f px, baseline B m) the same uncertainty has the closed
form of ``disparity_depth``: ``Z = f B / d``, ``sigma_Z = Z**2 / (f B) * sigma_d``. The wide,
converging pairs of a real multi-camera capture (about 90 degrees apart) are not worth
rectifying: triangulating the matched points directly is exact and cheaper.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from tracker.errors import InputError
from tracker.geometry.camera import Camera
from tracker.geometry.triangulation import triangulate
from tracker.measure.detectors import KP_L_WRIST, KP_R_WRIST, EyeDetection, HandDetection, HandParams, detect_hands

log = logging.getLogger(__name__)

_SIDES = {"right": 0, "r": 0, "left": 1, "l": 1}


@dataclass(frozen=True, eq=False)
class DepthMeasurement:
    """A point fixed in 3D by its stereo depth.

    point_world : (3,) metres, world frame; on the primary view's ray through the placement
        pixel, at ``depth_m``. NaN if the measurement failed.
    depth_m : depth along the primary camera's optical axis (camera z), metres.
    depth_std_m : 1-sigma uncertainty of ``depth_m`` (pixel noise through the geometry), metres.
    source : "hand-stereo" | "keypoint-stereo" | "eye-stereo" | ...
    reproj_px : RMS reprojection error of the triangulated point(s) in the two views, pixels.
    """

    point_world: np.ndarray
    depth_m: float
    depth_std_m: float
    source: str
    reproj_px: float

    @property
    def valid(self) -> bool:
        p = self.point_world
        return bool(math.isfinite(self.depth_m) and math.isfinite(p[0]) and math.isfinite(p[1]) and math.isfinite(p[2]))


def _pair(name: str, value) -> np.ndarray:
    p = np.asarray(value, dtype=np.float64)
    if p.shape != (2,):
        raise InputError(f"{name} must have shape (2,), got {p.shape}")
    return p


def _pixel_std(pixel_std_px) -> np.ndarray:
    """(2,) per-view pixel sigma from one number or a (primary, stereo) pair."""
    try:
        s = np.asarray(pixel_std_px, dtype=np.float64)
    except (TypeError, ValueError):
        s = np.full(3, np.nan)
    if s.ndim > 1 or s.size not in (1, 2) or not np.isfinite(s).all() or np.any(s < 0):
        raise InputError(f"pixel_std_px must be one or two (primary, stereo) finite numbers >= 0, got {pixel_std_px!r}")
    return np.broadcast_to(s.ravel(), (2,)).copy()


def _failed(source: str) -> DepthMeasurement:
    return DepthMeasurement(np.full(3, np.nan), float("nan"), float("nan"), source, float("nan"))


def stereo_depth(primary: Camera, stereo: Camera, uv_primary, uv_stereo, *, pixel_std_px,
                 place_px=None, source: str = "") -> DepthMeasurement:
    """Depth of a point matched in two views, placed on the primary view's ray.

    Parameters
    ----------
    primary, stereo : the two calibrated views; depth is measured along ``primary``'s axis.
    uv_primary, uv_stereo : (2,) raw pixels of the matched point in each view.
    pixel_std_px : 1-sigma pixel noise of the match: one number, or (primary, stereo).
    place_px : (2,) raw pixels in the primary view whose ray receives the point (default
        ``uv_primary``), e.g. the wrist keypoint when the match is the hand's centroid.
    source : label stored in the result.

    Returns
    -------
    DepthMeasurement. All NaN (``valid`` False) when a pixel is NaN, or the triangulated point
    is not in front of both cameras. :func:`stereo_depths` measures several points at once.
    """
    up = _pair("uv_primary", uv_primary)
    us = _pair("uv_stereo", uv_stereo)
    place = up if place_px is None else _pair("place_px", place_px)
    return stereo_depths(primary, stereo, up[None], us[None], pixel_std_px=pixel_std_px, place_px=place[None],
                         source=source)[0]


def stereo_depths(primary: Camera, stereo: Camera, uv_primary, uv_stereo, *, pixel_std_px,
                  place_px=None, source: str = "", depth_std: bool = True) -> list[DepthMeasurement]:
    """:func:`stereo_depth` of M matched points in one batched triangulation.

    Parameters
    ----------
    uv_primary, uv_stereo : (M, 2) raw pixels per view. place_px : (M, 2) or None (= uv_primary).
    pixel_std_px : one number or (primary, stereo), shared by the M points, or (M, 2) per point.
    depth_std : False = skip the 1-sigma (``depth_std_m`` NaN; the point, depth and reprojection
        error are the same, each point is triangulated on its own): for a caller that may not need it.

    Returns
    -------
    M DepthMeasurements, in order (each one as :func:`stereo_depth` returns it).
    """
    up = np.asarray(uv_primary, dtype=np.float64)
    us = np.asarray(uv_stereo, dtype=np.float64)
    place = up if place_px is None else np.asarray(place_px, dtype=np.float64)
    for name, arr in (("uv_primary", up), ("uv_stereo", us), ("place_px", place)):
        if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape != up.shape:
            raise InputError(f"{name} must have shape (M, 2) like uv_primary {up.shape}, got {arr.shape}")
    M = up.shape[0]
    sig_arr = np.asarray(pixel_std_px, dtype=np.float64) if not isinstance(pixel_std_px, str) else None
    if sig_arr is not None and sig_arr.ndim == 2:
        if sig_arr.shape != (M, 2) or not np.isfinite(sig_arr).all() or np.any(sig_arr < 0):
            raise InputError(f"pixel_std_px per point must be ({M}, 2) finite numbers >= 0, got shape {sig_arr.shape}")
        sig = sig_arr
    else:
        sig = np.broadcast_to(_pixel_std(pixel_std_px), (M, 2))
    ok = np.isfinite(up).all(axis=1) & np.isfinite(us).all(axis=1) & np.isfinite(place).all(axis=1)
    out = [_failed(source)] * M
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return out
    # per point: the base pixels plus +/- h on each of the 4 pixel coordinates, all in one triangulation
    h = 0.25
    uv = np.repeat(np.stack([up[idx], us[idx]])[:, :, None, :], 9 if depth_std else 1, axis=2)  # (2 views, m, 9, 2)
    if depth_std:
        uv[_STEP_VIEW, :, _STEP_COPY, _STEP_AXIS] += _STEP_H[:, None]
    X = triangulate([primary, stereo], uv)  # (m, 9, 3)
    z = primary.depth(X)                    # (m, 9)
    X0 = X[:, 0]
    with np.errstate(invalid="ignore"):
        good = np.isfinite(X0).all(axis=1) & (z[:, 0] > 0) & (stereo.depth(X0) > 0)
    n_ok = np.flatnonzero(good)
    if n_ok.size == 0:
        return out
    i_ok = idx[n_ok]
    zk = z[n_ok]
    if depth_std:
        J = (zk[:, 1::2] - zk[:, 2::2]) / (2 * h)  # d depth / d pixel, (k, 4) ordered (up_x, up_y, us_x, us_y)
        std = np.sqrt(np.sum((J * np.repeat(sig[i_ok], 2, axis=1)) ** 2, axis=1))
    else:
        std = np.full(n_ok.size, np.nan)
    Xg = X0[n_ok]
    err2 = (np.sum((primary.project(Xg) - up[i_ok]) ** 2, axis=1)
            + np.sum((stereo.project(Xg) - us[i_ok]) ** 2, axis=1))
    reproj = np.sqrt(0.5 * err2)
    z0 = zk[:, 0]
    placed = primary.point_at_depth(place[i_ok], z0)
    for i, p, zi, si, ri in zip(i_ok.tolist(), placed, z0.tolist(), std.tolist(), reproj.tolist()):
        out[i] = DepthMeasurement(p, zi, si, source, ri)
    return out


#: the 8 perturbed copies of ``stereo_depths``: copy 1 + 2k adds h to pixel coordinate k = (view, axis)
#: (primary x, primary y, stereo x, stereo y), copy 2 + 2k subtracts it (h = 0.25 px)
_STEP_VIEW = np.repeat([0, 0, 1, 1], 2)
_STEP_AXIS = np.repeat([0, 1, 0, 1], 2)
_STEP_COPY = np.arange(1, 9)
_STEP_H = np.tile([0.25, -0.25], 4)


def disparity_depth(focal_px: float, baseline_m: float, disparity_px, disparity_std_px=0.0):
    """Depth on a rectified parallel rig: ``Z = f B / d``, ``sigma_Z = Z**2 / (f B) * sigma_d``.

    Parameters
    ----------
    focal_px : rectified focal length, pixels. baseline_m : distance between the centres, metres.
    disparity_px : (...) disparity ``x_left - x_right`` in pixels (> 0 in front); NaN = missing.
    disparity_std_px : (...) 1-sigma disparity noise, pixels.

    Returns
    -------
    (depth_m, depth_std_m) arrays of the broadcast shape; NaN where the disparity is not > 0.
    """
    if not (np.isfinite(focal_px) and focal_px > 0 and np.isfinite(baseline_m) and baseline_m > 0):
        raise InputError(f"focal_px and baseline_m must be positive, got {focal_px!r} and {baseline_m!r}")
    d = np.asarray(disparity_px, dtype=np.float64)
    fb = focal_px * baseline_m
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(d > 0, fb / d, np.nan)
    return z, z * z / fb * np.asarray(disparity_std_px, dtype=np.float64)


# ============================================================================ hands
def _side_index(side) -> int:
    if isinstance(side, str) and side.lower() in _SIDES:
        return _SIDES[side.lower()]
    if isinstance(side, (int, np.integer)) and int(side) in (0, 1):
        return int(side)
    if isinstance(side, (int, np.integer)) and int(side) == 5:  # Joint.L_WRIST
        return 1
    raise InputError(f"side must be 'right' or 'left' (or 0/1), got {side!r}")


def hand_depth_from_detections(primary: Camera, stereo: Camera, hand_p: HandDetection, hand_s: HandDetection,
                               wrist_px_primary, *, pixel_std_px=None, max_reproj_px: float | None = None,
                               min_quality: float = 0.05) -> DepthMeasurement | None:
    """Wrist from hands already detected in both views (see ``hand_depth``).

    Parameters
    ----------
    hand_p, hand_s : the same hand detected in the primary and the stereo view.
    wrist_px_primary : (2,) raw pixels of the wrist keypoint in the primary view: the wrist is
        put on its ray at the hand's depth.
    pixel_std_px : centroid noise (one number or per view); default ``0.1 * sqrt(area)`` per
        view: the two views see different parts of the hand, so the centroids do not match exactly.
    max_reproj_px : reject the match (epipolar check) when the RMS reprojection error is larger;
        default ``max(6, 0.35 * sqrt(larger blob area))`` (a wide-baseline pair sees different
        sides of the hand, so the centroids disagree by a fraction of the hand's size).
    min_quality : detections below this quality are not used.

    Returns
    -------
    DepthMeasurement with ``source="hand-stereo"``, or None (not found, failed check).
    :func:`hands_depth_from_detections` measures several hands in one triangulation.
    """
    wrist = _pair("wrist_px_primary", wrist_px_primary)
    sig = None if pixel_std_px is None else _pixel_std(pixel_std_px)[None]
    return hands_depth_from_detections(primary, stereo, [hand_p], [hand_s], wrist[None], pixel_std_px=sig,
                                       max_reproj_px=max_reproj_px, min_quality=min_quality)[0]


def hands_depth_from_detections(primary: Camera, stereo: Camera, hands_p, hands_s, wrists_px_primary, *,
                                pixel_std_px=None, max_reproj_px: float | None = None,
                                min_quality: float = 0.05, depth_std: bool = True) -> list[DepthMeasurement | None]:
    """:func:`hand_depth_from_detections` for M hands at once (one batched triangulation).

    hands_p, hands_s : M detections per view; wrists_px_primary : (M, 2) raw pixels;
    pixel_std_px : (M, 2) per hand and view, or None for the area-based default.
    depth_std : False = without the 1-sigma (NaN), as :func:`stereo_depths`; each hand is the same
        alone as in the batch, to rounding (batched linear algebra may round the last bit by batch size).
    Returns M results (DepthMeasurement or None), in order.
    """
    wrists = np.asarray(wrists_px_primary, dtype=np.float64).reshape(-1, 2)
    M = len(hands_p)
    if len(hands_s) != M or wrists.shape[0] != M:
        raise InputError(f"hands_p, hands_s and wrists_px_primary must hold as many hands, got "
                         f"{M}, {len(hands_s)} and {wrists.shape[0]}")
    use = [i for i in range(M) if hands_p[i].found and hands_s[i].found
           and min(hands_p[i].quality, hands_s[i].quality) >= min_quality and np.isfinite(wrists[i]).all()]
    out: list[DepthMeasurement | None] = [None] * M
    if not use:
        return out
    if pixel_std_px is None:
        sig = np.array([[0.1 * np.sqrt(hands_p[i].area_px), 0.1 * np.sqrt(hands_s[i].area_px)] for i in use])
    else:
        sig = np.asarray(pixel_std_px, dtype=np.float64).reshape(M, 2)[use]
    ms = stereo_depths(primary, stereo, np.stack([hands_p[i].centroid_px for i in use]),
                       np.stack([hands_s[i].centroid_px for i in use]), pixel_std_px=sig,
                       place_px=wrists[use], source="hand-stereo", depth_std=depth_std)
    for i, m in zip(use, ms):
        if not m.valid:
            continue
        limit = max_reproj_px if max_reproj_px is not None else max(
            6.0, 0.35 * np.sqrt(max(hands_p[i].area_px, hands_s[i].area_px)))
        if m.reproj_px > limit:
            log.debug("hand match rejected: reprojection %.1f px > %.1f px", m.reproj_px, limit)
            continue
        out[i] = m
    return out


def hand_depth(primary: Camera, stereo: Camera, img_p: np.ndarray, img_s: np.ndarray, uv_p, conf_p, uv_s, conf_s,
               side, *, params: HandParams = HandParams(), pixel_std_px=None,
               max_reproj_px: float | None = None) -> DepthMeasurement | None:
    """Fix a wrist in 3D from the stereo depth of its hand.

    The hand is detected in both images (``detectors.detect_hands``, guided by each view's
    keypoints), the blob centroids are triangulated, and the wrist is placed on its primary
    keypoint's ray at the depth (along the primary axis) of the hand.

    Parameters
    ----------
    primary, stereo : the two views.
    img_p, img_s : (H, W, 3) uint8 BGR images of the two views.
    uv_p, uv_s : (9, 2) raw pixels per view, keypoints_io layout; NaN = unseen.
    conf_p, conf_s : (9,) confidences.
    side : "right" or "left" (the subject's).

    Returns
    -------
    DepthMeasurement (``source="hand-stereo"``) or None when the hand is not found in both
    views or the match fails the epipolar (reprojection) check.
    """
    s = _side_index(side)
    hp = detect_hands(img_p, uv_p, conf_p, params=params)[s]
    hs = detect_hands(img_s, uv_s, conf_s, params=params)[s]
    wrist = np.asarray(uv_p, dtype=np.float64)[KP_R_WRIST if s == 0 else KP_L_WRIST]
    return hand_depth_from_detections(primary, stereo, hp, hs, wrist, pixel_std_px=pixel_std_px,
                                      max_reproj_px=max_reproj_px)


def keypoint_depth(primary: Camera, stereo: Camera, uv_p, uv_s, joint: int, *, pixel_std_px=3.0,
                   conf_p=None, conf_s=None, min_conf: float = 0.05) -> DepthMeasurement | None:
    """Baseline: a keypoint's own two-view depth (``source="keypoint-stereo"``), or None if unseen.

    uv_p, uv_s : (9, 2) keypoints_io layout per view; joint : row index into it.
    """
    a = np.asarray(uv_p, dtype=np.float64)[joint]
    b = np.asarray(uv_s, dtype=np.float64)[joint]
    for c in (conf_p, conf_s):
        if c is not None and not np.nan_to_num(np.asarray(c, dtype=np.float64)[joint]) >= min_conf:
            return None
    m = stereo_depth(primary, stereo, a, b, pixel_std_px=pixel_std_px, source="keypoint-stereo")
    return m if m.valid else None


# ============================================================================ eyes
def eyes_depth(primary: Camera, stereo: Camera, eyes_p: EyeDetection, eyes_s: EyeDetection, neck_px_primary, *,
               pixel_std_px=1.5) -> DepthMeasurement | None:
    """N at the mean depth of the two eyes (paper 1.5), on the primary ray through N's pixel.

    Parameters
    ----------
    eyes_p, eyes_s : both eyes in each view (rows right, left).
    neck_px_primary : (2,) raw pixels of N in the primary view (mean of the two shoulders).
    pixel_std_px : eye-centre noise, one number or (primary, stereo).

    Returns
    -------
    DepthMeasurement (``source="eye-stereo"``; depth = mean of the eyes' depths, std =
    half the root-sum-square of theirs, reproj = RMS over both eyes), or None when an eye is
    missing in a view or is not in front of both cameras. The eyes lie a few centimetres in
    front of N for a subject facing the camera: the paper accepts that offset.
    """
    if not (eyes_p.found and eyes_s.found):
        return None
    neck = _pair("neck_px_primary", neck_px_primary)
    if not np.isfinite(neck).all():
        return None
    ms = [stereo_depth(primary, stereo, eyes_p.eyes_px[k], eyes_s.eyes_px[k], pixel_std_px=pixel_std_px,
                       source="eye-stereo") for k in range(2)]
    if not all(m.valid for m in ms):
        return None
    depth = 0.5 * (ms[0].depth_m + ms[1].depth_m)
    std = 0.5 * float(np.hypot(ms[0].depth_std_m, ms[1].depth_std_m))
    reproj = float(np.sqrt(0.5 * (ms[0].reproj_px ** 2 + ms[1].reproj_px ** 2)))
    return DepthMeasurement(primary.point_at_depth(neck, depth), float(depth), std, "eye-stereo", reproj)

