"""Left/right label flips of a 2D detector, found per view and frame and undone.

A detector may label a person's left side as the right one in a view: mediapipe does so on
cam_02 of the shared take in a third of the frames (whole-body flips, every left/right pair at
once). :func:`repair_lr_flips` decides, per view v and frame t, whether swapping the left and
right labels (``BODY25_LR_PAIRS``: eyes, ears, shoulders, elbows, wrists, hips, knees, ankles,
feet) makes v agree with the other views, and returns the keypoints with those swaps undone.
The decision uses the ``decide`` pairs (default: shoulders, elbows, wrists and hips, the large
and well-detected ones); the swap, when made, is of every pair.

Three views or more (per frame, no time): the decide joints are triangulated (plain DLT,
``tracker.geometry.triangulation.triangulate_dlt``) from the views other than v, each seen in at
least two of them, and projected into v. ``E_keep`` sums, over v's seen decide joints, the pixel
distance to the projection of the same joint, ``E_swap`` to the projection of its mirror
(both plus ``FLOOR_PX`` per joint, so that tiny errors do not make a ratio). The view whose
ratio ``E_swap / E_keep`` is the smallest is swapped when that ratio is at most
``MAX_RATIO``, with at least ``MIN_JOINTS`` joints compared; then the test is repeated with
that view repaired (a flipped view spoils the others' triangulations: the clearest goes
first), while fewer than half of the frame's views are swapped (the labelling of the majority
is the right one; with half or more swapped the frame is left as it is).

Two views (over time): with one other view, a triangulation cannot say which of the two is
wrong, only whether they agree. Per frame, ``q_t = ln(E1 / E0)``: E0 the summed reprojection
error of the decide joints triangulated from both views as labelled, E1 with one view's labels
swapped (in both views, plus the floor). Per view and pair of consecutive frames, the track's
own continuity: ``rho = ln(D_swap / D_keep)``, D_keep the summed pixel motion of the decide
joints, D_swap that of each joint to its mirror's previous position (a flip is a sudden
exchange of the left and right positions). Each log-ratio is clipped to +-``CLIP``; missing
evidence is 0. A min-sum (Viterbi) pass over the 4 states (swapped or not, per view) adds:
per frame, ``max(0, -q)`` when the two are taken to agree and ``max(0, q)`` when not; per view
and step, ``max(0, rho)`` for changing the view's state and ``max(0, -rho)`` for keeping it;
and ``PRIOR`` per swapped view-frame (the detector is right most of the time; this is what
tells a view's flips from the other's mirror image). View v is swapped at frame t only when
every labelling that leaves it unswapped costs at least ``MARGIN`` more than the best one that
swaps it (the min-marginals of the forward and backward passes).

Why these margins (measured on the shared take's mediapipe detections, whose 32 flipped cam_02
frames are known from OpenPose's labels): with 3 or 4 views, the flipped frames' ratios are 0.04 to
0.44 and, once they are repaired, every clean view-frame's is 1.7 or more, so 0.5 (the swapped
labels fit the other views at least twice as well) sits between the two; before the repair, a
clean cam_04 frame reads 0.24, triangulated with the flipped cam_02: hence the clearest view first.
With 2 views, the clipped log-ratio of a clear frame or of a clear break of a track is about
ln 20 = 3.0, and ``MARGIN = 3`` asks for that much evidence beyond the best alternative: on the 6
pairs of the take the flipped frames' margins are 3.5 or more (2.1 to 2.8 on frame 62, half
flipped, left as it is: 31 of 32 repaired), the clean frames' -1.7 or less. A flip lasting one frame
costs its alternative two continuity breaks and the frame's disagreement, about twice ``MARGIN``.

Left alone: a view-frame with fewer than ``MIN_JOINTS`` decide joints to compare is never swapped,
and with three views or more neither is a frame that fewer than three views see (its view needs
two others). Unseen keypoints (NaN, or confidence below ``min_confidence`` for the decision) stay
unseen: a swap exchanges labels, positions and confidences alike, and creates no point.

Shapes: ``uv`` (V, T, K, 2) raw pixels, NaN unseen; ``conf`` (V, T, K); cameras: V
``tracker.geometry.camera.Camera``. Pure: numpy and the geometry only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from tracker.errors import InputError
from tracker.geometry.camera import Camera
from tracker.geometry.triangulation import triangulate_dlt

#: BODY_25's left/right pairs (index pairs): shoulders, elbows, wrists, hips, knees, ankles, eyes,
#: ears, big toes, small toes, heels (Nose, Neck and MidHip are their own mirrors)
BODY25_LR_PAIRS: tuple[tuple[int, int], ...] = (
    (2, 5), (3, 6), (4, 7), (9, 12), (10, 13), (11, 14), (15, 16), (17, 18), (19, 22), (20, 23), (21, 24))
#: the pairs that decide: shoulders, elbows, wrists, hips
BODY25_DECIDE_PAIRS: tuple[tuple[int, int], ...] = ((2, 5), (3, 6), (4, 7), (9, 12))

#: three views or more: swap when E_swap / E_keep is at most this
MAX_RATIO = 0.5
#: pixels added per compared joint to every error sum (E_keep, E_swap, E0, E1, D_keep, D_swap)
FLOOR_PX = 2.0
#: at least this many decide joints compared for a view-frame to be decided
MIN_JOINTS = 2
#: two views: log-ratios clipped to +- this (ln 20), the swap prior per view-frame, the margin
CLIP = math.log(20.0)
PRIOR = 0.1
MARGIN = 3.0


@dataclass(frozen=True)
class LRRepair:
    """What :func:`repair_lr_flips` found: the repaired keypoints and where they were swapped.

    uv : (V, T, K, 2), conf : (V, T, K): the input with the swaps applied.
    swapped : (V, T) bool, True where view v's left and right labels were swapped at frame t.
    method : "views" (three views or more), "continuity" (two views) or "none" (one view).
    """

    uv: np.ndarray
    conf: np.ndarray
    swapped: np.ndarray
    method: str

    def counts(self) -> tuple[int, ...]:
        """Swapped frames per view."""
        return tuple(int(n) for n in self.swapped.sum(axis=1))


def mirror_permutation(n_keypoints: int, pairs: Sequence[tuple[int, int]] = BODY25_LR_PAIRS) -> np.ndarray:
    """(K,) index array: keypoint k's label after a left/right swap is ``perm[k]`` (an involution)."""
    perm = np.arange(n_keypoints)
    for a, b in pairs:
        if not (0 <= a < n_keypoints and 0 <= b < n_keypoints) or a == b:
            raise InputError(f"left/right pair {(a, b)} is not two keypoints of {n_keypoints}")
        perm[a], perm[b] = b, a
    return perm


