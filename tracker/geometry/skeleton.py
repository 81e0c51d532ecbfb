"""The upper-limb skeleton: joint names and order, bones, proportions, height range.

Joint order is the paper's chain P0..P5 followed by the neck point N:
RWrist, RElbow, RShoulder, LShoulder, LElbow, LWrist, Neck.
Bone lengths are ``L * m_i``; the paper's ``m`` is in centimetres for a person of 180 cm
(L = height / 180), so ``m`` in metres is ``m_cm / 100`` and L stays dimensionless.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from tracker.errors import InputError


class Joint(IntEnum):
    R_WRIST = 0
    R_ELBOW = 1
    R_SHOULDER = 2
    L_SHOULDER = 3
    L_ELBOW = 4
    L_WRIST = 5
    NECK = 6


JOINT_NAMES: tuple[str, ...] = ("RWrist", "RElbow", "RShoulder", "LShoulder", "LElbow", "LWrist", "Neck")
N_JOINTS = len(JOINT_NAMES)
#: Bones drawn between joints (parent, child); the chain P0..P5 plus the neck on the shoulder line.
BONES: tuple[tuple[int, int], ...] = ((0, 1), (1, 2), (2, 6), (6, 3), (3, 4), (4, 5))
#: Left/right mirror of each joint index.
MIRROR: tuple[int, ...] = (5, 4, 3, 2, 1, 0, 6)
REFERENCE_HEIGHT_CM = 180.0  # L = 1 is a person of this height


@dataclass(frozen=True)
class Proportions:
    """Bone proportions in centimetres at L = 1 (a person of 180 cm).

    Defaults are the paper's: forearm 28.26, upper arm 36.9, shoulder width 47.52.
    """

    forearm_cm: float = 28.26
    upper_arm_cm: float = 36.9
    shoulder_width_cm: float = 47.52

    def __post_init__(self) -> None:
        for name in ("forearm_cm", "upper_arm_cm", "shoulder_width_cm"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not np.isfinite(v) or v <= 0:
                raise InputError(f"proportion {name} must be a positive finite number, got {v!r}")

    def chain_m(self) -> np.ndarray:
        """(5,) bone lengths in metres at L = 1 along P0..P5: forearm, upper arm, shoulders, upper arm, forearm."""
        f, u, s = self.forearm_cm, self.upper_arm_cm, self.shoulder_width_cm
        return np.array([f, u, s, u, f], dtype=np.float64) / 100.0

    def half_chain_m(self) -> np.ndarray:
        """(3,) bone lengths in metres at L = 1 for wrist -> elbow -> shoulder -> N (occlusion mode)."""
        return np.array([self.forearm_cm, self.upper_arm_cm, self.shoulder_width_cm / 2.0]) / 100.0


@dataclass(frozen=True)
class HeightRange:
    """Allowed body height in centimetres; L = height / 180."""

    min_cm: float = 150.0
    max_cm: float = 200.0

    def __post_init__(self) -> None:
        lo, hi = self.min_cm, self.max_cm
        if not (np.isfinite(lo) and np.isfinite(hi)):
            raise InputError(f"height range must be finite, got [{lo}, {hi}]")
        if lo <= 0 or hi <= lo:
            raise InputError(f"height range must satisfy 0 < min < max, got [{lo}, {hi}] cm")

    @property
    def L_range(self) -> tuple[float, float]:
        """(L_min, L_max), dimensionless."""
        return self.min_cm / REFERENCE_HEIGHT_CM, self.max_cm / REFERENCE_HEIGHT_CM
