"""The settings the stages run with, built once from the config and the opened recording.

Specific parameter objects (``CandidateParams``, ``TrackingParams``) and the views that score
candidates, so that no stage below reads the config itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracker.choose.body_model import narrowed
from tracker.choose.candidates import CandidateParams, build_candidates, with_reprojection
from tracker.choose.kalman import TrackingParams
from tracker.errors import ConfigError, TrackerError
from tracker.geometry.camera import Camera
from tracker.geometry.plausibility import JointLimits
from tracker.io.config import KNOWN_BONES_L_WINDOW, RecordingConfig
from tracker.measure.measurement import Measurement
from tracker.types import FrameCandidates


def tracking_params(cfg: RecordingConfig, cameras: dict[str, Camera]) -> TrackingParams:
    """The temporal stage's settings from the config.

    ``tracking.gate_chi2`` is a threshold on one joint's squared Mahalanobis distance (3 dof);
    the filter gates on the probability it stands for, applied to every measured dimension.
    """
    from scipy.stats import chi2

    P = cameras[cfg.cameras.primary]
    return TrackingParams(
        fps=cfg.fps, pixel_noise_px=cfg.measurements.pixel_noise_px, focal_px=float(abs(P.K[0, 0])),
        accel_std_m_s2=cfg.tracking.accel_std_m_s2, max_gap_frames=cfg.tracking.max_gap_frames,
        gate_chi2=float(min(chi2.cdf(cfg.tracking.gate_chi2, 3), 1.0 - 1e-12)))


def candidate_params(cfg: RecordingConfig) -> CandidateParams:
    try:
        limits = JointLimits.from_mapping(dict(cfg.limits))
    except TrackerError as exc:
        raise ConfigError(str(exc), path=cfg.source, field="limits") from None
    cp = CandidateParams(proportions=cfg.skeleton.proportions(), height=cfg.skeleton.height_range(), limits=limits)
    # the person's bones given: L is held at 1 by the one L-window rule
    return narrowed(cp, cp.proportions, 1.0, KNOWN_BONES_L_WINDOW) if cfg.skeleton.known_bones else cp


def scoring_views(cfg: RecordingConfig, views: tuple[str, ...]) -> list[int]:
    """Views whose reprojection scores candidates: the primary only in "primary" mode (the paper's premise)."""
    if cfg.measurements.joints == "all-views":
        return list(range(len(views)))
    return [views.index(cfg.cameras.primary)]


@dataclass(frozen=True, eq=False)
class RunParams:
    """What the stages need beyond the data.

    cameras : every calibrated camera by name; views : the views read, in keypoint order.
    primary : the primary camera (rays, depths); forward : (3,) its optical axis, world.
    score_idx / score_cams : the views (indices into ``views``) whose reprojection scores candidates.
    cfg : the config these were built from, for the settings the stages read as they are.
    primary_mode : (a property of ``cfg``) ``measurements.joints`` is not "all-views".
    """

    cameras: dict[str, Camera]
    views: tuple[str, ...]
    primary: Camera
    forward: np.ndarray
    cparams: CandidateParams
    tparams: TrackingParams
    score_idx: list[int]
    score_cams: list[Camera]
    cfg: RecordingConfig

    @property
    def primary_mode(self) -> bool:
        """``measurements.joints`` is "primary" (the paper) rather than "all-views"."""
        return self.cfg.measurements.joints != "all-views"

    @property
    def forks(self) -> bool:
        """``measurements.image_worker = "auto"``: pure work may run in a forked child beside this process
        (``run.fork_map``, ``run.measure_worker``, where the platform can fork)."""
        return self.cfg.measurements.image_worker == "auto"

    def stereo_pair(self) -> tuple[Camera, Camera, int, int]:
        """The primary and the stereo camera (``cameras.stereo``) and their indices in ``views``."""
        p, s = self.cfg.cameras.primary, self.cfg.cameras.stereo
        return self.cameras[p], self.cameras[s], self.views.index(p), self.views.index(s)

    def candidates(self, cparams: CandidateParams, L_prior: float, meas: Measurement) -> FrameCandidates:
        """One frame's candidates with ``cparams``, scored by reprojection in the scoring views."""
        return with_reprojection(build_candidates(meas, cparams, self.forward, L_prior=L_prior),
                                 self.score_cams, meas.uv_px[self.score_idx])


def make_params(cfg: RecordingConfig, cameras: dict[str, Camera], views: tuple[str, ...]) -> RunParams:
    P = cameras[cfg.cameras.primary]
    score_idx = scoring_views(cfg, views)
    return RunParams(cameras, views, P, P.forward, candidate_params(cfg), tracking_params(cfg, cameras), score_idx,
                     [cameras[views[i]] for i in score_idx], cfg)
