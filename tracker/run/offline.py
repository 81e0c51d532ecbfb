"""The offline pass over a whole recording, after the streaming pass: data in, an ``OfflineTrack`` out.

Proportion calibration (this person's bone proportions and L, ``tracker.choose.body_model``),
candidates recomputed with them, the global (Viterbi) choice with its margins, RTS smoothing and
the per-frame least-squares refinement (``tracker.choose.refine``). World metres throughout.

Coverage: the offline track never has fewer estimated frames than the online
one. A frame the rebuilt (narrowed) candidates leave empty keeps the smoothed track across the
gap (flag ``bridged``); where that does not reach (a gap longer than ``max_gap_frames``, the
ends), it takes the wide window's candidate that continues the chosen path best
(``fallback-wide``, ``tracker.choose.fill``). Where the online tracker has an estimate and the
offline track still has none, the chosen track is smoothed across the gap whatever its length
(``bridged``), and beyond its first and last choice the nearest estimate is held (``held``).
Every frame with a streaming candidate has an offline choice or a fallback one, and the online
tracker coasts only after a choice, so these cover every frame the online track estimates.
Frames estimated without them keep their result exactly.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import numpy as np

from tracker.choose.body_model import BodyModel, all_views_body, narrowed, primary_body, reach
from tracker.choose.candidates import CandidateParams
from tracker.choose.fill import (FLAG_BRIDGED, FLAG_FALLBACK_WIDE, FLAG_HELD, cover_track, coverage_need, fill_holes,
                                 merge_candidates)
from tracker.choose.hand_segment import calibrate_hand_cm, keypoint_wrist_points, split_forearm
from tracker.choose.held_out_gate import judge_stage
from tracker.choose.kalman import TrackingParams
from tracker.choose.proportion_prior import ProportionPrior
from tracker.choose.proportions import ProportionsReport, identifiability_line
from tracker.choose.refine import REFINE_PRIOR_GAIN, refine_track
from tracker.choose.body_model import calibrate_proportions, noise_matched_params
from tracker.choose.scale_prior import ScalePrior
from tracker.choose.sequence_fit import depth_scale, fit_sequence, pixel_scale
from tracker.choose.smoothing import local_outliers, smooth_track, smooth_track_std
from tracker.choose.viterbi import OfflinePath, RunnerUps, chosen_joints, runner_ups
from tracker.geometry.skeleton import Proportions
from tracker.io.config import RecordingConfig
from tracker.measure.measurement import WRISTS_FUSED, Measurement
from tracker.measure.neck import NECK_OFFSET_STD_M, neck_costs
from tracker.run.fit_setup import (FIT_DEPTH_SCALE, FIT_DOF, FIT_PASSES, FIT_SIGMA_FLOOR, fit_settings,
                                    fit_views, frame_depths, narrow_all_views)
from tracker.run.fork_map import Forked, fork_each, fork_map, forked_map
from tracker.run.params import RunParams
from tracker.run.scale_evidence import depth_cost_fn, scale_evidence
from tracker.run.summary import GATED_TRACK
from tracker.run.verdict import INNER, Triangulated, held_out_depths, triangulated
from tracker.types import FrameCandidates

log = logging.getLogger(__name__)

#: primary mode: the per-frame refinement's N depth term, 1-sigma of the N offset (metres) beside the
#: stereo one; None: no N term
REFINE_NECK_STD_M: float | None = 0.04


@dataclass(frozen=True, eq=False)
class OfflineTrack:
    """What the offline pass chose. Joints (T, 7, 3) world metres, NaN = no estimate.

    index : (T,) chosen candidate per frame (-1: none) into ``candidates`` (recomputed with
    ``proportions``). joints : the chosen joints; smoothed : after RTS smoothing and refinement.
    L : median L of the choice (None: no frame chose a candidate with an L). margin : (T,)
    :func:`viterbi.runner_ups`' margin. neck_offset_m : the eye-to-N offset the pass used.
    runner_ups : each frame's runner-up, a candidate more than ``review.uncertain_distance_m``
    from the choice (:func:`viterbi.runner_ups`; None when not computed). source : per frame how
    a frame without its own choice got its estimate: ``"fallback-wide"``, ``"bridged"``,
    ``"held"`` (``tracker.choose.fill``'s flags), ``""`` for the others (empty: not computed).
    calibration : :func:`calibration_summary` of the proportion calibration (None: not calibrated).
    sigma_m : (T, 7) the RTS smoother's per-joint 1-sigma, metres, under the filter's noise model
    (:func:`choose.smoothing.smooth_track_std`): the model's stated uncertainty of the smoothed track
    the refinement starts from, not a measured error (the refinement does not update it). NaN where
    ``smoothed`` has no estimate of the joint, and on the frames whose estimate did not come from that
    smoothing: ``fallback-wide`` frames and the gaps they bridge, and the frames ``bridged`` or
    ``held`` by the coverage step (``choose.fill.cover_track``); a frame the main smoothing bridges
    keeps its (larger) sigma. None: not computed. refinement_gate : primary mode's held-out gate on the
    refinement (:func:`_gated`, ``GateDecision.as_dict`` with the held-out view's name; ``refused``:
    ``smoothed`` is the RTS-smoothed track, not refined); None: not judged.
    """

    index: np.ndarray
    joints: np.ndarray
    smoothed: np.ndarray
    candidates: list[FrameCandidates]
    proportions: Proportions
    L: float | None
    margin: np.ndarray
    neck_offset_m: float
    runner_ups: RunnerUps | None = None
    source: tuple[str, ...] = ()
    calibration: dict | None = None
    sigma_m: np.ndarray | None = None
    refinement_gate: dict | None = None


@dataclass(frozen=True, eq=False)
class _Decided:
    """The offline pass's body model and the candidates it chose among (see :func:`_decide`).

    wide_cp : the candidate parameters of ``cands`` before the L window was narrowed around
    ``body.L`` (None: the candidates were not rebuilt). report : the proportion calibration's
    report (None: not calibrated). depth_cost : primary mode's inner-joint depth cost
    ``cands -> per frame (K,)`` or None.
    """

    body: BodyModel
    wide_cp: CandidateParams | None
    cands: list[FrameCandidates]
    report: ProportionsReport | None
    depth_cost: object


def run_offline(meas: list[Measurement], cands: list[FrameCandidates], L_stream: float, params: RunParams,
                tri: Triangulated | None = None) -> OfflineTrack:
    """Calibrate proportions, recompute candidates, choose globally, smooth, refine.

    meas, cands : the streaming pass's per-frame measurements and candidates; L_stream : its L.
    Primary mode: the scale comes from ``choose_scale`` (with N measured from the eyes) with
    the configured eye-to-N offset; all-views: from the proportions calibrated on the
    triangulated joints. With ``skeleton.known_bones`` nothing is calibrated and L_ref = 1 (the
    solver's window is set by ``params.cparams``).
    L_stream is the streaming pass's body scale before any online choice (the warm-up's), so that
    no online-only setting reaches this pass. Every frame a tracker of ``cands`` would estimate
    (``choose.fill.coverage_need``) gets an estimate: bridged or held where nothing else reaches.
    tri : the run's :func:`run.verdict.triangulated` of the keypoints of ``params.views`` along the primary
    view, for primary mode's gate on the last stage (None: made from ``meas`` where the gate needs it).
    """
    cfg = params.cfg
    primary, primary_mode = params.primary, params.primary_mode
    tparams = noise_matched_params(params.tparams, meas, params.cparams)
    forks = params.forks
    d = _decide(meas, cands, L_stream, params, tparams)
    body, stream_cands, cands = d.body, cands, d.cands
    props, L_ref = body.proportions, body.L

    def unary_of(seq: list[FrameCandidates]) -> list[np.ndarray] | None:
        """Primary mode's per-candidate extras: the N depth cost, and the joint depths' (``d.depth_cost``)."""
        if not primary_mode:
            return None
        out = neck_costs(seq, meas, primary, NECK_OFFSET_STD_M)
        return out if d.depth_cost is None else [a + b for a, b in zip(out, d.depth_cost(seq))]

    extra = unary_of(cands)
    path = OfflinePath(cands, tparams)   # the choice and its min-marginals share the motion terms
    idx, _, ref = path.choose(L_ref, extra_unary=extra)
    joints, valid = chosen_joints(cands, idx)

    # where another pose came close to winning, for review (the model's certainty, not correctness:
    # no frame is flagged on it; benchmarks/README.md, round 4). ref NaN: no candidate fixes L, no L term
    def review_of(cands=cands, idx=idx) -> tuple:
        mm = path.min_marginals(ref, extra_unary=extra)
        return (runner_ups(cands, idx, mm).margin,                  # the runner-ups' margins
                runner_ups(cands, idx, mm, distinct_m=cfg.review.uncertain_distance_m))

    # a child computes them while this one smooths and refines (a failure here: the object's end stops it)
    review = Forked(review_of, enabled=forks)
    smoothed, sigma = smooth_track_std(joints, valid, tparams)
    L = _track_L(cands, idx, body, cfg, primary_mode, params.cparams.solver_L_range())
    L_fit = L if L is not None else L_stream
    use_fit = _sequence_fit_applies(params, smoothed)

    def refine(j: np.ndarray, prior: np.ndarray, ok: np.ndarray) -> np.ndarray:
        if not use_fit:
            return _refine(j, prior, ok, meas, params, L_fit, props,
                           map_fn=lambda fn, items: fork_map(fn, items, min_items=2, enabled=forks))
        return _fit(j, prior, ok, meas, params, L_fit, props, body.bone_rel_spread, tparams)

    refined, refine, gate = _gated(refine(joints, smoothed, valid), smoothed, valid, meas, params, refine,
                                   tri, "sequence fit" if use_fit else "refinement")
    own = np.isfinite(refined).any(axis=(1, 2))   # the frames this smoothing estimates (later steps fill others)
    source = [""] * len(cands)
    if d.wide_cp is not None:
        # the candidates were rebuilt: the frames they left empty, where the smoothed track does not
        # reach, take the best candidate of the wide window (calibrated proportions, and the
        # streaming candidates); the other frames keep their result
        def fallback_of(t: int) -> FrameCandidates:
            return merge_candidates(params.candidates(d.wide_cp, L_ref or L_stream, meas[t]), stream_cands[t])

        cands, idx, joints, refined = _fallback_wide(cands, idx, refined, fallback_of, extra, unary_of, tparams,
                                                     ref, refine, source)
    refined = _covered(refined, joints, idx, coverage_need(stream_cands, tparams.max_gap_frames), tparams, source)
    sigma = np.where(own[:, None] & np.isfinite(refined).all(axis=2), sigma, np.nan)
    margin, doubt = review.result()
    calibration = calibration_summary(d.report)
    if body.notes:
        calibration = {**(calibration or {}), "scale": "; ".join(body.notes)}
    return OfflineTrack(idx, joints, refined, cands, props, L, margin, float(cfg.measurements.eye_neck_offset_m),
                        doubt, tuple(source), calibration, sigma, gate)


def _decide(meas: list[Measurement], stream_cands: list[FrameCandidates], L_stream: float, params: RunParams,
            tparams: TrackingParams) -> _Decided:
    """The offline pass's body model (``choose.body_model``) and the candidates rebuilt with it.

    The proportion calibration and primary mode's scale evidence (``run.scale_evidence``, measured in
    a forked child meanwhile: it does not depend on the calibration) decide the body; the candidates
    are then rebuilt with its proportions in the L window narrowed around its L (the streaming ones
    where the settings are theirs). With ``skeleton.known_bones`` or without calibration they stay.
    """
    cfg, forks = params.cfg, params.forks
    primary, primary_mode, cparams = params.primary, params.primary_mode, params.cparams
    # known bones: the proportions are the person's, L = 1 (the solver's window, set by the pipeline)
    calibrate = cfg.skeleton.calibrate and not cfg.skeleton.known_bones
    prior = proportion_prior(cfg)
    hand_cm_of = _hand_length(meas, params) if calibrate else None       # the hand segment
    if hand_cm_of is not None:
        cparams = replace(cparams, hand_cm=hand_cm_of(L_stream))
    evidence_of = Forked(lambda props=cparams.proportions: scale_evidence(meas, params, props),
                         enabled=forks and primary_mode and bool(meas))
    try:
        report = (calibrate_proportions(meas, cparams, cfg.measurements.joints, prior, body_scale_prior(cfg),
                                        map_of=lambda fn: forked_map(fn, enabled=forks))
                  if calibrate else None)
    except BaseException:
        evidence_of.cancel()
        raise
    fused = any(WRISTS_FUSED in m.sources for m in meas)
    if report is not None and hand_cm_of is not None and not fused:   # the hands ended the calibrated chains
        report = replace(report, proportions=split_forearm(report.proportions, cparams.hand_cm))

    def candidates_with(cp: CandidateParams, L_prior: float) -> list[FrameCandidates]:
        if cp == params.cparams and len(stream_cands) == len(meas):
            # the streaming pass built these with the same settings: they are the same, except where
            # no closed chain fixes L (neck-only), the one mode whose candidates depend on L_prior
            return [params.candidates(cp, L_prior, m) if m.mode == "neck-only" else c
                    for m, c in zip(meas, stream_cands)]
        # per frame and pure: half of the frames in a forked child, beside this process (run.fork_map)
        return fork_map(lambda m: params.candidates(cp, L_prior, m), meas, enabled=forks)

    evidence = evidence_of.result()
    depth_cost = depth_cost_fn(evidence.inner, primary)   # cands -> the joint depth costs, or None
    body = BodyModel(cparams.proportions, 1.0 if cfg.skeleton.known_bones else None, notes=evidence.notes)
    with_width = None   # primary mode with the shoulder width: (candidate params, candidates) already built
    if calibrate and primary_mode:
        body, with_width = primary_body(meas, cparams.proportions, report, evidence.arms, evidence.width_m, cparams,
                                        primary, tparams, candidates_with, L_stream, reach(stream_cands),
                                        notes=evidence.notes, learn_offset=False, prior=prior, more_unary=depth_cost,
                                        map_fn=lambda fn, items: fork_each(fn, items, enabled=forks))
    elif calibrate and report is not None:
        body = all_views_body(report, body_scale_prior(cfg))   # (no scale evidence in all-views)
    if not (calibrate and (report is not None or primary_mode)):
        return _Decided(body, None, stream_cands, report, depth_cost)
    cparams = replace(cparams, proportions=body.proportions)
    if hand_cm_of is not None and body.L is not None:
        cparams = replace(cparams, hand_cm=hand_cm_of(body.L))
    wide_cp = cparams
    if body.L is not None:
        cparams = narrowed(cparams, body.proportions, body.L)
    reuse = with_width is not None and with_width[0] == cparams
    cands = with_width[1] if reuse else candidates_with(cparams, body.L or L_stream)
    return _Decided(body, wide_cp, cands, report, depth_cost)


def _track_L(cands: list[FrameCandidates], idx: np.ndarray, body: BodyModel, cfg: RecordingConfig,
             primary_mode: bool, window: tuple[float, float]) -> float | None:
    """The offline track's body scale: the median L of the chosen candidates (None: no frame chose
    one with an L); all-views: the MAP within the scale prior (the triangulated joints' depth errors
    inflate every bone on a narrow rig, ``choose.scale_prior``), or 1 with the person's bones given.
    Always within ``window``, the solver's L window (the configured height range with the keypoints'
    margin)."""
    Ls = np.array([c.L[i] if i >= 0 else np.nan for c, i in zip(cands, idx)])
    L = float(np.nanmedian(Ls)) if np.any(np.isfinite(Ls)) else None
    scale_prior = body_scale_prior(cfg)
    if L is not None and body.L_log_std is not None and scale_prior is not None:
        L = scale_prior.map_L(L, body.L_log_std)
    if cfg.skeleton.known_bones and not primary_mode and L is not None:
        L = 1.0
    return None if L is None else min(max(L, window[0]), window[1])


def _covered(refined: np.ndarray, joints: np.ndarray, idx: np.ndarray, need: np.ndarray,
             tparams: TrackingParams, source: list[str]) -> np.ndarray:
    """``refined`` (T, 7, 3) with the frames it estimates without a choice marked ``bridged`` in
    ``source``, and the frames of ``need`` (T,) it leaves empty bridged or held
    (``choose.fill.cover_track``). World metres."""
    for t in np.flatnonzero(np.isfinite(refined).any(axis=(1, 2)) & (idx < 0)):
        source[t] = source[t] or FLAG_BRIDGED
    refined, bridged, held = cover_track(refined, joints, idx >= 0, need, tparams)
    for t in np.flatnonzero(bridged):
        source[t] = FLAG_BRIDGED
    for t in np.flatnonzero(held):
        source[t] = FLAG_HELD
    return refined


def proportion_prior(cfg: RecordingConfig) -> ProportionPrior | None:
    """The ``[skeleton]`` prior on the keypoint skeleton's ratios, or None (``skeleton.prior = false``)."""
    sk = cfg.skeleton
    if not sk.prior:
        return None
    return ProportionPrior(sk.prior_forearm_ratio, sk.prior_upper_arm_ratio, sk.prior_bone_rel_std, sk.prior_max_sigma)


