"""A run against its reference and against its own detections: per-joint errors and the fit.

Pure (arrays in, arrays out, no rerun): the pipeline computes an :class:`Evaluation` once after
the offline pass; the sink draws it (``review.rerun_log.RerunSink.log_evaluation``) and the
summary reports its medians (:func:`evaluation_summary`).

- **Errors**: the distance of each joint of the online, offline and final tracks to the
  reference, (T, 7) mm, and their medians and 90th percentiles per joint group (:data:`JOINT_GROUPS`).
- **Fit**: the final skeleton (``RunResult.final``: the offline choice smoothed and refined when the
  offline pass ran, else the online track) reprojected into every
  view the run read (``Camera.project``, raw distorted pixels), the distance of each detected
  keypoint to its reprojection (px), and per view the median of that over the joints.

Joints (T, 7, 3) world metres, pixels (T, V, 7, 2) raw; NaN = missing everywhere.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tracker.geometry.camera import Camera
from tracker.geometry.skeleton import JOINT_NAMES, Joint

#: joint groups whose median errors the summary reports; "elbows+shoulders" is ``summary.ARM_JOINTS``
JOINT_GROUPS: dict[str, tuple[int, ...]] = {
    "wrists": (Joint.R_WRIST, Joint.L_WRIST),
    "elbows": (Joint.R_ELBOW, Joint.L_ELBOW),
    "shoulders": (Joint.R_SHOULDER, Joint.L_SHOULDER),
    "neck": (Joint.NECK,),
    "elbows+shoulders": (Joint.R_ELBOW, Joint.R_SHOULDER, Joint.L_SHOULDER, Joint.L_ELBOW),
}
#: each track's one name in the summary, by its key in ``Evaluation.errors_mm`` (the keys name the
#: recording's entities, ``plots/error_mm/<key>/...``): ``offline`` is the offline pass's choice of
#: candidates before smoothing and refinement, ``final`` the exported track
TRACK_LABELS: dict[str, str] = {"online": "online", "offline": "offline choice", "final": "final"}
#: a reprojection is drawn only for points at least this far in front of the camera (m)
MIN_DEPTH_M = 1e-3


@dataclass(frozen=True, eq=False)
class Evaluation:
    """What :func:`evaluate` computed for one run.

    frames : (T,) frame indices.
    errors_mm : track name (``online``, ``offline``, ``final``) -> (T, 7) distance to the
        reference, mm; empty without a reference.
    reference : (T, 7, 3) world metres, or None.
    views : V view names, in the order of the pixel arrays.
    detected_px : (T, V, 7, 2) detected keypoints, raw pixels, as given (float32 from the
        pipeline; None: not kept).
    projected_px : (T, V, 7, 2) float32, the final joints reprojected, raw pixels (NaN: joint
        missing or behind the camera).
    residual_px : (T, V, 7) float32, |detected - projected|, px.
    reproj_median_px : (T, V) median of ``residual_px`` over the joints seen in both.
    """

    frames: np.ndarray
    errors_mm: dict[str, np.ndarray]
    reference: np.ndarray | None
    views: tuple[str, ...]
    detected_px: np.ndarray | None
    projected_px: np.ndarray | None
    residual_px: np.ndarray | None
    reproj_median_px: np.ndarray | None


def joint_errors_mm(est: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """(T, 7, 3) estimate and reference, world metres -> (T, 7) per-joint errors in mm (NaN missing)."""
    est = np.asarray(est, dtype=np.float64)
    ref = np.asarray(ref, dtype=np.float64)
    return 1000.0 * np.linalg.norm(est - ref, axis=-1)


def evaluated_tracks(online: np.ndarray, offline: np.ndarray | None, final: np.ndarray) -> dict[str, np.ndarray]:
    """The tracks the errors are reported for: ``online``, ``offline`` (when run) and ``final``.

    ``final`` is the exported track; when it is the online one (an online-only run) it is left
    out, so each figure appears once.
    """
    tracks = {"online": online}
    if offline is not None:
        tracks["offline"] = offline
    if final is not online:
        tracks["final"] = final
    return tracks


def _nanmedian(a: np.ndarray, axis=None):
    """``np.nanmedian`` without the all-NaN RuntimeWarning: NaN where nothing is finite."""
    a = np.asarray(a, dtype=np.float64)
    if axis is None:
        ok = np.isfinite(a)
        return float(np.median(a[ok])) if ok.any() else float("nan")
    ok = np.isfinite(a).any(axis=axis)
    out = np.full(np.delete(a.shape, axis), np.nan)
    if ok.any():
        moved = np.moveaxis(a, axis, -1)[ok]
        out[ok] = np.nanmedian(moved, axis=-1)
    return out


def group_medians(errors_mm: np.ndarray) -> dict[str, float | None]:
    """(T, 7) per-joint errors, mm -> median over frames and the group's joints, per :data:`JOINT_GROUPS`.

    None for a group without any finite error.
    """
    out = {}
    for name, joints in JOINT_GROUPS.items():
        m = _nanmedian(np.asarray(errors_mm)[:, list(joints)])
        out[name] = None if not np.isfinite(m) else m
    return out


def group_percentiles(errors_mm: np.ndarray, q: float = 90.0) -> dict[str, float | None]:
    """(T, 7) per-joint errors, mm -> the ``q``-th percentile (``np.percentile``'s linear
    interpolation) over frames and the group's joints, per :data:`JOINT_GROUPS`; None for a group
    without any finite error."""
    out = {}
    for name, joints in JOINT_GROUPS.items():
        v = np.asarray(errors_mm, dtype=np.float64)[:, list(joints)]
        v = v[np.isfinite(v)]
        out[name] = float(np.percentile(v, q)) if v.size else None
    return out


def reproject(cameras: Sequence[Camera], joints: np.ndarray) -> np.ndarray:
    """(T, 7, 3) world metres -> (T, V, 7, 2) raw pixels in each camera (NaN: missing or behind it)."""
    joints = np.asarray(joints, dtype=np.float64)
    T, J = joints.shape[:2]
    out = np.full((T, len(cameras), J, 2), np.nan)
    ok = np.all(np.isfinite(joints), axis=-1)  # (T, J)
    safe = np.where(ok[..., None], joints, 0.0)
    for v, cam in enumerate(cameras):
        front = ok & (cam.depth(safe) > MIN_DEPTH_M)
        if front.any():
            out[:, v][front] = cam.project(joints[front])
    return out


def reprojection_residuals_px(detected_px: np.ndarray, projected_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T, V, 7, 2) detected and reprojected pixels -> (T, V, 7) distances, px, and (T, V) medians over joints."""
    res = np.linalg.norm(np.asarray(detected_px, dtype=np.float64) - np.asarray(projected_px, dtype=np.float64),
                         axis=-1)
    return res, _nanmedian(res, axis=2)


