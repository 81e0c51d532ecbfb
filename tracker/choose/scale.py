"""This person's proportions and body scale L from a whole sequence, and noise matched to it.

The proportion calibration (``tracker.choose.proportions``) proposes ratios; in primary mode
the defaults and the calibrated ratios compete at each of their L modes, scored by their
Viterbi path cost with the N-from-eyes depth cost (:func:`choose_scale`). The candidate noise is
raised to what the wrist depths carry (:func:`noise_matched_params`). World metres; L
dimensionless (height / 180 cm).
"""

from __future__ import annotations

import logging
from dataclasses import replace
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from tracker.choose.candidates import CandidateParams
from tracker.choose.kalman import TrackingParams
from tracker.choose.proportion_prior import ProportionPrior, log_ratios_of
from tracker.choose.scale_prior import ScalePrior
from tracker.choose.viterbi import OfflinePath, estimate_L_modes
from tracker.errors import TrackerError
from tracker.geometry.skeleton import Joint, Proportions
from tracker.measure.measurement import Measurement
from tracker.measure.neck import (
    LEARNED_OFFSET_STD_M,
    NECK_OFFSET_STD_M,
    learn_neck_offset,
    neck_depth_costs,
    neck_depth_deviation,
)

if TYPE_CHECKING:
    from tracker.choose.proportions import ProportionsReport

log = logging.getLogger(__name__)

#: primary mode with a measured shoulder width: the L modes scored lie within this relative distance
#: of the width's L (the detector's shoulder keypoints sit a few cm off the reference's: 28-35 cm
#: against 33.3 on the shared recording's 12 pairs)
WIDTH_L_GATE = 0.10


class ScaleChoice(NamedTuple):
    """:func:`choose_scale`'s pick: proportions (cm at L = 1), L (dimensionless), its path cost,
    the hypothesis's candidates over the whole L range, index (T,) the chosen candidate per
    frame into them, and offset_correction_m, the learned eye-to-N offset correction (metres;
    None: not learned)."""

    proportions: Proportions
    L: float
    cost: float
    candidates: list
    index: np.ndarray
    offset_correction_m: float | None


def _wrist_depth_stds(measurements: list[Measurement]) -> np.ndarray:
    """Every measured wrist's depth 1-sigma over the sequence, metres (finite, positive)."""
    return np.array([s for m in measurements for s in m.wrist_std_m if np.isfinite(s) and s > 0])


def closing_L_rel_std(measurements: list[Measurement], cparams: CandidateParams, floor: float = 0.01) -> float:
    """Relative 1-sigma of the L at which the true branch closes a frame's chain, from the wrist
    depth noise: each wrist's depth error (``wrist_std_m``) moves a chain end along its ray, which
    changes the closing L by about that error over the chain's length (``L * sum(m)``, with the
    middle of the height range). At least ``floor`` (the keypoints' own noise). Dimensionless."""
    sd = _wrist_depth_stds(measurements)
    if sd.size == 0:
        return floor
    chain = cparams.typical_L() * float(np.sum(cparams.proportions.chain_m()))
    return max(floor, float(np.median(sd)) * np.sqrt(2.0) / chain)


def noise_matched_params(tparams: TrackingParams, measurements: list[Measurement],
                         cparams: CandidateParams) -> TrackingParams:
    """``tparams`` with the candidate noise raised to what the wrist depths carry.

    A candidate's joints hang on the two wrists: a wrist depth error (``wrist_std_m``, large at a
    narrow baseline: about 4 cm at 12 cm and 2.5 m) moves the whole chain and its closing L. So
    the joint noise ``meas_std_m`` is at least the median wrist depth std (through ``chain_gain``)
    and ``L_std`` at least :func:`closing_L_rel_std` times the middle L. Unchanged on wide
    baselines, where the pixel noise dominates.
    """
    sd = _wrist_depth_stds(measurements)
    if sd.size == 0:
        return tparams
    w = float(np.median(sd))
    gain = max(tparams.chain_gain, w / max(tparams.meas_std_m / tparams.chain_gain, 1e-12))
    L_std = max(tparams.L_std, closing_L_rel_std(measurements, cparams) * cparams.typical_L())
    return replace(tparams, chain_gain=gain, L_std=L_std)


