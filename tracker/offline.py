"""Offline passes over a whole recording, after the streaming pass of ``tracker.pipeline``.

Proportion calibration (this person's bone proportions and L), candidates recomputed with
them, the global (Viterbi) choice, RTS smoothing and the per-frame least-squares refinement.
Works on the ``RunResult`` the streaming pass filled, in place. World metres throughout.
"""

from __future__ import annotations

import logging
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from tracker import temporal
from tracker.candidates import CandidateParams, build_candidates, neck_depth_deviation, with_reprojection
from tracker.config import RecordingConfig
from tracker.errors import TrackerError
from tracker.measure import Measurement
from tracker.skeleton import Joint

if TYPE_CHECKING:
    from tracker.pipeline import Recording, RunResult

log = logging.getLogger(__name__)

#: after calibration the solver searches L within this relative window around the calibrated L
L_WINDOW = 0.06
#: 1-sigma of the eye-to-N depth offset (``measurements.eye_neck_offset_m`` is its mean), metres
NECK_OFFSET_STD_M = 0.02


def closing_L_rel_std(measurements: list[Measurement], cparams: CandidateParams, floor: float = 0.01) -> float:
    """Relative 1-sigma of the L at which the true branch closes a frame's chain, from the wrist
    depth noise: each wrist's depth error (``wrist_std_m``) moves a chain end along its ray, which
    changes the closing L by about that error over the chain's length (``L * sum(m)``, with the
    middle of the height range). At least ``floor`` (the keypoints' own noise). Dimensionless."""
    sd = np.array([s for m in measurements for s in m.wrist_std_m if np.isfinite(s) and s > 0])
    if sd.size == 0:
        return floor
    chain = float(np.mean(cparams.height.L_range)) * float(np.sum(cparams.proportions.chain_m()))
    return max(floor, float(np.median(sd)) * np.sqrt(2.0) / chain)


def noise_matched_params(tparams: temporal.TrackingParams, measurements: list[Measurement],
                         cparams: CandidateParams) -> temporal.TrackingParams:
    """``tparams`` with the candidate noise raised to what the wrist depths carry.

    A candidate's joints hang on the two wrists: a wrist depth error (``wrist_std_m``, large at a
    narrow baseline: about 4 cm at 12 cm and 2.5 m) moves the whole chain and its closing L. So
    the joint noise ``meas_std_m`` is at least the median wrist depth std (through ``chain_gain``)
    and ``L_std`` at least :func:`closing_L_rel_std` times the middle L. Unchanged on wide
    baselines, where the pixel noise dominates.
    """
    sd = np.array([s for m in measurements for s in m.wrist_std_m if np.isfinite(s) and s > 0])
    if sd.size == 0:
        return tparams
    w = float(np.median(sd))
    gain = max(tparams.chain_gain, w / max(tparams.meas_std_m / tparams.chain_gain, 1e-12))
    L_std = max(tparams.L_std, closing_L_rel_std(measurements, cparams) * float(np.mean(cparams.height.L_range)))
    return replace(tparams, chain_gain=gain, L_std=L_std)


def calibrate_proportions(measurements: list[Measurement], cparams: CandidateParams, joints_mode: str) -> dict | None:
    """This person's proportions from the sequence (``tracker.proportions``), or None if too few frames.

    ``primary``: only the primary view's rays and the wrist depths inform it (the paper's premise);
    ``all-views``: bone lengths between joints triangulated from several views.
    """
    from tracker import chain_solver
    from tracker import proportions as prop_mod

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


def _neck_costs(cands: list, meas: list[Measurement], camera, offset_std_m: float) -> list[np.ndarray]:
    dev = [neck_depth_deviation(c, m, camera) for c, m in zip(cands, meas)]
    return temporal.neck_depth_costs(dev, [m.neck_std_m for m in meas], offset_std_m)


def choose_scale(meas: list[Measurement], hypotheses: list, candidates_with, camera, tparams: temporal.TrackingParams,
                 *, n_modes: int = 4, min_neck_frames: float = 0.3) -> tuple | None:
    """Primary mode: the proportions and body scale L whose best path explains the sequence best.

    hypotheses : (Proportions, number of ratios fitted to this sequence) pairs: the defaults (0)
    and the calibrated ones (2); a fitted hypothesis pays the BIC penalty ``k ln(n)`` (n the
    scalar measurements: 2 pixels per seen inner joint, 3 per wrist, 1 per N), since its ratios
    were tuned on the same frames (on clean synthetic data the calibration otherwise finds a
    wrong branch's ratios with a slightly cheaper path). For each, the
    candidates over the whole L range give up to ``n_modes`` L modes; each (proportions, mode)
    pair is scored by its Viterbi path cost (``temporal.choose_offline_cost``) with the depth of
    each candidate's N against the N measured from the eyes as an extra unary cost
    (``temporal.neck_depth_costs``): the shoulder line of a wrong scale or branch lies too near or
    too far. Returns (proportions, L, cost) of the cheapest, or None when fewer than
    ``min_neck_frames`` of the frames have a measured N (no evidence beyond the closing L: the
    caller keeps its heuristic).
    """
    has_neck = np.mean([np.all(np.isfinite(m.neck)) for m in meas]) if meas else 0.0
    if has_neck < min_neck_frames:
        return None
    n_obs = sum(2 * int(np.sum(np.all(np.isfinite(m.ray_d[[1, 2, 3, 4]]), axis=1)))
                + 3 * int(np.sum(np.all(np.isfinite(m.wrists), axis=1))) + int(np.all(np.isfinite(m.neck)))
                for m in meas)
    best = None
    for props, k_fit in hypotheses:
        wide = candidates_with(props, None)
        extra = _neck_costs(wide, meas, camera, NECK_OFFSET_STD_M)
        for L0 in temporal.estimate_L_modes(wide, tparams, n_modes):
            _, cost, _ = temporal.choose_offline_cost(wide, tparams, L_ref=float(L0), extra_unary=extra)
            cost += k_fit * np.log(max(n_obs, 1))
            log.debug("scale hypothesis %s L %.4f: path cost %.1f", props, L0, cost)
            if best is None or cost < best[2]:
                best = (props, float(L0), float(cost))
    return best


