"""measurements.joints = "auto": the mode chosen from the views' keypoints when the recording opens."""

from __future__ import annotations

import numpy as np

from tracker.io.config import load_config
from tracker.run.pipeline import run
from tracker.run.recording import Recording, auto_joints
from tracker.run.verdict import TWO_VIEW_SHARE
from tracker.synthetic.motion import MotionSpec
from tracker.synthetic.rig import RigSpec
from tracker.synthetic.writer import write_keypoints_only


def _uv(views: int = 2, frames: int = 20) -> np.ndarray:
    return np.random.default_rng(0).uniform(100.0, 500.0, (views, frames, 9, 2))


def test_all_views_where_two_views_see_the_elbows_and_shoulders():
    uv = _uv()
    assert auto_joints(uv) == ("all-views", 1.0)
    hidden = uv.copy()
    hidden[1, :, 1:5] = np.nan                       # the stereo view sees no elbow nor shoulder
    assert auto_joints(hidden) == ("primary", 0.0)
    half = uv.copy()
    half[1, :12, 1:5] = np.nan                       # seen twice in 8 of 20 frames: under half
    mode, share = auto_joints(half)
    assert mode == "primary" and share == 0.4 < TWO_VIEW_SHARE
    assert auto_joints(uv[:1]) == ("primary", 0.0)   # one view: nothing to triangulate


def test_the_recording_holds_the_chosen_mode_and_the_run_says_it(tmp_path):
    path = write_keypoints_only(RigSpec(), MotionSpec(frames=30), tmp_path / "rec", seed=4, name="auto")
    cfg = load_config(path, ["measurements.joints=auto"])
    rec = Recording(cfg, need_images=False)
    assert rec.cfg.measurements.joints == "all-views" and cfg.measurements.joints == "auto"
    assert rec.joints_note.startswith('measurements.joints = "auto": all-views (two or more views see 100 %')
    rec.close()
    auto = run(cfg, sink=None, offline=True, images=False)
    given = run(load_config(path, ["measurements.joints=all-views"]), sink=None, offline=True, images=False)
    assert auto.summary["joints_note"] == rec.joints_note
    assert given.summary["joints_note"] == ""
    assert auto.final.tobytes() == given.final.tobytes()        # the same run as all-views given