def evaluate(frames: np.ndarray, tracks: dict[str, np.ndarray], final: np.ndarray, reference: np.ndarray | None,
             cameras: Sequence[Camera], detected_px: np.ndarray | None) -> Evaluation:
    """Errors of ``tracks`` (name -> (T, 7, 3)) against ``reference`` and the fit of ``final`` in ``cameras``.

    detected_px : (T, V, 7, 2) keypoints of the V ``cameras`` (None: no fit).
    """
    frames = np.asarray(frames).astype(np.int64).reshape(-1)
    errors = {} if reference is None else {k: joint_errors_mm(v, reference) for k, v in tracks.items()}
    views = tuple(c.name for c in cameras)
    proj = res = med = None
    if detected_px is not None:
        detected_px = np.asarray(detected_px)
        if detected_px.shape != (len(frames), len(cameras), len(JOINT_NAMES), 2):
            raise ValueError(f"detected_px must have shape ({len(frames)}, {len(cameras)}, 7, 2), "
                             f"got {detected_px.shape}")
        # float32 storage (computed in float64): 100k frames x 4 views stay under 70 MB in all
        proj = reproject(cameras, final).astype(np.float32)
        res, med = reprojection_residuals_px(detected_px, proj)
        res = res.astype(np.float32)
    return Evaluation(frames, errors, reference, views, detected_px, proj, res, med)


#: a reference whose elbows and shoulders miss the views' keypoints by more than this share of the image's
#: longest side (median over frames, views and joints) is not of this take's world: the shared take's
#: reference lands within a few px to about 20 px of 1920 (verdict.FIT_MIN_IMAGE_SHARE's 4 %, as the views' check)
REFERENCE_MISS_SHARE = 0.04


def reference_miss_px(cameras: Sequence[Camera], reference: np.ndarray, detected_px: np.ndarray) -> float:
    """Median distance, px, between the reference's elbows and shoulders (T, 7, 3) reprojected into
    ``cameras`` and their keypoints (T, V, 7, 2); NaN when none can be compared."""
    inner = list(JOINT_GROUPS["elbows+shoulders"])
    proj = reproject(cameras, reference)[:, :, inner]
    d = np.linalg.norm(np.asarray(detected_px, dtype=np.float64)[:, :, inner] - proj, axis=-1)
    d = d[np.isfinite(d)]
    return float(np.median(d)) if d.size else float("nan")


def evaluation_summary(ev: Evaluation) -> dict:
    """The summary's figures of an evaluation (rounded; None = nothing to measure).

    ``median_error_mm``, ``p90_error_mm``: track -> joint group -> median and 90th percentile, mm
    (only with a reference; tracks by their keys, printed as :data:`TRACK_LABELS`);
    ``median_arm_error_mm``: track -> its elbows' and shoulders' median (``run.batch.result_figures``
    reads ``final``); ``reference_frames``: the frames the reference has;
    ``median_reproj_px``: view -> median over frames of the per-frame median over joints, px.
    """
    s: dict = {}
    if ev.reference is not None:
        s["reference_frames"] = int(np.isfinite(ev.reference).any(axis=(1, 2)).sum())
    if ev.errors_mm:
        s["median_error_mm"] = {t: _rounded(group_medians(e)) for t, e in ev.errors_mm.items()}
        s["p90_error_mm"] = {t: _rounded(group_percentiles(e)) for t, e in ev.errors_mm.items()}
        s["median_arm_error_mm"] = {t: m["elbows+shoulders"] for t, m in s["median_error_mm"].items()}
    if ev.reproj_median_px is not None:
        s["median_reproj_px"] = {}
        for v, name in enumerate(ev.views):
            m = _nanmedian(ev.reproj_median_px[:, v])
            s["median_reproj_px"][name] = None if not np.isfinite(m) else round(m, 2)
    return s


def _rounded(groups: dict[str, float | None]) -> dict[str, float | None]:
    return {g: None if v is None else round(v, 1) for g, v in groups.items()}
