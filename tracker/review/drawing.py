"""What the recording draws, computed without rerun: arrays ready for :mod:`tracker.review.rerun_log` to log.

It owns the float64 -> float32 conversion at the Rerun boundary (:func:`_f32`; the inputs are
never modified), splitting polylines at missing joints (:func:`_finite_runs`), the ray end points,
the candidate and skeleton line strips (world metres) with their labels and colours, the legend, the
2D detection points (pixels), the fit's bone and residual segments per view (pixels, with the
residual colour ramp), and the numbers of a batch summary row. It does no geometry beyond
drawing. Names and colours come from :mod:`tracker.review.entities`.
"""

from __future__ import annotations

import numpy as np

from tracker.geometry.skeleton import BONES
from tracker.review.entities import (
    CANDIDATE_RGBA,
    EYE_RGB,
    FINAL_LABEL,
    FINAL_TRACK,
    HAND_RGB,
    LEFT_PATH,
    ONLINE_LEFT_RGB,
    ONLINE_RIGHT_RGB,
    REJECTED_RGBA,
    RESIDUAL_RAMP,
    RIGHT_PATH,
    SKELETON_PATH,
)
from tracker.types import FrameCandidates, FrameRecord, ViewObservation


def _f32(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float32)


def logged_image_scale(size_wh, max_px: int) -> float:
    """Stored pixels per full-resolution pixel of an image of ``size_wh`` in the recording
    (``output.max_image_px``): ``max_px`` over its longest side, 1 when ``max_px`` is 0 or the image
    is already that small. The JPEG encoder (``run.prefetch.jpeg_encoder``) scales the image by it,
    the sink its Pinhole's K and the 2D overlays (one factor for both axes, so an image whose size
    differs a little from the calibration's, e.g. 1080 against 1088 px, still scales alike)."""
    longest = max(int(size_wh[0]), int(size_wh[1]))
    return 1.0 if max_px <= 0 or longest <= max_px else max_px / longest


def logged_image_size(size_wh, max_px: int) -> tuple[int, int]:
    """The (width, height) an image of ``size_wh`` pixels is stored at: each side times
    :func:`logged_image_scale`, rounded (at least 1 px); full size when the scale is 1."""
    w, h = int(size_wh[0]), int(size_wh[1])
    s = logged_image_scale((w, h), max_px)
    return (w, h) if s == 1.0 else (max(1, round(w * s)), max(1, round(h * s)))


def _finite_runs(points: np.ndarray) -> list[np.ndarray]:
    """Split a (P, 3) polyline at non-finite points into runs of >= 2 points."""
    ok = np.all(np.isfinite(points), axis=1)
    if ok.all():
        return [points]
    runs, start = [], None
    for i, good in enumerate(ok):
        if good and start is None:
            start = i
        elif not good and start is not None:
            if i - start >= 2:
                runs.append(points[start:i])
            start = None
    if start is not None and len(points) - start >= 2:
        runs.append(points[start:])
    return runs


def detection_points(view: ViewObservation) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """The view's finite hand centroids and eyes: (D, 2) pixels (float64), labels, (D, 3) uint8 colours, radii.

    None if none of the four is finite.
    """
    det = np.concatenate([np.asarray(view.hands, dtype=np.float64).reshape(2, 2),
                          np.asarray(view.eyes, dtype=np.float64).reshape(2, 2)])
    ok = np.all(np.isfinite(det), axis=1)
    if ok.any():
        labels = np.array(["R hand", "L hand", "R eye", "L eye"])[ok]
        colors = np.array([HAND_RGB, HAND_RGB, EYE_RGB, EYE_RGB], dtype=np.uint8)[ok]
        radii = np.array([-8.0, -8.0, -4.0, -4.0], dtype=np.float32)[ok]
        return det[ok], labels, colors, radii
    return None


