"""The online tracker's warm-up: its parameters settled on the first frames, its only look-ahead.

The streaming pass buffers :data:`WARMUP_FRAMES` frames, :func:`warm_up` settles the noise, the
body scale and the eye-to-N correction on them and chooses their path; the online tracker then
locks on that choice. World metres.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from tracker.choose.body_model import ONLINE_L_WINDOW, narrowed, noise_matched_params, reach, scale_with_width
from tracker.choose.candidates import CandidateParams
from tracker.choose.kalman import TrackingParams
from tracker.choose.viterbi import OfflinePath, choose_offline, smallest_supported_L
from tracker.geometry.skeleton import Proportions
from tracker.measure.measurement import Measurement
from tracker.measure.neck import (
    LEARNED_OFFSET_STD_M,
    NECK_LEARN_MIN_SHIFT_M,
    NECK_OFFSET_STD_M,
    neck_costs,
    relocate_neck,
)

#: frames the streaming pass buffers before the online tracker locks (its only look-ahead)
WARMUP_FRAMES = 30


@dataclass(frozen=True, eq=False)
class OnlineSetup:
    """What the online tracker runs with after its warm-up (see :func:`warm_up`).

    tparams : noise-matched tracking parameters. cparams : the online candidates' parameters (the
    winning proportions; the L range narrowed only where the width was used, see :func:`warm_up`).
    L_ref : the warm-up's body scale. neck_correction_m : metres to add to the depth of each later
    frame's N (learned eye-to-N offset minus the configured one).
    neck_std_m : 1-sigma of the eye-to-N offset in the online N cost (NaN: no N cost, all-views).
    candidates, index : the warm-up frames' candidates (rebuilt with ``cparams``) and their choice.
    measurements : the warm-up measurements with N re-placed.
    """

    tparams: TrackingParams
    cparams: CandidateParams
    L_ref: float | None
    neck_correction_m: float
    neck_std_m: float
    candidates: list
    index: np.ndarray
    measurements: list


def warm_up(meas: list[Measurement], cands: list, cparams: CandidateParams, tparams: TrackingParams,
            camera, build, *, primary_mode: bool, width_m: float | None = None, arms: Proportions | None = None,
            more_unary=None) -> OnlineSetup:
    """Settle the online tracker's parameters on the first frames (no look-ahead beyond them).

    On the warm-up frames' measurements and streaming candidates (built with ``cparams`` over the
    whole L range): the noise-matched parameters (:func:`noise_matched_params`); the body scale
    (primary mode: ``body_model.scale_with_width`` with the configured proportions and the measured
    bones ``arms``, the shoulder width ``width_m`` metres and the inner joints' depth costs
    ``more_unary(cands) -> per frame (K,)``, as the offline pass takes them on the whole recording),
    which becomes the tracker's L prior; N re-placed by the learned offset; the candidates rebuilt
    (``build(cparams, L_prior, measurement)``) and chosen again (Viterbi). The L range is narrowed to
    ``body_model.ONLINE_L_WINDOW`` around the L where the width was used, else stays whole.
    """
    tp = noise_matched_params(tparams, meas, cparams)
    L_ref, corr = None, 0.0
    props, narrow = cparams.proportions, False
    if primary_mode:
        def cands_of(pr: Proportions) -> list:
            if pr == cparams.proportions:
                return cands
            cp_pr = replace(cparams, proportions=pr)
            return [build(cp_pr, cparams.typical_L(), m) for m in meas]

        pick, with_width = scale_with_width(meas, [(cparams.proportions, 0)], arms, cands_of, camera, tp, width_m,
                                            cparams, lambda cp, L: [build(cp, L, m) for m in meas], reach(cands),
                                            more_unary=more_unary)
        if pick is not None:
            L_ref, corr, props = pick.L, (pick.offset_correction_m or 0.0), pick.proportions
            narrow = with_width is not None
    if L_ref is None:
        # no N from the eyes: the offline pass's smallest well-supported L mode; all-views the cheapest path's
        L0 = smallest_supported_L(cands, tp) if primary_mode else OfflinePath(cands, tp).choose()[2]
        L_ref = float(L0) if np.isfinite(L0) else None
    # without the width the L range stays whole (30 frames' scale is often wrong: benchmarks/README.md)
    cp = cparams if props == cparams.proportions else replace(cparams, proportions=props)
    if narrow:
        cp = narrowed(cp, props, L_ref, ONLINE_L_WINDOW, within_solver=False)
    if abs(corr) >= NECK_LEARN_MIN_SHIFT_M:
        meas = relocate_neck(meas, camera, corr)
    else:
        corr = 0.0
    L_prior = L_ref if L_ref is not None else cparams.typical_L()
    new = [build(cp, L_prior, m) for m in meas]
    nstd = (LEARNED_OFFSET_STD_M if corr else NECK_OFFSET_STD_M) if primary_mode else float("nan")
    extra = neck_costs(new, meas, camera, nstd) if primary_mode else None
    if extra is not None and more_unary is not None:
        extra = [a + b for a, b in zip(extra, more_unary(new))]
    idx = choose_offline(new, tp, L_ref=L_ref, extra_unary=extra)
    return OnlineSetup(tp, cp, L_ref, float(corr), float(nstd), new, idx, meas)
