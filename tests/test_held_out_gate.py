"""Primary mode's held-out gate on its last stage (issue 26): a refinement that moves the track away
from the held-out stereo view's elbows and shoulders is refused, the smoothed track stands and the
summary says so (``choose.held_out_gate``, ``run.offline._gated``)."""

from __future__ import annotations

import numpy as np
import pytest

from tracker.choose.held_out_gate import GATE_MIN_FRAMES, judge_stage
from tracker.io.config import load_config
from tracker.run import offline
from tracker.run.pipeline import run
from tracker.run.summary import format_summary
from tracker.synthetic.motion import MotionSpec
from tracker.synthetic.rig import RigSpec
from tracker.synthetic.sequence import make_sequence
from tracker.synthetic.writer import write_recording


def _depths(T=80, J=4, seed=0):
    rng = np.random.default_rng(seed)
    truth = 2.5 + 0.2 * rng.standard_normal((T, J))
    sigma = np.full((T, J), 0.1)
    held = truth + sigma * rng.standard_normal((T, J))
    before = truth + 0.03 * rng.standard_normal((T, J))
    return truth, held, sigma, before


def test_a_stage_that_moves_away_from_the_held_out_depths_is_refused():
    truth, held, sigma, before = _depths()
    assert judge_stage(before, before + 0.1, held, sigma).refused         # one sigma off in depth
    assert not judge_stage(before, truth, held, sigma).refused            # closer to the truth
    assert not judge_stage(before, before, held, sigma).refused           # no change: no spread, not judged
    few = np.zeros(len(before), dtype=bool)
    few[:GATE_MIN_FRAMES - 1] = True
    d = judge_stage(before, before + 0.1, held, sigma, frames=few)       # too few frames: not judged
    assert not d.refused and d.t is None and d.frames == GATE_MIN_FRAMES - 1


def test_nan_entries_are_left_out():
    truth, held, sigma, before = _depths()
    held[::3] = np.nan
    sigma[1::5, 0] = np.nan
    d = judge_stage(before, before + 0.1, held, sigma)
    assert d.refused and d.frames == len(before) - len(before[::3])


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A 60-frame keypoints-only narrow stereo recording with a detector's noise."""
    seq = make_sequence(RigSpec(baseline_m=0.12, distance_m=2.5), MotionSpec(frames=60), pixel_noise_px=3.0, seed=5)
    return write_recording(seq, tmp_path_factory.mktemp("gate"), images=False, name="gate")


def _planted(push_m: float):
    """A refinement that returns the smoothed track pushed ``push_m`` along the primary view's axis
    on the refined frames (away from every view's depth)."""
    def refine(joints, prior, valid, meas, params, L, props, map_fn=None):
        out = np.array(prior, copy=True)
        out[valid] += push_m * params.primary.forward
        return out
    return refine


def test_a_refinement_pushed_off_in_depth_is_refused(recording, monkeypatch):
    cfg = load_config(recording, ["measurements.joints=primary"])
    honest = run(cfg, sink=None, offline=True, images=False)
    assert honest.summary["refinement_gate"]["refused"] is False      # the real refinement stands here
    # 0.6 m: this 12 cm rig's held-out depth sigma is tens of cm; a push of half that can bring the track
    # nearer (the smoothed track sits off the held-out depths: |z - z_tri| is not monotone in the push)
    monkeypatch.setattr(offline, "_refine", _planted(0.6))
    res = run(cfg, sink=None, offline=True, images=False)
    gate = res.summary["refinement_gate"]
    assert gate["refused"] and gate["t"] > 2.0 and gate["view"] == cfg.cameras.stereo
    assert gate["stage"] == "refinement"
    assert "refinement refused: the held-out view cam1's elbows and shoulders sit farther from the refined" \
        in format_summary(res.summary)
    # the final track is the smoothed one: not pushed
    own = np.isfinite(res.offline).all(axis=(1, 2))
    d = (res.final[own] - honest.final[own]) @ cfg.load_cameras()[cfg.cameras.primary].forward
    assert np.nanmedian(np.abs(d)) < 0.1


def test_the_sequence_fit_is_gated_under_its_own_name(recording, monkeypatch):
    """``tracking.refine = "sequence"`` makes the sequence fit primary mode's last stage: the gate's figures,
    its warning and the summary's line name it, not the refinement."""
    cfg = load_config(recording, ["measurements.joints=primary", "experimental.refine=sequence"])
    honest = run(cfg, sink=None, offline=True, images=False)
    assert honest.summary["refinement_gate"]["stage"] == "sequence fit"
    planted = _planted(0.6)
    monkeypatch.setattr(offline, "_fit", lambda joints, prior, valid, meas, params, *a: planted(
        joints, prior, valid, meas, params, None, None))
    res = run(cfg, sink=None, offline=True, images=False)
    gate = res.summary["refinement_gate"]
    assert gate["refused"] and gate["stage"] == "sequence fit"
    text = format_summary(res.summary)
    assert ("sequence fit refused: the held-out view cam1's elbows and shoulders sit farther from the fitted "
            "track's depth than from the smoothed one's") in text and "refinement refused" not in text


def test_all_views_is_not_gated(recording):
    cfg = load_config(recording, ["measurements.joints=all-views"])
    res = run(cfg, sink=None, offline=True, images=False)
    assert "refinement_gate" not in res.summary
