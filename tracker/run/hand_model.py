"""Hands mode's model of the hand, chosen per recording (``measurements.hand_segment = "auto"``, issue 13).

The hands' stereo depth enters the chain in one of two ways:
- **the hand as the wrist** (``hand_segment = false``): the hand's depth on the wrist keypoint's ray,
  combined with the wrist keypoints' own stereo depth (``fuse_keypoint_wrists``);
- **the hand segment** (``hand_segment = true``): the hand centre ends the chain, the wrist keypoint
  is one more inner joint on its ray (``tracker.choose.hand_segment``).

Which is better depends on the recording (benchmarks/README.md, "Hand segment"). The models' own
costs cannot compare them: they have different unknowns. Their elbows and shoulders can: the stereo
view sees those joints too, and their two-view depths are independent of the wrists' model.

:func:`agreement` is the median over frames and joints of ``|z_track - z_stereo| / sigma`` along
the primary axis, at the detector-like pixel error of ``measure.joint_stereo``. The offline pass
runs for both models and keeps the one whose final elbows and shoulders agree better.

It is run only where the hands' depths carry the wrists (:func:`hand_weight` at least
``HAND_WEIGHT_MIN``); on a wide pair the wrist keypoints' stereo carries them, and the segment adds
nothing but branches. Pure apart from the offline pass it calls. World metres.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from tracker.measure.joint_stereo import INNER_JOINTS
from tracker.measure.measurement import WRISTS_FUSED, Measurement, as_hand_segment
from tracker.measure.wrist_depth import hand_as_wrist_std
from tracker.run.params import RunParams
from tracker.run.scale_evidence import inner_points

log = logging.getLogger(__name__)

#: "auto" compares the models only where the hand's share of the combined wrist depth's variance
#: (median over the measured wrists) is at least this: where the hands' depths carry the wrists
HAND_WEIGHT_MIN = 0.5
#: the models' names in the log, the summary and the flags
AS_WRIST, SEGMENT = "hand-as-wrist", "hand-segment"


@dataclass(frozen=True)
class HandModelChoice:
    """What "auto" decided: ``model`` (:data:`AS_WRIST` or :data:`SEGMENT`), the hands' median
    weight in the wrists' depths, each model's :func:`agreement` (None: not run), and why the
    segment's pass failed (None: it did not)."""

    model: str
    hand_weight: float
    agreement: dict[str, float | None]
    failed: str | None = None

    def line(self) -> str:
        """One line for the log and the summary."""
        if self.failed is not None:
            return f"hand model: {self.model} (the hand segment's offline pass failed: {self.failed})"
        a = ", ".join(f"{k} {v:.3f}" for k, v in self.agreement.items() if v is not None)
        why = (f"elbows and shoulders against their own stereo depths (median |dz| / sigma): {a}" if a else
               f"the hands carry {100 * self.hand_weight:.0f} % of the wrists' depth (under "
               f"{100 * HAND_WEIGHT_MIN:.0f} %): not compared")
        return f"hand model: {self.model} ({why})"


def applies(params: RunParams, meas: list[Measurement]) -> bool:
    """Whether "auto" has a choice to make: hands mode, primary mode, ``hand_segment = "auto"``,
    and some frame kept the hands at their own pixels."""
    cfg = params.cfg
    m = cfg.measurements
    return (m.wrists == "hands" and m.hand_segment == "auto" and params.primary_mode
            and any(x.segment_hands is not None and np.isfinite(x.segment_hands[0]).any() for x in meas))


def hand_weight(meas: list[Measurement]) -> float:
    """The median share of the hand in the wrists' depths: 1 where the wrist is the hand alone, else
    ``wrist_std^2 / hand_as_wrist_std(hand_std)^2`` of the combination by variances
    (``measure.wrist_depth``); over the frame-sides with both a wrist and a hand. NaN: none."""
    w = []
    for m in meas:
        if m.segment_hands is None:
            continue
        hstd = np.asarray(m.segment_hands[1], dtype=np.float64)
        ok = np.isfinite(hstd) & np.isfinite(m.wrist_std_m)
        if WRISTS_FUSED in m.sources:
            w += list(m.wrist_std_m[ok] ** 2 / hand_as_wrist_std(hstd[ok]) ** 2)
        else:
            w += [1.0] * int(ok.sum())
    return float(np.median(w)) if w else float("nan")


def agreement(track: np.ndarray, inner: tuple[np.ndarray, np.ndarray], primary) -> float:
    """Median over frames and joints of ``|z_track - z_stereo| / sigma``: the track's (T, 7, 3) elbows and
    shoulders (``INNER_JOINTS``) against their two-view points ``inner`` ((T, 4, 3) world metres, (T, 4)
    depth 1-sigma metres, ``scale_evidence.inner_points``), depths along ``primary``'s axis. NaN: no
    joint in both."""
    pts, std = inner
    z_t = primary.depth(np.asarray(track, dtype=np.float64)[:, list(INNER_JOINTS)])
    d = np.abs(z_t - primary.depth(pts)) / np.where(std > 0, std, np.nan)
    d = d[np.isfinite(d)]
    return float(np.median(d)) if d.size else float("nan")


def choose_hand_model(meas: list[Measurement], params: RunParams, first,
                      run_offline: Callable[[list[Measurement]], object], final_of: Callable[[object], np.ndarray]
                      ) -> tuple[object, list[Measurement], HandModelChoice]:
    """The offline result to keep, its measurements, and the choice.

    meas : the streaming pass's measurements (the hand as the wrist, with ``segment_hands``);
    first : the offline pass's result on them; run_offline : measurements -> the offline pass's
    result on them (the segment's twins, :func:`measurement.as_hand_segment`); final_of : a
    result -> its final (T, 7, 3) track.
    """
    w = hand_weight(meas)
    if not (w >= HAND_WEIGHT_MIN):
        return first, meas, HandModelChoice(AS_WRIST, w, {AS_WRIST: None, SEGMENT: None})
    twins = [as_hand_segment(m) for m in meas]
    try:
        second = run_offline(twins)
    except Exception as exc:   # the hand as the wrist is already computed: keep it, say why
        log.warning("hand model: the hand segment's offline pass failed (%s); keeping the hand as the wrist", exc)
        return first, meas, HandModelChoice(AS_WRIST, w, {AS_WRIST: None, SEGMENT: None}, failed=str(exc))
    inner = inner_points(meas, params)
    a = {AS_WRIST: agreement(final_of(first), inner, params.primary),
         SEGMENT: agreement(final_of(second), inner, params.primary)}
    pick = SEGMENT if a[SEGMENT] < a[AS_WRIST] else AS_WRIST    # a NaN compares False: the hand as the wrist
    choice = HandModelChoice(pick, w, a)
    log.info("%s", choice.line())
    return (second, twins, choice) if pick == SEGMENT else (first, meas, choice)