def calibrate_proportions(measurements: list[Measurement], cparams: CandidateParams, joints_mode: str,
                          prior: ProportionPrior | None = None, scale_prior: ScalePrior | None = None,
                          map_of=None) -> ProportionsReport | None:
    """This person's proportions from the sequence (``tracker.choose.proportions``), or None if too few frames.

    ``primary``: only the primary view's rays and the wrist depths inform it (the paper's premise);
    ``all-views``: bone lengths between joints triangulated from several views.
    prior : the keypoint skeleton's prior: the estimate is its MAP, and the report says whether the
    data identified it (``identified``, ``reason``; the prior's median is kept when not).
    scale_prior : all-views: L is the MAP of the measured chain total and this prior on L
    (``tracker.choose.scale_prior``; the report's ``L_data`` keeps the measured one).
    map_of : primary: ``map_of(fn)``, a context giving a (parallel) map of ``fn`` for the ratio search's
    solves (``proportions.estimate_proportions_from_chains``).
    """
    from tracker.choose import proportions as prop_mod
    from tracker.geometry import chain_solver

    try:
        if joints_mode == "all-views":
            pts = np.stack([m.fixed for m in measurements]).copy()
            pts[:, Joint.R_WRIST] = [m.wrists[0] for m in measurements]
            pts[:, Joint.L_WRIST] = [m.wrists[1] for m in measurements]
            both = np.all(np.isfinite(pts[:, [Joint.R_SHOULDER, Joint.L_SHOULDER]]), axis=(1, 2))
            pts[both, Joint.NECK] = 0.5 * (pts[both, Joint.R_SHOULDER] + pts[both, Joint.L_SHOULDER])
            return prop_mod.estimate_proportions_from_points(pts, reference=cparams.proportions, prior=prior,
                                                             scale_prior=scale_prior)
        inner = [Joint.R_ELBOW, Joint.R_SHOULDER, Joint.L_SHOULDER, Joint.L_ELBOW]
        chain4 = [m for m in measurements if m.mode == "chain4"]
        inputs = [(m.wrists[0], m.wrists[1], m.ray_o[inner], m.ray_d[inner]) for m in chain4]
        return prop_mod.estimate_proportions_from_chains(chain_solver.solve_chain, inputs, cparams.proportions,
                                                         cparams.height, L_rel_std=closing_L_rel_std(chain4, cparams),
                                                         prior=prior, map_of=map_of)
    except TrackerError as exc:
        log.warning("proportions not calibrated: %s", exc)
        return None


