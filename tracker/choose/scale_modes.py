"""The sequence's body scale L (height / 180 cm, dimensionless) from the L of all its candidates.

The true branch closes the chain at the same L in every frame while wrong branches wander,
so the person's L is a peak of the candidates' L density (:func:`estimate_L_modes`); the
offline choice (:mod:`tracker.choose.viterbi`) tries those peaks, and
:func:`smallest_supported_L` picks the smallest well-supported one.
Pure: numpy only.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from tracker.choose.kalman import TrackingParams
from tracker.types import FrameCandidates


def estimate_L_modes(seq: Sequence[FrameCandidates], params: TrackingParams, n_modes: int = 4, *,
                     return_density: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Body scales most candidates of the sequence agree on, best first (empty if no L).

    The true branch closes the chain at the same L in every frame while wrong branches close
    it at an L that wanders with the pose, so the person's L is a peak of the distribution of
    the L of all candidates (a Gaussian kernel density of bandwidth ``L_std``; plausible
    candidates weigh 1, others 0.2). Wrong branches lingering near one L can make a peak too,
    so up to ``n_modes`` local maxima are returned (highest density first), dimensionless.
    With ``return_density`` also their densities (same order, weighted candidate counts).
    """
    Ls, ws = [], []
    for c in seq:
        if len(c):
            Ls.append(np.asarray(c.L, dtype=np.float64))
            ws.append(np.where(np.asarray(c.plausible, bool), 1.0, 0.2))
    empty = (np.zeros(0), np.zeros(0)) if return_density else np.zeros(0)
    if not Ls:
        return empty
    L, w = np.concatenate(Ls), np.concatenate(ws)
    ok = np.isfinite(L)
    if not ok.any():
        return empty
    L, w = L[ok], w[ok]
    h = params.L_std
    grid = np.arange(L.min() - 3 * h, L.max() + 3 * h, h / 10.0)
    dens = np.zeros(grid.size)
    for i in range(0, L.size, 4096):   # chunks keep the (grid, n) kernel matrix small
        dens += np.exp(-0.5 * ((grid[:, None] - L[None, i:i + 4096]) / h) ** 2) @ w[i:i + 4096]
    d = np.r_[-np.inf, dens, -np.inf]
    peaks = np.flatnonzero((d[1:-1] >= d[:-2]) & (d[1:-1] > d[2:]))
    peaks = peaks[np.argsort(-dens[peaks], kind="stable")][:n_modes]
    if return_density:
        return grid[peaks], dens[peaks]
    return grid[peaks]


def smallest_supported_L(seq: Sequence[FrameCandidates], params: TrackingParams, *, support: float = 0.3,
                         n_modes: int = 6) -> float:
    """The smallest body scale among the L modes whose density is at least ``support`` times the
    highest one (NaN if no candidate has an L).

    Why the smallest: the true branch closes near the person's L in every frame, while longer
    bones admit extra closures of wrong branches, which cluster at larger L (with noisy 2D
    detections such a cluster can be denser and smoother than the true one: on the shared
    real recording the densest mode, L = 0.935, is a wrong track, the true one is at 0.83).
    """
    modes, dens = estimate_L_modes(seq, params, n_modes, return_density=True)
    if modes.size == 0:
        return float("nan")
    keep = modes[dens >= support * dens.max()]
    return float(keep.min())
