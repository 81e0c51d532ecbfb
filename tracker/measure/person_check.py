"""Which views' detections are the same person: the views checked against each other (issue 27, item 2).

A one-person detector (``tracker.measure.pose_detector``) keeps each view on one person over time
(:class:`~tracker.measure.pose_detector.PersonFollower`), but cannot say whether two views follow the
same person. Here, per frame, every pair of views is compared through the calibration:

- a pair's distance is the median, over the upper-body keypoints (``CHECK_JOINTS``: nose, neck,
  shoulders, elbows, wrists, hips, eyes, ears) seen in both views (confidence at least
  ``min_confidence``, at least ``MIN_SHARED`` of them), of the symmetric epipolar distance
  (``tracker.geometry.camera.epipolar_distance_px``); the smaller of that and the same with one
  view's left and right labels exchanged (a whole-body flip is the same person: the flips are the
  left/right repair's, ``tracker.measure.lr_flips``). Fewer shared keypoints: the pair is unknown;
- the pair is consistent when its distance is at most ``MAX_EPIPOLAR_FRACTION`` of the two views'
  mean person size (``pose_detector.person_box``'s longer side, px): a fraction, so that the test
  holds at any resolution and distance;
- a set of three views or more is consistent when every pair of it is and each of its views agrees
  with the others' triangulation: ``TRANSFER_JOINTS`` (nose, neck, mid-hip: labels a flip does not
  change) triangulated from the other views (plain DLT) and projected into the view lie within
  ``MAX_TRANSFER_FRACTION`` of its person size (median; fewer than two such keypoints: not
  against; nothing either from views whose widest vergence at the person is below
  ``MIN_TRANSFER_VERGENCE_DEG``, a narrow pair's depth being too uncertain). This is what the pairs miss: cameras at one height see a person beside the subject
  along their epipolar lines, the transfer sees them beside;
- "the person" is the largest consistent set of at least two views with a detection (every
  subset is tried), if it is the only one of that size; with ``anchors`` (the views whose person
  the user chose), the largest that holds every anchor with a detection. No such unique set (two
  views that disagree, a 2-2 split, the anchors at odds): the frame is undecided and nothing is
  said of its views;
- a view with a detection outside the person's set is *inconsistent* when its transfer from the
  set exceeds ``MAX_TRANSFER_FRACTION`` (unknown transfer: when more of its pairs with the set are
  inconsistent than consistent).

Why these fractions: on the shared take (mediapipe's detections, 100 frames, 4 views, person size
650-750 px) the same person's pair distance is at most 0.058 of the person's size (median 0.012 to
0.029 per pair; 39 px) and a view's transfer from two or three others at most 0.102 (median
0.016 to 0.066). A second person 300 px (0.4 of a person's size) to the side in one view reads
0.39 to 0.45 in its transfer, and 0.2 to 0.5 in the pairs whose epipolar lines cross that
displacement (0.1 in those along it). 0.15 and 0.2 are 2.6 and 2 times the same-person maxima.

:func:`predicted_points` triangulates the person's views (``tracker.geometry.triangulation.triangulate``)
and projects the points into another view: where that view should see the person
(``pose_detector.person_box`` of them is the box to detect again in).

Shapes: ``uv`` (V, T, K, 2) raw pixels, NaN unseen; ``conf`` (V, T, K); cameras: V
``tracker.geometry.camera.Camera``, in the views' order. Pure: numpy and the geometry only.
"""

from __future__ import annotations

import itertools
import warnings
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from tracker.errors import InputError
from tracker.geometry.camera import Camera, epipolar_distance_px, vergence_at_track_deg
from tracker.geometry.triangulation import triangulate, triangulate_dlt
from tracker.measure.lr_flips import check_keypoints, mirror_permutation
from tracker.measure.pose_detector import person_box

