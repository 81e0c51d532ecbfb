"""Hand and eye detectors on camera images (OpenCV + numpy).

Owns the pixel-level detection of the two things the method measures by stereo: the hands
(skin-coloured blobs beyond the wrists, paper section 1.2) and the eyes (for the depth of N
when one hand is hidden, section 1.5). Outputs are raw (distorted) pixel coordinates of the
image handed in, origin at the top-left pixel's centre (OpenCV convention); NaN = not found.
No camera geometry here (that is ``tracker.measure.stereo`` / ``tracker.geometry.camera``), no IO, no rerun.

Hands
    Keypoint-guided skin blob. The forearm direction u = (wrist - elbow) / |wrist - elbow| and
    a scale S (the forearm's image length, or a larger length handed in when the forearm is
    foreshortened) define a disc of radius ``hand_radius * S`` centred ``hand_offset * S``
    beyond the wrist. Only skin pixels (YCrCb box) in that disc and on the hand side of the
    wrist line ``(p - wrist) . u >= -wrist_margin * S`` are kept, so the forearm, a bare torso
    or a face are cut off; pixels inside an ``avoid_polygon_px`` (the torso predicted from the
    shoulders) are removed unless the wrist itself lies inside it. The largest blob near the
    predicted hand centre wins. All work is done on a crop, shrunk to at most
    ``max_work_px`` on a side, so a call costs about a millisecond at any image size.

Eyes
    In order of preference: the keypoint model's eyes; OpenCV Haar cascades (frontal face,
    then eyes in the face's upper half); a dark-blob fallback (two dark blobs, one per half,
    in the eye band of the face, the face being the Haar box or else the largest skin blob of
    the search region). Search only a region predicted from the shoulders/neck
    (``search_xywh``): Haar costs ~80 ms on a 640x480 frame and a few ms on 160x160.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np

from tracker.errors import InputError
from tracker.measure.detector_kernels import search_keep

log = logging.getLogger(__name__)

#: keypoint layout of tracker.io.keypoints: per view (9, 2) pixels and (9,) confidences
KP_R_WRIST, KP_R_ELBOW, KP_R_SHOULDER, KP_L_SHOULDER, KP_L_ELBOW, KP_L_WRIST, KP_R_EYE, KP_L_EYE, KP_NOSE = range(9)
N_KEYPOINTS = 9


# ============================================================================ hands
@dataclass(frozen=True)
class HandParams:
    """Tuning of the keypoint-guided skin detector. Lengths are fractions of the scale S (px).

    skin_cr, skin_cb : inclusive YCrCb chroma box of skin (0..255, OpenCV's 8-bit YCrCb).
    skin_y_min : minimum luma (drops dark shadows whose chroma is noisy).
    hand_offset : predicted hand centre = wrist + hand_offset * S * u.
    hand_radius : radius of the disc searched around the predicted centre.
    wrist_margin : pixels up to this far behind the wrist line are kept (the wrist's own skin).
    min_area_frac : blobs smaller than ``min_area_frac * S**2`` are ignored.
    min_forearm_px : below this the elbow -> wrist direction is not trusted (no cut at the wrist).
    default_scale_px : S when neither the elbow nor a scale is given.
    max_work_px : the crop is shrunk so that its longer side is at most this (speed).
    min_conf : keypoints below this confidence are treated as unseen (``detect_hands``).
    """

    skin_cr: tuple[int, int] = (135, 180)
    skin_cb: tuple[int, int] = (80, 130)
    skin_y_min: int = 40
    hand_offset: float = 0.25
    hand_radius: float = 0.45
    wrist_margin: float = 0.04
    min_area_frac: float = 0.01
    min_forearm_px: float = 6.0
    default_scale_px: float = 60.0
    max_work_px: int = 96
    min_conf: float = 0.05

    def __post_init__(self) -> None:
        for name in ("hand_radius", "min_area_frac", "default_scale_px", "min_forearm_px"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise InputError(f"HandParams.{name} must be a positive finite number, got {v!r}")
        if self.max_work_px < 16:
            raise InputError(f"HandParams.max_work_px must be >= 16, got {self.max_work_px!r}")


@dataclass(frozen=True, eq=False)
class HandDetection:
    """One hand found (or not) in one image.

    centroid_px : (2,) float64 raw pixels of the blob's centroid; NaN if none.
    bbox_xywh : blob bounding box (x, y, w, h) in image pixels, or None.
    area_px : blob area in image pixels (0 if none).
    quality : in [0, 1]; 0 if none. Falls when the blob is small for the scale, far from the
        predicted centre, or when the wrist lies on the torso (hand and body indistinguishable).
    mask : (h, w) bool blob mask in bbox coordinates, or None.
    """

    centroid_px: np.ndarray
    bbox_xywh: tuple[int, int, int, int] | None
    area_px: int
    quality: float
    mask: np.ndarray | None = None

    @property
    def found(self) -> bool:
        c = self.centroid_px
        return math.isfinite(c[0]) and math.isfinite(c[1])

    @staticmethod
    def none() -> "HandDetection":
        return HandDetection(np.full(2, np.nan), None, 0, 0.0, None)


def _check_image(image_bgr) -> np.ndarray:
    img = np.asarray(image_bgr)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise InputError(f"image_bgr must be a (H, W, 3) uint8 BGR image, got shape {img.shape} dtype {img.dtype}")
    return img


def _point(name: str, value) -> np.ndarray:
    """(2,) float64 or a NaN pair for None."""
    if value is None:
        return np.full(2, np.nan)
    p = np.asarray(value, dtype=np.float64)
    if p.shape != (2,):
        raise InputError(f"{name} must have shape (2,), got {p.shape}")
    return p


def skin_mask(image_bgr: np.ndarray, params: HandParams = HandParams()) -> np.ndarray:
    """(H, W) uint8 mask (255 = skin) of a BGR image by a YCrCb box."""
    return _skin(_check_image(image_bgr), params)


def _skin(img: np.ndarray, params: HandParams) -> np.ndarray:
    """``skin_mask`` of a checked image."""
    return cv2.inRange(cv2.cvtColor(img, cv2.COLOR_BGR2YCrCb), *_skin_box(params))


@lru_cache(maxsize=8)
def _skin_box(params: HandParams) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) (3,) uint8 YCrCb bounds of skin."""
    return (np.array([params.skin_y_min, params.skin_cr[0], params.skin_cb[0]], np.uint8),
            np.array([255, params.skin_cr[1], params.skin_cb[1]], np.uint8))


class _Disc(NamedTuple):
    """Where the hand is searched, image pixels: forearm direction u (2,) or None, scale S,
    predicted hand centre c0 (2,), disc radius r."""

    u: np.ndarray | None
    S: float
    c0: np.ndarray
    r: float


class _Work(NamedTuple):
    """The work crop: image box [x0, x1) x [y0, y1) (pixels), shrink f <= 1, work pixels per image pixel fx, fy."""

    x0: int
    y0: int
    x1: int
    y1: int
    f: float
    fx: float
    fy: float


def _hand_disc(w: np.ndarray, e: np.ndarray, params: HandParams, scale_px: float | None) -> _Disc:
    """The search disc from the wrist w (2,) and elbow e (2,) (raw pixels, e may be NaN)."""
    u = None
    fore = w - e
    fore_len = float(np.hypot(*fore)) if np.isfinite(fore).all() else np.nan
    if np.isfinite(fore_len) and fore_len >= params.min_forearm_px:
        u = fore / fore_len
    S = scale_px if scale_px is not None and np.isfinite(scale_px) and scale_px > 0 else (
        fore_len if u is not None else params.default_scale_px)
    S = max(float(S), params.min_forearm_px)
    c0 = w + (params.hand_offset * S * u if u is not None else 0.0)
    r = params.hand_radius * S
    return _Disc(u, S, c0, r)


def _work_crop(img: np.ndarray, disc: _Disc, params: HandParams) -> tuple[np.ndarray, _Work] | None:
    """(crop (h, w, 3) uint8 BGR shrunk to at most ``params.max_work_px`` a side, its box), or None under 2 px."""
    H, W = img.shape[:2]
    c0, r = disc.c0, disc.r
    # crop: the disc around the predicted centre (it contains the wrist by construction when u is set)
    x0, y0 = int(np.floor(c0[0] - r)), int(np.floor(c0[1] - r))
    x1, y1 = int(np.ceil(c0[0] + r)) + 1, int(np.ceil(c0[1] + r)) + 1
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
    if x1 - x0 < 2 or y1 - y0 < 2:
        return None
    crop = img[y0:y1, x0:x1]
    f = min(1.0, params.max_work_px / max(x1 - x0, y1 - y0))  # work scale (<= 1)
    if f < 1.0:
        crop = cv2.resize(crop, (max(2, round((x1 - x0) * f)), max(2, round((y1 - y0) * f))),
                          interpolation=cv2.INTER_AREA)
    fx = crop.shape[1] / (x1 - x0)
    fy = crop.shape[0] / (y1 - y0)
    return crop, _Work(x0, y0, x1, y1, f, fx, fy)


def _search_mask(skin: np.ndarray, work: _Work, disc: _Disc, w: np.ndarray, params: HandParams,
                 avoid_polygon_px: np.ndarray | None) -> tuple[np.ndarray, bool]:
    """(keep (h, w) bool in work pixels: in the disc, on the hand side of the wrist line, off the
    avoided polygon; whether the wrist w (2,) lies inside that polygon)."""
    x0, y0, _, _, _, fx, fy = work
    u, S, c0, r = disc
    # geometry masks in work coordinates: pixel centre (i, j) -> image (x0 + (j + .5)/fx - .5, ...)
    hh, ww = skin.shape
    wx, wy = float(w[0]), float(w[1])
    cut = u is not None
    ux, uy = (float(u[0]), float(u[1])) if cut else (0.0, 0.0)
    keep = search_keep(hh, ww, x0, y0, fx, fy, float(c0[0]), float(c0[1]), r * r, cut, ux, uy, wx, wy,
                       -params.wrist_margin * S)
    on_torso = False
    poly = avoid_polygon_px   # (P >= 3, 2) float64, checked by detect_hand
    if poly is not None:
        pts = poly.tolist()
        if all(math.isfinite(a) and math.isfinite(b) for a, b in pts):
            on_torso = cv2.pointPolygonTest(poly.astype(np.float32), (wx, wy), False) >= 0
            if not on_torso:
                # work pixels in 1/16 (fillPoly's shift 4), rounded half to even as np.round
                pw = np.array([[round(((a - x0 + 0.5) * fx - 0.5) * 16), round(((b - y0 + 0.5) * fy - 0.5) * 16)]
                               for a, b in pts], dtype=np.int32)
                # the polygon's pixels are cleared in keep itself (a bool array is one byte a pixel)
                cv2.fillPoly(keep.view(np.uint8), [pw], 0, shift=4)
    return keep, on_torso


_KERNEL_3 = np.ones((3, 3), np.uint8)


def _blob_detection(skin: np.ndarray, work: _Work, disc: _Disc, params: HandParams, image_hw: tuple[int, int],
                    on_torso: bool) -> HandDetection:
    """The best hand blob of ``skin`` ((h, w) uint8 work mask, 255 = kept skin), reported in image pixels."""
    H, W = image_hw
    x0, y0, _, _, f, fx, fy = work
    S, c0, r = disc.S, disc.c0, disc.r
    hh, ww = skin.shape
    k = 3 if min(hh, ww) >= 24 else 1
    if k > 1:
        skin = cv2.morphologyEx(skin, cv2.MORPH_OPEN, _KERNEL_3)
        skin = cv2.morphologyEx(skin, cv2.MORPH_CLOSE, _KERNEL_3)
    n, labels, stats, cents = cv2.connectedComponentsWithStats(skin, connectivity=8)
    if n <= 1:
        return HandDetection.none()
    area_img = stats[1:, cv2.CC_STAT_AREA] / (fx * fy)
    cx = x0 + (cents[1:, 0] + 0.5) / fx - 0.5
    cy = y0 + (cents[1:, 1] + 0.5) / fy - 0.5
    dist = np.hypot(cx - c0[0], cy - c0[1]) / r
    score = area_img * np.exp(-0.5 * (dist / 0.6) ** 2)
    score[area_img < params.min_area_frac * S * S] = 0.0
    best = int(np.argmax(score))
    if score[best] <= 0.0:
        return HandDetection.none()
    lab = best + 1
    bx, by, bw, bh = (int(v) for v in stats[lab, :4])
    mask_work = labels[by:by + bh, bx:bx + bw] == lab
    X0 = x0 + math.floor(bx / fx)
    Y0 = y0 + math.floor(by / fy)
    X1 = min(W, x0 + math.ceil((bx + bw) / fx))
    Y1 = min(H, y0 + math.ceil((by + bh) / fy))
    if f < 1.0:
        mask = cv2.resize(mask_work.astype(np.uint8), (X1 - X0, Y1 - Y0), interpolation=cv2.INTER_NEAREST) > 0
    else:
        mask = mask_work
    # quality: enough area for a hand at this scale (a hand covers ~0.1 S^2), near the prediction
    expected = 0.1 * S * S
    q = min(1.0, float(area_img[best]) / expected) * float(np.exp(-0.5 * (dist[best] / 0.8) ** 2))
    if on_torso:
        q *= 0.3
    return HandDetection(np.array([cx[best], cy[best]]), (X0, Y0, X1 - X0, Y1 - Y0),
                         int(round(area_img[best])), min(max(q, 0.0), 1.0), mask)


def detect_hand(image_bgr: np.ndarray, wrist_px, elbow_px=None, *, params: HandParams = HandParams(),
                scale_px: float | None = None, avoid_polygon_px=None) -> HandDetection:
    """Find the hand beyond a wrist as a skin blob.

    Parameters
    ----------
    image_bgr : (H, W, 3) uint8 BGR image.
    wrist_px : (2,) raw pixels of the wrist keypoint; NaN -> no detection.
    elbow_px : (2,) raw pixels of the elbow, or None/NaN: without it the disc is centred on the
        wrist and nothing is cut at the wrist line.
    params : detector tuning.
    scale_px : the scale S in pixels (about the forearm's length); default: the image length
        of the forearm, or ``params.default_scale_px`` without an elbow.
    avoid_polygon_px : (P, 2) pixels of a polygon (e.g. the torso) whose skin is never the hand,
        unless the wrist itself lies inside it.

    Returns
    -------
    HandDetection (``HandDetection.none()`` when nothing skin-coloured is found).
    """
    img = _check_image(image_bgr)
    w = _point("wrist_px", wrist_px)
    e = _point("elbow_px", elbow_px)
    if not np.isfinite(w).all():
        return HandDetection.none()
    poly = None
    if avoid_polygon_px is not None:
        poly = np.asarray(avoid_polygon_px, dtype=np.float64)
        if poly.ndim != 2 or poly.shape[1] != 2 or poly.shape[0] < 3:
            raise InputError(f"avoid_polygon_px must have shape (P >= 3, 2), got {poly.shape}")
    return _detect_hand(img, w, e, params, scale_px, poly)


def _detect_hand(img: np.ndarray, w: np.ndarray, e: np.ndarray, params: HandParams, scale_px: float | None,
                 poly: np.ndarray | None) -> HandDetection:
    """``detect_hand`` of a checked image, a finite wrist w (2,), an elbow e (2,) (NaN = none) and
    an avoided polygon (P >= 3, 2) float64 or None."""
    disc = _hand_disc(w, e, params, scale_px)
    cropped = _work_crop(img, disc, params)
    if cropped is None:
        return HandDetection.none()
    crop, work = cropped
    skin = _skin(crop, params)
    keep, on_torso = _search_mask(skin, work, disc, w, params, poly)
    skin[~keep] = 0
    return _blob_detection(skin, work, disc, params, img.shape[:2], on_torso)


def _check_keypoints(uv_px, conf) -> tuple[np.ndarray, np.ndarray]:
    uv = np.asarray(uv_px, dtype=np.float64)
    c = np.asarray(conf, dtype=np.float64)
    if uv.shape != (N_KEYPOINTS, 2) or c.shape != (N_KEYPOINTS,):
        raise InputError(f"keypoints must be uv_px (9, 2) and conf (9,) (keypoints_io layout), "
                         f"got {uv.shape} and {c.shape}")
    return uv, c


def _seen_shoulders(uv_px, conf, min_conf: float):
    """(uv (9, 2), seen (9,), right shoulder (2,), left shoulder (2,)) or None if a shoulder is unseen."""
    uv, c = _check_keypoints(uv_px, conf)
    ok = np.isfinite(uv).all(axis=1) & (np.nan_to_num(c) >= min_conf)
    if not (ok[KP_R_SHOULDER] and ok[KP_L_SHOULDER]):
        return None
    return uv, ok, uv[KP_R_SHOULDER], uv[KP_L_SHOULDER]


def torso_polygon(uv_px, conf, *, min_conf: float = 0.05) -> np.ndarray | None:
    """(4, 2) pixels of the torso predicted from the shoulders, or None when a shoulder is unseen.

    The shoulder line, shrunk by 15 % at each end, swept away from the head (the eyes/nose, or
    image-down without them) by 1.3 shoulder widths (at least 0.9 of an upper arm's length).
    """
    uv, c = _check_keypoints(uv_px, conf)
    return _torso_polygon(uv, _seen(uv, c, min_conf))


def _seen(uv: np.ndarray, c: np.ndarray, min_conf: float) -> list[bool]:
    """(9,) whether each keypoint is seen: finite pixels and a confidence >= min_conf (NaN counts as 0)."""
    fin = np.isfinite(uv)
    ok = fin[:, 0] & fin[:, 1] & ((c >= min_conf) | (np.isnan(c) & (0.0 >= min_conf)))
    return ok.tolist()


def _torso_polygon(uv: np.ndarray, ok: list[bool]) -> np.ndarray | None:
    """``torso_polygon`` of checked keypoints uv (9, 2) and their seen flags (9,)."""
    if not (ok[KP_R_SHOULDER] and ok[KP_L_SHOULDER]):
        return None
    p = uv.tolist()
    (rx, ry), (lx, ly) = p[KP_R_SHOULDER], p[KP_L_SHOULDER]
    nx, ny = 0.5 * (rx + lx), 0.5 * (ry + ly)
    ax, ay = lx - rx, ly - ry
    width = float(np.hypot(ax, ay))
    dx, dy = (0.0, 1.0) if width < 1e-9 else (-ay / width, ax / width)
    head = [p[j] for j in (KP_R_EYE, KP_L_EYE, KP_NOSE) if ok[j]]
    if head:
        hx, hy = head[0]
        for q in head[1:]:
            hx, hy = hx + q[0], hy + q[1]
        hx, hy = hx / len(head), hy / len(head)
        if (hx - nx) * dx + (hy - ny) * dy > 0:
            dx, dy = -dx, -dy
    elif dy < 0:
        dx, dy = -dx, -dy
    upper = [float(np.hypot(p[e][0] - p[s][0], p[e][1] - p[s][1]))
             for s, e in ((KP_R_SHOULDER, KP_R_ELBOW), (KP_L_SHOULDER, KP_L_ELBOW)) if ok[s] and ok[e]]
    height = max(1.3 * width, 0.9 * max(upper) if upper else 0.0)
    a = (rx + 0.15 * ax, ry + 0.15 * ay)
    b = (lx - 0.15 * ax, ly - 0.15 * ay)
    return np.array([a, b, (b[0] + height * dx, b[1] + height * dy), (a[0] + height * dx, a[1] + height * dy)])


def detect_hands(image_bgr: np.ndarray, uv_px, conf, *, params: HandParams = HandParams()
                 ) -> tuple[HandDetection, HandDetection]:
    """Detect both hands guided by one view's keypoints.

    Parameters
    ----------
    image_bgr : (H, W, 3) uint8 BGR image.
    uv_px : (9, 2) raw pixels in the keypoints_io layout (RWrist, RElbow, RShoulder, LShoulder,
        LElbow, LWrist, REye, LEye, Nose); NaN = unseen.
    conf : (9,) confidences in [0, 1]; below ``params.min_conf`` counts as unseen.

    Returns
    -------
    (right, left) HandDetection. The scale S of each side is the larger of the forearm's image
    length and 0.75 of the upper arm's (a forearm pointing at the camera looks short).
    """
    img = _check_image(image_bgr)
    uv, c = _check_keypoints(uv_px, conf)
    ok = _seen(uv, c, params.min_conf)
    torso = _torso_polygon(uv, ok)
    out = []
    for wi, ei, si in ((KP_R_WRIST, KP_R_ELBOW, KP_R_SHOULDER), (KP_L_WRIST, KP_L_ELBOW, KP_L_SHOULDER)):
        if not ok[wi]:
            out.append(HandDetection.none())
            continue
        scale = None
        if ok[ei]:
            scale = float(np.hypot(*(uv[wi] - uv[ei])))
            if ok[si]:
                scale = max(scale, 0.75 * float(np.hypot(*(uv[ei] - uv[si]))))
        out.append(_detect_hand(img, uv[wi], uv[ei] if ok[ei] else np.full(2, np.nan), params, scale, torso))
    return out[0], out[1]


# ============================================================================ eyes
@dataclass(frozen=True, eq=False)
class EyeDetection:
    """Both eyes found (or not) in one image.

    eyes_px : (2, 2) float64 raw pixels of the right and left eye centres. The subject's right
        eye is on the image left for a subject facing the camera. NaN rows = not found.
    face_xywh : face box (x, y, w, h) in image pixels, or None.
    method : "keypoints" | "haar" | "dark-blob" | "none".
    quality : in [0, 1]; 0 if none.
    """

    eyes_px: np.ndarray
    face_xywh: tuple[int, int, int, int] | None
    method: str
    quality: float

    @property
    def found(self) -> bool:
        return bool(np.isfinite(self.eyes_px).all())

    @staticmethod
    def none() -> "EyeDetection":
        return EyeDetection(np.full((2, 2), np.nan), None, "none", 0.0)


@lru_cache(maxsize=4)
def _cascade(name: str) -> cv2.CascadeClassifier:
    """Load an OpenCV Haar cascade once (cached per process)."""
    path = Path(cv2.data.haarcascades) / name
    cc = cv2.CascadeClassifier(str(path))
    if cc.empty():
        raise InputError(f"{path}: cannot load Haar cascade (opencv-python-headless >= 4.10, < 5 ships it)")
    return cc


def _clip_box(box, W: int, H: int) -> tuple[int, int, int, int] | None:
    x, y, w, h = (int(round(v)) for v in box)
    x0, y0, x1, y1 = max(x, 0), max(y, 0), min(x + w, W), min(y + h, H)
    if x1 - x0 < 8 or y1 - y0 < 8:
        return None
    return x0, y0, x1 - x0, y1 - y0


def _haar_eyes(gray: np.ndarray, face: tuple[int, int, int, int]) -> np.ndarray | None:
    """(2, 2) eye centres (image-left first) from the eye cascade within a face box, or None."""
    fx, fy, fw, fh = face
    top = gray[fy:fy + int(0.6 * fh), fx:fx + fw]
    mn = max(6, fw // 8)
    eyes = _cascade("haarcascade_eye.xml").detectMultiScale(top, scaleFactor=1.1, minNeighbors=3,
                                                            minSize=(mn, mn), maxSize=(fw // 2, fw // 2))
    if len(eyes) < 2:
        return None
    cen = np.array([[fx + x + w / 2.0 - 0.5, fy + y + h / 2.0 - 0.5] for x, y, w, h in eyes])
    best, best_cost = None, np.inf
    for i in range(len(cen)):
        for j in range(len(cen)):
            if i == j or cen[i, 0] >= cen[j, 0]:
                continue
            sep = (cen[j, 0] - cen[i, 0]) / fw
            if not 0.2 <= sep <= 0.7:
                continue
            cost = abs(cen[j, 1] - cen[i, 1]) / fh + abs(sep - 0.4) + abs(0.5 * (cen[i, 0] + cen[j, 0]) - (fx + fw / 2)) / fw
            if cost < best_cost:
                best, best_cost = np.stack([cen[i], cen[j]]), cost
    return best


def _dark_blob_eyes(gray: np.ndarray, face: tuple[int, int, int, int]) -> np.ndarray | None:
    """(2, 2) centres of the two darkest blobs, one in each half of the face's eye band, or None."""
    fx, fy, fw, fh = face
    bx0, bx1 = fx + int(0.08 * fw), fx + int(np.ceil(0.92 * fw))
    by0, by1 = fy + int(0.15 * fh), fy + int(np.ceil(0.6 * fh))
    band = gray[by0:by1, bx0:bx1]
    if band.size < 16:
        return None
    thr = min(float(np.percentile(band, 6)) + 10.0, float(np.median(band)) - 25.0)
    dark = (band <= thr).astype(np.uint8)
    n, _, stats, cents = cv2.connectedComponentsWithStats(dark, connectivity=8)
    face_area = fw * fh
    cand = [(cents[k, 0] + bx0, cents[k, 1] + by0, stats[k, cv2.CC_STAT_AREA]) for k in range(1, n)
            if 0.0008 * face_area <= stats[k, cv2.CC_STAT_AREA] <= 0.06 * face_area
            and stats[k, cv2.CC_STAT_WIDTH] <= 0.35 * fw]
    mid = fx + fw / 2.0
    left = [p for p in cand if p[0] < mid]
    right = [p for p in cand if p[0] >= mid]
    best, best_cost = None, np.inf
    for a in left:
        for b in right:
            sep = (b[0] - a[0]) / fw
            if not 0.2 <= sep <= 0.75:
                continue
            cost = abs(b[1] - a[1]) / fh + 0.5 * abs(sep - 0.42) + abs(0.5 * (a[0] + b[0]) - mid) / fw \
                + 0.2 * abs(a[2] - b[2]) / max(a[2], b[2])
            if cost < best_cost:
                best, best_cost = np.array([[a[0], a[1]], [b[0], b[1]]], dtype=np.float64), cost
    return best


def _skin_face(img: np.ndarray, region: tuple[int, int, int, int]) -> tuple[int, int, int, int] | None:
    """Bounding box (image pixels) of the largest skin blob in a region, or None."""
    x, y, w, h = region
    skin = skin_mask(img[y:y + h, x:x + w])
    # close the eyes' holes so the face is one blob
    skin = cv2.morphologyEx(skin, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    n, _, stats, _ = cv2.connectedComponentsWithStats(skin, connectivity=8)
    if n <= 1:
        return None
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    if stats[k, cv2.CC_STAT_AREA] < 0.02 * w * h or stats[k, cv2.CC_STAT_AREA] < 64:
        return None
    sx, sy, sw, sh = (int(v) for v in stats[k, :4])
    return x + sx, y + sy, sw, sh


def detect_eyes(image_bgr: np.ndarray, *, search_xywh=None, keypoints_eyes_px=None,
                keypoints_quality: float = 1.0, use_haar: bool = True) -> EyeDetection:
    """Find both eyes.

    Parameters
    ----------
    image_bgr : (H, W, 3) uint8 BGR image.
    search_xywh : (x, y, w, h) image region to search (predicted from the shoulders/neck);
        default the whole image (slow with Haar: ~80 ms at 640x480).
    keypoints_eyes_px : (2, 2) raw pixels of the right and left eye from the keypoint model; used
        as they are when both are finite.
    keypoints_quality : quality reported for keypoint eyes (e.g. their mean confidence).
    use_haar : try the Haar cascades before the dark-blob fallback.

    Returns
    -------
    EyeDetection; ``method`` says which path found them ("none" with NaN eyes otherwise).
    """
    if keypoints_eyes_px is not None:
        kp = np.asarray(keypoints_eyes_px, dtype=np.float64)
        if kp.shape != (2, 2):
            raise InputError(f"keypoints_eyes_px must have shape (2, 2), got {kp.shape}")
        if np.isfinite(kp).all():
            return EyeDetection(kp.copy(), None, "keypoints", float(np.clip(keypoints_quality, 0.0, 1.0)))
    img = _check_image(image_bgr)
    H, W = img.shape[:2]
    if search_xywh is None:
        region = (0, 0, W, H)
    else:
        if len(search_xywh) != 4 or not np.isfinite(np.asarray(search_xywh, dtype=np.float64)).all():
            raise InputError(f"search_xywh must be 4 finite numbers (x, y, w, h), got {search_xywh!r}")
        region = _clip_box(search_xywh, W, H)
        if region is None:
            return EyeDetection.none()
    rx, ry, rw, rh = region
    gray = cv2.cvtColor(img[ry:ry + rh, rx:rx + rw], cv2.COLOR_BGR2GRAY)
    face = None
    if use_haar:
        eq = cv2.equalizeHist(gray)
        mn = max(20, min(rw, rh) // 5)
        faces = _cascade("haarcascade_frontalface_default.xml").detectMultiScale(
            eq, scaleFactor=1.1, minNeighbors=4, minSize=(mn, mn))
        if len(faces):
            fx, fy, fw, fh = max(faces, key=lambda b: b[2] * b[3])
            face = (int(fx), int(fy), int(fw), int(fh))  # region coordinates
            eyes = _haar_eyes(eq, face)
            if eyes is not None:
                return EyeDetection(eyes + [rx, ry], (face[0] + rx, face[1] + ry, face[2], face[3]), "haar", 0.9)
    if face is None:
        sf = _skin_face(img, region)
        if sf is None:
            return EyeDetection.none()
        face = (sf[0] - rx, sf[1] - ry, sf[2], sf[3])
    eyes = _dark_blob_eyes(gray, face)
    face_img = (face[0] + rx, face[1] + ry, face[2], face[3])
    if eyes is None:
        return EyeDetection(np.full((2, 2), np.nan), face_img, "none", 0.0)
    return EyeDetection(eyes + [rx, ry], face_img, "dark-blob", 0.5)


def eye_search_region(uv_px, conf, *, min_conf: float = 0.05) -> tuple[int, int, int, int] | None:
    """(x, y, w, h) square above the shoulder midpoint where the face should be, or None.

    Centred 0.55 shoulder widths from N towards the head (the eyes/nose keypoints when seen,
    image-up otherwise), side 1.1 shoulder widths.
    """
    seen = _seen_shoulders(uv_px, conf, min_conf)
    if seen is None:
        return None
    uv, ok, rs, ls = seen
    neck = 0.5 * (rs + ls)
    width = float(np.hypot(*(ls - rs)))
    head = [uv[j] for j in (KP_R_EYE, KP_L_EYE, KP_NOSE) if ok[j]]
    if head:
        centre = np.mean(head, axis=0)
        side = max(1.1 * width, 2.5 * float(np.hypot(*(centre - neck))))
    else:
        centre = neck + np.array([0.0, -0.55 * width])
        side = 1.1 * width
    side = max(side, 16.0)
    return (int(round(centre[0] - side / 2)), int(round(centre[1] - side / 2)), int(round(side)), int(round(side)))
