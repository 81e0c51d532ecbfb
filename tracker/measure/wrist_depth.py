"""The wrist's depth in hands mode: the hand's depth and the wrist keypoints' own stereo, combined.

With ``measurements.wrists = "hands"`` two things measure a wrist's depth along the primary axis:
the hand centre's stereo depth (placed on the wrist keypoint's ray: the hand stands for the
wrist, a few cm off along the forearm) and, where both views give the wrist keypoint, that
keypoint's own two-view depth. Each is a Gaussian measurement of the same depth; this module
combines them by their variances. On a narrow rig the keypoints' depth is poor (cm per pixel of
disparity) and the hand's wins; on a wide one the keypoints' is the better one.
Depths are camera-z metres of the primary view.
"""

from __future__ import annotations

import numpy as np

#: 1-sigma, metres, of the hand centre's depth taken as the wrist's depth, beyond the hand's own
#: measurement noise: the hand centre lies 7-8 cm from the wrist along the hand, which projects on
#: the primary axis by the hand's direction. On the shared videos the centroid-triangulated hand
#: against the reference wrist is 23-55 mm (median 40 mm) off over the 12 ordered pairs
#: (benchmarks/README.md, "Sub-pixel hand stereo"), a 1-sigma of about 0.04 / 0.674 = 0.06 m.
HAND_AS_WRIST_STD_M = 0.06


def hand_as_wrist_std(hand_std_m: np.ndarray) -> np.ndarray:
    """The 1-sigma (metres) of a hand's depth taken as its wrist's: the hand's own 1-sigma and
    ``HAND_AS_WRIST_STD_M`` in quadrature. (M,) in, (M,) out."""
    return np.hypot(hand_std_m, HAND_AS_WRIST_STD_M)


def fuse_depths(z_a: np.ndarray, std_a: np.ndarray, z_b: np.ndarray, std_b: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """Inverse-variance combination of two depth measurements of the same points.

    z_a, std_a, z_b, std_b : (M,) depths and their 1-sigmas, metres; NaN (or a sigma that is not
    a finite number > 0) = that measurement is missing. Returns (z, std), (M,) each: the combined
    depth and its 1-sigma; the one present where the other is missing; NaN where both are.
    """
    za, sa, zb, sb = (np.asarray(x, dtype=np.float64).reshape(-1) for x in (z_a, std_a, z_b, std_b))
    ok_a = np.isfinite(za) & np.isfinite(sa) & (sa > 0)
    ok_b = np.isfinite(zb) & np.isfinite(sb) & (sb > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        wa = np.where(ok_a, 1.0 / sa**2, 0.0)
        wb = np.where(ok_b, 1.0 / sb**2, 0.0)
        w = wa + wb
        z = (wa * np.where(ok_a, za, 0.0) + wb * np.where(ok_b, zb, 0.0)) / w
        s = 1.0 / np.sqrt(w)
    none = ~(ok_a | ok_b)
    return np.where(none, np.nan, z), np.where(none, np.nan, s)
