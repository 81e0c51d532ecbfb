"""Where N (the neck point between the shoulders) sits: the eye-to-N placement and its costs.

The paper puts N at the eyes' stereo depth. The eyes lie ahead of the shoulder line by an
amount that depends on the head's pose and the viewing direction, so this module owns every
step of that placement: moving a measured N deeper along its ray (:func:`shift_neck`,
:func:`relocate_neck`), learning a recording's correction from a chosen path
(:func:`learn_neck_offset`), and scoring each candidate's N depth against the measured one
(:func:`neck_depth_deviation`, :func:`neck_depth_costs`, :func:`neck_costs`).
World metres; depths along the primary camera's optical axis.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Sequence

import numpy as np

from tracker.geometry.camera import Camera
from tracker.geometry.skeleton import Joint
from tracker.measure.measurement import Measurement
from tracker.types import FrameCandidates

#: 1-sigma of the eye-to-N depth offset (``measurements.eye_neck_offset_m`` is its mean), metres
NECK_OFFSET_STD_M = 0.02
#: fewest chain4 frames with a measured N for :func:`learn_neck_offset` to correct the offset
NECK_LEARN_MIN_FRAMES = 10
#: a learned correction smaller than this (metres) is not applied (online warm-up)
NECK_LEARN_MIN_SHIFT_M = 0.01
#: 1-sigma of the per-frame eye-to-N depth around a learned offset (head motion), metres
LEARNED_OFFSET_STD_M = 0.04


def shift_neck(primary: Camera, meas: Measurement, offset_m: float) -> Measurement:
    """``meas`` with N moved ``offset_m`` metres deeper along its primary ray.

    The paper puts N at the eyes' mean depth; for a person facing the camera the eyes are
    some 10-15 cm nearer than the shoulder line (``measurements.eye_neck_offset_m``).
    """
    if offset_m == 0.0 or not np.isfinite(meas.neck).all():
        return meas
    uv = primary.project(meas.neck)
    neck = primary.point_at_depth(uv, float(primary.depth(meas.neck)) + offset_m)
    return replace(meas, neck=neck, sources=meas.sources + (f"neck:+{offset_m:.3f}m",))


def offset_neck(primary: Camera, meas: Measurement, eye_offset_m: float) -> Measurement:
    """``meas`` with a measured N moved to where N lies: ``eye_offset_m`` deeper when it was measured
    from the eyes (:func:`shift_neck`); as it is when measured from the shoulders (their midpoint is
    N) or not at all."""
    from_shoulders = any(s.startswith("neck:shoulder") for s in meas.sources)
    return meas if from_shoulders else shift_neck(primary, meas, eye_offset_m)


def learn_neck_offset(cands: list, index, meas: list[Measurement], camera, *,
                      min_frames: int = NECK_LEARN_MIN_FRAMES) -> tuple[float, float, int] | None:
    """This recording's correction to the eye-to-N depth offset, from a first choice.

    The eyes lie ahead of N by an amount that depends on the head's pose and on the viewing
    direction (on the shared recording 16 cm from cam_01, 25 cm from cam_02, -3 cm from cam_03),
    so a fixed ``measurements.eye_neck_offset_m`` is biased. In the chain4 frames N is not a
    measurement: the chosen candidate's N is its shoulders' midpoint, fixed by the wrists and the
    primary rays. The robust median over those frames of (chosen N depth - measured N depth),
    along ``camera``'s axis, is the correction to add to the measured N's depth.

    Parameters
    ----------
    cands : per frame ``FrameCandidates``; index : (T,) chosen index per frame (-1: none).
    meas : per frame ``Measurement`` (N as placed so far, world metres).
    camera : the primary camera.

    Returns
    -------
    (correction_m, spread_m, n_frames): the median deviation (metres, positive = N deeper than
    placed), 1.4826 times its median absolute deviation (metres), and the number of chain4
    frames used; None with fewer than ``min_frames`` such frames.
    """
    devs = []
    for c, k, m in zip(cands, index, meas):
        if k < 0 or m.mode != "chain4" or not np.isfinite(m.neck).all():
            continue
        d = float(neck_depth_deviation(c, m, camera)[int(k)])
        if np.isfinite(d):
            devs.append(d)
    if len(devs) < min_frames:
        return None
    d = np.asarray(devs)
    med = float(np.median(d))
    return med, float(1.4826 * np.median(np.abs(d - med))), int(d.size)


def relocate_neck(meas: list[Measurement], camera, correction_m: float) -> list[Measurement]:
    """Every measurement with its N moved ``correction_m`` deeper along its primary ray
    (:func:`shift_neck`; frames without N are returned as they are)."""
    return [shift_neck(camera, m, correction_m) for m in meas]


def neck_costs(cands: list, meas: list[Measurement], camera, offset_std_m: float) -> list[np.ndarray]:
    """Per frame (K,) N-depth unary costs of the candidates (:func:`neck_depth_costs` of
    :func:`neck_depth_deviation`), offset 1-sigma ``offset_std_m``."""
    dev = [neck_depth_deviation(c, m, camera) for c, m in zip(cands, meas)]
    return neck_depth_costs(dev, [m.neck_std_m for m in meas], offset_std_m)


def neck_depth_deviation(cands: FrameCandidates, meas: Measurement, camera: Camera) -> np.ndarray:
    """(K,) depth of each candidate's N minus the depth of the N measured from the eyes
    (``meas.neck``), along ``camera``'s optical axis (the primary view), metres; NaN where either
    is missing. A chain4 candidate's N is its shoulders' midpoint, so this scores the depth of its
    shoulder line against the eyes (the occluded modes fix N there: deviation 0)."""
    if len(cands) == 0:
        return np.zeros(0)
    if not np.isfinite(meas.neck).all():
        return np.full(len(cands), np.nan)
    n = np.asarray(cands.joints, dtype=np.float64)[:, Joint.NECK]
    return camera.depth(n) - float(camera.depth(meas.neck))


def neck_depth_costs(neck_dev_m: Sequence[np.ndarray], neck_std_m: Sequence[float], offset_std_m: float = 0.05,
                     cap: float = 9.0) -> list[np.ndarray]:
    """Per frame (K,) unary cost of the candidates' N against the N measured from the eyes.

    neck_dev_m : per frame (K,) depth of the candidate's N (shoulder midpoint) minus the depth of
        the measured N (eyes' depth plus ``eye_neck_offset_m``) along the primary axis, metres;
        NaN where either is missing (cost 0).
    neck_std_m : per frame the measured N's depth 1-sigma (stereo), metres (NaN: 0).
    offset_std_m : 1-sigma of the eye-to-N offset itself (head pose, person; metres).
    Returns ``min((dev / sqrt(std^2 + offset_std^2))^2, cap)`` per candidate (capped: a biased
    eye depth cannot dominate the path).
    """
    out = []
    for dev, sd in zip(neck_dev_m, neck_std_m):
        d = np.asarray(dev, dtype=np.float64)
        s = float(sd) if np.isfinite(sd) and sd > 0 else 0.0   # unknown stereo std: the offset's alone
        var = s * s + offset_std_m ** 2
        out.append(np.where(np.isfinite(d), np.minimum(d * d / var, cap), 0.0))
    return out