def body_scale_prior(cfg: RecordingConfig) -> ScalePrior | None:
    """The ``[skeleton]`` prior on the body scale L (all-views calibration), or None (``skeleton.prior = false``)."""
    sk = cfg.skeleton
    if not sk.prior:
        return None
    return ScalePrior(sk.prior_scale_median, sk.prior_scale_log_std)


def calibration_summary(report: ProportionsReport | None) -> dict | None:
    """The summary's ``calibration`` entry of a proportions report: method, frames, whether the data
    identified the proportions and why not (None: nothing was calibrated)."""
    if report is None:
        return None
    out = {"method": report.method, "n_frames": int(report.n_frames), "identified": bool(report.identified),
           "reason": report.reason, "line": identifiability_line(report)}
    if report.prior_sigma is not None:
        out["prior_sigma"] = round(float(report.prior_sigma), 2)
    return out


def _fallback_wide(cands: list[FrameCandidates], idx: np.ndarray, refined: np.ndarray, fallback_of, extra, extra_of,
                   tparams: TrackingParams, L_ref: float, refine, source: list[str]):
    """Frames without a choice that the smoothed and refined track ``refined`` (T, 7, 3) leaves empty,
    filled from their wide candidates ``fallback_of(t)``: the one that continues the chosen path best
    (:func:`choose.fill.fill_holes`, every chosen frame pinned; ``extra`` the choice's unary extras
    per frame or None, ``extra_of`` those of a candidate list, ``L_ref`` the choice's body scale).
    Those frames' joints are smoothed with the chosen track and refined (``refine(joints, prior,
    valid)``); every other frame keeps its result. Returns (candidates, index, chosen joints,
    refined track) with the fallback frames' candidates in place; marks them ``fallback-wide`` in
    ``source``."""
    empty = (idx < 0) & ~np.isfinite(refined).any(axis=(1, 2))
    if not empty.any():
        return cands, idx, chosen_joints(cands, idx)[0], refined
    fallback = [fallback_of(t) if empty[t] else FrameCandidates.empty(c.frame, c.mode) for t, c in enumerate(cands)]
    fb = fill_holes(cands, idx, fallback, tparams, L_ref, extra_unary=extra, extra_fallback=extra_of(fallback))
    new = fb >= 0
    cands, idx = list(cands), idx.copy()
    for t in np.flatnonzero(new):
        cands[t], idx[t] = fallback[t], int(fb[t])
        source[t] = FLAG_FALLBACK_WIDE
    joints, valid = chosen_joints(cands, idx)
    if not new.any():
        return cands, idx, joints, refined
    with_new = refine(joints, smooth_track(joints, valid, tparams), new)
    take = empty & np.isfinite(with_new).any(axis=(1, 2))     # the new frames, and the gaps they bridge
    refined = refined.copy()
    refined[take] = with_new[take]
    log.info("offline: %d frames without a candidate in the narrowed L window take one of the wide window",
             int(new.sum()))
    return cands, idx, joints, refined


