"""The per-frame refinement of a chosen track: ``choose.track_fit`` with the prior form of its time term.

Every chosen frame's joints minimise ``track_fit``'s terms: the reprojection in every view that
sees a joint (N's keypoint included), the bone lengths ``L * m`` at the spread :func:`bone_rel_std`
measures, the wrist (and in primary mode N) depths along the primary axis, and the smoothed track as
a prior at ``REFINE_PRIOR_GAIN`` times the pixel-noise joint std; soft-l1 on every residual
(``REFINE_LOSS``). Each frame is its own problem, all in one banded solve (:func:`refine_frames`).
World metres, raw pixels.
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from tracker.choose.hand_segment import hand_depth_terms
from tracker.choose.track_fit import N_J, FitSettings, check_inputs, fit_window
from tracker.errors import InputError
from tracker.geometry.camera import Camera, ViewStack
from tracker.geometry.skeleton import BONES, Joint

#: refinement: bounds of a bone length's 1-sigma relative to its length (see :func:`bone_rel_std`)
REFINE_BONE_REL_STD = (0.02, 0.15)
#: refinement: 1-sigma of the smoothed-track prior, in units of the pixel-noise joint std
REFINE_PRIOR_GAIN = 2.0
#: refinement: robust loss of the least squares (``track_fit.LOSSES``: soft-l1 on every residual) and its
#: scale in sigma units
REFINE_LOSS = ("soft_l1_each", 3.0)
#: refinement: iterations, and the relative cost decrease and step (metres) at which a frame stops
REFINE_ITERS, REFINE_RTOL, REFINE_XTOL = 50, 1e-12, 1e-9
#: frames per half from which :func:`refine_frames` solves the two halves through its ``map_fn``
SPLIT_MIN_FRAMES = 50


def bones6(bone_m: np.ndarray) -> np.ndarray:
    """(6,) lengths in ``skeleton.BONES`` order from (6,) as is or (5,) chain bones
    (forearm, upper arm, shoulder width, upper arm, forearm; the width is split at N)."""
    b = np.asarray(bone_m, dtype=np.float64).ravel()
    if b.shape == (6,):
        return b
    if b.shape == (5,):
        return np.array([b[0], b[1], b[2] / 2, b[2] / 2, b[3], b[4]])
    raise InputError(f"bone_m must have 5 (chain) or 6 (skeleton.BONES) lengths, got shape {b.shape}")


def refinement_settings(pixel_std_px: float, bone_m: np.ndarray, bone_std_m: float, loss: str = "linear",
                        f_scale: float = 3.0, max_iter: int = REFINE_ITERS) -> FitSettings:
    """The per-frame refinement's ``track_fit.FitSettings``: pixel 1-sigma (px), bones (5,) or (6,) and
    their 1-sigma (metres), no second differences and no anchor, N's keypoint reprojected, the loss."""
    return FitSettings(pixel_std_px=pixel_std_px, bone_m=bones6(bone_m), bone_std_m=bone_std_m, accel_std_m=None,
                       anchor_std_m=None, loss=loss, f_scale=f_scale, neck_seen=True, max_nfev=max_iter,
                       rtol=REFINE_RTOL, xtol=REFINE_XTOL)