def ray_strips(rec: FrameRecord) -> tuple[np.ndarray, list[str] | None] | None:
    """The frame's finite joint rays as (K, 2, 3) segments, world metres (float64), and their labels.

    None if no ray is finite; labels are None unless there is one per ray.
    """
    o = np.asarray(rec.ray_origins, dtype=np.float64).reshape(-1, 3)
    d = np.asarray(rec.ray_dirs, dtype=np.float64).reshape(-1, 3)
    ok = np.all(np.isfinite(o), axis=1) & np.all(np.isfinite(d), axis=1)
    if not ok.any():
        return None
    # Each ray ends a little beyond the subject: 1.2 x the distance from its origin to the
    # centroid of the chosen (else measured, else candidate) joints; 5 m if there is none.
    pts = [np.asarray(rec.choice.joints).reshape(-1, 3), np.asarray(rec.wrists).reshape(-1, 3),
           np.asarray(rec.candidates.joints).reshape(-1, 3)]
    length = np.full(len(o), 5.0)
    for p in pts:
        p = p[np.all(np.isfinite(p), axis=1)]
        if len(p):
            length = 1.2 * np.linalg.norm(p.mean(axis=0) - o, axis=1)
            break
    ends = o + d * length[:, None]
    strips = np.stack([o, ends], axis=1)[ok]
    labels = [lab for lab, good in zip(rec.ray_labels, ok) if good] if len(rec.ray_labels) == len(o) else None
    return strips, labels


def candidate_strips(c: FrameCandidates) -> tuple[list[np.ndarray], list[str], list[tuple[int, ...]]]:
    """Every candidate skeleton as (P, 3) float32 line strips (split at missing joints), labels and RGBA colours.

    A label gives the branch, L and closing residual (mm); implausible candidates are marked
    ``(rejected)`` and coloured fainter.
    """
    strips, labels, colors = [], [], []
    paths = np.asarray(c.joints, dtype=np.float64)[:, SKELETON_PATH]          # (K, P, 3)
    whole = np.isfinite(paths).all(axis=(1, 2))                               # (K,) no joint missing
    paths32 = _f32(paths)
    for k in range(len(c)):
        plausible = bool(c.plausible[k])
        label = f"{c.branch[k]} L={c.L[k]:.4f} res={1000.0 * c.residual[k]:.2f}mm"
        if not plausible:
            label += " (rejected)"
        runs = [paths32[k]] if whole[k] else [_f32(run) for run in _finite_runs(paths[k])]
        for run in runs:
            strips.append(run)
            labels.append(label)
            colors.append(CANDIDATE_RGBA if plausible else REJECTED_RGBA)
    return strips, labels, colors


