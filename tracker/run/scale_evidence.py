"""Primary mode's scale evidence from a run of measurements, shared by the offline pass
(``run.offline``) and the online tracker's warm-up (``run.stream``, ``choose.warmup``).

The shoulder width from the shoulders' stereo depths (``measure.shoulder_width``), the forearm
and upper arm between the stereo-fixed wrists and shoulders (``measure.arm_bones``) and the
elbows' and shoulders' own two-view depths (``measure.joint_stereo``), each gated by the
``[measurements]`` config keys. The offline pass gives them the whole recording, the warm-up its
first frames only (no look-ahead beyond them). World metres.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from tracker.choose.proportions import scaled_proportions
from tracker.geometry.skeleton import Proportions
from tracker.measure.arm_bones import arm_samples, estimate_arm_bones
from tracker.measure.joint_stereo import DEPTH_COST_PX, INNER_JOINTS, joint_depth_costs, stereo_points
from tracker.measure.measurement import Measurement
from tracker.measure.shoulder_width import measured_shoulder_width, shoulder_points, width_stats
from tracker.run.params import RunParams
from tracker.types import FrameCandidates

log = logging.getLogger(__name__)

@dataclass(frozen=True, eq=False)
class ScaleEvidence:
    """What primary mode's scale choice takes beside the N depth, from one run of frames.

    width_m : the measured shoulder width (metres) or None (not measured, or
    ``measurements.shoulder_width`` off). arms : the measured-bones proportions hypothesis or None
    (``measurements.arm_bones`` off, no width, or the gates refused). inner : the elbows' and
    shoulders' stereo points (T, 4, 3) world metres and depth 1-sigma (T, 4) metres, or None
    (``measurements.joint_depths`` off).
    """

    width_m: float | None = None
    arms: Proportions | None = None
    inner: tuple[np.ndarray, np.ndarray] | None = None
    shoulders: np.ndarray | None = None
    notes: tuple[str, ...] = ()


def scale_evidence(meas: list[Measurement], params: RunParams, defaults: Proportions) -> ScaleEvidence:
    """The evidence of ``meas`` (primary mode; empty otherwise) with the config's keys respected."""
    cfg = params.cfg
    if not params.primary_mode or not meas:
        return ScaleEvidence()
    m = cfg.measurements
    inner = inner_points(meas, params) if m.joint_depths else None
    shoulders = shoulder_points_of(meas, params) if m.shoulder_width else None
    width = shoulder_width_of(shoulders) if shoulders is not None else None
    notes: list[str] = []
    if width is not None:
        notes.append(f"shoulder width {100 * width:.1f} cm measured between the shoulders' stereo points")
    arms = arm_bones_of(meas, shoulders, width, defaults, notes) if width is not None and m.arm_bones else None
    return ScaleEvidence(width, arms, inner, shoulders, tuple(notes))


def depth_cost_fn(inner: tuple[np.ndarray, np.ndarray] | None, camera):
    """``cands -> per frame (K,) costs``: the inner joints' depth cost (``joint_depth_costs``) of
    the first ``len(cands)`` frames of ``inner``; None without ``inner``."""
    if inner is None:
        return None
    pts, std = inner

    def cost(cands: list[FrameCandidates]) -> list[np.ndarray]:
        n = len(cands)
        return joint_depth_costs(cands, pts[:n], std[:n], camera)
    return cost


def shoulder_points_of(meas: list[Measurement], params: RunParams) -> np.ndarray:
    """(T, 2, 3) the shoulder keypoints at their pair's stereo depths (``measure.shoulder_width``)."""
    return shoulder_points([m.uv_px for m in meas], *params.stereo_pair(),
                           pixel_std_px=params.cfg.measurements.pixel_noise_px)