def swap_lr(uv, conf, swapped, pairs: Sequence[tuple[int, int]] = BODY25_LR_PAIRS) -> tuple[np.ndarray, np.ndarray]:
    """The keypoints with the left and right labels exchanged where ``swapped`` (V, T) is True.

    Positions and confidences move together; the other view-frames are copied unchanged."""
    uv = np.array(uv, dtype=np.float64)
    conf = np.array(conf, dtype=np.float64)
    swapped = np.asarray(swapped, dtype=bool)
    perm = mirror_permutation(uv.shape[2], pairs)
    uv[swapped] = uv[swapped][:, perm]
    conf[swapped] = conf[swapped][:, perm]
    return uv, conf


def check_keypoints(cameras: Sequence[Camera], uv, conf) -> tuple[np.ndarray, np.ndarray]:
    """``uv`` (V, T, K, 2) and ``conf`` (V, T, K) as float arrays, for V cameras; else an InputError."""
    uv = np.asarray(uv, dtype=np.float64)
    conf = np.asarray(conf, dtype=np.float64)
    if uv.ndim != 4 or uv.shape[-1] != 2 or conf.shape != uv.shape[:3]:
        raise InputError(f"expected (V, T, K, 2) keypoints and (V, T, K) confidences, got {uv.shape} and {conf.shape}")
    if len(cameras) != uv.shape[0]:
        raise InputError(f"{len(cameras)} cameras for {uv.shape[0]} views")
    return uv, conf


def _decide_joints(uv: np.ndarray, conf: np.ndarray, decide: Sequence[tuple[int, int]],
                   min_confidence: float) -> tuple[np.ndarray, np.ndarray]:
    """(V, T, J, 2) pixels of the decide joints (NaN unseen or below ``min_confidence``) and the
    (J,) mirror of each within them."""
    joints = [j for p in decide for j in p]
    d = uv[:, :, joints].copy()
    c = conf[:, :, joints]
    d[~(np.isfinite(c) & (c > 0.0) & (c >= min_confidence))] = np.nan
    mirror = np.array([joints.index(b if j == a else a) for a, b in decide for j in (a, b)])
    return d, mirror


