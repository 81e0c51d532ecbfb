"""Offline passes over a whole recording, after the streaming pass of ``tracker.run.pipeline``.

Proportion calibration (this person's bone proportions and L), candidates recomputed with
them, the global (Viterbi) choice, RTS smoothing and the per-frame least-squares refinement.
Works on the ``RunResult`` the streaming pass filled, in place. World metres throughout.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from tracker.choose.candidates import CandidateParams, build_candidates, neck_depth_deviation, with_reprojection
from tracker.choose.kalman import TrackingParams
from tracker.choose.scale_modes import estimate_L_modes, smallest_supported_L
from tracker.choose.smoothing import smooth_track
from tracker.choose.viterbi import choice_margins, choose_offline, choose_offline_cost, chosen_joints, neck_depth_costs
from tracker.errors import TrackerError
from tracker.geometry.skeleton import BONES, Joint
from tracker.io.config import RecordingConfig
from tracker.measure.measurement import Measurement, shift_neck

if TYPE_CHECKING:
    from tracker.run.recording import Recording
    from tracker.run.result import RunResult

log = logging.getLogger(__name__)

#: after calibration the solver searches L within this relative window around the calibrated L
L_WINDOW = 0.06
#: 1-sigma of the eye-to-N depth offset (``measurements.eye_neck_offset_m`` is its mean), metres
NECK_OFFSET_STD_M = 0.02
#: fewest chain4 frames with a measured N for :func:`learn_neck_offset` to correct the offset
NECK_LEARN_MIN_FRAMES = 10
#: a learned correction smaller than this (metres) is not applied (online warm-up)
NECK_LEARN_MIN_SHIFT_M = 0.01
#: 1-sigma of the per-frame eye-to-N depth around a learned offset (head motion), metres
LEARNED_OFFSET_STD_M = 0.04
#: refinement: bounds of a bone length's 1-sigma relative to its length (see :func:`bone_rel_std`)
REFINE_BONE_REL_STD = (0.02, 0.15)
#: refinement: 1-sigma of the smoothed-track prior, in units of the pixel-noise joint std
REFINE_PRIOR_GAIN = 2.0
#: refinement: robust loss of the least squares and its scale in sigma units (a detector's
#: keypoint can be far off: cam_03's right elbow and shoulder on the shared recording sit a median
#: 44 px from the reference's reprojection, against 5-10 px elsewhere)
REFINE_LOSS = ("soft_l1", 3.0)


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


def calibrate_proportions(measurements: list[Measurement], cparams: CandidateParams, joints_mode: str) -> dict | None:
    """This person's proportions from the sequence (``tracker.choose.proportions``), or None if too few frames.

    ``primary``: only the primary view's rays and the wrist depths inform it (the paper's premise);
    ``all-views``: bone lengths between joints triangulated from several views.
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
            return prop_mod.estimate_proportions_from_points(pts, reference=cparams.proportions)
        inner = [Joint.R_ELBOW, Joint.R_SHOULDER, Joint.L_SHOULDER, Joint.L_ELBOW]
        chain4 = [m for m in measurements if m.mode == "chain4"]
        inputs = [(m.wrists[0], m.wrists[1], m.ray_o[inner], m.ray_d[inner]) for m in chain4]
        return prop_mod.estimate_proportions_from_chains(chain_solver.solve_chain, inputs, cparams.proportions,
                                                         cparams.height, L_rel_std=closing_L_rel_std(chain4, cparams))
    except TrackerError as exc:
        log.warning("proportions not calibrated: %s", exc)
        return None


