"""A population prior on the detector's keypoint skeleton: the forearm / shoulder-width and
upper-arm / shoulder-width ratios of *keypoints* (OpenPose-style joint centres), not of
anatomical landmarks.

The prior is log-normal in the two ratios that the calibration (``tracker.choose.proportions``)
estimates; body scale is left to L. Each bone carries an independent relative 1-sigma at a
given body size, so the two log ratios share the shoulder width's variance (correlation 0.5 when
all three are equal). Its cost is the squared Mahalanobis distance (``-2 ln`` of the density up
to a constant), in the units of the calibration's data term.

Where the figures come from:

- *Anatomy* (Drillis & Contini 1966, as tabulated in D. A. Winter, "Biomechanics and Motor
  Control of Human Movement", Wiley, segment lengths as fractions of stature H): upper arm
  0.186 H, forearm 0.146 H, shoulder width 0.259 H, i.e. forearm / shoulder 0.564 and upper arm /
  shoulder 0.718. (These fractions are the widely tabulated ones; they were not re-read from the
  book in this session.)
- *Population spread of one bone*: R. L. Huston, "Principles of Biomechanics" (CRC Press 2009),
  as tabulated in the University of Rhode Island's BME 207 "Anthropometric Data" sheet (2016):
  male upper arm length 5th / 50th / 95th percentile 0.333 / 0.361 / 0.389 m, i.e. 1-sigma
  0.017 m = 4.7 % (95th - 5th over 3.29 sigma); lower arm + hand 0.451 / 0.483 / 0.517 m, 4.2 %.
  The 2012 US Army survey (ANSUR II; C. C. Gordon et al., NATICK/TR-15/007, 2014) has the same
  kind of table for biacromial breadth; its figures were not read here.
- *Keypoints, own measurement*: the shared recording's 4-camera reference triangulation of
  OpenPose BODY_25B keypoints (``../shared/data/pose2sim-balancing``, Pose2Sim): median bones
  forearm 25.62, upper arm 27.92, shoulder width 33.25 cm (benchmarks/README.md, "What one view
  allows"), i.e. ratios 0.771 and 0.840. A detector's shoulder keypoint sits near the
  glenohumeral centre or inside it, well medial of the acromion that the anatomical shoulder
  width spans, so the keypoint ratios are larger than the anatomical ones.

The mean is the geometric mean of the anatomical and the measured keypoint ratios (0.66 and
0.78: one person measured is not a population, and the detectors, models and views differ). The
spread is widened from the anatomical 4-5 % per bone to 9 % per bone (13 % per ratio) because a
keypoint is not a landmark: its placement moves by a few centimetres with the view, the
clothing, the detector and its model (the shared recording's per-camera keypoint errors are
5-44 px, 1-7 cm at the subject), which on a 25-33 cm bone is another 6-8 %; with it both the
anatomical and the measured keypoint ratios lie within 1.3 sigma of the mean.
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