def run_offline(result: RunResult, rec: Recording, cfg: RecordingConfig, cparams: CandidateParams,
             tparams: temporal.TrackingParams, score_cams, score_idx, forward) -> None:
    """Calibrate proportions, recompute candidates, choose globally, smooth, refine (in place)."""
    meas = result.measurements
    primary = rec.cameras[cfg.cameras.primary]
    tparams = noise_matched_params(tparams, meas, cparams)

    def candidates_with(cp: CandidateParams, L_prior: float) -> list:
        return [with_reprojection(build_candidates(m, cp, forward, L_prior=L_prior), score_cams, m.uv_px[score_idx])
                for m in meas]

    L_ref = None
    primary_mode = cfg.measurements.joints != "all-views"
    if cfg.skeleton.calibrate:
        report = calibrate_proportions(meas, cparams, cfg.measurements.joints)
        if report is not None or primary_mode:
            if primary_mode:
                # the ratios and the scale are weakly determined by the closing L alone (module
                # docstring): the defaults and the calibrated proportions compete, each at its L modes
                hyps = [(cparams.proportions, 0)] + ([(report["proportions"], 2)] if report is not None else [])
                pick = choose_scale(meas, hyps, lambda pr, _: candidates_with(replace(cparams, proportions=pr),
                                                                               result.L), primary, tparams)
                if pick is not None:
                    props, L_ref, _ = pick
                    log.info("primary-mode scale: %s, L %.4f", props, L_ref)
                elif report is not None:
                    props = report["proportions"]
                    wide = candidates_with(replace(cparams, proportions=props), result.L)
                    L_ref = temporal.smallest_supported_L(wide, tparams)
                    L_ref = L_ref if np.isfinite(L_ref) else None
                    log.info("primary-mode scale: no N from the eyes; smallest supported L mode %s", L_ref)
                else:
                    props = cparams.proportions
            else:
                props = report["proportions"]
                L_ref = float(report["L"]) if np.isfinite(report["L"]) else None
            cparams = replace(cparams, proportions=props)
            result.proportions = props
            if L_ref is not None:
                cparams = replace(cparams, L_range=(L_ref / (1.0 + L_WINDOW), L_ref * (1.0 + L_WINDOW)))
            result.candidates = candidates_with(cparams, L_ref or result.L)
    extra = _neck_costs(result.candidates, meas, primary, NECK_OFFSET_STD_M) if primary_mode else None
    idx = temporal.choose_offline(result.candidates, tparams, L_ref=L_ref, extra_unary=extra)
    joints, valid = temporal.chosen_joints(result.candidates, idx)
    result.offline_index = idx
    result.offline = joints
    Ls = np.array([c.L[i] if i >= 0 else np.nan for c, i in zip(result.candidates, idx)])
    if np.any(np.isfinite(Ls)):
        result.L = float(np.nanmedian(Ls))
    smoothed = temporal.smooth_track(joints, valid, tparams)
    result.smoothed = _refine(result, rec, cfg, cparams, joints, smoothed, valid)


def _refine(result: RunResult, rec: Recording, cfg: RecordingConfig, cparams: CandidateParams,
            joints: np.ndarray, prior: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Least-squares refinement of each chosen frame: reprojection in the views the mode allows,
    bone lengths L * m, the wrist depths, and the smoothed track as the prior."""
    from tracker import refine

    views = rec.views if cfg.measurements.joints == "all-views" else (cfg.cameras.primary,)
    cams = [rec.cameras[v] for v in views]
    vidx = [rec.views.index(v) for v in views]
    primary = rec.cameras[cfg.cameras.primary]
    bone = result.L * cparams.proportions.chain_m()
    prior_std = 2.0 * temporal.TrackingParams(fps=cfg.fps, pixel_noise_px=cfg.measurements.pixel_noise_px,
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
                                     0.02 * float(np.mean(bone)), depth, prior_mean=prior[t], prior_cov=prior_cov)
    return out