def learn_neck_offset(cands: list, index, meas: list[Measurement], camera, *,
                      min_frames: int = NECK_LEARN_MIN_FRAMES) -> tuple[float, float, int] | None:
    """This recording's correction to the eye-to-N depth offset, from a first choice.

    The eyes lie ahead of N by an amount that depends on the head's pose and on the viewing
    direction (on the shared recording 16 cm from cam_01, 25 cm from cam_02, -3 cm from cam_03),
    so a fixed ``measurements.eye_neck_offset_m`` is biased. In the chain4 frames N is not a
    measurement: the chosen candidate's N is its shoulders' midpoint, fixed by the wrists and the
    primary rays. The robust median over those frames of (chosen N depth - measured N depth),
    along ``camera``'s axis, is the correction to add to the measured N's depth.

    Parameters
    ----------
    cands : per frame ``FrameCandidates``; index : (T,) chosen index per frame (-1: none).
    meas : per frame ``Measurement`` (N as placed so far, world metres).
    camera : the primary camera.

    Returns
    -------
    (correction_m, spread_m, n_frames): the median deviation (metres, positive = N deeper than
    placed), 1.4826 times its median absolute deviation (metres), and the number of chain4
    frames used; None with fewer than ``min_frames`` such frames.
    """
    devs = []
    for c, k, m in zip(cands, index, meas):
        if k < 0 or m.mode != "chain4" or not np.all(np.isfinite(m.neck)):
            continue
        d = float(neck_depth_deviation(c, m, camera)[int(k)])
        if np.isfinite(d):
            devs.append(d)
    if len(devs) < min_frames:
        return None
    d = np.asarray(devs)
    med = float(np.median(d))
    return med, float(1.4826 * np.median(np.abs(d - med))), int(d.size)


def relocate_neck(meas: list[Measurement], camera, correction_m: float) -> list[Measurement]:
    """Every measurement with its N moved ``correction_m`` deeper along its primary ray
    (``measure.shift_neck``; frames without N are returned as they are)."""
    return [shift_neck(camera, m, correction_m) for m in meas]


def _neck_costs(cands: list, meas: list[Measurement], camera, offset_std_m: float) -> list[np.ndarray]:
    dev = [neck_depth_deviation(c, m, camera) for c, m in zip(cands, meas)]
    return neck_depth_costs(dev, [m.neck_std_m for m in meas], offset_std_m)


def choose_scale(meas: list[Measurement], hypotheses: list, candidates_with, camera, tparams: TrackingParams,
                 *, n_modes: int = 4, min_neck_frames: float = 0.3, offset_std_m: float = NECK_OFFSET_STD_M,
                 learn_offset: bool = True) -> tuple | None:
    """Primary mode: the proportions and body scale L whose best path explains the sequence best.

    hypotheses : (Proportions, number of ratios fitted to this sequence) pairs: the defaults (0)
    and the calibrated ones (2); a fitted hypothesis pays the BIC penalty ``k ln(n)`` (n the
    scalar measurements: 2 pixels per seen inner joint, 3 per wrist, 1 per N), since its ratios
    were tuned on the same frames (on clean synthetic data the calibration otherwise finds a
    wrong branch's ratios with a slightly cheaper path). For each, the
    candidates over the whole L range give up to ``n_modes`` L modes; each (proportions, mode)
    pair is scored by its Viterbi path cost (``viterbi.choose_offline_cost``) with the depth of
    each candidate's N against the N measured from the eyes as an extra unary cost
    (``viterbi.neck_depth_costs``): the shoulder line of a wrong scale or branch lies too near or
    too far. Returns (proportions, L, cost, wide candidates, path, offset correction) of the
    cheapest (the path: (T,) chosen index into those candidates), or None when fewer than
    ``min_neck_frames`` of the frames have a measured N (no evidence beyond the closing L: the
    caller keeps its heuristic).

    learn_offset : the eye-to-N offset is not known per recording (it depends on the viewing
    direction), so each (proportions, mode) hypothesis learns its own from its first path
    (:func:`learn_neck_offset`) and is scored again with its chain4 frames' N costs centred on it
    (1-sigma ``LEARNED_OFFSET_STD_M``): the hypotheses then compete on how steady the depth
    between their shoulder line and the eyes is, not on an assumed offset (a wrong scale or branch
    puts the shoulder line at a depth that wanders with the pose). The correction is returned.

    candidates_with : ``candidates_with(proportions)`` -> per frame ``FrameCandidates`` over the
    whole L range. offset_std_m : 1-sigma of the eye-to-N offset in the neck cost.
    """
    has_neck = np.mean([np.all(np.isfinite(m.neck)) for m in meas]) if meas else 0.0
    if has_neck < min_neck_frames:
        return None
    n_obs = sum(2 * int(np.sum(np.all(np.isfinite(m.ray_d[[1, 2, 3, 4]]), axis=1)))
                + 3 * int(np.sum(np.all(np.isfinite(m.wrists), axis=1))) + int(np.all(np.isfinite(m.neck)))
                for m in meas)
    best = None
    for props, k_fit in hypotheses:
        wide = candidates_with(props)
        dev = [neck_depth_deviation(c, m, camera) for c, m in zip(wide, meas)]
        nstd = [m.neck_std_m for m in meas]
        extra = neck_depth_costs(dev, nstd, offset_std_m)
        for L0 in estimate_L_modes(wide, tparams, n_modes):
            idx, cost, _ = choose_offline_cost(wide, tparams, L_ref=float(L0), extra_unary=extra)
            corr = None   # None: not learned here (the caller may learn it from the chosen path)
            if learn_offset:
                corr = 0.0
                learned = learn_neck_offset(wide, idx, meas, camera)
                if learned is not None:
                    corr = learned[0]
                    # this hypothesis's own offset; N-built frames (occluded modes) are not scored
                    dev_c = [d - corr if m.mode == "chain4" else np.full(len(d), np.nan) for d, m in zip(dev, meas)]
                    idx, cost, _ = choose_offline_cost(
                        wide, tparams, L_ref=float(L0),
                        extra_unary=neck_depth_costs(dev_c, nstd, LEARNED_OFFSET_STD_M))
            cost += k_fit * np.log(max(n_obs, 1))
            log.debug("scale hypothesis %s L %.4f: offset correction %s m, path cost %.1f", props, L0, corr, cost)
            if best is None or cost < best[2]:
                best = (props, float(L0), float(cost), wide, idx, corr)
    return best