def arm_bones_of(meas: list[Measurement], shoulders: np.ndarray, width_m: float, defaults: Proportions,
                 notes: list[str]) -> Proportions | None:
    """Primary mode: the proportions measured between the stereo-fixed wrists and shoulders
    (``measure.arm_bones``) with the measured shoulder width, at L = 1 by the chain-length
    convention of the calibration; None when too few frames give them. What it found is appended
    to ``notes``."""
    got = estimate_arm_bones(*arm_samples(np.stack([m.wrists for m in meas]), np.stack([m.wrist_std_m for m in meas]),
                                          np.stack([m.ray_o for m in meas]), np.stack([m.ray_d for m in meas]),
                                          shoulders))
    if got is None:
        notes.append("arm bones not measured (too few frames, or the wrists' depths too loose)")
        return None
    notes.append(f"arm bones measured between the fixed ends: forearm {100 * got.forearm_m:.1f} cm, upper arm "
                 f"{100 * got.upper_arm_m:.1f} cm ({got.n_samples} frame-arms, {100 * got.support:.0f} % agree)")
    props, L = scaled_proportions(np.array([got.forearm_m, got.upper_arm_m, width_m]), defaults, None)
    log.info("primary-mode bones: forearm %.3f m, upper arm %.3f m (%d samples, support %.2f): %s at L %.4f",
             got.forearm_m, got.upper_arm_m, got.n_samples, got.support, props, L)
    return props


def inner_points(meas: list[Measurement], params: RunParams) -> tuple[np.ndarray, np.ndarray]:
    """The elbows' and shoulders' stereo points and depth 1-sigma (``measure.joint_stereo``) at the
    detector-like pixel error ``DEPTH_COST_PX``."""
    return stereo_points([m.uv_px for m in meas], *params.stereo_pair(), INNER_JOINTS, pixel_std_px=DEPTH_COST_PX)


def shoulder_width_of(points: np.ndarray) -> float | None:
    """The shoulder width (metres) from the shoulder points, or None where it is not measured well enough."""
    got = measured_shoulder_width(points)
    if got is None:
        return None
    log.info("primary-mode scale: shoulder width %.3f m (spread %.3f, %d frames)", *got)
    return got[0]


#: the online tracker's running shoulder width: the frames it keeps (the last ones, 30 s at 30 fps)
RUNNING_WIDTH_FRAMES = 900
#: the running width's L cost: 1-sigma of a candidate's L relative to the width's L. Tight: it
#: picks, among the candidates, the L the width gives (measured, benchmarks/README.md "Online
#: tracker: the warm-up's and the running shoulder width")
RUNNING_WIDTH_L_STD = 0.01


class RunningWidth:
    """The shoulder width of the frames so far (causal), and an L cost from it for the online choice.

    :meth:`add` takes one frame's shoulder points ((2, 3) world metres, :func:`shoulder_points_of`);
    :meth:`L_cost` gives a frame's candidates the cost ``((L - L_w) / (rel_std * L_w))^2`` of their
    L against the width's L ``L_w = width / shoulder_width`` (the width of the kept frames,
    ``measured_shoulder_width`` with its gates: None before 20 frames or with a loose spread).
    """

    def __init__(self, frames: int = RUNNING_WIDTH_FRAMES, rel_std: float = RUNNING_WIDTH_L_STD) -> None:
        # each frame's width (NaN: a shoulder missing) in a ring of the last ``frames`` frames
        self.widths = np.full(int(frames), np.nan)
        self.n = 0
        self.rel_std = float(rel_std)

    def add(self, points: np.ndarray) -> None:
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2, 3)
        w = np.linalg.norm(pts[:, 0] - pts[:, 1], axis=1)   # NaN where a point is missing
        for v in w[-self.widths.size:]:
            self.widths[self.n % self.widths.size] = v
            self.n += 1

    def width_m(self) -> float | None:
        """The width of the kept frames (metres), or None (too few frames, too loose)."""
        w = self.widths[np.isfinite(self.widths)]
        got = width_stats(w) if w.size else None
        return None if got is None else got[0]

    def L_cost(self, L: np.ndarray, shoulder_width_cm: float) -> np.ndarray | None:
        """(K,) costs of candidates with scales ``L`` (NaN L: 0), or None without a width."""
        w = self.width_m()
        if w is None:
            return None
        L_w = 100.0 * w / float(shoulder_width_cm)
        d = (np.asarray(L, dtype=np.float64) - L_w) / (self.rel_std * L_w)
        return np.where(np.isfinite(d), d * d, 0.0)
