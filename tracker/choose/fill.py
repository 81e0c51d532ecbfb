"""Coverage of the offline choice: frames the narrowed candidates left empty, filled from wider ones.

The offline pass's candidates lie in a narrow L window around the decided L
(``choose.body_model.L_WINDOW``); a frame whose chain has no root there has none. :func:`fill_holes`
picks there the wider window's candidate that continues the chosen path best, :func:`cover_track`
fills the frames a smoothed track leaves empty where an estimate is wanted. Pure: numpy; world metres.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Sequence

import numpy as np

from tracker.choose.kalman import TrackingParams
from tracker.choose.smoothing import smooth_track
from tracker.choose.viterbi import OfflinePath
from tracker.types import FrameCandidates

#: export flag of a frame whose estimate is a candidate of the wide (streaming) L window
FLAG_FALLBACK_WIDE = "fallback-wide"
#: export flag of a frame without a candidate, whose estimate is the smoothed track across the gap
#: (a gap longer than ``max_gap_frames`` too, where the online tracker coasted: :func:`cover_track`)
FLAG_BRIDGED = "bridged"
#: export flag of a frame beyond the first or last estimate of the track where the online tracker
#: coasted: the nearest estimate held (constant position, which beat constant velocity there;
#: benchmarks/README.md, "Coverage")
FLAG_HELD = "held"


def only_candidate(c: FrameCandidates, k: int) -> FrameCandidates:
    """The frame's candidate ``k`` alone (a set of one)."""
    s = slice(int(k), int(k) + 1)
    return FrameCandidates(c.frame, c.joints[s], c.L[s], c.residual[s], c.plausible[s], c.branch[s], c.reasons[s],
                           c.reproj_px[s], c.mode)


def merge_candidates(a: FrameCandidates, b: FrameCandidates) -> FrameCandidates:
    """The candidates of ``a`` then those of ``b`` (same frame), as one set; ``a``'s frame and mode."""
    if len(b) == 0:
        return a
    if len(a) == 0:
        return FrameCandidates(a.frame, b.joints, b.L, b.residual, b.plausible, b.branch, b.reasons, b.reproj_px,
                               a.mode)
    return FrameCandidates(a.frame, np.concatenate([a.joints, b.joints]), np.concatenate([a.L, b.L]),
                           np.concatenate([a.residual, b.residual]), np.concatenate([a.plausible, b.plausible]),
                           a.branch + b.branch, a.reasons + b.reasons, np.concatenate([a.reproj_px, b.reproj_px]),
                           a.mode)


def fill_holes(seq: Sequence[FrameCandidates], index: np.ndarray, fallback: Sequence[FrameCandidates],
               params: TrackingParams, L_ref: float, *, extra_unary: Sequence[np.ndarray] | None = None,
               extra_fallback: Sequence[np.ndarray] | None = None) -> np.ndarray:
    """The fallback candidate of each frame the choice left empty.

    seq : per frame the candidates the choice was made from; index : (T,) its choice (-1: none).
    fallback : per frame the wider candidates (only read where ``index`` is -1).
    L_ref : the body scale of the choice (NaN: no L term). extra_unary, extra_fallback : per
    frame (K,) unary costs added for ``seq`` and ``fallback`` (e.g. the N-depth costs), or None.

    Returns (T,) int index into ``fallback[t]`` where ``index[t]`` is -1 and ``fallback[t]`` is not
    empty (the :func:`viterbi.choose_offline` objective at ``L_ref`` with every chosen frame pinned
    to its choice), -1 elsewhere.
    """
    idx = np.asarray(index)
    T = len(seq)
    out = np.full(T, -1, dtype=int)
    holes = [t for t in range(T) if idx[t] < 0 and len(fallback[t]) > 0]
    if not holes:
        return out
    hole = set(holes)
    pinned, extra = [], []
    for t in range(T):
        if t in hole:
            pinned.append(fallback[t])
            extra.append(np.zeros(len(fallback[t])) if extra_fallback is None else extra_fallback[t])
        elif idx[t] >= 0:
            pinned.append(only_candidate(seq[t], idx[t]))
            extra.append(np.zeros(1) if extra_unary is None else np.asarray(extra_unary[t])[[int(idx[t])]])
        else:
            pinned.append(FrameCandidates.empty(seq[t].frame, seq[t].mode))
            extra.append(np.zeros(0))
    choice, _, _ = OfflinePath(pinned, params).choose(float(L_ref), extra_unary=extra)
    out[holes] = choice[holes]
    return out


def hold_track(track: np.ndarray, need: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Frames of ``need`` that ``track`` leaves empty, filled with its nearest earlier estimate
    (the nearest later one before its first estimate): constant position.

    track : (T, 7, 3) world metres, a frame with no finite joint = no estimate. need : (T,) bool.
    Returns (the filled track (T, 7, 3), held (T,) bool: the frames filled). Nothing is filled when
    the track has no estimate at all.
    """
    X = np.array(track, dtype=np.float64, copy=True)
    has = np.isfinite(X).any(axis=(1, 2))
    held = np.asarray(need, dtype=bool) & ~has
    est = np.flatnonzero(has)
    if est.size == 0:
        return X, np.zeros_like(held)
    t = np.flatnonzero(held)
    src = est[np.maximum(np.searchsorted(est, t) - 1, 0)]   # the last estimate before t, else the first
    X[t] = X[src]
    return X, held


def cover_track(track: np.ndarray, joints: np.ndarray, valid: np.ndarray, need: np.ndarray,
                params: TrackingParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frames of ``need`` that ``track`` leaves empty, filled: inside the chosen track's span, the
    RTS-smoothed chosen track across the gap whatever its length (``max_gap_frames`` lifted);
    beyond its first and last chosen frame, :func:`hold_track`.

    track : (T, 7, 3) world metres, the smoothed and refined track (NaN frames: no estimate).
    joints, valid : (T, 7, 3) the chosen joints and (T,) bool the frames with a choice.
    need : (T,) bool, the frames that want an estimate (e.g. the online track's).
    Returns (the filled track, bridged (T,) bool, held (T,) bool).
    """
    X = np.array(track, dtype=np.float64, copy=True)
    T = X.shape[0]
    empty = np.asarray(need, dtype=bool) & ~np.isfinite(X).any(axis=(1, 2))
    bridged = np.zeros(T, dtype=bool)
    if empty.any() and np.any(valid):
        across = smooth_track(joints, valid, replace(params, max_gap_frames=max(T, 1)))
        bridged = empty & np.isfinite(across).any(axis=(1, 2))
        X[bridged] = across[bridged]
    X, held = hold_track(X, need)
    return X, bridged, held


def coverage_need(cands: list[FrameCandidates], max_gap_frames: int) -> np.ndarray:
    """(T,) bool: the frames a track of these candidates should estimate, from the streaming
    candidates alone (no online setting): from the first frame with a candidate to the last one
    plus ``max_gap_frames`` (how long a tracker coasts after its last candidate)."""
    T = len(cands)
    need = np.zeros(T, dtype=bool)
    has = np.flatnonzero([len(c) > 0 for c in cands]) if T else np.zeros(0, dtype=int)
    if has.size:
        need[has[0]:min(T, has[-1] + int(max_gap_frames) + 1)] = True
    return need
