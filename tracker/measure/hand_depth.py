"""The hands' depth of one frame: centroid triangulation or the sub-pixel patch matcher, with a reason per hand.

Owns the choice between the two hand-depth methods (``measurements.hand_depth``):
- "centroid": the blobs detected in both views are triangulated (``stereo.hands_depth_from_detections``);
- "patch": the primary hand patch is matched along the rectified epipolar line of the stereo
  view (``hand_stereo.hand_patch_depth``), searched around the centroids' disparity when the
  stereo view detected the hand too, else over the plausible depth range;
- "auto": the patch matcher where the two views see the hand from nearly the same direction (their
  rays meet at the hand at less than ``auto_max_angle_deg``: a narrow rig), the centroid where the
  matcher's gate rejects the match; the centroids where the views are far apart (a wide rig).
Each hand gets a DepthMeasurement (the wrist on its primary ray at the hand's depth) or a
reason (``REASONS``) why not.

Frames and units: world metres, raw pixels, as ``tracker.measure.stereo``. Pure apart from OpenCV.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from tracker.errors import InputError
from tracker.geometry.camera import Camera, widest_vergence_deg
from tracker.measure.detectors import HandDetection
from tracker.measure.hand_stereo import HandStereo, RectifiedPair, disparity_window, hand_patch_depth, raw_to_rectified
from tracker.measure.patch_match import MatchParams
from tracker.measure.stereo import DepthMeasurement, hands_depth_from_detections

METHODS = ("centroid", "patch", "auto")
#: why a hand has no depth (besides "ok"); "patch:<gate>" reasons are ``patch_match.REASONS``
REASONS = ("no-wrist", "not-detected:primary", "not-detected:stereo", "low-quality", "epipolar",
           "depth-implausible")


@dataclass(frozen=True)
class HandDepthParams:
    """How the hands' depth is measured.

    method : "centroid" | "patch" | "auto" (module docstring).
    auto_max_angle_deg : "auto" uses the patch matcher when the views' rays meet at the hand at
        less than this, degrees (benchmarks/README.md, "Hand and eye depth", measured the crossover).
    depth_range_m : plausible hand depths along the primary axis, metres.
    window_px : half-width of the disparity search around the centroids' disparity, pixels
        (at least ``window_frac`` of the hand's size).
    min_quality : detections below this quality are not used.
    wrist_std_floor_m : added in quadrature to the patch matcher's depth sigma for the wrist it
        places (the wrist sits 2-5 cm from the hand's centre along the primary axis, unmeasured;
        benchmarks/README.md, "Hand and eye depth", measured 0.02 m on three demo seeds).
    match : the patch matcher's gate and noise model.
    """

    method: str = "centroid"
    auto_max_angle_deg: float = 15.0
    depth_range_m: tuple[float, float] = (0.3, 10.0)
    window_px: float = 8.0
    window_frac: float = 0.5
    min_quality: float = 0.05
    wrist_std_floor_m: float = 0.02
    match: MatchParams = field(default_factory=MatchParams)

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise InputError(f"measurements.hand_depth must be one of {', '.join(METHODS)}, got {self.method!r}")
        if not (np.isfinite(self.wrist_std_floor_m) and self.wrist_std_floor_m >= 0):
            raise InputError(f"wrist_std_floor_m must be a finite number >= 0, got {self.wrist_std_floor_m!r}")
        z0, z1 = self.depth_range_m
        if not (0 < z0 < z1):
            raise InputError(f"hand depth range must be 0 < near < far metres, got {self.depth_range_m!r}")


def vergence_deg(pair: RectifiedPair, point_world) -> float:
    """Angle (degrees) between the two views' rays to a (3,) world point: how differently they see it."""
    return widest_vergence_deg(np.stack([pair.primary.center, pair.stereo.center]), point_world)


def pair_method(pair: RectifiedPair | None, params: HandDepthParams, point_world=None) -> str:
    """"centroid" or "patch": what ``params.method`` means for this pair and a hand near ``point_world``.

    "auto" takes the patch matcher when the views' rays meet at the hand (``point_world``, (3,)
    world metres, e.g. the centroids' triangulation) at less than ``params.auto_max_angle_deg``,
    or, without a point, when the optical axes are less far apart than that.
    """
    if params.method != "auto":
        return params.method
    if pair is None:
        return "centroid"
    angle = pair.angle_deg
    if point_world is not None and np.isfinite(point_world).all():
        angle = vergence_deg(pair, point_world)
    return "patch" if angle < params.auto_max_angle_deg else "centroid"


def _why_not_detected(hp: HandDetection, hs: HandDetection, wrist: np.ndarray, min_quality: float) -> str | None:
    if not np.isfinite(wrist).all():
        return "no-wrist"
    if not hp.found:
        return "not-detected:primary"
    if not hs.found:
        return "not-detected:stereo"
    if min(hp.quality, hs.quality) < min_quality:
        return "low-quality"
    return None


def patch_hand(pair: RectifiedPair, img_p, img_s, hp: HandDetection, hs: HandDetection, wrist: np.ndarray,
               params: HandDepthParams) -> tuple[DepthMeasurement | None, str, HandStereo | None]:
    """One hand by the patch matcher (the primary detection is required, the stereo one optional).

    Returns (the wrist's DepthMeasurement or None, reason, the matcher's HandStereo or None).
    """
    size = math.sqrt(max(hp.area_px, 1))
    half = min(max(0.75 * size, 6.0), 40.0)
    z_lo, z_hi = disparity_window(pair, params.depth_range_m)
    lo, hi = z_lo, z_hi
    if hs.found and hs.quality >= params.min_quality:
        cp, cs = raw_to_rectified(pair, 0, hp.centroid_px), raw_to_rectified(pair, 1, hs.centroid_px)
        d0 = float(cs[pair.axis] - cp[pair.axis] - pair.offset_px)
        w = max(params.window_px, params.window_frac * size)
        lo, hi = max(z_lo, d0 - w), min(z_hi, d0 + w)
        if not lo < hi:
            return None, "depth-implausible", None
    mask = None if hp.mask is None or hp.bbox_xywh is None else (hp.mask, hp.bbox_xywh[:2])
    r = hand_patch_depth(pair, img_p, img_s, hp.centroid_px, half, disparity_range_px=(lo, hi), mask_p=mask,
                         params=params.match)
    if not r.ok:
        return None, f"patch:{r.reason}", r
    z0, z1 = params.depth_range_m
    if not z0 <= r.depth_m <= z1:
        return None, "depth-implausible", r
    point = pair.primary.point_at_depth(wrist, r.depth_m)
    std = float(np.hypot(r.depth_std_m, params.wrist_std_floor_m))  # the wrist is not the hand
    return DepthMeasurement(point, r.depth_m, std, "hand-patch", float(abs(r.match.row_px))), "ok", r


def measure_hands(primary: Camera, stereo: Camera, pair: RectifiedPair | None, img_p: np.ndarray,
                  img_s: np.ndarray, hands_p, hands_s, wrists_px_primary, params: HandDepthParams
                  ) -> list[tuple[DepthMeasurement | None, str]]:
    """Both hands' depths by the configured method, each with a reason.

    Parameters
    ----------
    primary, stereo : the views; pair : their rectification (``rectify_pair``; None = centroids only).
    img_p, img_s : (H, W, 3) uint8 BGR images. hands_p, hands_s : M HandDetections per view.
    wrists_px_primary : (M, 2) raw primary pixels of the wrist keypoints (the hands' rays).

    Returns
    -------
    M pairs (DepthMeasurement or None, reason): "ok" with a measurement (``source`` "hand-stereo"
    for the centroids, "hand-patch" for the matcher), else one of ``REASONS`` or "patch:<gate>".
    """
    wrists = np.asarray(wrists_px_primary, dtype=np.float64).reshape(-1, 2)
    M = len(hands_p)
    if len(hands_s) != M or wrists.shape[0] != M:
        raise InputError(f"hands_p, hands_s and wrists_px_primary must hold as many hands, got "
                         f"{M}, {len(hands_s)} and {wrists.shape[0]}")
    out: list[tuple[DepthMeasurement | None, str]] = []
    # "auto" first needs only the centroids' point (which method); their depth's 1-sigma (8 more
    # triangulations per hand) only where the centroids' depth is kept
    lazy = params.method == "auto" and pair is not None
    cent = hands_depth_from_detections(primary, stereo, hands_p, hands_s, wrists, min_quality=params.min_quality,
                                       depth_std=not lazy)

    def centroid(i: int, why: str | None) -> tuple[DepthMeasurement | None, str]:
        if cent[i] is None:
            return None, why or "epipolar"
        if lazy:
            return hands_depth_from_detections(primary, stereo, hands_p[i:i + 1], hands_s[i:i + 1], wrists[i:i + 1],
                                               min_quality=params.min_quality)[0], "ok"
        return cent[i], "ok"

    for i in range(M):
        why = _why_not_detected(hands_p[i], hands_s[i], wrists[i], params.min_quality)
        method = pair_method(pair, params, None if cent[i] is None else cent[i].point_world)
        if method == "centroid" or why in ("no-wrist", "not-detected:primary") or (
                why == "low-quality" and hands_p[i].quality < params.min_quality):
            out.append(centroid(i, why))
            continue
        m = patch_hand(pair, img_p, img_s, hands_p[i], hands_s[i], wrists[i], params)[:2]
        if m[0] is None and params.method == "auto" and cent[i] is not None:
            out.append(centroid(i, why))  # the matcher's gate said no: keep the centroids' depth
        else:
            out.append(m)
    return out
