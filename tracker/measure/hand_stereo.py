"""Sub-pixel hand stereo: rectify a pair once, then match the hand patch along the epipolar line.

Owns the rectification of a calibrated pair (``cv2.stereoRectify``) and the maps between raw
and rectified pixels, the rectified patch of an image (``cv2.initUndistortRectifyMap`` for the
patch's box only, then ``cv2.remap``), and the depth of a rectified disparity with its 1-sigma
along the primary ray. The matcher itself (zero-mean NCC, sub-pixel peak, curvature noise
model, score gate) is ``tracker.measure.patch_match``; ``hand_patch_depth`` composes the two.

Frames and units
- world: the calibration's frame, metres. camera: OpenCV RDF. Raw pixels: the distorted image
  pixels, origin at the top-left pixel's centre (as ``tracker.geometry.camera``).
- rectified pixels: the pixels of the rectified (undistorted, rotated) views ``P1`` / ``P2`` of
  ``stereoRectify``. In them a world point has the same row (``axis = 0``, a horizontal pair)
  or the same column (``axis = 1``, a vertical pair) in both views, and the other coordinate
  differs by the disparity ``d = shift_px / Z_rect`` (``Z_rect`` = depth in the rectified
  primary frame, metres; ``shift_px = f_rect * T``, signed).
Pure apart from OpenCV: arrays in, arrays out; no IO, no rerun.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from tracker.errors import InputError
from tracker.geometry.camera import Camera
from tracker.measure.patch_match import MatchParams, PatchMatch, match_patch

_CRIT = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 60, 1e-12)


@dataclass(frozen=True, eq=False)
class RectifiedPair:
    """A calibrated pair and its rectification (computed once per recording by ``rectify_pair``).

    primary, stereo : the two views (depth is measured along ``primary``'s axis).
    R_rect : (2, 3, 3) rotation camera -> rectified camera, per view (``stereoRectify``'s R1, R2).
    P : (2, 3, 4) rectified projection matrices (P1, P2), rectified-primary frame -> rectified pixels.
    axis : 0 if the rectified views share rows (disparity along x), 1 if they share columns.
    focal_px : rectified focal length, pixels. shift_px : ``P2[axis, 3]`` = f_rect * T (signed),
        pixel-metres: a point at rectified depth Z has disparity ``shift_px / Z`` after subtracting
        ``offset_px`` (the principal points' difference along ``axis``).
    baseline_m : distance between the optical centres, metres.
    angle_deg : angle between the two optical axes, degrees (0 = parallel).
    """

    primary: Camera
    stereo: Camera
    R_rect: np.ndarray
    P: np.ndarray
    axis: int
    focal_px: float
    shift_px: float
    offset_px: float
    baseline_m: float
    angle_deg: float
    #: (view, axis) -> the view's rectified extent along the axis (``_rectified_extent``), filled on first use
    _extents: dict = field(default_factory=dict, init=False, repr=False)
    #: view -> (K, dist, R_rect, P[:, :3]) as contiguous arrays for OpenCV (``_view_consts``), filled on first use
    _consts: dict = field(default_factory=dict, init=False, repr=False)

    @property
    def cameras(self) -> tuple[Camera, Camera]:
        return self.primary, self.stereo


def relative_pose(primary: Camera, stereo: Camera) -> tuple[np.ndarray, np.ndarray]:
    """(R (3, 3), T (3,) metres) mapping primary-camera to stereo-camera coordinates: X_s = R X_p + T."""
    R = stereo.R @ primary.R.T
    return R, stereo.t - R @ primary.t


def rectify_pair(primary: Camera, stereo: Camera, *, alpha: float = -1.0) -> RectifiedPair:
    """Rectify a calibrated pair (``cv2.stereoRectify``, CALIB_ZERO_DISPARITY).

    Parameters
    ----------
    primary, stereo : the two views; their image sizes may differ (``primary.size_wh`` is the
        rectified size).
    alpha : ``stereoRectify``'s free scaling (-1 = OpenCV's default, 0 = only valid pixels).

    Returns
    -------
    RectifiedPair. Raises InputError when the optical centres coincide.
    """
    R, T = relative_pose(primary, stereo)
    baseline = float(np.linalg.norm(T))
    if not baseline > 1e-9:
        raise InputError(f"cameras {primary.name} and {stereo.name}: the optical centres coincide (baseline 0)")
    R1, R2, P1, P2, _Q, _r1, _r2 = cv2.stereoRectify(primary.K, primary.dist, stereo.K, stereo.dist,
                                                     tuple(int(v) for v in primary.size_wh), R, T.reshape(3, 1),
                                                     flags=cv2.CALIB_ZERO_DISPARITY, alpha=alpha)
    axis = 0 if abs(P2[0, 3]) >= abs(P2[1, 3]) else 1
    cosang = float(np.clip(primary.R[2] @ stereo.R[2], -1.0, 1.0))
    return RectifiedPair(primary, stereo, np.stack([R1, R2]), np.stack([P1, P2]), axis, float(P1[0, 0]),
                         float(P2[axis, 3]), float(P2[axis, 2] - P1[axis, 2]), baseline,
                         float(np.degrees(np.arccos(cosang))))


def _view(pair: RectifiedPair, view: int) -> int:
    if view not in (0, 1):
        raise InputError(f"view must be 0 (primary) or 1 (stereo), got {view!r}")
    return view


def _pixels(name: str, uv) -> np.ndarray:
    arr = np.asarray(uv, dtype=np.float64)
    if arr.shape[-1:] != (2,):
        raise InputError(f"{name} must have shape (..., 2), got {arr.shape}")
    return arr


def _view_consts(pair: RectifiedPair, v: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(K (3, 3), dist (D,), R_rect (3, 3), P[:, :3] (3, 3)) of view v, contiguous, built once per pair."""
    c = pair._consts.get(v)
    if c is None:
        cam = pair.cameras[v]
        c = pair._consts[v] = tuple(np.ascontiguousarray(a) for a in (cam.K, cam.dist, pair.R_rect[v], pair.P[v][:, :3]))
    return c


def raw_to_rectified(pair: RectifiedPair, view: int, uv_px) -> np.ndarray:
    """(..., 2) raw pixels of ``view`` (0 primary, 1 stereo) -> (..., 2) rectified pixels; NaN stays NaN."""
    v = _view(pair, view)
    uv = _pixels("uv_px", uv_px)
    K, dist, R_rect, Pk = _view_consts(pair, v)
    if uv.shape == (2,):   # one point (the hands' centres): no masking
        if not (np.isfinite(uv[0]) and np.isfinite(uv[1])):
            return np.full(2, np.nan)
        return cv2.undistortPointsIter(uv.reshape(1, 1, 2), K, dist, R_rect, Pk, _CRIT).reshape(2)
    flat = uv.reshape(-1, 2)
    ok = np.isfinite(flat).all(axis=1)
    out = np.full_like(flat, np.nan)
    if ok.any():
        r = cv2.undistortPointsIter(flat[ok].reshape(-1, 1, 2), K, dist, R_rect, Pk, _CRIT)
        out[ok] = r.reshape(-1, 2)
    return out.reshape(uv.shape)


def rectified_to_raw(pair: RectifiedPair, view: int, uv_rect) -> np.ndarray:
    """(..., 2) rectified pixels of ``view`` -> (..., 2) raw pixels (NaN behind the camera)."""
    v = _view(pair, view)
    uv = _pixels("uv_rect", uv_rect)
    cam = pair.cameras[v]
    Pk = pair.P[v][:, :3]
    flat = uv.reshape(-1, 2)
    rays = np.column_stack([(flat[:, 0] - Pk[0, 2]) / Pk[0, 0], (flat[:, 1] - Pk[1, 2]) / Pk[1, 1],
                            np.ones(len(flat))]) @ pair.R_rect[v]  # R_rect^T ray, camera frame
    ok = np.isfinite(rays).all(axis=1) & (rays[:, 2] > 1e-9)
    out = np.full_like(flat, np.nan)
    if ok.any():
        p, _ = cv2.projectPoints(rays[ok], np.zeros(3), np.zeros(3), cam.K, cam.dist)
        out[ok] = p.reshape(-1, 2)
    return out.reshape(uv.shape)


def _box_maps(pair: RectifiedPair, v: int, x0: int, y0: int, w: int, h: int) -> tuple[np.ndarray, np.ndarray]:
    """(map_x, map_y) (h, w) float32 raw pixels of the rectified box [x0, x0 + w) x [y0, y0 + h) of view v."""
    K, dist, R_rect, Pk = _view_consts(pair, v)
    Pk = Pk.copy()
    Pk[0, 2] -= x0
    Pk[1, 2] -= y0
    return cv2.initUndistortRectifyMap(K, dist, R_rect, Pk, (int(w), int(h)), cv2.CV_32FC1)


def rectified_patch(pair: RectifiedPair, view: int, image: np.ndarray, x0: int, y0: int, w: int, h: int
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The rectified image of ``view`` on the box [x0, x0 + w) x [y0, y0 + h) (rectified pixels).

    image : (H, W) or (H, W, 3) uint8/float raw image of that view (BGR is averaged to grey).
    Returns (patch (h, w) float32 grey, valid (h, w) bool: the source pixel lies in the image).
    Only the box's map is built (``initUndistortRectifyMap`` with the principal point shifted by
    (-x0, -y0)), so the cost grows with the box, not the image.
    """
    v = _view(pair, view)
    img = np.asarray(image)
    if not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 3)):
        raise InputError(f"image must be (H, W) or (H, W, 3), got shape {img.shape}")
    if w < 1 or h < 1:
        raise InputError(f"patch size must be positive, got {w} x {h}")
    return _sample(img, *_box_maps(pair, v, x0, y0, w, h))


def _sample(img: np.ndarray, m1: np.ndarray, m2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(patch (h, w) float32 grey, valid (h, w) bool) of ``img`` at the raw pixels (m1, m2) (h, w) float32."""
    H, W = img.shape[:2]
    valid = (m1 >= 0) & (m1 <= W - 1) & (m2 >= 0) & (m2 <= H - 1)
    src = img if img.dtype in (np.uint8, np.float32) else img.astype(np.float32)
    patch = cv2.remap(src, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float32)
    if patch.ndim == 3:
        patch = patch.mean(axis=2)
    return patch, valid


def rectified_to_world(pair: RectifiedPair, uv_rect_primary, z_rect) -> np.ndarray:
    """(..., 2) rectified primary pixels and (...) rectified depths (m) -> (..., 3) world metres."""
    uv = _pixels("uv_rect_primary", uv_rect_primary)
    z = np.asarray(z_rect, dtype=np.float64)
    Pk = pair.P[0][:, :3]
    xr = np.stack([(uv[..., 0] - Pk[0, 2]) / Pk[0, 0], (uv[..., 1] - Pk[1, 2]) / Pk[1, 1], np.ones(uv.shape[:-1])],
                  axis=-1) * z[..., None]
    xc = xr @ pair.R_rect[0]  # rectified -> primary camera (R_rect^T)
    return (xc - pair.primary.t) @ pair.primary.R


@dataclass(frozen=True, eq=False)
class HandStereo:
    """One hand's patch-matched stereo measurement.

    point_world : (3,) world metres of the hand centre (the primary patch's centre at the
        matched depth); NaN unless ``ok``.
    depth_m, depth_std_m : depth along the primary camera's optical axis and its 1-sigma, metres.
    disparity_px, disparity_std_px : |rectified disparity| and its 1-sigma, pixels.
    centre_rect : (2,) rectified primary pixels of the patch's centre (where the disparity is measured).
    match : the matcher's result (score, peak ratio, reason).
    """

    point_world: np.ndarray
    depth_m: float
    depth_std_m: float
    disparity_px: float
    disparity_std_px: float
    match: PatchMatch | None
    reason: str
    centre_rect: np.ndarray | None = None

    @property
    def ok(self) -> bool:
        return self.reason == "ok"


def _failed(reason: str, match: PatchMatch | None = None) -> HandStereo:
    return HandStereo(np.full(3, np.nan), float("nan"), float("nan"), float("nan"), float("nan"), match, reason)


def disparity_window(pair: RectifiedPair, depth_range_m: tuple[float, float]) -> tuple[float, float]:
    """(lo, hi) signed rectified disparity (px, offset removed) of the depths in ``depth_range_m``."""
    z0, z1 = depth_range_m
    if not (0 < z0 < z1):
        raise InputError(f"depth_range_m must be 0 < near < far, got {depth_range_m!r}")
    a, b = pair.shift_px / z0, pair.shift_px / z1
    return (min(a, b), max(a, b))


def hand_patch_depth(pair: RectifiedPair, image_p: np.ndarray, image_s: np.ndarray, centre_px, half_size_px: float,
                     *, disparity_range_px: tuple[float, float],
                     mask_p: tuple[np.ndarray, tuple[int, int]] | None = None,
                     params: MatchParams = MatchParams()) -> HandStereo:
    """Depth of a hand by matching its primary patch along the epipolar line of the stereo view.

    Parameters
    ----------
    pair : the rectified pair.
    image_p, image_s : raw images of the primary and the stereo view ((H, W, 3) BGR or grey).
    centre_px : (2,) raw primary pixels of the hand centre (e.g. the detected blob's centroid).
    half_size_px : half the patch side, rectified pixels (the patch is 2 * half + 1 square).
    disparity_range_px : (lo, hi) signed rectified disparity to search (offset removed), e.g.
        ``disparity_window`` of a depth range, or a window around the centroids' disparity.
    mask_p : optional (mask (h, w) bool, (x0, y0) raw pixel of its top-left) of the hand in the
        primary view; the NCC then weighs the hand's pixels (dilated by 2 px) only.
    params : the matcher's gate and noise model.

    Returns
    -------
    HandStereo; ``reason`` is "ok" or why not ("out-of-image", "no-texture", "low-score",
    "ambiguous", "edge", "flat", "behind").
    """
    c = _pixels("centre_px", centre_px)
    if c.shape != (2,):
        raise InputError(f"centre_px must have shape (2,), got {c.shape}")
    if not np.isfinite(c).all():
        return _failed("no-detection")
    lo, hi = sorted(float(v) for v in disparity_range_px)
    if not (np.isfinite(lo) and np.isfinite(hi)):
        raise InputError(f"disparity_range_px must be finite, got {disparity_range_px!r}")
    r = int(max(3, round(half_size_px)))
    cr = raw_to_rectified(pair, 0, c)
    if not np.isfinite(cr).all():
        return _failed("out-of-image")
    ax = pair.axis
    # template box (rectified primary), centred on the rounded centre
    ci = [int(round(x)) for x in cr.tolist()]   # round half to even, as np.round
    img_p = np.asarray(image_p)
    if not (img_p.ndim == 2 or (img_p.ndim == 3 and img_p.shape[2] == 3)):
        raise InputError(f"image must be (H, W) or (H, W, 3), got shape {img_p.shape}")
    maps = _box_maps(pair, 0, ci[0] - r, ci[1] - r, 2 * r + 1, 2 * r + 1)  # the template's and the mask's
    tpl, valid = _sample(img_p, *maps)
    if valid.mean() < 0.9:
        return _failed("out-of-image")
    weight = None
    if mask_p is not None:
        weight = _rectified_mask(mask_p, maps, 2 * r + 1)
    # search strip in the stereo view: along the axis from (centre + offset + lo - 1) to (+ hi + 1)
    v = params.vertical_slack_px
    s_lo, length = _search_span(pair, ci[ax], r, lo, hi)
    if length < 2 * r + 4 or length > params.max_search_px:
        return _failed("out-of-image")
    img_s = np.asarray(image_s)
    if not (img_s.ndim == 2 or (img_s.ndim == 3 and img_s.shape[2] == 3)):
        raise InputError(f"image must be (H, W) or (H, W, 3), got shape {img_s.shape}")
    if ax == 0:
        strip, svalid = _sample(img_s, *_box_maps(pair, 1, s_lo, ci[1] - r - v, length, 2 * (r + v) + 1))
    else:
        strip, svalid = _sample(img_s, *_box_maps(pair, 1, ci[0] - r - v, s_lo, 2 * (r + v) + 1, length))
        tpl, strip, svalid = tpl.T, strip.T, svalid.T
        weight = None if weight is None else weight.T
    if svalid.mean() < 0.5:
        return _failed("out-of-image")
    m = match_patch(tpl, strip, weight=weight, params=params)
    if m.reason != "ok":
        return _failed(m.reason, m)
    return _matched_hand(pair, m, ci, r, s_lo)


def _search_span(pair: RectifiedPair, c_ax: int, r: int, lo: float, hi: float) -> tuple[int, int]:
    """(first rectified coordinate, length) along ``pair.axis`` of the search strip in the stereo view,
    pixels: from (centre + offset + lo - 1) to (+ hi + 1), widened by the patch half ``r`` and clipped
    to the stereo image's rectified extent. c_ax : the template's rounded centre along the axis."""
    s_lo = math.floor(c_ax + pair.offset_px + lo) - r - 1
    s_hi = math.ceil(c_ax + pair.offset_px + hi) + r + 1
    lo_img, hi_img = _rectified_extent(pair, 1, pair.axis)  # the stereo image's rectified extent along the axis
    s_lo, s_hi = max(s_lo, math.floor(lo_img) - r - 1), min(s_hi, math.ceil(hi_img) + r + 1)
    return s_lo, s_hi - s_lo + 1


def _matched_hand(pair: RectifiedPair, m: PatchMatch, ci: list[int], r: int, s_lo: int) -> HandStereo:
    """The hand's measurement from an accepted match ``m`` of the template centred on ``ci`` (2,)
    rectified primary pixels, half size ``r``, in the strip starting at ``s_lo`` along the axis."""
    ax = pair.axis
    # position of the template's first column in the strip -> stereo centre along the axis
    d = (s_lo + m.shift_px + r) - ci[ax] - pair.offset_px
    if d * pair.shift_px <= 0:
        return _failed("behind", m)
    z_rect = pair.shift_px / d
    cx, cy = m.centre_px if ax == 0 else m.centre_px[::-1]  # template (x, y) -> rectified offset
    centre_rect = np.array([ci[0] - r + cx, ci[1] - r + cy])
    X = rectified_to_world(pair, centre_rect, z_rect)
    depth = float(pair.primary.depth(X))
    std = abs(depth * m.shift_std_px / d)
    return HandStereo(X, depth, std, abs(float(d)), m.shift_std_px, m, "ok", centre_rect)


def _rectified_extent(pair: RectifiedPair, view: int, axis: int) -> tuple[float, float]:
    """(min, max) rectified coordinate along ``axis`` of the view's image border (sampled at 64 points;
    computed once per pair, view and axis)."""
    key = (view, axis)
    if key not in pair._extents:
        pair._extents[key] = _border_extent(pair, view, axis)
    return pair._extents[key]


def _border_extent(pair: RectifiedPair, view: int, axis: int) -> tuple[float, float]:
    W, H = pair.cameras[view].size_wh
    t = np.linspace(0.0, 1.0, 16)
    xs, ys, zero, one = t * (W - 1), t * (H - 1), np.zeros(16), np.ones(16)
    border = np.concatenate([np.column_stack([xs, zero]), np.column_stack([xs, one * (H - 1)]),
                             np.column_stack([zero, ys]), np.column_stack([one * (W - 1), ys])])
    r = raw_to_rectified(pair, view, border)[:, axis]
    r = r[np.isfinite(r)]
    return (float(r.min()), float(r.max())) if r.size else (np.inf, -np.inf)


def _rectified_mask(mask_p: tuple[np.ndarray, tuple[int, int]], maps: tuple[np.ndarray, np.ndarray],
                    side: int) -> np.ndarray | None:
    """The primary hand mask (raw bbox coordinates) resampled on the rectified template box (its
    ``_box_maps``, (side, side) raw pixels), dilated by 2 px."""
    mask, (mx, my) = mask_p
    mask = np.asarray(mask, dtype=bool)
    if mask.ndim != 2 or mask.size == 0:
        raise InputError(f"mask_p must be a 2-D bool mask, got shape {mask.shape}")
    m1, m2 = maps
    ix = np.round(m1).astype(np.int64) - int(mx)
    iy = np.round(m2).astype(np.int64) - int(my)
    inside = (ix >= 0) & (ix < mask.shape[1]) & (iy >= 0) & (iy < mask.shape[0])
    w = np.zeros((side, side), np.uint8)
    w[inside] = mask[iy[inside], ix[inside]]
    w = cv2.dilate(w, np.ones((5, 5), np.uint8)) > 0
    return w if w.sum() >= 9 else None
