"""The hand segment (``measurements.hand_segment``): the measured hand centre ends the chain.

With ``measurements.wrists = "hands"`` a hand centre (the centroid of the detected skin blob,
triangulated from the primary and stereo views) is what was measured, not the wrist. The chain
is then RHand -> RWrist -> RElbow -> RShoulder -> LShoulder -> LElbow -> LWrist -> LHand: the
hands are its fixed ends (points 7 and 8 of an extended (9, 3) frame) and each wrist is one
more inner joint on the primary view's ray through its keypoint (n = 6). Where a wrist keypoint
is missing, that side ends at the hand with the forearm and the hand as one bone (n one less)
and the wrist is placed on that bone (:func:`place_combined_wrists`).

The hand length (wrist keypoint to hand centre, cm at L = 1) is a proportion: the default
:data:`DEFAULT_HAND_CM`, calibrated per sequence by :func:`calibrate_hand_cm` from the frames
where both the hand centre and the wrist keypoints' two-view triangulation exist.
World metres, raw pixels; L dimensionless (height / 180 cm).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from tracker.geometry.camera import Camera
from tracker.geometry.skeleton import Joint, Proportions
from tracker.geometry.triangulation import triangulate

#: the hand centres' rows in the extended (9, 3) frame of the candidates builder
R_HAND, L_HAND = 7, 8
HANDS = (R_HAND, L_HAND)
#: wrist -> hand centre at L = 1 (180 cm), cm: 0.4 of an anthropometric hand length (0.108 of
#: stature); sources and the shared videos' 7.2 cm: benchmarks/README.md, "Hand segment"
DEFAULT_HAND_CM = 7.8
#: 1-sigma of the prior on the hand length, cm at L = 1 (the spread of the blob's centroid
#: between an open hand and a fist)
HAND_PRIOR_STD_CM = 2.0
#: the largest bend at the wrist (forearm direction to wrist -> hand centre), degrees: a candidate
#: bent more is implausible (the wrong one of a wrist's two roots folds the hand back; the true
#: bends measured: benchmarks/README.md, "Hand segment")
WRIST_BEND_MAX_DEG = 90.0
#: the sides' (wrist, elbow, hand) rows
_SIDES = ((Joint.R_WRIST, Joint.R_ELBOW, R_HAND), (Joint.L_WRIST, Joint.L_ELBOW, L_HAND))


def _wrist_seen(ray_d: np.ndarray, wrist: int) -> bool:
    return bool(np.all(np.isfinite(ray_d[wrist])))


def hand_path(path: tuple[int, ...], ray_d: np.ndarray, hand_ends=None) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """A chain ``path`` over skeleton joints (its wrist ends replaced by the hands' rows) with
    every wrist whose primary ray is missing dropped (the combined forearm + hand bone).

    path : joint indices from one fixed end to the other, e.g. ``FULL_CHAIN`` RWrist..LWrist or
        LWrist..N; ray_d : (7, 3) the primary view's ray directions, NaN where unseen.
    hand_ends : (2,) bool per side (right, left), False = that side keeps its wrist as the end
        (``Measurement.hand_ends``); None = both end at the hands.
    Returns (the path with the hands, the wrists dropped).
    """
    out, dropped = [], []
    for i, j in enumerate(path):
        side = 0 if j == Joint.R_WRIST else 1 if j == Joint.L_WRIST else None
        if side is None or i not in (0, len(path) - 1) or (hand_ends is not None and not hand_ends[side]):
            out.append(j)
            continue
        hand = HANDS[side]
        seen = _wrist_seen(ray_d, j)
        if i == 0:
            out += [hand] + ([j] if seen else [])
        else:
            out += ([j] if seen else []) + [hand]
        if not seen:
            dropped.append(j)
    return tuple(out), tuple(dropped)


def place_combined_wrists(joints: np.ndarray, props: Proportions, hand_cm: float,
                          wrists: tuple[int, ...]) -> np.ndarray:
    """(K, 9, 3) candidates -> the same with each wrist in ``wrists`` placed on the combined bone
    elbow -> hand, ``forearm / (forearm + hand)`` of the way (world metres)."""
    out = np.array(joints, copy=True)
    frac = props.forearm_cm / (props.forearm_cm + hand_cm)
    for w, e, h in _SIDES:
        if w in wrists:
            out[:, w] = out[:, e] + frac * (out[:, h] - out[:, e])
    return out


def keypoint_wrist_points(measurements: list, cameras: tuple[Camera, Camera], views: tuple[int, int]) -> np.ndarray:
    """(T, 2, 3) the wrist keypoints triangulated from the two views ``views`` (indices into each
    measurement's ``uv_px``) of ``cameras``, world metres, NaN where a view misses one."""
    if not measurements:
        return np.zeros((0, 2, 3))
    uv = np.stack([np.stack([m.uv_px[v][[Joint.R_WRIST, Joint.L_WRIST]] for m in measurements]) for v in views])
    return triangulate(list(cameras), uv)   # (2, T, 2, 2) -> (T, 2, 3)


def calibrate_hand_cm(hands: np.ndarray, wrists: np.ndarray, L: float, *, prior_cm: float = DEFAULT_HAND_CM,
                      prior_std_cm: float = HAND_PRIOR_STD_CM, min_frames: int = 10) -> tuple[float, int]:
    """The hand length at L = 1 (cm) from measured distances under a Gaussian prior.

    hands, wrists : (T, 2, 3) the hand centres and the triangulated wrist keypoints, world metres,
    NaN where unmeasured; L : the body scale the distances are divided by. The measured value is
    the median distance; its 1-sigma 1.4826 MAD / sqrt(count). Returns (hand_cm, frames used);
    the prior alone with fewer than ``min_frames`` pairs.
    """
    d = np.linalg.norm(np.asarray(hands) - np.asarray(wrists), axis=-1).ravel()
    d = 100.0 * d[np.isfinite(d)] / L
    if d.size < min_frames:
        return float(prior_cm), int(d.size)
    med = float(np.median(d))
    std = max(1.4826 * float(np.median(np.abs(d - med))), 0.1) / np.sqrt(d.size)
    w_m, w_p = 1.0 / std**2, 1.0 / prior_std_cm**2
    return float((w_m * med + w_p * prior_cm) / (w_m + w_p)), int(d.size)


def split_forearm(props: Proportions, hand_cm: float, min_forearm_cm: float = 10.0) -> Proportions:
    """Proportions calibrated with the hand centres as the chain's ends measure forearm + hand as
    the forearm: the forearm without the hand (cm at L = 1, at least ``min_forearm_cm``)."""
    return replace(props, forearm_cm=max(props.forearm_cm - hand_cm, min_forearm_cm))


def hand_depth_terms(meas, joints: np.ndarray, primary: Camera) -> list[tuple]:
    """The refinement's depth terms in the hand segment: the hand is what was measured, so each
    side with a hand and a wrist keypoint pins the wrist at the depth the chosen chain gives it
    (on its ray, one hand length from the measured hand centre), with the hand's depth 1-sigma; a
    side that ends at its measured wrist (``meas.hand_ends``) pins the wrist at that depth.

    meas : the frame's ``Measurement`` (``hands``, ``hand_std_m``); joints : (7, 3) its chosen
    pose, world metres. Returns ``(joint, camera, depth m, 1-sigma m)`` tuples.
    """
    terms = []
    for s, (w, _, _) in enumerate(_SIDES):
        if meas.hand_ends is not None and not meas.hand_ends[s]:   # the measured wrist ended this side
            std = float(meas.wrist_std_m[s])
            if np.all(np.isfinite(meas.wrists[s])) and np.isfinite(std) and std > 0:
                terms.append((w, primary, float(primary.depth(meas.wrists[s])), std))
            continue
        std = float(meas.hand_std_m[s])
        if (np.all(np.isfinite(meas.hands[s])) and _wrist_seen(meas.ray_d, w) and np.all(np.isfinite(joints[w]))
                and np.isfinite(std) and std > 0):
            terms.append((w, primary, float(primary.depth(joints[w])), std))
    return terms


def wrist_bend_check(joints: np.ndarray, max_deg: float = WRIST_BEND_MAX_DEG) -> tuple[np.ndarray, list[tuple[str, ...]]]:
    """(K, 9, 3) candidates (hands in rows 7, 8) -> (K,) bool within the wrist bend limit, and per
    candidate the reasons it is not ("right wrist bent 120 deg > 90 deg"). A side without a hand
    or an elbow passes."""
    ok = np.ones(len(joints), dtype=bool)
    reasons: list[list[str]] = [[] for _ in range(len(joints))]
    for name, (w, e, h) in zip(("right", "left"), _SIDES):
        fore, hand = joints[:, w] - joints[:, e], joints[:, h] - joints[:, w]
        n = np.linalg.norm(fore, axis=-1) * np.linalg.norm(hand, axis=-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            deg = np.degrees(np.arccos(np.clip(np.sum(fore * hand, axis=-1) / n, -1.0, 1.0)))
        bad = np.isfinite(deg) & (deg > max_deg)
        ok &= ~bad
        for k in np.flatnonzero(bad):
            reasons[k].append(f"{name} wrist bent {deg[k]:.0f} deg > {max_deg:.0f} deg")
    return ok, [tuple(r) for r in reasons]

