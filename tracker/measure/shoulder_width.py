"""The recording's shoulder width from the two shoulder keypoints' stereo depths (primary mode).

Primary mode measures N from the shoulders' stereo depths where the eyes are not seen
(``measurements.neck``): each shoulder keypoint on its primary ray at its own two-view depth.
The same two points, taken apart instead of averaged, give the shoulder width in metres, which
fixes the body scale L of a hypothesis (``L * shoulder_width_cm / 100``) where the closing L of
the chains and the N depth leave it to the proportions (benchmarks/README.md, "Shoulder width").
World metres.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from tracker.geometry.camera import Camera
from tracker.geometry.skeleton import Joint
from tracker.measure.joint_stereo import stereo_points

#: fewest frames with both shoulders' stereo depths for a width
WIDTH_MIN_FRAMES = 20
#: the width is not used when its robust spread over the frames exceeds this share of it (a
#: narrow rig's shoulder depths: the per-frame width is then noise, 50-100 % on 7-10 cm rigs)
WIDTH_MAX_REL_SPREAD = 0.25


def shoulder_points(uv_px: Sequence[np.ndarray], primary: Camera, stereo: Camera, ip: int, is_: int, *,
                    pixel_std_px: float = 2.0) -> np.ndarray:
    """(T, 2, 3) right/left shoulder points, world metres: each shoulder keypoint on its primary
    ray at its two-view depth; NaN where a view misses it or the depth is not valid.

    uv_px : per frame (V, 7, 2) raw pixels of the skeleton joints (``Measurement.uv_px``), NaN unseen.
    primary, stereo : the pair's cameras; ip, is_ : their indices in V.
    """
    return stereo_points(uv_px, primary, stereo, ip, is_, (int(Joint.R_SHOULDER), int(Joint.L_SHOULDER)),
                         pixel_std_px=pixel_std_px)[0]


def measured_shoulder_width(points: np.ndarray, *, min_frames: int = WIDTH_MIN_FRAMES,
                            max_rel_spread: float = WIDTH_MAX_REL_SPREAD) -> tuple[float, float, int] | None:
    """The recording's shoulder width from the shoulder points (:func:`shoulder_points`, (T, 2, 3)
    world metres): the distance between the two points of each frame that has both.

    Returns (median_m, spread_m, n_frames): the median width (metres), 1.4826 times its median
    absolute deviation (metres) and the frames used; None with fewer than ``min_frames`` frames
    or a spread above ``max_rel_spread`` times the median.
    """
    both = np.isfinite(points).all(axis=(1, 2))
    return width_stats(np.linalg.norm(points[both, 0] - points[both, 1], axis=1), min_frames=min_frames,
                       max_rel_spread=max_rel_spread)


def _median(x: np.ndarray) -> float:
    """``np.median`` of a 1-D finite array, by one sort (np.median's overhead is 4-5x a sort of a
    few hundred values, and the online tracker takes this every frame)."""
    s = np.sort(x)
    n = s.size
    return float(s[n // 2]) if n % 2 else float((s[n // 2 - 1] + s[n // 2]) / 2.0)


def width_stats(w: np.ndarray, *, min_frames: int = WIDTH_MIN_FRAMES,
                max_rel_spread: float = WIDTH_MAX_REL_SPREAD) -> tuple[float, float, int] | None:
    """:func:`measured_shoulder_width` of per-frame widths ``w`` (metres, finite)."""
    if w.size < min_frames:
        return None
    med = _median(w)
    spread = 1.4826 * _median(np.abs(w - med))
    if not med > 0 or spread > max_rel_spread * med:
        return None
    return med, spread, int(w.size)
