"""Filtering and Rauch-Tung-Striebel smoothing of a chosen track.

A chosen track (T, 7, 3) world metres with a valid (T,) mask in, a forward Kalman filter over
it (:func:`filter_track`, no L in the state; state layout and noise of
:mod:`tracker.choose.kalman`) and its RTS-smoothed joints (T, 7, 3) out (:func:`smooth_track`;
with their per-joint 1-sigma (T, 7): :func:`smooth_track_std`).
Pure: numpy + filterpy, no IO, no rerun, no cv2.
"""

from __future__ import annotations

import numpy as np
from filterpy.kalman import KalmanFilter

from tracker.choose.kalman import _F_Q, N_J, N_P, TrackingParams, kf_update, make_filter, state_dim
from tracker.errors import InputError


# ============================================================================ filtering / RTS
def filter_track(joints: np.ndarray, valid: np.ndarray, params: TrackingParams
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Forward Kalman filter over a chosen track (no L in the state).

    joints : (T, 7, 3) world metres, NaN joints = not measured; valid : (T,) bool.
    Returns Xs (T, dim_x) posterior means, Ps (T, dim_x, dim_x), started (T,) bool (False before
    the first valid frame, where Xs/Ps are meaningless). Invalid frames are predict-only steps.
    """
    J = np.asarray(joints, dtype=np.float64)
    v = np.asarray(valid, dtype=bool)
    if J.ndim != 3 or J.shape[1:] != (N_J, 3) or v.shape != (J.shape[0],):
        raise InputError(f"joints must be (T, 7, 3) and valid (T,), got {J.shape} and {v.shape}")
    T = J.shape[0]
    dim_x = state_dim(with_L=False)
    Xs, Ps = np.zeros((T, dim_x)), np.zeros((T, dim_x, dim_x))
    started = np.zeros(T, dtype=bool)
    kf = None
    for t in range(T):
        z = J[t].reshape(N_P)
        has = v[t] and np.isfinite(z).any()
        if kf is None:
            if not has:
                continue
            kf = make_filter(params, J[t], with_L=False)
        else:
            kf.predict()
            if has:
                rows = np.flatnonzero(np.isfinite(z))
                kf_update(kf, z[rows], rows)
            else:
                kf.update(None)
        Xs[t], Ps[t], started[t] = kf.x.reshape(-1), kf.P, True
    return Xs, Ps, started


def smooth_track(joints: np.ndarray, valid: np.ndarray, params: TrackingParams) -> np.ndarray:
    """RTS-smoothed joints (T, 7, 3) of a chosen track.

    joints : (T, 7, 3) world metres (NaN joints not measured); valid : (T,) bool.
    Gaps are predict-only steps of the forward filter (filterpy ``rts_smoother`` then fills
    them smoothly); a gap longer than ``max_gap_frames`` splits the track into independent
    segments, and frames outside every segment (before the first / after the last valid
    frame, inside long gaps) are NaN, as are joints never measured in a segment.
    """
    return smooth_track_std(joints, valid, params)[0]


def smooth_track_std(joints: np.ndarray, valid: np.ndarray, params: TrackingParams
                     ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`smooth_track`'s joints (T, 7, 3) and their 1-sigma (T, 7): per frame and joint, metres,
    the square root of the mean of the joint's three position variances in the RTS-smoothed
    covariance (the noise model's own uncertainty, growing across gaps, not a measured error); NaN
    where the joint is NaN."""
    J = np.asarray(joints, dtype=np.float64)
    v = np.asarray(valid, dtype=bool)
    if J.ndim != 3 or J.shape[1:] != (N_J, 3) or v.shape != (J.shape[0],):
        raise InputError(f"joints must be (T, 7, 3) and valid (T,), got {J.shape} and {v.shape}")
    T = J.shape[0]
    out = np.full((T, N_J, 3), np.nan)
    sigma = np.full((T, N_J), np.nan)
    good = v & np.isfinite(J.reshape(T, -1)).any(axis=1)
    frames = np.flatnonzero(good)
    if frames.size == 0:
        return out, sigma
    # segments of valid frames separated by more than max_gap_frames missing frames
    cuts = np.flatnonzero(np.diff(frames) - 1 > params.max_gap_frames)
    starts = np.r_[frames[0], frames[cuts + 1]]
    ends = np.r_[frames[cuts], frames[-1]]
    F, Q = _F_Q(params, with_L=False)
    for a, b in zip(starts, ends):
        seg = slice(int(a), int(b) + 1)
        Xs, Ps, _ = filter_track(J[seg], good[seg], params)
        kf = KalmanFilter(dim_x=Xs.shape[1], dim_z=N_P)
        kf.F, kf.Q = F, Q
        xs, Pss, _, _ = kf.rts_smoother(Xs, Ps)
        pos = xs[:, :N_P].reshape(-1, N_J, 3)
        seen = np.isfinite(J[seg][good[seg]]).any(axis=0)  # (7, 3) measured somewhere in the segment
        out[seg] = np.where(seen[None], pos, np.nan)
        var = np.diagonal(Pss, axis1=1, axis2=2)[:, :N_P].reshape(-1, N_J, 3)   # (n, 7, 3) position variances
        sigma[seg] = np.where(seen.all(axis=1)[None], np.sqrt(var.mean(axis=2)), np.nan)
    return out, sigma


#: :func:`local_outliers`: the window (frames each side) of the local median, and the threshold in
#: robust sigmas of the track's own distances to it (first values tried, not tuned: benchmarks/README.md,
#: "Issue 26: the sequence fit's start")
OUTLIER_HALF_WINDOW = 7
OUTLIER_K = 5.0


def local_outliers(joints: np.ndarray, valid: np.ndarray, half_window: int = OUTLIER_HALF_WINDOW,
                   k: float = OUTLIER_K, min_count: int = 10) -> np.ndarray:
    """(T, 7) bool: the joints of a chosen track far from their local median.

    joints : (T, 7, 3) world metres, NaN = not estimated; valid : (T,) bool. A joint is an outlier
    where its distance to the median of the valid frames within ``half_window`` frames exceeds ``k``
    times ``1.4826 * median`` of those distances over the track (a joint with fewer than
    ``min_count`` distances has none). On a narrow rig a triangulated joint's depth error has heavy
    tails (metres on nearly parallel rays); a fit started there stays near them.
    """
    J = np.asarray(joints, dtype=np.float64)
    v = np.asarray(valid, dtype=bool)
    T = J.shape[0]
    d = np.linalg.norm(J - _local_median(J, v, half_window), axis=-1)   # (T, 7), NaN where either is missing
    out = np.zeros((T, N_J), dtype=bool)
    for j in range(N_J):
        ok = v & np.isfinite(d[:, j])
        if ok.sum() >= min_count:
            out[:, j] = ok & (d[:, j] > k * 1.4826 * np.median(d[ok, j]))
    return out


#: frames per block of :func:`_local_median` (its windows' copy: block x (2 h + 1) x 21 floats)
_MEDIAN_BLOCK = 4096


def _local_median(J: np.ndarray, valid: np.ndarray, half_window: int) -> np.ndarray:
    """(T, 7, 3) per frame and joint the per-coordinate median of that joint over the valid frames
    within ``half_window`` frames whose three coordinates are finite (NaN where there are none)."""
    T = J.shape[0]
    w = 2 * half_window + 1
    x = np.where((valid[:, None] & np.isfinite(J).all(axis=2))[..., None], J, np.nan)
    pad = np.full((half_window, N_J, 3), np.nan)
    x = np.concatenate([pad, x, pad])                                   # (T + 2 h, 7, 3)
    out = np.full((T, N_J, 3), np.nan)
    windows = np.lib.stride_tricks.sliding_window_view(x, w, axis=0)    # (T, 7, 3, w), a view
    for a in range(0, T, _MEDIAN_BLOCK):
        blk = windows[a:a + _MEDIAN_BLOCK]
        seen = np.isfinite(blk).any(axis=-1)                            # (n, 7, 3)
        out[a:a + _MEDIAN_BLOCK][seen] = np.nanmedian(blk[seen], axis=-1)
    return out