def run_offline(result: RunResult, rec: Recording, cfg: RecordingConfig, cparams: CandidateParams,
             tparams: TrackingParams, score_cams, score_idx, forward) -> None:
    """Calibrate proportions, recompute candidates, choose globally, smooth, refine (in place).

    Primary mode: the scale comes from :func:`choose_scale` (with N measured from the eyes) with
    the configured eye-to-N offset, which ``result.neck_offset_m`` receives; all-views: from the
    proportions calibrated on the triangulated joints. With ``skeleton.known_bones`` nothing is
    calibrated and L_ref = 1 (the solver's window is set by the pipeline).
    ``result.offline_margin`` receives :func:`viterbi.choice_margins` of the choice.
    """
    primary = rec.cameras[cfg.cameras.primary]
    meas = result.measurements
    tparams = noise_matched_params(tparams, meas, cparams)
    primary_mode = cfg.measurements.joints != "all-views"

    def build(cp: CandidateParams, L_prior: float, m: Measurement):
        return with_reprojection(build_candidates(m, cp, forward, L_prior=L_prior), score_cams, m.uv_px[score_idx])

    # known bones: the proportions are the person's, L = 1 (the solver's window, set by the pipeline)
    calibrate = cfg.skeleton.calibrate and not cfg.skeleton.known_bones
    report = calibrate_proportions(meas, cparams, cfg.measurements.joints) if calibrate else None
    L_stream = result.L

    def candidates_with(cp: CandidateParams, L_prior: float):
        return [build(cp, L_prior, m) for m in meas]

    L_ref, props = (1.0 if cfg.skeleton.known_bones else None), cparams.proportions
    cands = result.candidates
    if calibrate and (report is not None or primary_mode):
        if primary_mode:
            # the ratios and the scale are weakly determined by the closing L alone (module
            # docstring): the defaults and the calibrated proportions compete, each at its L modes
            hyps = [(cparams.proportions, 0)] + ([(report["proportions"], 2)] if report is not None else [])
            pick = choose_scale(meas, hyps, lambda pr: candidates_with(replace(cparams, proportions=pr), L_stream),
                                primary, tparams, offset_std_m=NECK_OFFSET_STD_M, learn_offset=False)
            if pick is not None:
                props, L_ref = pick[0], pick[1]
                log.info("primary-mode scale: %s, L %.4f", props, L_ref)
            elif report is not None:
                props = report["proportions"]
                wide = candidates_with(replace(cparams, proportions=props), L_stream)
                L_ref = smallest_supported_L(wide, tparams)
                L_ref = L_ref if np.isfinite(L_ref) else None
                log.info("primary-mode scale: no N from the eyes; smallest supported L mode %s", L_ref)
        else:
            props = report["proportions"]
            L_ref = float(report["L"]) if np.isfinite(report["L"]) else None
        cparams = replace(cparams, proportions=props)
        if L_ref is not None:
            cparams = replace(cparams, L_range=(L_ref / (1.0 + L_WINDOW), L_ref * (1.0 + L_WINDOW)))
        cands = candidates_with(cparams, L_ref or L_stream)
    extra = _neck_costs(cands, meas, primary, NECK_OFFSET_STD_M) if primary_mode else None
    idx, _, ref = choose_offline_cost(cands, tparams, L_ref=L_ref, extra_unary=extra)
    # No offline re-choice with an eye-to-N offset learned from this first path (round 3, removed
    # in round 4): the learned offset follows the first path, right or wrong, and the re-choice
    # cost the demo 12 mm (final 30.5 -> 42.3) and cam_01+cam_02 38 mm (benchmarks/README.md).
    result.neck_offset_m = float(cfg.measurements.eye_neck_offset_m)
    result.proportions = props
    result.candidates = cands
    joints, valid = chosen_joints(cands, idx)
    result.offline_index = idx
    result.offline = joints
    # logged for review (plots/offline_margin): where another pose came close to winning. It
    # measures the model's own certainty, not correctness (benchmarks/README.md, round 4), so no
    # frame is flagged on it. (ref is NaN when no candidate fixes L: the L term is then 0.)
    result.offline_margin = choice_margins(cands, idx, tparams, ref, extra_unary=extra)
    Ls = np.array([c.L[i] if i >= 0 else np.nan for c, i in zip(cands, idx)])
    if np.any(np.isfinite(Ls)):
        result.L = float(np.nanmedian(Ls))
    smoothed = smooth_track(joints, valid, tparams)
    result.smoothed = _refine(result, rec, cfg, cparams, joints, smoothed, valid)


