"""Is a candidate upper-limb skeleton humanly possible? Joint limits and the residual test.

Pure (numpy, and numba for the vector part of :func:`pose_angles`: ``plausibility_kernel``). Input skeletons are ``(K, 7, 3)`` world metres in
``skeleton.JOINT_NAMES`` order (RWrist, RElbow, RShoulder, LShoulder, LElbow, LWrist, Neck);
a NaN joint skips only the tests that need it.

Body frame (per candidate), for a subject facing the primary camera
-------------------------------------------------------------------
- ``s`` = unit(LShoulder - RShoulder), the shoulder line (right to left).
- ``front`` = the component of ``-camera_forward`` orthogonal to ``s`` (the chest faces the
  camera), unit; ``up = front x s``; ``down = -up``. For a camera behind the subject pass
  ``-camera.forward``: only the back-bend test depends on the sign.

Measures (all in degrees)
-------------------------
- elbow flexion: angle between the upper arm ``u = unit(elbow - shoulder)`` and the forearm
  ``f = unit(wrist - elbow)``; 0 = straight arm.
- elbow back-bend (hyperextension): the elbow flexes towards a "neutral" direction ``n``:
  ``front`` for a hanging arm, carried along with the upper arm by the smallest rotation
  taking ``down`` to ``u`` (arm forward -> the hand comes up, arm sideways -> forward, arm
  back -> down). Humeral rotation swings the flexion plane sideways, up to 90 deg from ``n``
  either way; the forearm bending to the far side of ``n``, ``asin(max(0, -f . n))``, is a
  backwards bend. Skipped when the arm points within ``overhead_skip_deg`` of straight up
  (the neutral direction is undefined there).
- upper-arm range: angle between ``u`` and the outward shoulder line (``-s`` for the right
  arm, ``+s`` for the left); 0 = arm straight out sideways, 180 = through the other shoulder.
- shoulder tilt in depth: angle between the shoulder line and the primary camera's image
  plane, ``asin(|s . camera_forward|)``.
- residual: ``|closing residual|`` in metres, when given.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Mapping

import numpy as np

from tracker.errors import ConfigError, InputError
from tracker.geometry.plausibility_kernel import pose_terms

__all__ = ["JointLimits", "check_pose", "pose_angles", "RESIDUAL_TOL_M"]

#: Default tolerance of the residual test, metres.
RESIDUAL_TOL_M = 0.01


@dataclass(frozen=True)
class JointLimits:
    """Configurable joint limits, degrees. Defaults are generous human ranges.

    Attributes
    ----------
    elbow_flexion_min_deg : 0. Smallest elbow flexion (0 = a straight arm is fine).
    elbow_flexion_max_deg : 160. Largest flexion (forearm folded onto the upper arm; the
        soft tissue stops an adult at about 145-160).
    elbow_backbend_max_deg : 30. Largest bend of the forearm beyond the humeral-rotation range
        (see the module docstring); real elbows hyperextend 0-10 deg, the rest of the margin
        covers the approximate neutral direction (the real recording's reference poses reach
        24 deg against the camera the subject faces).
    overhead_skip_deg : 25. The back-bend test is skipped for upper arms within this angle of
        straight up.
    upper_arm_max_deg : 150. Largest angle between the upper arm and the outward shoulder line
        (horizontal adduction across the chest reaches about 130-140).
    shoulder_tilt_max_deg : 60. Largest angle between the shoulder line and the primary
        camera's image plane (a subject roughly facing the camera).
    """

    elbow_flexion_min_deg: float = 0.0
    elbow_flexion_max_deg: float = 160.0
    elbow_backbend_max_deg: float = 30.0
    overhead_skip_deg: float = 25.0
    upper_arm_max_deg: float = 150.0
    shoulder_tilt_max_deg: float = 60.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise InputError(f"must be a finite number of degrees, got {v!r}", field=f.name)
            if not 0.0 <= v <= 180.0:
                raise InputError(f"must lie in [0, 180] degrees, got {v!r}", field=f.name)
        if self.elbow_flexion_min_deg > self.elbow_flexion_max_deg:
            raise InputError(f"must not exceed elbow_flexion_max_deg ({self.elbow_flexion_max_deg}), "
                             f"got {self.elbow_flexion_min_deg}", field="elbow_flexion_min_deg")
        if self.shoulder_tilt_max_deg > 90.0:
            raise InputError(f"must lie in [0, 90] degrees, got {self.shoulder_tilt_max_deg}",
                             field="shoulder_tilt_max_deg")

    @classmethod
    def from_mapping(cls, mapping: Mapping, *, path: object | None = None, table: str = "limits") -> "JointLimits":
        """Build from a config table such as ``[limits]``; unknown keys or bad values -> ConfigError."""
        if not isinstance(mapping, Mapping):
            raise ConfigError(f"must be a table, got {type(mapping).__name__}", path=path, field=table)
        known = {f.name for f in fields(cls)}
        for key in mapping:
            if key not in known:
                raise ConfigError(f"unknown key; expected one of {', '.join(sorted(known))}", path=path,
                                  field=f"{table}.{key}")
        try:
            return cls(**{k: (float(v) if isinstance(v, int) and not isinstance(v, bool) else v)
                          for k, v in mapping.items()})
        except InputError as exc:
            raise ConfigError(str(exc).split(": ", 1)[-1], path=path, field=f"{table}.{exc.field}") from None


def pose_angles(joints: np.ndarray, camera_forward: np.ndarray, *, overhead_skip_deg: float = 25.0) -> dict[str, np.ndarray]:
    """The measures of the module docstring, degrees, per candidate and side.

    Parameters
    ----------
    joints : (K, 7, 3) world metres, ``JOINT_NAMES`` order; NaN = unknown joint.
    camera_forward : (3,) optical axis (camera +z) of the primary camera, world frame.

    Returns
    -------
    dict with ``elbow_flexion``, ``elbow_backbend``, ``upper_arm`` (each (K, 2), columns right,
    left) and ``shoulder_tilt`` (K,); NaN where a needed joint is NaN (and ``elbow_backbend``
    where the arm is near vertical up).
    """
    J = np.asarray(joints, dtype=np.float64)
    if J.ndim != 3 or J.shape[1:] != (7, 3):
        raise InputError(f"must have shape (K, 7, 3), got {J.shape}", field="joints")
    fwd = np.asarray(camera_forward, dtype=np.float64)
    if fwd.shape != (3,) or not np.all(np.isfinite(fwd)) or np.linalg.norm(fwd) < 1e-12:
        raise InputError(f"must be a finite non-zero (3,) vector, got {fwd.tolist()}", field="camera_forward")
    fwd = fwd / np.linalg.norm(fwd)
    K = J.shape[0]
    flex, arm, back, over = (np.empty((K, 2)) for _ in range(4))
    s = np.empty((K, 3))
    pose_terms(np.ascontiguousarray(J), fwd, flex, arm, back, over, s)
    deg = np.degrees
    out = {"elbow_flexion": deg(np.arccos(np.clip(flex, -1.0, 1.0))),
           "upper_arm": deg(np.arccos(np.clip(arm, -1.0, 1.0)))}
    back = deg(np.arcsin(np.clip(back, 0.0, 1.0)))
    out["elbow_backbend"] = np.where(over > math.cos(math.radians(overhead_skip_deg)), np.nan, back)
    out["shoulder_tilt"] = deg(np.arcsin(np.clip(np.abs(s @ fwd), 0.0, 1.0)))
    return out


def check_pose(joints, limits: JointLimits, camera_forward, *, residual=None,
               residual_tol_m: float = RESIDUAL_TOL_M) -> tuple[np.ndarray, list[tuple[str, ...]]]:
    """Plausibility of each candidate skeleton.

    Parameters
    ----------
    joints : (K, 7, 3) world metres, ``skeleton.JOINT_NAMES`` order; NaN joints skip the tests
        that need them.
    limits : JointLimits (degrees).
    camera_forward : (3,) optical axis of the primary camera (the one the subject faces), world.
    residual : (K,) closing residuals in metres, or None (no residual test). NaN fails.
    residual_tol_m : the residual test's tolerance, metres.

    Returns
    -------
    plausible : (K,) bool.
    reasons : K tuples of human-readable reasons for rejection (empty when plausible).
    """
    if not isinstance(limits, JointLimits):
        raise InputError(f"must be a JointLimits, got {type(limits).__name__}", field="limits")
    if not (isinstance(residual_tol_m, (int, float)) and math.isfinite(residual_tol_m) and residual_tol_m >= 0):
        raise InputError(f"must be a finite number >= 0, got {residual_tol_m!r}", field="residual_tol_m")
    ang = pose_angles(joints, camera_forward, overhead_skip_deg=limits.overhead_skip_deg)
    K = ang["shoulder_tilt"].shape[0]
    res = None
    if residual is not None:
        res = np.asarray(residual, dtype=np.float64).reshape(-1)
        if res.shape != (K,):
            raise InputError(f"must have shape ({K},), got {res.shape}", field="residual")
    flex, back, arm = ang["elbow_flexion"], ang["elbow_backbend"], ang["upper_arm"]
    tilt = ang["shoulder_tilt"]
    # every test at once (NaN passes an angle test and fails the residual's), the words only
    # for the candidates that fail one
    res_bad = ~(np.abs(res) <= residual_tol_m) if res is not None else np.zeros(K, dtype=bool)
    flex_hi, flex_lo = flex > limits.elbow_flexion_max_deg, flex < limits.elbow_flexion_min_deg
    back_hi, arm_hi = back > limits.elbow_backbend_max_deg, arm > limits.upper_arm_max_deg
    tilt_hi = tilt > limits.shoulder_tilt_max_deg
    bad = res_bad | tilt_hi | np.any(flex_hi | flex_lo | back_hi | arm_hi, axis=1)
    reasons: list[tuple[str, ...]] = [()] * K
    for k in np.flatnonzero(bad):
        why: list[str] = []
        if res_bad[k]:
            why.append(f"closing residual {abs(res[k]):.3g} m > {residual_tol_m:.3g} m")
        for col, side in enumerate(("right", "left")):
            if flex_hi[k, col]:
                why.append(f"{side} elbow flexion {flex[k, col]:.1f} deg > {limits.elbow_flexion_max_deg:g} deg")
            if flex_lo[k, col]:
                why.append(f"{side} elbow flexion {flex[k, col]:.1f} deg < {limits.elbow_flexion_min_deg:g} deg")
            if back_hi[k, col]:
                why.append(f"{side} elbow bends backwards by {back[k, col]:.1f} deg > "
                           f"{limits.elbow_backbend_max_deg:g} deg")
            if arm_hi[k, col]:
                why.append(f"{side} upper arm {arm[k, col]:.1f} deg from the outward shoulder line > "
                           f"{limits.upper_arm_max_deg:g} deg")
        if tilt_hi[k]:
            why.append(f"shoulder line tilted {tilt[k]:.1f} deg in depth > {limits.shoulder_tilt_max_deg:g} deg")
        reasons[k] = tuple(why)
    return ~bad, reasons
