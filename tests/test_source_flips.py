"""Left/right flips repaired for any keypoint source (issue 27, item 3): a view's labels swapped in
some frames of OpenPose JSON are found across the views when the recording opens, swapped back as
the frames are read, and flagged ``lr-swap:<view>``."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tracker.io.config import load_config
from tracker.io.keypoints import open_keypoints
from tracker.measure.lr_flips import BODY25_LR_PAIRS, mirror_permutation
from tracker.run import recording
from tracker.run.pipeline import run
from tracker.run.recording import Recording
from tracker.run.summary import arm_errors_mm, load_reference
from tracker.synthetic.motion import MotionSpec
from tracker.synthetic.rig import RigSpec
from tracker.synthetic.sequence import make_sequence
from tracker.synthetic.writer import write_recording

FLIPPED = (10, 11, 12, 13, 14, 30, 31)


def _take(tmp_path, flipped=FLIPPED, view: int = 1, seed: int = 5):
    """A 60-frame synthetic take (30 cm pair) written as OpenPose JSON, ``view``'s labels mirrored on
    the ``flipped`` frames (the whole body, as a detector flips it); (its config, the clean keypoints)."""
    seq = make_sequence(RigSpec(baseline_m=0.3, distance_m=2.5), MotionSpec(frames=60), pixel_noise_px=1.0, seed=seed)
    uv, conf = seq.uv25_px.copy(), seq.conf25.copy()
    perm = mirror_permutation(uv.shape[2], BODY25_LR_PAIRS)
    for t in flipped:
        uv[view, t], conf[view, t] = uv[view, t][perm], conf[view, t][perm]
    cfg = load_config(write_recording(replace(seq, uv25_px=uv, conf25=conf), tmp_path, images=False, name="f"))
    return cfg


def test_planted_flips_are_found_swapped_back_and_flagged(tmp_path):
    cfg = _take(tmp_path / "flipped")
    clean = _take(tmp_path / "clean", flipped=())
    rec, ref = Recording(cfg, need_images=False), Recording(clean, need_images=False)   # the stereo view flipped
    view = rec.views[1]
    assert rec.lr_swapped == {view: frozenset(FLIPPED)}
    for t in range(rec.n_frames):
        kp, _, flags = rec.read(t)
        kp_ref, _, _ = ref.read(t)
        for v in rec.views:   # the labels as if never flipped (the same files otherwise)
            np.testing.assert_array_equal(kp[v][0], kp_ref[v][0])
            np.testing.assert_array_equal(kp[v][1], kp_ref[v][1])
        assert (f"lr-swap:{view}" in flags) == (t in FLIPPED)


def test_clean_keypoints_are_not_touched(tmp_path):
    rec = Recording(_take(tmp_path, flipped=()), need_images=False)
    assert rec.lr_swapped == {} and rec.swap_on_read


def test_reading_the_take_first_leaves_the_readers_as_new(tmp_path):
    """The flips are found by reading every frame once; the streaming pass then reads exactly what a
    fresh reader (one that follows one subject) gives."""
    cfg = _take(tmp_path, flipped=())
    rec = Recording(cfg, need_images=False)
    fresh = open_keypoints(cfg.keypoints, rec.views)
    for t in range(rec.n_frames):
        kp, _, _ = rec.read(t)
        for v in rec.views:
            uv, c, _ = fresh[v].read_safe(t)
            np.testing.assert_array_equal(kp[v][0], uv)
            np.testing.assert_array_equal(kp[v][1], c)


@pytest.mark.parametrize("joints", ["primary", "all-views"])
def test_the_track_with_flips_repaired_is_the_clean_takes(tmp_path, joints, monkeypatch):
    """Through the pipeline: the flipped take tracks as the clean one does (the same final track to
    the bit, the keypoints being the same once swapped back); with the repair off it does not."""
    over = [f"measurements.joints={joints}"]
    flipped = load_config(_take(tmp_path / "flipped", view=0).source, over)   # the primary view flipped
    clean = load_config(_take(tmp_path / "clean", flipped=()).source, over)
    a = run(flipped, sink=None, offline=True, images=False)
    b = run(clean, sink=None, offline=True, images=False)
    np.testing.assert_array_equal(a.final, b.final)
    assert sum(any(f.startswith("lr-swap:") for f in fl) for fl in a.flags) == len(FLIPPED)
    assert not any("bridged" in a.flags[t] for t in FLIPPED)
    monkeypatch.setattr(recording, "find_source_flips", lambda *args, **kw: {})
    c = run(flipped, sink=None, offline=True, images=False)
    if joints == "primary":   # left flipped, no chain closes there: the frames are only bridged
        assert all("bridged" in c.flags[t] for t in FLIPPED), [c.flags[t] for t in FLIPPED]
    else:                     # left flipped, the triangulated arms cross: the worst joint there, mm
        ref = load_reference(clean, len(b.frames))
        err = [float(np.nanmax(arm_errors_mm(r.final, ref)[list(FLIPPED)])) for r in (b, c)]
        assert err[1] > err[0] + 20.0, err
