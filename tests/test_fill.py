"""tracker.choose.fill: the fallback candidates of frames the choice left empty, and the held ends."""

from __future__ import annotations

import numpy as np
import pytest

from tracker.choose.fill import cover_track, fill_holes, hold_track, merge_candidates, only_candidate
from tracker.choose.kalman import TrackingParams
from tracker.choose.smoothing import smooth_track
from tracker.choose.viterbi import choose_offline
from tracker.types import FrameCandidates

T = 20


def _skeleton(t: int) -> np.ndarray:
    """(7, 3) a skeleton moving at 0.3 m/s along x at 30 fps."""
    base = np.array([[-0.3, 0, 1.0], [-0.3, 0, 1.3], [-0.2, 0, 1.5], [0.2, 0, 1.5], [0.3, 0, 1.3], [0.3, 0, 1.0],
                     [0.0, 0, 1.5]])
    return base + np.array([0.01 * t, 0.0, 0.0])


def _cands(t: int, offsets_m, L=0.97) -> FrameCandidates:
    """Candidates of frame t: the true skeleton shifted along y by each offset."""
    J = np.stack([_skeleton(t) + np.array([0.0, d, 0.0]) for d in offsets_m])
    K = len(offsets_m)
    return FrameCandidates(t, J, np.full(K, L), np.zeros(K), np.ones(K, bool), tuple(f"b{k}" for k in range(K)),
                           tuple(() for _ in range(K)), np.zeros(K), "chain4")


def test_only_and_merge_keep_every_field():
    a, b = _cands(0, [0.0, 0.2]), _cands(0, [0.5], L=1.1)
    one = only_candidate(a, 1)
    assert len(one) == 1 and one.branch == ("b1",)
    np.testing.assert_array_equal(one.joints[0], a.joints[1])
    m = merge_candidates(a, b)
    assert len(m) == 3 and m.branch == ("b0", "b1", "b0")
    np.testing.assert_array_equal(m.L, [0.97, 0.97, 1.1])
    np.testing.assert_array_equal(m.joints[2], b.joints[0])
    e = FrameCandidates.empty(0, "none")
    assert merge_candidates(e, b).mode == "none" and len(merge_candidates(e, b)) == 1
    assert merge_candidates(a, e) is a


def test_fill_holes_picks_the_fallback_that_continues_the_path_and_pins_the_rest():
    p = TrackingParams(fps=30.0)
    hole = range(8, 12)
    # the chosen frames: the true skeleton or, in odd frames, a decoy 40 cm off that the choice avoids
    seq = [FrameCandidates.empty(t, "chain4") if t in hole else _cands(t, [0.0, 0.4] if t % 2 else [0.0])
           for t in range(T)]
    idx = choose_offline(seq, p, L_ref=0.97)
    assert np.all(idx[list(hole)] == -1) and np.all(np.delete(idx, list(hole)) == 0)
    # the fallback: a far decoy listed first, the continuing skeleton second (and a different L)
    fallback = [_cands(t, [0.3, 0.0], L=1.05) if t in hole else _cands(t, [0.6]) for t in range(T)]
    fb = fill_holes(seq, idx, fallback, p, 0.97)
    assert fb.shape == (T,)
    np.testing.assert_array_equal(fb[list(hole)], 1)
    assert np.all(np.delete(fb, list(hole)) == -1)   # chosen frames keep their choice: no fallback


def test_fill_holes_without_holes_or_fallbacks_returns_minus_one():
    p = TrackingParams(fps=30.0)
    seq = [_cands(t, [0.0]) for t in range(5)]
    idx = np.zeros(5, dtype=int)
    assert np.all(fill_holes(seq, idx, seq, p, 0.97) == -1)
    idx[2] = -1
    empty = [FrameCandidates.empty(t, "none") for t in range(5)]
    assert np.all(fill_holes(seq, idx, empty, p, 0.97) == -1)


def test_hold_track_holds_the_nearest_estimate_where_needed():
    X = np.full((10, 7, 3), np.nan)
    for t in range(3, 7):
        X[t] = _skeleton(t)
    need = np.zeros(10, bool)
    need[[0, 7, 8]] = True
    need[4] = True                 # already estimated: untouched
    out, held = hold_track(X, need)
    np.testing.assert_array_equal(np.flatnonzero(held), [0, 7, 8])
    np.testing.assert_array_equal(out[7], X[6])
    np.testing.assert_array_equal(out[8], X[6])
    np.testing.assert_array_equal(out[0], X[3])   # before the first estimate: the first one
    np.testing.assert_array_equal(out[4], X[4])
    assert np.isnan(out[9]).all() and np.isnan(out[1]).all()
    assert np.isnan(X[7]).all()                    # the input is not modified
    out, held = hold_track(np.full((4, 7, 3), np.nan), np.ones(4, bool))
    assert not held.any() and np.isnan(out).all()


@pytest.mark.parametrize("L_ref", [0.97, float("nan")])
def test_fill_holes_accepts_a_missing_L_ref(L_ref):
    p = TrackingParams(fps=30.0)
    seq = [FrameCandidates.empty(t, "none") if t == 3 else _cands(t, [0.0]) for t in range(6)]
    idx = np.array([0, 0, 0, -1, 0, 0])
    fb = fill_holes(seq, idx, [_cands(t, [0.5, 0.0]) for t in range(6)], p, L_ref)
    np.testing.assert_array_equal(fb, [-1, -1, -1, 1, -1, -1])


def test_cover_track_bridges_a_long_gap_and_holds_beyond_the_ends():
    """A track moving at constant velocity with a 20-frame gap (longer than max_gap_frames = 5, so
    the smoother leaves it empty) and nothing after frame 34: the wanted frames inside the gap get
    the smoothed track across it (close to the truth: the motion is linear), those after the end
    the last estimate."""
    p = TrackingParams(fps=30.0, max_gap_frames=5)
    T = 40
    truth = np.stack([_skeleton(t) for t in range(T)])
    valid = np.ones(T, bool)
    valid[10:30] = False
    valid[35:] = False
    joints = np.where(valid[:, None, None], truth, np.nan)
    track = smooth_track(joints, valid, p)
    assert np.isnan(track[10:30]).all() and np.isnan(track[35:]).all()
    need = np.ones(T, bool)
    need[20] = False                                   # not wanted: stays empty
    out, bridged, held = cover_track(track, joints, valid, need, p)
    np.testing.assert_array_equal(np.flatnonzero(bridged), [t for t in range(10, 30) if t != 20])
    np.testing.assert_array_equal(np.flatnonzero(held), range(35, 40))
    assert np.isnan(out[20]).all()
    assert np.max(np.abs(out[bridged] - truth[bridged])) < 0.01
    np.testing.assert_array_equal(out[valid], track[valid])   # the estimated frames are not touched
    for t in range(35, 40):
        np.testing.assert_array_equal(out[t], track[34])
    # nothing chosen at all: nothing to bridge or hold
    out, bridged, held = cover_track(np.full((T, 7, 3), np.nan), np.full((T, 7, 3), np.nan), np.zeros(T, bool),
                                     need, p)
    assert not bridged.any() and not held.any() and np.isnan(out).all()
