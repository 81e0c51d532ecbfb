"""Per-frame faults of real labs: the run finishes, the frames are flagged, the summary counts them."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from tracker.io.config import load_config
from tracker.run.pipeline import run
from tracker.run.summary import arm_errors_mm, load_reference
from tracker.synthetic.motion import MotionSpec
from tracker.synthetic.rig import RigSpec
from tracker.synthetic.sequence import make_sequence
from tracker.synthetic.writer import write_recording

T = 60


@pytest.fixture(scope="module")
def faulty(tmp_path_factory) -> tuple[Path, Path]:
    """A 60-frame image-folder recording with a truncated JSON, a missing JSON, a corrupt image,
    a view that stops 8 frames early and a detection 200 px off."""
    d = tmp_path_factory.mktemp("faulty")
    seq = make_sequence(RigSpec(), MotionSpec(frames=T), pixel_noise_px=0.5, seed=4)
    cfg = write_recording(seq, d / "rec", images=True, image_format="folder", image_ext="jpg", name="faulty")
    pose = d / "rec" / "pose"
    p1 = sorted((pose / "cam1_json").glob("*.json"))
    p1[10].write_text(p1[10].read_text()[:50])              # truncated file in the stereo view
    sorted((pose / "cam0_json").glob("*.json"))[15].unlink()  # missing frame in the primary view
    for f in p1[-8:]:                                         # the stereo view stops early
        f.unlink()
    f = sorted((pose / "cam0_json").glob("*.json"))[30]       # outlier: right elbow 200 px off
    data = json.loads(f.read_text())
    kp = data["people"][0]["pose_keypoints_2d"]
    kp[3 * 3] += 200.0                                        # BODY_25 index 3 = RElbow
    f.write_text(json.dumps(data))
    img = sorted((d / "rec" / "images" / "cam0").glob("*.jpg"))[20]
    img.write_bytes(b"not a jpeg")                            # corrupt video frame
    return cfg, d


def test_run_finishes_and_flags_each_fault(faulty):
    cfg_path, _ = faulty
    cfg = load_config(cfg_path)
    res = run(cfg, sink=None, offline=True, images=False)
    assert len(res.frames) == T  # the longest view sets the length
    flags = [set(f.split(":")[0] for f in fl) for fl in res.flags]
    assert "bad-keypoints" in flags[10]
    assert "no-keypoints" in flags[15]
    assert "bad-frame" in flags[20]
    assert all("view-ended" in flags[t] for t in range(T - 8, T))
    counts = res.summary["flags"]
    assert counts["view-ended"] == 8 and counts["bad-keypoints"] == 1 and counts["bad-frame"] == 1
    assert res.summary["frames_flagged"] >= 11
    # the outlier frame does not drag the track: the exported elbow stays near the truth
    ref = load_reference(cfg, T)
    err = arm_errors_mm(res.final, ref)
    assert np.isfinite(res.final[30]).all()
    assert err[30, 0] < 150.0, err[30]
    # one-frame faults are bridged; after the stereo view ends no wrist is measured: no estimate
    assert np.all(np.isfinite(res.final[: T - 8])), "short gaps are bridged by the smoother"
    assert {m for m in res.modes[T - 8:]} == {"none"}


def test_no_nan_leaks_into_exports(faulty, tmp_path):
    from tracker.cli import main

    cfg_path, _ = faulty
    out = tmp_path / "f.csv"
    assert main(["run", str(cfg_path), "--no-images", "--out", str(tmp_path / "f.rrd"), "--export", str(out),
                 "--no-progress"]) == 0
    text = out.read_text()
    assert "nan" not in text.lower() and "inf" not in text.lower()
    assert cv2.__version__.startswith("4.")


def test_faults_are_grouped_one_line_per_view_and_kind(faulty, caplog):
    """Each per-frame fault is one warning line per view and kind, with the count and the first
    file; the per-frame detail stays at DEBUG."""
    import logging

    cfg_path, _ = faulty
    cfg = load_config(cfg_path)
    with caplog.at_level(logging.DEBUG, logger="tracker"):
        res = run(cfg, sink=None, offline=False, images=True)
    kinds = {line.split(" in ")[0]: line for line in res.input_issues}
    assert set(kinds) == {"cam0: no keypoint file", "cam1: bad keypoints", "cam0: undecodable image"}
    assert kinds["cam0: no keypoint file"] == "cam0: no keypoint file in 1 of 60 frames (first: frame 15)"
    assert kinds["cam1: bad keypoints"].startswith("cam1: bad keypoints in 1 of 60 frames (first: ")
    assert "cam1.0010.json" in kinds["cam1: bad keypoints"]
    assert kinds["cam0: undecodable image"] == "cam0: undecodable image in 1 of 60 frames (first: 0020.jpg)"
    warned = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert [m for m in warned if m in res.input_issues] == res.input_issues   # each said once
    assert not [m for m in warned if "keypoints unseen" in m or "cannot decode" in m]
    assert [r.levelno for r in caplog.records if "cannot decode image" in r.getMessage()] == [logging.DEBUG]