def bone_rel_std(joints: np.ndarray, bounds: tuple[float, float] = REFINE_BONE_REL_STD) -> float:
    """How much the bone lengths of a track vary, relative to their lengths (dimensionless).

    joints : (T, 7, 3) world metres, NaN = not estimated. Per bone of ``skeleton.BONES`` the
    length in every frame over the bone's median length; the pooled 1.4826 * MAD of those ratios
    around 1, clipped to ``bounds``. A 2D detector's keypoints are not a rigid skeleton (on the
    shared real recording the reference bones vary 1.5 to 2.2 cm, 5 to 9 %, frame to frame), while
    a rigid synthetic one keeps them within the noise; the refinement's bone term takes this width.
    """
    rel = []
    for a, b in BONES:
        ln = np.linalg.norm(joints[:, a] - joints[:, b], axis=-1)
        ln = ln[np.isfinite(ln)]
        if ln.size >= 3 and np.median(ln) > 0:
            rel.append(ln / np.median(ln) - 1.0)
    if not rel:
        return float(bounds[1])
    r = np.concatenate(rel)
    return float(np.clip(1.4826 * np.median(np.abs(r - np.median(r))), *bounds))


def _refine(result: RunResult, rec: Recording, cfg: RecordingConfig, cparams: CandidateParams,
            joints: np.ndarray, prior: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Least-squares refinement of each chosen frame: reprojection in the views the mode allows,
    bone lengths L * m, the wrist depths, and the smoothed track as the prior."""
    from tracker.choose import refine

    views = rec.views if cfg.measurements.joints == "all-views" else (cfg.cameras.primary,)
    cams = [rec.cameras[v] for v in views]
    vidx = [rec.views.index(v) for v in views]
    primary = rec.cameras[cfg.cameras.primary]
    bone = result.L * cparams.proportions.chain_m()
    bone_std = bone_rel_std(joints) * float(np.mean(bone))
    prior_std = REFINE_PRIOR_GAIN * TrackingParams(fps=cfg.fps, pixel_noise_px=cfg.measurements.pixel_noise_px,
                                              focal_px=float(abs(primary.K[0, 0]))).meas_std_m
    prior_cov = np.tile(np.eye(3) * prior_std**2, (7, 1, 1))
    out = np.array(prior, copy=True)
    for t, m in enumerate(result.measurements):
        if not valid[t]:
            continue
        depth = [(j, primary, float(primary.depth(m.wrists[s])), float(m.wrist_std_m[s]))
                 for s, j in enumerate((Joint.R_WRIST, Joint.L_WRIST))
                 if np.all(np.isfinite(m.wrists[s])) and np.isfinite(m.wrist_std_m[s]) and m.wrist_std_m[s] > 0]
        out[t] = refine.refine_frame(joints[t], cams, m.uv_px[vidx], cfg.measurements.pixel_noise_px, bone,
                                     bone_std, depth, prior_mean=prior[t], prior_cov=prior_cov,
                                     loss=REFINE_LOSS[0], f_scale=REFINE_LOSS[1])
    return out




# ============================================================================ online warm-up
#: frames the streaming pass buffers before the online tracker locks (its only look-ahead)
WARMUP_FRAMES = 30


@dataclass(frozen=True, eq=False)
class OnlineSetup:
    """What the online tracker runs with after its warm-up (see :func:`warm_up`).

    tparams : noise-matched tracking parameters. cparams : candidate parameters (the streaming
    ones: the L range is not narrowed, see :func:`warm_up`). L_ref : the warm-up's body scale. neck_correction_m : metres to add to the depth
    of each later frame's N (learned eye-to-N offset minus the configured one).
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
            camera, build, *, primary_mode: bool) -> OnlineSetup:
    """Settle the online tracker's parameters on the first frames (no look-ahead beyond them).

    On the warm-up frames' measurements and streaming candidates (built with ``cparams`` over the
    whole L range): the noise-matched parameters (:func:`noise_matched_params`); the body scale
    as the L mode whose Viterbi path is cheapest, in primary mode with the N-from-eyes depth
    cost and each mode's own learned eye-to-N offset (:func:`choose_scale` with the configured
    proportions only: the proportion search needs a whole recording), which becomes the tracker's
    L prior; N re-placed by the learned offset; the candidates rebuilt and chosen again (Viterbi). ``build(cparams, L_prior, measurement)`` builds one frame's candidates.
    """
    tp = noise_matched_params(tparams, meas, cparams)
    L_ref, corr = None, 0.0
    if primary_mode:
        pick = choose_scale(meas, [(cparams.proportions, 0)], lambda pr: cands, camera, tp)
        if pick is not None:
            L_ref, corr = pick[1], (pick[5] or 0.0)
    if L_ref is None:
        # no N from the eyes: primary mode keeps the offline pass's heuristic (the smallest
        # well-supported L mode: wrong branches cluster at larger L); all-views the cheapest path's
        L0 = smallest_supported_L(cands, tp) if primary_mode else choose_offline_cost(cands, tp)[2]
        L_ref = float(L0) if np.isfinite(L0) else None
    # the L range stays whole: on 30 frames the scale is often wrong (no proportion search), and a
    # narrowed range then leaves the tracker nothing in its gate (measured: it coasts and is lost)
    cp = cparams
    if abs(corr) >= NECK_LEARN_MIN_SHIFT_M:
        meas = relocate_neck(meas, camera, corr)
    else:
        corr = 0.0
    L_prior = L_ref if L_ref is not None else cparams.typical_L()
    new = [build(cp, L_prior, m) for m in meas]
    nstd = (LEARNED_OFFSET_STD_M if corr else NECK_OFFSET_STD_M) if primary_mode else float("nan")
    extra = _neck_costs(new, meas, camera, nstd) if primary_mode else None
    idx = choose_offline(new, tp, L_ref=L_ref, extra_unary=extra)
    return OnlineSetup(tp, cp, L_ref, float(corr), float(nstd), new, idx, meas)
