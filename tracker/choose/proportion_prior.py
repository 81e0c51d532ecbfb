"""A population prior on the detector's keypoint skeleton: the forearm / shoulder-width and
upper-arm / shoulder-width ratios of *keypoints* (OpenPose-style joint centres), not of
anatomical landmarks.

The prior is log-normal in the two ratios that the calibration (``tracker.choose.proportions``)
estimates; body scale is left to L. Each bone carries an independent relative 1-sigma at a
given body size, so the two log ratios share the shoulder width's variance (correlation 0.5 when
all three are equal). Its cost is the squared Mahalanobis distance (``-2 ln`` of the density up
to a constant), in the units of the calibration's data term.

The mean is the geometric mean of the anatomical ratios (Drillis & Contini via Winter) and the
shared recording's keypoint ratios; the spread, 9 % per bone, widens the anatomical 4-5 % by the
keypoints' placement error. Sources and arithmetic: benchmarks/README.md, "Proportion prior".
Pure: numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracker.errors import InputError
from tracker.geometry.skeleton import Proportions

#: anatomical ratios (Drillis & Contini via Winter) and the shared recording's keypoint ratios
ANATOMICAL_RATIOS = (0.146 / 0.259, 0.186 / 0.259)
MEASURED_KEYPOINT_RATIOS = (25.62 / 33.25, 27.92 / 33.25)


def _geometric_mean(a: float, b: float) -> float:
    return float(np.sqrt(a * b))


DEFAULT_FOREARM_RATIO = round(_geometric_mean(ANATOMICAL_RATIOS[0], MEASURED_KEYPOINT_RATIOS[0]), 3)   # 0.659
DEFAULT_UPPER_ARM_RATIO = round(_geometric_mean(ANATOMICAL_RATIOS[1], MEASURED_KEYPOINT_RATIOS[1]), 3)  # 0.777
DEFAULT_BONE_REL_STD = 0.09


@dataclass(frozen=True)
class ProportionPrior:
    """Log-normal prior on (forearm / shoulder width, upper arm / shoulder width) of keypoints.

    forearm_ratio, upper_arm_ratio : the medians (dimensionless).
    bone_rel_std : each bone's relative 1-sigma at a given body size (forearm, upper arm and
        shoulder width alike); the log ratios then have 1-sigma ``sqrt(2) bone_rel_std``.
    max_sigma : an estimate farther than this (Mahalanobis) from the median is not trusted.
    """

    forearm_ratio: float = DEFAULT_FOREARM_RATIO
    upper_arm_ratio: float = DEFAULT_UPPER_ARM_RATIO
    bone_rel_std: float = DEFAULT_BONE_REL_STD
    max_sigma: float = 3.0

    def __post_init__(self) -> None:
        for name in ("forearm_ratio", "upper_arm_ratio", "bone_rel_std", "max_sigma"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"proportion prior: {name} must be a positive number, got {v!r}")

    @property
    def mean_log(self) -> np.ndarray:
        """(2,) log of the median ratios."""
        return np.log([self.forearm_ratio, self.upper_arm_ratio])

    @property
    def cov_log(self) -> np.ndarray:
        """(2, 2) covariance of the log ratios (shared shoulder-width variance off the diagonal)."""
        v = np.log1p(self.bone_rel_std) ** 2
        return np.array([[2.0 * v, v], [v, 2.0 * v]])

    def cost(self, log_ratios) -> np.ndarray:
        """Squared Mahalanobis distance of log ratios (..., 2) from the median: (...,)."""
        d = np.asarray(log_ratios, dtype=np.float64) - self.mean_log
        return np.einsum("...i,ij,...j->...", d, np.linalg.inv(self.cov_log), d)

    def sigma(self, log_ratios) -> np.ndarray:
        """Mahalanobis distance (number of sigmas) of log ratios (..., 2): (...,)."""
        return np.sqrt(self.cost(log_ratios))

    def proportions(self, total_cm: float) -> Proportions:
        """The median ratios as proportions (cm at L = 1) with ``2 f + 2 u + s = total_cm``."""
        return Proportions(*ratio_bones(self.forearm_ratio, self.upper_arm_ratio, total_cm))


def ratio_bones(forearm_ratio: float, upper_arm_ratio: float, total: float) -> tuple[float, float, float]:
    """(forearm, upper arm, shoulder width) with these ratios to the shoulder width and the chain
    total ``2 f + 2 u + s = total`` (in the unit of ``total``)."""
    s = total / (2.0 * forearm_ratio + 2.0 * upper_arm_ratio + 1.0)
    return forearm_ratio * s, upper_arm_ratio * s, s


def log_ratios_of(p: Proportions) -> np.ndarray:
    """(2,) log(forearm / shoulder width), log(upper arm / shoulder width) of proportions."""
    return np.log([p.forearm_cm / p.shoulder_width_cm, p.upper_arm_cm / p.shoulder_width_cm])


def gaussian_map(data_log: np.ndarray, data_cov: np.ndarray, prior: ProportionPrior) -> np.ndarray:
    """(2,) the MAP of log ratios from a Gaussian measurement ``data_log`` (2,) with covariance
    ``data_cov`` (2, 2) and the prior: the precision-weighted mean."""
    Pi = np.linalg.inv(prior.cov_log)
    Di = np.linalg.inv(data_cov)
    return np.linalg.solve(Pi + Di, Pi @ prior.mean_log + Di @ np.asarray(data_log, dtype=np.float64))
