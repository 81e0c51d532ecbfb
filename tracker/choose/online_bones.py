"""This person's bone lengths, learned causally for the online tracker.

A narrow rig's triangulated joints are far off along their depth, and that error lengthens every
bone (the 3D median over the first 30 frames of the semi-real rigs: 10 to 50 % too long). Across the
primary view's rays the joints are placed to millimetres, so a bone's length projected across the
ray is precise, and never longer than the bone: its upper quantile is a lower bound that reaches the
length once the bone has been seen across the view. A bone that keeps pointing at the camera (the
demo's right upper arm: 0.58 of its length) is caught by the lower quartile of the 3D lengths, which
noise lengthens less than the median. :class:`BoneLengths` takes the larger of the two over the
frames seen so far. Pure: numpy; metres.
"""

from __future__ import annotations

import numpy as np

from tracker.geometry.skeleton import BONES

#: quantile of the lateral lengths taken as the bone's length (0.9: within about 10 % of the
#: reference on the semi-real rigs' first 30 frames, benchmarks/README.md "Online tracker")
LATERAL_QUANTILE = 90.0
#: quantile of the 3D lengths (the lower bound's companion, see the module docstring)
LENGTH_QUANTILE = 25.0
#: fewer lateral lengths than this: no estimate
MIN_SAMPLES = 10
#: past this many frames the quantiles are recomputed every REFRESH_FRAMES frames (for speed)
REFRESH_AFTER = 100
REFRESH_FRAMES = 10
_IA = np.array([b[0] for b in BONES])   # each bone's first and second joint
_IB = np.array([b[1] for b in BONES])


def lateral_lengths(joints: np.ndarray, center: np.ndarray) -> np.ndarray:
    """(6,) metres: each ``skeleton.BONES`` bone of joints (7, 3) world metres projected across the
    ray from ``center`` (3,) (the primary camera) through its midpoint; NaN where a joint is NaN."""
    x = np.asarray(joints, dtype=np.float64)
    a = x[_IA]
    b = x[_IB]
    d = a - b
    u = 0.5 * (a + b) - np.asarray(center, dtype=np.float64)
    u = u / np.maximum(np.linalg.norm(u, axis=-1, keepdims=True), 1e-9)
    return np.linalg.norm(d - np.sum(d * u, axis=-1, keepdims=True) * u, axis=-1)


def nan_percentile_columns(a: np.ndarray, q: float) -> np.ndarray:
    """(k,) the q-th percentile (0..100) of each column of ``a`` (n, k) over its finite values, NaN
    for a column without one: ``np.nanpercentile(a, q, axis=0)`` (its "linear" method, the same
    bits) with one sort for all columns instead of a Python call per column (0.5 ms instead of 4)."""
    s = np.sort(a, axis=0)                                   # NaN sorts last
    cnt = np.sum(np.isfinite(a), axis=0)
    v = (cnt - 1) * (q / 100.0)                              # numpy's virtual index
    lo = np.floor(v)
    t = v - lo
    top = np.maximum(cnt - 1, 0)
    lo = np.clip(lo, 0, top).astype(np.intp)
    hi = np.minimum(lo + 1, top)
    k = np.arange(a.shape[1])
    a_lo, a_hi = s[lo, k], s[hi, k]
    diff = a_hi - a_lo
    out = np.where(t >= 0.5, a_hi - diff * (1.0 - t), a_lo + diff * t)   # numpy's _lerp
    out[cnt == 0] = np.nan
    return out


class BoneLengths:
    """Running estimate of the six ``skeleton.BONES`` lengths from the frames seen so far.

    ``add(joints)`` takes one frame's joints (7, 3) world metres; ``lengths()`` is (6,) metres, per
    bone the larger of the :data:`LATERAL_QUANTILE` percentile of its lateral lengths and the
    :data:`LENGTH_QUANTILE` percentile of its 3D lengths (NaN with fewer than :data:`MIN_SAMPLES`). The buffer keeps the last ``max_frames`` frames (memory stays flat); past
    :data:`REFRESH_AFTER` frames the estimate is recomputed every :data:`REFRESH_FRAMES` frames.
    """

    def __init__(self, center: np.ndarray, max_frames: int = 3000, quantile: float = LATERAL_QUANTILE):
        self.center = np.asarray(center, dtype=np.float64)
        self.quantile = float(quantile)
        self._buf = np.full((max_frames, 2, len(BONES)), np.nan)   # lateral, 3D
        self._n = 0
        self._cache: np.ndarray | None = None
        self._cache_n = 0

    def add(self, joints: np.ndarray) -> None:
        x = np.asarray(joints, dtype=np.float64)
        ln = lateral_lengths(x, self.center)
        if np.isfinite(ln).any():
            self._buf[self._n % len(self._buf), 0] = ln
            self._buf[self._n % len(self._buf), 1] = np.linalg.norm(x[_IA] - x[_IB], axis=-1)
            self._n += 1

    def lengths(self) -> np.ndarray:
        n = self._n
        if self._cache is None or (n != self._cache_n and (n < REFRESH_AFTER or n - self._cache_n >= REFRESH_FRAMES)):
            buf = self._buf[:min(self._n, len(self._buf))]
            out = np.full(len(BONES), np.nan)
            ok = np.sum(np.isfinite(buf[:, 0]), axis=0) >= MIN_SAMPLES
            if ok.any():
                lat = nan_percentile_columns(buf[:, 0][:, ok], self.quantile)
                full = nan_percentile_columns(buf[:, 1][:, ok], LENGTH_QUANTILE)
                out[ok] = np.maximum(lat, full)
            self._cache, self._cache_n = out, n
        return self._cache