#: BODY_25 keypoints compared: Nose, Neck, shoulders, elbows, wrists, MidHip, hips, eyes, ears
CHECK_JOINTS: tuple[int, ...] = (0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 12, 15, 16, 17, 18)
#: at least this many keypoints seen in both views for a pair to be compared
MIN_SHARED = 3
#: a pair is consistent when its median epipolar distance is at most this fraction of the person's
#: size (px; the module docstring says why)
MAX_EPIPOLAR_FRACTION = 0.15
#: BODY_25 keypoints transferred (their labels do not change with a left/right flip): Nose, Neck, MidHip
TRANSFER_JOINTS: tuple[int, ...] = (0, 1, 8)
#: a view agrees with a set's triangulation when its transferred keypoints are at most this fraction of
#: its person size away (the module docstring says why)
MAX_TRANSFER_FRACTION = 0.2
#: a transfer from views whose widest vergence at the person is below this (degrees) says nothing:
#: with a detector's error of 3 % of the person's size, a 45-degree view's transfer from a pair of
#: vergence v is off by about 0.03 x 0.7 / tan(v) of it: 0.08 at 15 degrees, 0.4 at 3 (a 12 cm pair at 2.5 m)
MIN_TRANSFER_VERGENCE_DEG = 15.0
#: the subsets of the views are enumerated: at most this many views
MAX_VIEWS = 8


@dataclass(frozen=True)
class PersonViews:
    """What :func:`check_views` found, per frame t and view v (V views, T frames).

    distance_px : (T, V, V) a pair's median epipolar distance, px (NaN: not compared; symmetric).
    limit_px : (T, V, V) the pair's threshold, px.
    person : (T, V) bool, v is in the person's set at t.
    inconsistent : (T, V) bool, v's detection is another person's (module docstring).
    decided : (T,) bool, the frame has a unique person's set of at least two views.
    """

    distance_px: np.ndarray
    limit_px: np.ndarray
    person: np.ndarray
    inconsistent: np.ndarray
    decided: np.ndarray


def _check(cameras: Sequence[Camera], uv, conf) -> tuple[np.ndarray, np.ndarray]:
    uv, conf = check_keypoints(cameras, uv, conf)
    if uv.shape[0] > MAX_VIEWS:
        raise InputError(f"{uv.shape[0]} views: the person check compares at most {MAX_VIEWS}")
    return uv, conf