def _gated(refined: np.ndarray, smoothed: np.ndarray, valid: np.ndarray, meas: list[Measurement],
           params: RunParams, refine, tri: Triangulated | None, stage: str):
    """Primary mode's gate on its last stage (``choose.held_out_gate``), the ``stage`` ("refinement" or
    "sequence fit") of the smoothed track ``smoothed`` into ``refined`` (T, 7, 3) world metres on the frames
    ``valid`` (T,): refused when the held-out stereo view's elbows and shoulders, triangulated with the
    other views (``tri``, ``run.verdict.held_out_depths``), sit measurably farther from its depths along
    the primary view. Refused: the smoothed track stands and ``refine`` (the later fallback frames'
    refinement) becomes the smoothing alone. Returns (track, refine, the decision's dict or None: not judged)."""
    cfg = params.cfg
    if not params.primary_mode or cfg.cameras.stereo not in params.views or not valid.any():
        return refined, refine, None
    if tri is None:
        tri = triangulated([params.cameras[v] for v in params.views], np.stack([m.uv_px for m in meas]),
                           params.views.index(cfg.cameras.primary))
    z_held, sig = held_out_depths(tri)
    J = list(INNER)
    depth = (lambda track: tri.cams[tri.view].depth(track[:, J]))
    decision = judge_stage(depth(smoothed), depth(refined), z_held, sig, frames=valid)
    out = {**decision.as_dict(), "stage": stage, "view": cfg.cameras.stereo}
    if not decision.refused:
        return refined, refine, out
    log.warning("offline: the %s is refused: the held-out view %s's elbows and shoulders sit farther from "
                "the %s track's depth than from the smoothed one's (paired t %.1f over %d frames); the smoothed "
                "track stands", stage, cfg.cameras.stereo, GATED_TRACK[stage], decision.t, decision.frames)
    return np.array(smoothed, copy=True), (lambda j, prior, ok: np.array(prior, copy=True)), out


