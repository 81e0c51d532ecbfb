"""A population prior on the body scale L of the detector's keypoint skeleton.

L is the keypoint chain ``2 forearm + 2 upper arm + shoulder width`` over the default skeleton's
(``geometry.skeleton.Proportions()``, 177.84 cm at L = 1, a person of 180 cm). The prior is
log-normal: ``log L ~ N(log median_L, log_std^2)``. It bounds what the all-views calibration may
take from triangulated joints whose depth errors inflate every bone (a narrow rig: L 1.5-1.9 on
the semi-real and synthetic rigs for a true 0.79-0.97).

``median_L = 0.944 * 0.909 = 0.858`` (adult stature 170 cm over 180, times the geometric mean of
the shared recording's keypoint chain over the default skeleton's, 0.826, and the synthetic
bodies', 1.0) and ``log_std = sqrt(0.057^2 + 0.096^2) = 0.112`` (stature, and half the two chains'
log gap). Sources: benchmarks/README.md, "All-views on narrow rigs".
Pure: numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracker.errors import InputError

#: pooled adult stature (cm) and its log spread (NCHS Series 11 No. 8; module docstring)
STATURE_CM, STATURE_LOG_STD = 170.0, float(np.hypot(0.042, 0.038))
#: keypoint chain / default chain at the same stature: the shared recording's OpenPose keypoints, synthetic bodies
KEYPOINT_CHAIN_FACTORS = ((25.62 * 2 + 27.92 * 2 + 33.25) * 180.0 / 172.0 / 177.84, 1.0)
#: how much taller than ``L x 180 cm`` a person may be whose keypoints sit inside the joints: the
#: shared recording's OpenPose chain is 0.826 of the default skeleton's at its participant's height,
#: so ``L x 180 cm`` up to 21 % more is the height span an L stands for (the summary's)
KEYPOINT_HEIGHT_MARGIN = round(1.0 / min(KEYPOINT_CHAIN_FACTORS) - 1.0, 2)                              # 0.21
DEFAULT_MEDIAN_L = round(STATURE_CM / 180.0 * float(np.sqrt(np.prod(KEYPOINT_CHAIN_FACTORS))), 3)        # 0.858
DEFAULT_LOG_STD = round(float(np.hypot(STATURE_LOG_STD, 0.5 * abs(np.log(KEYPOINT_CHAIN_FACTORS[0])))), 3)  # 0.112


@dataclass(frozen=True)
class ScalePrior:
    """Log-normal prior on the body scale L (dimensionless, default skeleton = 1).

    median_L : the prior's median. log_std : 1-sigma of log L.
    """

    median_L: float = DEFAULT_MEDIAN_L
    log_std: float = DEFAULT_LOG_STD

    def __post_init__(self) -> None:
        for name in ("median_L", "log_std"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"scale prior: {name} must be a positive number, got {v!r}")

    def sigma(self, L) -> np.ndarray:
        """Signed distance of L (...) from the median in prior sigmas: ``log(L / median_L) / log_std``."""
        return np.log(np.asarray(L, dtype=np.float64) / self.median_L) / self.log_std

    def map_L(self, L_data: float, data_log_std: float) -> float:
        """The MAP of L from a log-normal measurement ``L_data`` with 1-sigma ``data_log_std`` (in
        log) and the prior: the precision-weighted mean of the logs. NaN data -> NaN."""
        if not (np.isfinite(L_data) and L_data > 0):
            return float("nan")
        wd = 1.0 / max(float(data_log_std), 1e-9) ** 2
        wp = 1.0 / self.log_std ** 2
        return float(np.exp((wd * np.log(L_data) + wp * np.log(self.median_L)) / (wd + wp)))


def weighted_spread(rel_spread: np.ndarray, weights: np.ndarray) -> float:
    """The bones' relative spreads (3,) averaged with their shares of the chain total (weights (3,))."""
    w = np.asarray(weights, dtype=np.float64)
    return float(np.sum(w / w.sum() * np.asarray(rel_spread, dtype=np.float64)))


def points_L_log_std(rel_spread: np.ndarray, n_samples: np.ndarray, weights: np.ndarray,
                     frames_per_sample: float = 5.0) -> float:
    """1-sigma (log) of the L that the all-views calibration takes from triangulated bones.

    rel_spread : (3,) each bone's robust spread over the frames over its median (forearm, upper
    arm, shoulder width); n_samples : (3,) their sample counts; weights : (3,) each bone's share of
    the chain total. Two parts, added in quadrature: the random part, the weighted spread over
    ``sqrt(n / frames_per_sample)`` (consecutive frames are not independent), and the systematic
    part, the weighted spread squared. A triangulated joint's error e inflates a bone b on average
    (``|b + e| ~ |b| + |e_perp|^2 / (2 |b|)``) and the inflation does not average out over frames;
    it is of the order of the squared relative spread when that is small (a wide rig: 5 % spread,
    0.25 %) and of the spread itself when it is large (a narrow rig's depth errors: 30-50 %).
    """
    r = np.asarray(rel_spread, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    w = w / w.sum()
    n = np.maximum(np.asarray(n_samples, dtype=np.float64) / frames_per_sample, 1.0)
    random = float(np.sqrt(np.sum((w * r / np.sqrt(n)) ** 2)))
    mean_r = weighted_spread(r, w)
    systematic = mean_r ** 2 if mean_r < 1.0 else mean_r
    return float(np.hypot(random, systematic))