def person_sizes(uv: np.ndarray, conf: np.ndarray) -> np.ndarray:
    """(V, T) the person's size per view and frame: ``pose_detector.person_box``'s longer side (px, at
    least 1, as ``box_centre_size``) over the keypoints with a confidence above 0; NaN: fewer than two."""
    ok = (conf > 0) & np.isfinite(uv).all(axis=-1)
    pts = np.where(ok[..., None], uv, np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        side = np.nanmax(pts, axis=2) - np.nanmin(pts, axis=2)        # (V, T, 2)
    size = np.maximum(np.max(side, axis=-1), 1.0)
    size[ok.sum(axis=2) < 2] = np.nan
    return size


def pair_distances(cameras: Sequence[Camera], uv, conf, *, min_confidence: float = 0.0) -> np.ndarray:
    """(T, V, V) each pair's median epipolar distance over ``CHECK_JOINTS``, px, the smaller of the
    labels as they are and one view's mirrored; NaN on the diagonal and where fewer than
    ``MIN_SHARED`` keypoints are seen in both views. uv (V, T, K, 2) raw px, conf (V, T, K)."""
    uv, conf = _check(cameras, uv, conf)
    V, T, K = conf.shape
    joints = [j for j in CHECK_JOINTS if j < K]
    perm = mirror_permutation(K) if K == 25 else np.arange(K)
    seen = np.where((conf >= min_confidence)[..., None] & (conf > 0)[..., None], uv, np.nan)
    out = np.full((T, V, V), np.nan)
    for a, b in itertools.combinations(range(V), 2):
        best = np.full(T, np.inf)
        for ub in (seen[b], seen[b][:, perm]):
            d = epipolar_distance_px(cameras[a], cameras[b], seen[a][:, joints], ub[:, joints])   # (T, J)
            enough = np.sum(np.isfinite(d), axis=1) >= MIN_SHARED
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                med = np.nanmedian(np.where(enough[:, None], d, np.nan), axis=1)
            best = np.fmin(best, np.where(enough, med, np.inf))
        best[~np.isfinite(best)] = np.nan
        out[:, a, b] = out[:, b, a] = best
    return out


def _subsets(V: int) -> tuple[list[tuple[int, ...]], np.ndarray]:
    """Every set of at least two of V views, and (M, V) bool masks of them."""
    subsets = [s for n in range(2, V + 1) for s in itertools.combinations(range(V), n)]
    masks = np.zeros((len(subsets), V), bool)
    for i, s in enumerate(subsets):
        masks[i, list(s)] = True
    return subsets, masks


def person_sets(ok: np.ndarray, masks: np.ndarray, present: np.ndarray, anchors: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
    """The person's views per frame: (T, V) bool and (T,) decided (module docstring's rule).

    ok : (T, M) bool, set m is consistent at t; masks : (M, V) bool, the sets' views (at least two
    each). present : (T, V) bool, the view has a detection. anchors : (V,) bool, views that must be
    in the set where they have a detection."""
    T, V = present.shape
    anchors = np.zeros(V, bool) if anchors is None else np.asarray(anchors, bool)
    need = present & anchors                                          # (T, V): anchors seen at t
    ok = ok & ~np.any(need[:, None, :] & ~masks[None], axis=2)        # the set holds them all
    score = np.where(ok, masks.sum(axis=1)[None], 0)
    best = score.max(axis=1, initial=0)
    decided = (best >= 2) & (np.sum(score == best[:, None], axis=1) == 1)
    person = np.zeros((T, V), bool)
    if masks.size:
        person = np.where(decided[:, None], masks[np.argmax(score, axis=1)], False)
    return person, decided


def transfer_ratio(cameras: Sequence[Camera], uv: np.ndarray, seen: np.ndarray, size: np.ndarray,
                   views: Sequence[int], target: int) -> np.ndarray:
    """(T,) the median distance, over ``TRANSFER_JOINTS``, between ``target``'s keypoints and those
    triangulated from ``views`` (plain DLT) and projected into it, as a fraction of the target's
    person size; NaN where fewer than two keypoints can be compared, and everywhere when the views'
    widest vergence at the person is below ``MIN_TRANSFER_VERGENCE_DEG``.

    uv : (V, T, K, 2) raw px; seen : (V, T, K) bool; size : (V, T) px."""
    views = list(views)
    pts = np.where(seen[views][:, :, TRANSFER_JOINTS, None], uv[views][:, :, TRANSFER_JOINTS], np.nan)
    X = triangulate_dlt([cameras[v] for v in views], pts)             # (T, J, 3) world m
    if not vergence_at_track_deg([cameras[v] for v in views], X) >= MIN_TRANSFER_VERGENCE_DEG:
        return np.full(uv.shape[1], np.nan)
    d = np.linalg.norm(cameras[target].project(X) - uv[target][:, TRANSFER_JOINTS], axis=-1)
    d[~seen[target][:, TRANSFER_JOINTS]] = np.nan
    enough = np.sum(np.isfinite(d), axis=1) >= 2
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.where(enough, np.nanmedian(d, axis=1), np.nan) / size[target]


def _sets_ok(cameras, uv, seen, size, consistent, present, subsets) -> np.ndarray:
    """(T, M) bool: every pair of set m consistent, and (three views or more) each view's transfer
    from the others at most ``MAX_TRANSFER_FRACTION`` (unknown: not against)."""
    ok = np.zeros((present.shape[0], len(subsets)), bool)
    for i, s in enumerate(subsets):
        ok[:, i] = present[:, list(s)].all(axis=1)
        for a, b in itertools.combinations(s, 2):
            ok[:, i] &= consistent[:, a, b]
        if len(s) >= 3 and ok[:, i].any():
            for v in s:
                r = transfer_ratio(cameras, uv, seen, size, [u for u in s if u != v], v)
                ok[:, i] &= ~(r > MAX_TRANSFER_FRACTION)
    return ok


def check_views(cameras: Sequence[Camera], uv, conf, *, min_confidence: float = 0.0,
                anchors: Sequence[bool] | None = None) -> PersonViews:
    """Per frame, the views whose detections are one person and those that are another's.

    cameras : V cameras. uv : (V, T, K, 2) raw px, NaN unseen. conf : (V, T, K).
    min_confidence : keypoints below it are not compared. anchors : (V,) the views whose person
    was chosen (``video.person_boxes``): the person's set holds them where they see someone."""
    uv, conf = _check(cameras, uv, conf)
    V, T, _ = conf.shape
    dist = pair_distances(cameras, uv, conf, min_confidence=min_confidence)
    size = person_sizes(uv, conf)                                      # (V, T)
    limit = MAX_EPIPOLAR_FRACTION * 0.5 * (size.T[:, :, None] + size.T[:, None, :])
    with np.errstate(invalid="ignore"):
        consistent, against = dist <= limit, dist > limit
    seen = (conf >= min_confidence) & (conf > 0) & np.isfinite(uv).all(axis=-1)
    present = (np.isfinite(size) & (seen.sum(axis=2) >= MIN_SHARED)).T  # (T, V)
    subsets, masks = _subsets(V)
    ok = _sets_ok(cameras, uv, seen, size, consistent, present, subsets)
    person, decided = person_sets(ok, masks, present, anchors)
    inconsistent = np.zeros((T, V), bool)
    for i, s in enumerate(subsets):
        frames = decided & (person == masks[i]).all(axis=1)
        for v in set(range(V)) - set(s):
            f = frames & present[:, v]
            if not f.any():
                continue
            r = transfer_ratio(cameras, uv, seen, size, s, v)
            n_ok = np.sum(consistent[:, v, list(s)], axis=1)
            n_bad = np.sum(against[:, v, list(s)], axis=1)
            inconsistent[:, v] |= f & np.where(np.isnan(r), n_bad > n_ok, r > MAX_TRANSFER_FRACTION)
    return PersonViews(dist, limit, person, inconsistent, decided)


def predicted_points(cameras: Sequence[Camera], uv, conf, views: Sequence[int], target: int, *,
                     min_confidence: float = 0.0) -> np.ndarray:
    """(K, 2) raw px in ``target``: one frame's keypoints triangulated from ``views`` and projected.

    uv : (V, K, 2) raw px, conf : (V, K), one frame; a keypoint is used where at least two of
    ``views`` see it (confidence at least ``min_confidence``); NaN elsewhere and where the point is
    not in front of the target camera."""
    uv = np.asarray(uv, dtype=np.float64)
    conf = np.asarray(conf, dtype=np.float64)
    views = list(views)
    if len(views) < 2:
        raise InputError(f"a prediction needs two views or more, got {len(views)}")
    seen = (conf[views] >= min_confidence) & (conf[views] > 0)
    pts = np.where(seen[..., None], uv[views], np.nan)
    X = triangulate([cameras[v] for v in views], pts)               # (K, 3) world m
    cam = cameras[target]
    out = cam.project(X)
    with np.errstate(invalid="ignore"):
        out[~(cam.depth(X) > 0)] = np.nan
    return out


def predicted_box(cameras: Sequence[Camera], uv, conf, views: Sequence[int], target: int, *,
                  min_confidence: float = 0.0) -> np.ndarray | None:
    """(4,) ``x0, y0, x1, y1`` px: the box of :func:`predicted_points` in ``target``, or None."""
    pts = predicted_points(cameras, uv, conf, views, target, min_confidence=min_confidence)
    return person_box(pts, np.isfinite(pts).all(axis=1).astype(float))