def _refine(joints: np.ndarray, prior: np.ndarray, valid: np.ndarray, meas: list[Measurement], params: RunParams,
            L: float, props: Proportions, map_fn=None) -> np.ndarray:
    """Refinement in the views the mode allows, bones L * m, the smoothed track as the prior
    (``map_fn``: the batch's halves, perhaps in parallel; ``refine.refine_frames``)."""
    cams, vidx = fit_views(params)
    return refine_track(joints, prior, valid, meas, cams, vidx, params.primary, L * props.chain_m(),
                        params.cfg.measurements.pixel_noise_px, REFINE_PRIOR_GAIN * params.tparams.meas_std_m,
                        neck_offset_std_m=REFINE_NECK_STD_M if params.primary_mode else None, map_fn=map_fn)


def _hand_length(meas: list[Measurement], params: RunParams):
    """The hand segment's calibration (``tracker.choose.hand_segment``): None when it is off, else
    ``L -> hand length at L = 1 (cm)`` from the frames with a hand centre and both views' wrist keypoints."""
    if not any(m.hands is not None for m in meas):
        return None
    P, S, ip, is_ = params.stereo_pair()
    hands = np.stack([m.hands if m.hands is not None else np.full((2, 3), np.nan) for m in meas])
    wrists = keypoint_wrist_points(meas, (P, S), (ip, is_))

    def hand_cm(L: float) -> float:
        cm, n = calibrate_hand_cm(hands, wrists, L)
        log.info("hand segment: hand length %.2f cm at L = 1 (L %.3f, %d wrist-frames)", cm, L, n)
        return cm
    return hand_cm