def choose_scale(meas: list[Measurement], hypotheses: list, candidates_with, camera, tparams: TrackingParams,
                 *, n_modes: int = 4, min_neck_frames: float = 0.3, offset_std_m: float = NECK_OFFSET_STD_M,
                 learn_offset: bool = True, prior: ProportionPrior | None = None,
                 width_m: float | None = None, width_gate: float = WIDTH_L_GATE, more_unary=None,
                 map_fn=None) -> ScaleChoice | None:
    """Primary mode: the proportions and body scale L whose best path explains the sequence best.

    hypotheses : (Proportions, number of ratios fitted to this sequence) pairs, e.g. the defaults (0)
    and the calibrated ones (2); a fitted one pays the BIC penalty ``k ln(n)``, n the scalar
    measurements (2 per seen inner joint, 3 per wrist, 1 per N). candidates_with :
    ``candidates_with(proportions)`` -> per frame ``FrameCandidates`` over the whole L range. Each
    (proportions, L mode) pair, up to ``n_modes`` modes each, is scored by its Viterbi path cost
    (``viterbi.OfflinePath.choose``) with each candidate's N depth against the N measured from the
    eyes as an extra unary cost (``neck.neck_depth_costs``, offset 1-sigma ``offset_std_m``), plus
    ``more_unary(candidates)`` if given. learn_offset : each pair learns its own eye-to-N offset from
    its first path (:func:`learn_neck_offset`) and is scored again with its chain4 frames' N costs
    centred on it (1-sigma ``LEARNED_OFFSET_STD_M``). prior : a ``ProportionPrior`` whose cost each
    hypothesis also pays. width_m : the measured shoulder width (metres) or None: each hypothesis
    then scores only the L modes within ``width_gate`` (relative) of the width's L
    (``width_m / shoulder_width``), and that L. map_fn : ``map_fn(fn, hypotheses)``, perhaps parallel.

    Returns the cheapest as a :class:`ScaleChoice` (its learned offset correction included), or None
    when fewer than ``min_neck_frames`` of the frames have a measured N.
    """
    has_neck = np.mean([np.all(np.isfinite(m.neck)) for m in meas]) if meas else 0.0
    if has_neck < min_neck_frames:
        return None
    n_obs = sum(2 * int(np.sum(np.all(np.isfinite(m.ray_d[[1, 2, 3, 4]]), axis=1)))
                + 3 * int(np.sum(np.all(np.isfinite(m.wrists), axis=1))) + int(np.all(np.isfinite(m.neck)))
                for m in meas)
    def scored(hyp: tuple) -> tuple:
        """(wide candidates, [(L0, path cost, idx, offset correction) per scored L mode]) of one hypothesis."""
        props, k_fit = hyp
        out = []
        wide = candidates_with(props)
        dev = [neck_depth_deviation(c, m, camera) for c, m in zip(wide, meas)]
        nstd = [m.neck_std_m for m in meas]
        extra = neck_depth_costs(dev, nstd, offset_std_m)
        if more_unary is not None:
            extra = [a + b for a, b in zip(extra, more_unary(wide))]
        path = OfflinePath(wide, tparams)   # the modes' choices share the motion terms
        modes = estimate_L_modes(wide, tparams, n_modes)
        if width_m is not None:
            L_w = 100.0 * float(width_m) / props.shoulder_width_cm
            modes = np.r_[[L_w], [L0 for L0 in modes if abs(L0 / L_w - 1.0) <= width_gate]]
        for L0 in modes:
            idx, cost, corr = _mode_path(path, float(L0), extra, wide, dev, nstd, meas, camera, learn_offset)
            cost += k_fit * np.log(max(n_obs, 1))
            if prior is not None:
                cost += float(prior.cost(log_ratios_of(props)))
            log.debug("scale hypothesis %s L %.4f: offset correction %s m, path cost %.1f", props, L0, corr, cost)
            out.append((float(L0), float(cost), idx, corr))
        return wide, out

    best = None
    runs = map_fn(scored, hypotheses) if map_fn is not None else [scored(h) for h in hypotheses]
    for (props, _), (wide, modes_scored) in zip(hypotheses, runs):
        for L0, cost, idx, corr in modes_scored:
            if best is None or cost < best[2]:
                best = ScaleChoice(props, L0, cost, wide, idx, corr)
    return best


def _mode_path(path: OfflinePath, L0: float, extra: list, wide: list, dev: list, nstd: list, meas: list[Measurement],
               camera, learn_offset: bool) -> tuple[np.ndarray, float, float | None]:
    """One L mode's cheapest path of :func:`choose_scale`: (T,) index, its cost, and the eye-to-N
    offset correction (metres) it learned (None: ``learn_offset`` off). With ``learn_offset`` the
    path is chosen again with its chain4 frames' N costs centred on the learned offset (1-sigma
    ``LEARNED_OFFSET_STD_M``; N-built frames, the occluded modes, are not scored)."""
    idx, cost, _ = path.choose(L0, extra_unary=extra)
    if not learn_offset:
        return idx, cost, None   # the caller may learn it from the chosen path
    learned = learn_neck_offset(wide, idx, meas, camera)
    if learned is None:
        return idx, cost, 0.0
    corr = learned[0]
    dev_c = [d - corr if m.mode == "chain4" else np.full(len(d), np.nan) for d, m in zip(dev, meas)]
    idx, cost, _ = path.choose(L0, extra_unary=neck_depth_costs(dev_c, nstd, LEARNED_OFFSET_STD_M))
    return idx, cost, corr
