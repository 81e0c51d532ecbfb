"""The proportion search's per-frame agreement costs in one numba loop (``proportions._agreement``).

The search scores about 1500 ratio pairs a calibration, each on 10 to 60 frames of up to 80 closing
L values against a grid of about 70 L: the numpy version spent its time in some 30 array calls
per score. This kernel does the same arithmetic, in the same order, element by element, so its
costs are bit for bit numpy's (tests/test_proportions.py); the logarithms stay in numpy (its log
and libm's may differ in the last bit). Pure: numba and numpy.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def nearest_costs(logs: np.ndarray, ok: np.ndarray, lg: np.ndarray, rel_std: float, cap: float) -> np.ndarray:
    """(F, G) ``min((d / rel_std)^2, cap)``, d the distance from each grid log L ``lg`` (G,) to the
    nearest of frame f's log closing L ``logs[f, ok[f]]`` (``logs``, ``ok`` (F, K)); ``cap`` for a
    frame with none.

    The nearest value is found as numpy's vectorised version finds it: the frames' sorted values
    are shifted into bands of their own (frame f at ``f * band``, ``band = 4 span + 1``, span the
    largest |value| or |lg|, each row padded with its last value) and each shifted grid value's
    left insertion point in its frame's shifted row gives the two neighbours compared."""
    F, K0 = logs.shape
    G = lg.size
    v = np.full((F, K0), np.inf)
    n_ok = np.zeros(F, np.int64)
    span = 0.0
    for f in range(F):
        k = 0
        for j in range(K0):
            if ok[f, j]:
                v[f, k] = logs[f, j]
                k += 1
        n_ok[f] = k
        v[f, :k] = np.sort(v[f, :k])
        for j in range(k):
            a = abs(v[f, j])
            if a > span:
                span = a
    for g in range(G):
        a = abs(lg[g])
        if a > span:
            span = a
    K = 1
    for f in range(F):
        if n_ok[f] > K:
            K = n_ok[f]
    band = 4.0 * span + 1.0
    per = np.empty((F, G))
    shifted = np.empty(K)
    for f in range(F):
        n = n_ok[f]
        if n == 0:
            for g in range(G):
                per[f, g] = cap
            continue
        last = v[f, n - 1]
        for j in range(n, K):
            v[f, j] = last
        off = band * f
        for j in range(K):
            shifted[j] = v[f, j] + off
        for g in range(G):
            q = lg[g] + off
            lo_i, hi_i = 0, K             # the first j with shifted[j] >= q (numpy's side="left")
            while lo_i < hi_i:
                mid = (lo_i + hi_i) // 2
                if shifted[mid] < q:
                    lo_i = mid + 1
                else:
                    hi_i = mid
            lo = max(lo_i - 1, 0)
            hi = min(lo_i, K - 1)
            d = min(abs(lg[g] - v[f, lo]), abs(v[f, hi] - lg[g]))
            x = d / rel_std
            per[f, g] = min(x * x, cap)
    return per