def _ratio(cost_a: np.ndarray, cost_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row of (..., J) distances: ((sum b + n F) / (sum a + n F), n), over the joints where both are finite."""
    ok = np.isfinite(cost_a) & np.isfinite(cost_b)
    n = ok.sum(axis=-1)
    a = np.where(ok, cost_a, 0.0).sum(axis=-1) + FLOOR_PX * n
    b = np.where(ok, cost_b, 0.0).sum(axis=-1) + FLOOR_PX * n
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(n > 0, b / a, np.nan), n


# --------------------------------------------------------------------------- three views or more

def _leave_one_out(cameras: Sequence[Camera], d: np.ndarray, mirror: np.ndarray, v: int) -> np.ndarray:
    """(T,) E_swap / E_keep of view v against the decide joints triangulated from the others (inf: undecided)."""
    V, T, J, _ = d.shape
    others = [u for u in range(V) if u != v]
    X = triangulate_dlt([cameras[u] for u in others], d[others].reshape(len(others), T * J, 2)).reshape(T, J, 3)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        P = cameras[v].project(X)
        behind = cameras[v].depth(X) <= 0.0
    P[behind] = np.nan
    keep = np.linalg.norm(d[v] - P, axis=-1)
    swap = np.linalg.norm(d[v] - P[:, mirror], axis=-1)
    r, n = _ratio(keep, swap)
    return np.where((n >= MIN_JOINTS) & np.isfinite(r), r, np.inf)


def _views_swaps(cameras: Sequence[Camera], d: np.ndarray, mirror: np.ndarray) -> np.ndarray:
    """(V, T) swaps by the leave-one-out test, clearest view first, a minority of views per frame."""
    V, T = d.shape[:2]
    d = d.copy()
    swapped = np.zeros((V, T), dtype=bool)
    active = np.ones(T, dtype=bool)
    while active.any():
        ratio = np.full((V, T), np.inf)
        for v in range(V):
            ratio[v, active] = _leave_one_out(cameras, d[:, active], mirror, v)
        ratio[swapped] = np.inf            # a view is swapped at most once per frame
        best = np.argmin(ratio, axis=0)
        t = np.flatnonzero(active & (ratio[best, np.arange(T)] <= MAX_RATIO)
                           & (2 * (swapped.sum(axis=0) + 1) < V))
        if t.size == 0:
            break
        swapped[best[t], t] = True
        d[best[t], t] = d[best[t], t][:, mirror]
        active = np.zeros(T, dtype=bool)
        active[t] = True                   # only the frames just changed can change again
    return swapped


# --------------------------------------------------------------------------- two views

def _clipped_log(r: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.clip(np.log(r), -CLIP, CLIP)
    return np.where(np.isfinite(out), out, 0.0)


def _agreement(cameras: Sequence[Camera], d: np.ndarray, mirror: np.ndarray) -> np.ndarray:
    """(T,) q = ln(E1 / E0) of two views (> 0: they agree as labelled), clipped; 0 where undecided."""
    T, J = d.shape[1:3]

    def cost(b: np.ndarray) -> np.ndarray:
        X = triangulate_dlt(cameras, np.stack([d[0], b]).reshape(2, T * J, 2)).reshape(T, J, 3)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            return (np.linalg.norm(cameras[0].project(X) - d[0], axis=-1)
                    + np.linalg.norm(cameras[1].project(X) - b, axis=-1))

    r, n = _ratio(cost(d[1]), cost(d[1][:, mirror]))
    return np.where(n >= MIN_JOINTS, _clipped_log(r), 0.0)


def _continuity(d: np.ndarray, mirror: np.ndarray) -> np.ndarray:
    """(V, T) rho = ln(D_swap / D_keep) of each view's step t-1 -> t (> 0: no exchange), clipped; 0 at t = 0
    and where undecided."""
    keep = np.linalg.norm(d[:, 1:] - d[:, :-1], axis=-1)
    swap = np.linalg.norm(d[:, 1:][:, :, mirror] - d[:, :-1], axis=-1)
    r, n = _ratio(keep, swap)
    rho = np.where(n >= MIN_JOINTS, _clipped_log(r), 0.0)
    return np.concatenate([np.zeros((d.shape[0], 1)), rho], axis=1)


def _min_marginals(unary: np.ndarray, step: np.ndarray) -> np.ndarray:
    """(T, S) min-marginals of a chain: unary (T, S), step (T, S, S) the cost of state i at t-1 -> j at t."""
    T, S = unary.shape
    fwd = np.empty((T, S))
    bwd = np.zeros((T, S))
    fwd[0] = unary[0]
    for t in range(1, T):
        fwd[t] = unary[t] + np.min(fwd[t - 1][:, None] + step[t], axis=0)
    for t in range(T - 2, -1, -1):
        bwd[t] = np.min(step[t + 1] + (unary[t + 1] + bwd[t + 1])[None, :], axis=1)
    return fwd + bwd


def _pair_swaps(cameras: Sequence[Camera], d: np.ndarray, mirror: np.ndarray) -> np.ndarray:
    """(2, T) swaps of two views by agreement and each track's continuity (module docstring)."""
    T = d.shape[1]
    q = _agreement(cameras, d, mirror)
    rho = _continuity(d, mirror)
    states = np.array([(0, 0), (1, 0), (0, 1), (1, 1)])          # (swap view 0, swap view 1)
    disagree = states[:, 0] != states[:, 1]
    unary = np.where(disagree[None], np.maximum(q, 0.0)[:, None], np.maximum(-q, 0.0)[:, None])
    unary = unary + PRIOR * states.sum(axis=1)[None]
    change = states[:, None, :] != states[None, :, :]            # (S, S, V)
    r = rho.T[:, None, None, :]                                   # (T, 1, 1, V)
    step = np.where(change[None], np.maximum(r, 0.0), np.maximum(-r, 0.0)).sum(axis=-1)
    m = _min_marginals(unary, step)
    out = np.zeros((2, T), dtype=bool)
    for v in range(2):
        on, off = states[:, v] == 1, states[:, v] == 0
        out[v] = np.min(m[:, off], axis=1) - np.min(m[:, on], axis=1) >= MARGIN
    return out


# --------------------------------------------------------------------------- entry point

def find_lr_flips(cameras: Sequence[Camera], uv, conf, *, min_confidence: float = 0.0,
                  decide: Sequence[tuple[int, int]] = BODY25_DECIDE_PAIRS) -> tuple[np.ndarray, str]:
    """(V, T) bool, True where view v's left and right labels should be swapped at frame t, and the
    method ("views", "continuity", "none"): see the module docstring.

    ``decide``: the (left, right) index pairs compared; ``min_confidence``: below it a keypoint is
    not compared."""
    uv, conf = check_keypoints(cameras, uv, conf)
    V, T = uv.shape[:2]
    if V < 2 or T == 0:
        return np.zeros((V, T), dtype=bool), "none"
    d, mirror = _decide_joints(uv, conf, decide, min_confidence)
    if V == 2:
        swapped, method = _pair_swaps(cameras, d, mirror), "continuity"
    else:
        swapped, method = _views_swaps(cameras, d, mirror), "views"
    seen = np.isfinite(d).all(axis=-1).sum(axis=-1) >= MIN_JOINTS   # (V, T): something to compare
    return swapped & seen, method


def repair_lr_flips(cameras: Sequence[Camera], uv, conf, *, min_confidence: float = 0.0,
                    pairs: Sequence[tuple[int, int]] = BODY25_LR_PAIRS,
                    decide: Sequence[tuple[int, int]] = BODY25_DECIDE_PAIRS) -> LRRepair:
    """Find the left/right flips (:func:`find_lr_flips`) and undo them (every pair of ``pairs``).

    Parameters
    ----------
    cameras : V cameras, in the order of the views of ``uv``.
    uv : (V, T, K, 2) raw pixels, NaN unseen. conf : (V, T, K) confidences.
    min_confidence : keypoints below it are not compared (they are still swapped with the rest).
    pairs : the (left, right) index pairs a swap exchanges (default BODY_25's).
    decide : the pairs compared (default BODY_25's shoulders, elbows, wrists, hips).

    Returns
    -------
    LRRepair (repaired copies, the (V, T) swaps, the method).
    """
    swapped, method = find_lr_flips(cameras, uv, conf, min_confidence=min_confidence, decide=decide)
    new_uv, new_conf = swap_lr(uv, conf, swapped, pairs)
    return LRRepair(new_uv, new_conf, swapped, method)
