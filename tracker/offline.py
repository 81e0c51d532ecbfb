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
from tracker.candidates import CandidateParams, build_candidates, with_reprojection
from tracker.config import RecordingConfig
from tracker.errors import TrackerError
from tracker.measure import Measurement
from tracker.skeleton import Joint

if TYPE_CHECKING:
    from tracker.pipeline import Recording, RunResult

log = logging.getLogger(__name__)

#: after calibration the solver searches L within this relative window around the calibrated L
L_WINDOW = 0.06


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
        inputs = [(m.wrists[0], m.wrists[1], m.ray_o[inner], m.ray_d[inner]) for m in measurements
                  if m.mode == "chain4"]
        return prop_mod.estimate_proportions_from_chains(chain_solver.solve_chain, inputs, cparams.proportions,
                                                         cparams.height)
    except TrackerError as exc:
        log.warning("proportions not calibrated: %s", exc)
        return None


def run_offline(result: RunResult, rec: Recording, cfg: RecordingConfig, cparams: CandidateParams,
             tparams: temporal.TrackingParams, score_cams, score_idx, forward) -> None:
    """Calibrate proportions, recompute candidates, choose globally, smooth, refine (in place)."""
    meas = result.measurements

    def candidates_with(cp: CandidateParams, L_prior: float) -> list:
        return [with_reprojection(build_candidates(m, cp, forward, L_prior=L_prior), score_cams, m.uv_px[score_idx])
                for m in meas]

    L_ref = None
    if cfg.skeleton.calibrate:
        report = calibrate_proportions(meas, cparams, cfg.measurements.joints)
        if report is not None:
            cparams = replace(cparams, proportions=report["proportions"])
            result.proportions = report["proportions"]
            L_ref = float(report["L"]) if np.isfinite(report["L"]) else None
            if cfg.measurements.joints != "all-views":
                # primary mode: the ratios are well determined, the scale is not (module
                # docstring); take the smallest well-supported L mode of the recomputed candidates
                wide = candidates_with(cparams, L_ref or result.L)
                L_mode = temporal.smallest_supported_L(wide, tparams)
                if np.isfinite(L_mode):
                    log.info("primary-mode scale: calibration L %.4f, smallest supported mode %.4f", L_ref, L_mode)
                    L_ref = L_mode
            if L_ref is not None:
                cparams = replace(cparams, L_range=(L_ref / (1.0 + L_WINDOW), L_ref * (1.0 + L_WINDOW)))
            result.candidates = candidates_with(cparams, L_ref or result.L)
    idx = temporal.choose_offline(result.candidates, tparams, L_ref=L_ref)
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


