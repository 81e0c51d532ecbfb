"""What a run computed: the online and offline tracks, their choices, flags and timings.

Frozen: the streaming pass builds it, and each later stage (the offline pass, the evaluation, the
summary) returns a new one with ``dataclasses.replace``; nothing changes a result after it is built.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tracker.choose.viterbi import RunnerUps
from tracker.geometry.skeleton import Proportions
from tracker.measure.measurement import Measurement
from tracker.types import FrameCandidates


@dataclass(frozen=True, eq=False)
class RunResult:
    """What a run computed. Joints: (T, 7, 3) world metres, NaN = no estimate."""

    frames: np.ndarray
    online: np.ndarray
    offline: np.ndarray | None
    smoothed: np.ndarray | None
    online_index: np.ndarray
    offline_index: np.ndarray | None
    candidates: list[FrameCandidates]   # kept for the offline pass only (empty online: flat memory)
    measurements: list[Measurement]     # idem
    modes: list[str]
    chosen: dict[str, list]             # per frame: branch, L, residual_m of the online choice
    flags: list[tuple[str, ...]]
    proportions: Proportions
    proportions_default: Proportions
    L: float
    timings_s: dict[str, float] = field(default_factory=dict)
    interrupted: bool = False
    summary: dict = field(default_factory=dict)
    neck_offset_m: float | None = None  # eye-to-N depth offset the offline pass used (the configured one)
    offline_margin: np.ndarray | None = None  # (T,) how clearly the offline choice wins (viterbi.runner_ups' margin)
    runner_ups: RunnerUps | None = None  # each frame's runner-up of the offline choice (viterbi.runner_ups)
    uncertain: np.ndarray | None = None  # (T,) bool: the runner-up came within review.uncertain_margin
    views: tuple[str, ...] = ()                # the views read, in the order of keypoints_px
    keypoints_px: np.ndarray | None = None     # (T, V, 7, 2) float32 raw pixels of each view's joints, NaN unseen
    input_issues: list[str] = field(default_factory=list)  # per-frame input problems, one line per view and kind
    calibration: dict | None = None  # the proportion calibration's verdict (run.offline.calibration_summary)
    hands: np.ndarray | None = None  # (T, 2, 3) measured hand centres (hand segment, offline runs), NaN unmeasured
    hand_model: object | None = None  # measurements.hand_segment = "auto": run.hand_model.HandModelChoice
    L_warmup: float | None = None  # the warm-up's body scale (before any online choice; the offline pass's start)
    joints_note: str = ""  # measurements.joints = "auto": the mode it chose and why (run.recording.auto_joints)
    hand_outcomes: dict[str, int] = field(default_factory=dict)  # hands mode: stages.ImageMeasures.hand_outcomes counted
    sigma_m: np.ndarray | None = None  # (T, 7) the offline smoother's per-joint 1-sigma, metres (run.offline.OfflineTrack)
    up_axis: str = "+Z"  # the world's up (run.recording.up_axis_of): the .rrd's, the exports' and the TRC's
    refinement_gate: dict | None = None  # primary mode's held-out gate on the refinement (run.offline.OfflineTrack)

    @property
    def final(self) -> np.ndarray:
        """The result a user exports: smoothed offline track if there is one, else online."""
        return self.smoothed if self.smoothed is not None else self.online