def _sequence_fit_applies(params: RunParams, track: np.ndarray) -> bool:
    """Whether the offline pass's last least squares is the sequence fit (else the per-frame
    refinement): ``tracking.refine``; "auto" = all-views on a rig narrower than
    ``FIT_MAX_VERGENCE_DEG`` at the person (the median of ``track`` (T, 7, 3), world metres)."""
    mode = params.cfg.tracking.refine
    if mode != "auto":
        return mode == "sequence"
    return narrow_all_views(params, track, "offline refinement")


def _fit(joints: np.ndarray, prior: np.ndarray, valid: np.ndarray, meas: list[Measurement], params: RunParams,
         L: float, props: Proportions, bone_spread: float | None,
         tparams: TrackingParams) -> np.ndarray:
    """The sequence fit (``choose.sequence_fit``) of the chosen track ``joints`` (T, 7, 3) on the
    frames ``valid`` (T,), in the views the mode allows: bones L * m with their measured spread,
    the wrist (and in primary mode N) depths along the primary axis with their own 1-sigma, the
    smoothness of ``tracking.accel_std_m_s2``, the pixel sigma per view and joint re-measured on
    the first pass's residuals. Frames not fitted keep ``prior`` (T, 7, 3) (the smoothed track).
    The fit starts from the chosen joints, their local outliers (``choose.smoothing.local_outliers``)
    from the track smoothed without them (``tparams``)."""
    cfg = params.cfg
    cams, vidx = fit_views(params)
    primary = params.primary
    T = len(meas)
    uv = np.stack([m.uv_px[vidx] for m in meas]) if T else np.zeros((0, len(cams), 7, 2))
    z, zs = np.full((T, 7), np.nan), np.full((T, 7), np.nan)
    for t, m in enumerate(meas):
        z[t], zs[t] = frame_depths(m, params)
    far = local_outliers(joints, valid)
    if far.any():
        clean = np.where(far[..., None], np.nan, joints)
        joints = np.where(far[..., None], smooth_track(clean, valid, tparams), joints)
    x0 = np.where(valid[:, None, None], joints, np.nan)
    s = fit_settings(params, L, props, joints, bone_spread)
    fit = x0
    for k in range(FIT_PASSES[0 if params.primary_mode else 1]):
        if k:   # re-measure the noise on the previous pass: pixels per view and joint, depths per joint
            s = replace(s, pixel_std_px=pixel_scale(fit, cams, uv, default_px=cfg.measurements.pixel_noise_px,
                                                       dof_views=FIT_DOF,
                                                       floor_px=max(0.5, FIT_SIGMA_FLOOR * cfg.measurements.pixel_noise_px)))
            if FIT_DEPTH_SCALE:
                zs = zs * depth_scale(fit, primary, z, zs)[None]
        fit = fit_sequence(x0, valid, cams, uv, s, primary, z, zs)
    out = np.array(prior, copy=True)
    take = valid[:, None] & np.isfinite(fit).all(axis=2)
    out[take] = fit[take]
    return out