def chosen_bones(joints: np.ndarray, coast: bool, *, colors: tuple[tuple[int, int, int], tuple[int, int, int]] =
                 (ONLINE_RIGHT_RGB, ONLINE_LEFT_RGB), name: str = ""
                 ) -> tuple[list[np.ndarray], list[tuple[int, ...]], list[str]]:
    """The (7, 3) joints' right arm (RWrist..Neck) and left arm as float32 line strips, colours, labels.

    colors : (right, left) RGB, by default the online choice's muted ones; name : prefix of the
    labels (``"final"`` -> ``"final right"``). Split at missing joints; while coasting (no candidate
    chosen) the colours are halved and the labels say ``(coast)``.
    """
    strips, strip_colors, strip_labels = [], [], []
    prefix = f"{name} " if name else ""
    for side, path, rgb in (("right", RIGHT_PATH, colors[0]), ("left", LEFT_PATH, colors[1])):
        for run in _finite_runs(joints[path]):
            strips.append(_f32(run))
            strip_colors.append(tuple(v // 2 for v in rgb) if coast else tuple(rgb))
            strip_labels.append(prefix + side + (" (coast)" if coast else ""))
    return strips, strip_colors, strip_labels


def legend_markdown(*, final: str = "offline", reference: bool = True, runner_up: bool = True) -> str:
    """The viewer's legend (markdown, one short line per group, for the panel under the 3D view):
    which colour and thickness is which track.

    final : ``"offline"`` (the final track is ``world/skeleton/smoothed``, the online choice is
    drawn thin), ``"online"`` (an online-only run: the online choice is the final track, drawn
    thick by the blueprint) or ``"unknown"`` (the recording is still being written: both said).
    reference, runner_up : whether those tracks are in the recording (left out of it otherwise).
    """
    if final == "online":
        lines = ["**final track** (exported; online choice, no offline pass): **thick, dull red = right, blue = left**"]
    else:
        lines = [f"**{FINAL_LABEL} track** (exported, `{FINAL_TRACK}`): **thickest, red = right, blue = left**",
                 "online choice: thin, dull red/blue" + (" (final if no offline pass)"
                                                          if final == "unknown" else "")]
    others = (["reference: gold"] if reference else []) + (["runner-up (uncertain frames): magenta"]
                                                           if runner_up else [])
    if final == "online":
        lines[0] += "".join(f" · {o}" for o in others)
    elif others:
        lines[1] += "".join(f" · {o}" for o in others)
    lines.append("measured wrists, N: green dots · rays: orange · hidden (eye icon): candidates"
                 + ("" if final == "online" else ", offline choice"))
    lines.append("images: keypoints (dots), final reprojected (magenta), residuals green/yellow/red at 5, 15 px")
    if reference:
        lines.append("error vs reference: grey (the online choice, the final track)" if final == "online" else
                     "error vs reference: final red (wide), offline dull orange, online grey")
    return "".join(f"- {line}\n" for line in lines)


# ----------------------------------------------------------------------------- the fit (batched, per view)
def residual_rgb(residual_px) -> np.ndarray:
    """(...) residual lengths, px -> (..., 3) uint8 colours of ``entities.RESIDUAL_RAMP``.

    Green below 5 px, yellow from 5 to below 15 px, red from 15 px (and for NaN).
    """
    r = np.asarray(residual_px, dtype=np.float64)
    bounds = np.array([b for b, _ in RESIDUAL_RAMP[:-1]])
    colours = np.array([c for _, c in RESIDUAL_RAMP], dtype=np.uint8)
    level = np.where(np.isfinite(r), np.searchsorted(bounds, np.nan_to_num(r), side="right"), len(RESIDUAL_RAMP) - 1)
    return colours[level]


def bone_segments_2d(uv_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A skeleton's bones in one view over time as 2-point segments, for a partitioned ``send_columns``.

    uv_px : (T, 7, 2) pixels of the joints, NaN = not drawn.
    Returns (N, 2, 2) float32 segments (frame-major, bones in ``skeleton.BONES`` order, only
    bones with both ends finite) and (T,) int64 segment counts per frame.
    """
    uv = np.asarray(uv_px, dtype=np.float64)
    ends = np.array(BONES)  # (B, 2) joint indices
    seg = uv[:, ends]  # (T, B, 2, 2)
    ok = np.all(np.isfinite(seg), axis=(2, 3))  # (T, B)
    return _f32(seg[ok]).reshape(-1, 2, 2), ok.sum(axis=1).astype(np.int64)


def residual_segments(detected_px: np.ndarray, projected_px: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Segments from each detected keypoint to its reprojection, coloured by their length.

    detected_px, projected_px : (T, 7, 2) pixels, NaN = missing.
    Returns (N, 2, 2) float32 segments [detected, projected] (frame-major, joints in order, only
    joints with both finite), (N, 3) uint8 colours (:func:`residual_rgb` of the length in px)
    and (T,) int64 segment counts per frame.
    """
    d = np.asarray(detected_px, dtype=np.float64)
    p = np.asarray(projected_px, dtype=np.float64)
    ok = np.all(np.isfinite(d), axis=-1) & np.all(np.isfinite(p), axis=-1)  # (T, 7)
    seg = np.stack([d[ok], p[ok]], axis=1)  # (N, 2, 2)
    colours = residual_rgb(np.linalg.norm(seg[:, 1] - seg[:, 0], axis=-1))
    return _f32(seg).reshape(-1, 2, 2), colours.reshape(-1, 3), ok.sum(axis=1).astype(np.int64)


def _batch_value(v) -> float:
    try:
        return float(v) if v not in (None, "") else float("nan")
    except (TypeError, ValueError):
        return float("nan")


# ----------------------------------------------------------------------------- review framing
#: up vector of each world up axis (``RerunSink``'s ``up_axis``)
UP_VECTORS = {"+Z": (0.0, 0.0, 1.0), "+Y": (0.0, 1.0, 0.0), "+X": (1.0, 0.0, 0.0),
              "-Z": (0.0, 0.0, -1.0), "-Y": (0.0, -1.0, 0.0), "-X": (-1.0, 0.0, 0.0)}


def median_skeleton(joints: np.ndarray) -> np.ndarray:
    """(T, 7, 3) world metres (NaN = missing) -> (7, 3) per-joint median over the frames that
    have the joint (NaN for a joint no frame has); no warning on all-NaN joints."""
    J = np.asarray(joints, dtype=np.float64).reshape(-1, 7, 3)
    out = np.full((7, 3), np.nan)
    for j in range(7):
        ok = np.all(np.isfinite(J[:, j]), axis=1)
        if ok.any():
            out[j] = np.median(J[ok, j], axis=0)
    return out


def review_eye(joints: np.ndarray, camera_center: np.ndarray, up_axis: str = "+Z", *,
               elevation_deg: float = 20.0, azimuth_deg: float = 35.0, distance_factor: float = 3.0,
               min_distance_m: float = 2.0, max_distance_m: float = 6.0
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Where a reviewer's 3D eye goes to see the person: (position, look_target, eye_up), each (3,)
    world metres (eye_up a unit vector), or None when no joint is known.

    joints : (T, 7, 3) or (7, 3) world metres, NaN = missing; framed on its per-joint median
        (:func:`median_skeleton`): the target is the centre of the median skeleton's bounding box.
    camera_center : (3,) the primary camera's centre: the eye looks from that camera's side,
        turned ``azimuth_deg`` about the up axis (counter-clockwise seen from above) away from the
        camera's direction, so that depth (what one camera does not see) shows and the eye is
        off the camera's rays; ``elevation_deg`` above the horizontal plane of ``up_axis``
        (``"+Z"``, ``"+Y"``, ``"+X"``), at ``distance_factor`` times the skeleton's largest extent
        (clipped to [``min_distance_m``, ``max_distance_m``]). A camera straight above or below
        the target gives a horizontal direction of its own (the first world axis across the up axis).
    """
    up = np.asarray(UP_VECTORS[up_axis], dtype=np.float64)
    med = median_skeleton(joints)
    ok = np.all(np.isfinite(med), axis=1)
    if not ok.any():
        return None
    lo, hi = med[ok].min(axis=0), med[ok].max(axis=0)
    target = 0.5 * (lo + hi)
    extent = float(np.max(hi - lo))
    dist = float(np.clip(distance_factor * extent, min_distance_m, max_distance_m))
    v = np.asarray(camera_center, dtype=np.float64).reshape(3) - target
    h = v - float(v @ up) * up
    if not np.all(np.isfinite(h)) or np.linalg.norm(h) < 1e-6:
        h = np.eye(3)[int(np.argmin(np.abs(up)))]
        h = h - float(h @ up) * up
    h /= np.linalg.norm(h)
    a = np.radians(azimuth_deg)
    h = np.cos(a) * h + np.sin(a) * np.cross(up, h)           # Rodrigues about up (h is across up)
    e = np.radians(elevation_deg)
    position = target + dist * (np.cos(e) * h + np.sin(e) * up)
    return position, target, up


def sparse_track(frames: np.ndarray, mask: np.ndarray, joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A track shown only on the frames of ``mask``: those frames' joints, plus an all-NaN frame
    right after each run of them (it clears the track there; the viewer shows the latest data).

    frames : (T,) int consecutive frame indices; mask : (T,) bool; joints : (T, 7, 3) world metres.
    Returns (frames (M,), joints (M, 7, 3)).
    """
    frames = np.asarray(frames).astype(np.int64).reshape(-1)
    mask = np.asarray(mask, dtype=bool).reshape(-1)
    J = np.asarray(joints, dtype=np.float64)
    keep = mask.copy()
    ends = np.flatnonzero(mask[:-1] & ~mask[1:]) + 1     # first frame after each run
    keep[ends] = True
    out = J[keep].copy()
    out[~mask[keep]] = np.nan
    return frames[keep], out
