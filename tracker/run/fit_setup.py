"""The sequence fit's set-up, shared by the offline pass (``run.offline``) and the online sliding-window
fit of the streaming pass (``run.stream``): which rigs take it, its views, the per-frame depth
measurements and its first-pass settings with their tuned constants. World metres, pixels.
"""

from __future__ import annotations

import logging

import numpy as np

from tracker.choose.refine import bone_rel_std, bones6
from tracker.choose.track_fit import FitSettings
from tracker.geometry.camera import vergence_at_track_deg
from tracker.geometry.skeleton import Joint, Proportions
from tracker.measure.measurement import Measurement
from tracker.run.params import RunParams

log = logging.getLogger(__name__)


#: sequence fit, ``tracking.refine = "auto"``: all-views rigs whose widest pair of views sees the person
#: at less than this vergence (degrees) take the sequence fit, wider ones the per-frame refinement
#: (benchmarks/README.md, "Sequence fit")
FIT_MAX_VERGENCE_DEG = 20.0


def narrow_all_views(params: RunParams, track: np.ndarray, what: str) -> bool:
    """``auto``'s rule for the sequence fit (offline) and its sliding-window counterpart (online):
    all-views on a rig whose widest pair of views sees the person (the median of ``track`` (T, 7, 3),
    world metres) at less than ``FIT_MAX_VERGENCE_DEG``. ``what`` names the decision in the log."""
    if params.primary_mode or not np.isfinite(track).any():
        return False
    angle = vergence_at_track_deg([params.cameras[v] for v in params.views], track)
    log.info("%s: views %.1f deg apart at the person -> %s", what, angle,
             "sequence fit" if angle < FIT_MAX_VERGENCE_DEG else "per frame")
    return bool(angle < FIT_MAX_VERGENCE_DEG)


#: sequence fit: the smoothness term's 1-sigma in units of ``tracking.accel_std_m_s2 / fps^2``
FIT_ACCEL_GAIN = 1.0
#: sequence fit: passes per mode (primary, all-views); after each but the last the pixel sigma per view
#: and joint and the depths' spread are re-measured. all-views: one pass (re-measured sigmas measured
#: worse there, benchmarks/README.md)
FIT_PASSES = (3, 1)
#: sequence fit: the bone term's 1-sigma in units of the measured spread (``refine.bone_rel_std``),
#: per mode (primary, all-views). all-views: 3, with L the MAP within the scale prior (without it L ran
#: far above the person's on narrow rigs and the bones cost accuracy); gated by ``FIT_BONE_MIN_SPREAD``
#: (benchmarks/README.md, "All-views on narrow rigs")
FIT_BONE_GAIN = (1.0, 3.0)
#: sequence fit, all-views: the bone term is on only where the triangulated bones spread by at least this
#: (relative robust std, weighted over the chain: ``proportions`` report's ``bone_rel_spread``), i.e. where
#: the depth errors dwarf the keypoints' own non-rigidity; elsewhere its gain is ``FIT_NO_BONES`` (off)
FIT_BONE_MIN_SPREAD = 0.45
FIT_NO_BONES = 1000.0
#: sequence fit: robust loss and its scale, sigma units
FIT_LOSS = ("soft_l1", 1.0)
#: sequence fit: the pixel sigma's dof correction for a joint seen by n views (``pixel_scale``)
FIT_DOF = True
#: sequence fit: the re-measured pixel sigma's floor in units of ``measurements.pixel_noise_px``
FIT_SIGMA_FLOOR = 0.0
#: sequence fit: re-measure the depth measurements' 1-sigma per joint between passes (``depth_scale``)
FIT_DEPTH_SCALE = True
#: sequence fit: solver evaluations per window and pass
FIT_MAX_NFEV = 15


def fit_bone_gain(primary_mode: bool, bone_spread: float | None) -> float:
    """The sequence fit's bone-term gain (1-sigma in units of ``refine.bone_rel_std``): primary
    ``FIT_BONE_GAIN[0]``; all-views ``FIT_BONE_GAIN[1]`` where the triangulated bones' relative spread
    ``bone_spread`` is at least ``FIT_BONE_MIN_SPREAD``, else ``FIT_NO_BONES`` (no bone term)."""
    if primary_mode:
        return FIT_BONE_GAIN[0]
    return FIT_BONE_GAIN[1] if bone_spread is not None and bone_spread >= FIT_BONE_MIN_SPREAD else FIT_NO_BONES


def fit_views(params: RunParams) -> tuple[list, list[int]]:
    """The sequence fit's cameras and their positions in ``params.views``: every view in all-views,
    the primary alone in primary mode."""
    cfg = params.cfg
    views = params.views if not params.primary_mode else (cfg.cameras.primary,)
    return [params.cameras[v] for v in views], [params.views.index(v) for v in views]


def frame_depths(m: Measurement, params: RunParams) -> tuple[np.ndarray, np.ndarray]:
    """(7,) depth along the primary axis and (7,) its 1-sigma, metres, of one frame's measured
    joints for the sequence fit: the wrists, and in primary mode N (NaN = none)."""
    primary = params.primary
    z, zs = np.full(7, np.nan), np.full(7, np.nan)
    for s, j in enumerate((Joint.R_WRIST, Joint.L_WRIST)):
        if np.all(np.isfinite(m.wrists[s])):
            z[j], zs[j] = float(primary.depth(m.wrists[s])), float(m.wrist_std_m[s])
    if params.primary_mode and np.all(np.isfinite(m.neck)):
        z[Joint.NECK], zs[Joint.NECK] = float(primary.depth(m.neck)), float(m.neck_std_m)
    return z, zs


def fit_settings(params: RunParams, L: float, props: Proportions,
                 joints: np.ndarray, bone_spread: float | None = None) -> FitSettings:
    """The sequence fit's first-pass settings: keypoint sigma ``measurements.pixel_noise_px``, bones
    L * m at the spread of ``joints`` (T, 7, 3) world metres (``refine.bone_rel_std``) times
    :func:`fit_bone_gain` of the triangulated bones' relative spread ``bone_spread`` (None: no bone term in
    all-views), the smoothness of ``tracking.accel_std_m_s2 / fps^2``, the robust loss."""
    cfg = params.cfg
    bone = L * props.chain_m()
    return FitSettings(pixel_std_px=cfg.measurements.pixel_noise_px, bone_m=bones6(bone),
                       bone_std_m=fit_bone_gain(params.primary_mode, bone_spread) * bone_rel_std(joints)
                       * float(np.mean(bone)),
                       accel_std_m=FIT_ACCEL_GAIN * cfg.tracking.accel_std_m_s2 / cfg.fps ** 2,
                       loss=FIT_LOSS[0], f_scale=FIT_LOSS[1], max_nfev=FIT_MAX_NFEV)