def refine_frames(x0: np.ndarray, cameras: Sequence[Camera], uv_px: np.ndarray, pixel_std_px: float,
                  bone_m: np.ndarray, bone_std_m: float, depth_camera: Camera | None = None,
                  depth_m: np.ndarray | None = None, depth_std_m: np.ndarray | None = None,
                  prior_mean: np.ndarray | None = None, prior_cov: np.ndarray | None = None, *,
                  loss: str = "linear", f_scale: float = 3.0, max_iter: int = REFINE_ITERS,
                  map_fn: Callable | None = None) -> np.ndarray:
    """Refine T frames, each its own problem, iterated to convergence.

    x0 : (T, 7, 3) world metres, the chosen joints (NaN joints take prior_mean's where finite, else
    stay NaN); cameras : V views; uv_px : (T, V, 7, 2) raw pixels (Neck = mean of the shoulders),
    NaN = unseen; pixel_std_px : keypoint 1-sigma, px; bone_m : (5,) chain or (6,) ``skeleton.BONES``
    lengths ``L * m``, bone_std_m their 1-sigma, metres; depth_m, depth_std_m : (T, 7) camera-z depth
    along ``depth_camera`` and its 1-sigma, metres (NaN = none); prior_mean : (T, 7, 3) world metres
    (NaN joints: no prior) or None, prior_cov : (7, 3, 3) m^2 per joint, every frame's. loss, f_scale :
    ``track_fit.LOSSES`` and the scale (sigma units). map_fn : ``map_fn(fn, items) -> [fn(x) for x in
    items]``, perhaps in parallel: from ``2 * SPLIT_MIN_FRAMES`` frames on the two halves are solved
    through it (each frame's iterations are its own: the one batch's result).
    Returns (T, 7, 3) world metres, N the shoulders' midpoint where both are refined; NaN where a
    joint could not be placed; a frame with fewer residuals than unknowns keeps its start.
    Raises InputError on bad shapes or settings (one line naming the argument).
    """
    s = refinement_settings(pixel_std_px, bone_m, bone_std_m, loss, f_scale, max_iter)
    T = len(x0)
    x0, valid, uv, z, zs, sig, prior = check_inputs(x0, np.ones(T, dtype=bool), cameras, uv_px, depth_m,
                                                    depth_std_m, s, prior_mean, prior_cov, what="refinement")
    views = [ViewStack([c]) for c in cameras]

    def part(idx: np.ndarray) -> np.ndarray:
        pr = None if prior is None else (prior[0][idx], prior[1])
        return fit_window(x0[idx], valid[idx], views, uv[idx], sig, s, depth_camera, z[idx], zs[idx], pr)

    if map_fn is None or T < 2 * SPLIT_MIN_FRAMES:
        return part(np.arange(T))
    return np.concatenate(map_fn(part, [np.arange(T // 2), np.arange(T // 2, T)]), axis=0)


def depth_arrays(terms: Sequence[Sequence[tuple]], camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """(T, 7) depth and (T, 7) 1-sigma, metres (NaN = none), of per-frame ``(joint, camera, depth_m,
    std_m)`` terms along ``camera`` (:func:`wrist_depth_terms`, :func:`neck_depth_term`,
    ``hand_segment.hand_depth_terms``). InputError for a term along another camera."""
    z, zs = np.full((len(terms), N_J), np.nan), np.full((len(terms), N_J), np.nan)
    for t, frame_terms in enumerate(terms):
        for j, cam, d, sd in frame_terms:
            if cam is not camera:
                raise InputError("refinement: every depth term must run along the same camera")
            z[t, int(j)], zs[t, int(j)] = d, sd
    return z, zs


def refine_track(joints: np.ndarray, prior: np.ndarray, valid: np.ndarray, measurements: Sequence,
                 cameras: Sequence[Camera], view_index: Sequence[int], primary: Camera, bone_m: np.ndarray,
                 pixel_std_px: float, prior_std_m: float, neck_offset_std_m: float | None = None,
                 map_fn: Callable | None = None) -> np.ndarray:
    """Least-squares refinement of each chosen frame (:func:`refine_frames`): reprojection in
    ``cameras`` (the views the mode allows; ``view_index`` picks their rows of each measurement's
    ``uv_px``), bone lengths ``bone_m`` (5,) metres with the spread :func:`bone_rel_std` measures
    on ``joints``, the wrist depths along ``primary``'s axis (the hands' in the hand segment), and
    ``prior`` as the prior (isotropic 1-sigma ``prior_std_m``); with ``neck_offset_std_m`` (metres)
    also the measured N's depth (:func:`neck_depth_term`; primary mode, where N is a measured end).

    joints, prior : (T, 7, 3) world metres (the chosen and the smoothed track); valid : (T,) frames
    to refine (others keep ``prior``). measurements : per frame ``Measurement``.
    map_fn : passed to :func:`refine_frames` (its halves perhaps in parallel; None: one batch).
    Returns the refined (T, 7, 3) track.
    """
    bone_std = bone_rel_std(joints) * float(np.mean(bone_m))
    prior_cov = np.tile(np.eye(3) * prior_std_m**2, (N_J, 1, 1))
    vidx = list(view_index)
    out = np.array(prior, copy=True)
    frames = np.flatnonzero(np.asarray(valid, dtype=bool)[:len(measurements)])
    if frames.size == 0:
        return out
    depth = []
    for t in frames:
        m = measurements[t]
        # the hand segment: the depths are the hands', not the wrists'
        d = hand_depth_terms(m, joints[t], primary) if m.hands is not None else wrist_depth_terms(m, primary)
        if neck_offset_std_m is not None:
            d = d + neck_depth_term(m, primary, neck_offset_std_m)
        depth.append(d)
    z, zs = depth_arrays(depth, primary)
    out[frames] = refine_frames(joints[frames], cameras, np.stack([measurements[t].uv_px[vidx] for t in frames]),
                                pixel_std_px, bone_m, bone_std, primary, z, zs, prior_mean=prior[frames],
                                prior_cov=prior_cov, loss=REFINE_LOSS[0], f_scale=REFINE_LOSS[1], map_fn=map_fn)
    return out


def bone_rel_std(joints: np.ndarray, bounds: tuple[float, float] = REFINE_BONE_REL_STD) -> float:
    """How much the bone lengths of a track vary, relative to their lengths (dimensionless).

    joints : (T, 7, 3) world metres, NaN = not estimated. Per bone of ``skeleton.BONES`` the
    length in every frame over the bone's median length; the pooled 1.4826 * MAD of those ratios
    around 1, clipped to ``bounds`` (a detector's keypoints are not a rigid skeleton: 5 to 9 % on
    the shared recording's reference).
    """
    rel = []
    for a, b in BONES:
        ln = np.linalg.norm(joints[:, a] - joints[:, b], axis=-1)
        ln = ln[np.isfinite(ln)]
        if ln.size >= 3 and np.median(ln) > 0:
            rel.append(ln / np.median(ln) - 1.0)
    if not rel:
        return float(bounds[1])
    r = np.concatenate(rel)
    return float(np.clip(1.4826 * np.median(np.abs(r - np.median(r))), *bounds))


def wrist_depth_terms(m, primary: Camera) -> list:
    """(joint, camera, depth_m, std_m) of a frame's measured wrists (a ``Measurement``), depth along
    ``primary``'s axis: the refinement's depth terms (finite, with a positive 1-sigma)."""
    return [(j, primary, float(primary.depth(m.wrists[s])), float(m.wrist_std_m[s]))
            for s, j in enumerate((Joint.R_WRIST, Joint.L_WRIST))
            if np.all(np.isfinite(m.wrists[s])) and np.isfinite(m.wrist_std_m[s]) and m.wrist_std_m[s] > 0]


def neck_depth_term(m, primary: Camera, offset_std_m: float) -> list:
    """[(Joint.NECK, primary, depth_m, std_m)] of a frame's measured N (a ``Measurement``), depth along
    ``primary``'s axis, 1-sigma its stereo one and the N offset's ``offset_std_m`` (metres) combined;
    [] when N is not measured."""
    if not np.all(np.isfinite(m.neck)):
        return []
    sd = float(m.neck_std_m) if np.isfinite(m.neck_std_m) and m.neck_std_m > 0 else 0.0
    return [(Joint.NECK, primary, float(primary.depth(m.neck)), float(np.hypot(sd, offset_std_m)))]
