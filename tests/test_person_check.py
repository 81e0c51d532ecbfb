"""One person across the views (issue 27, item 2): ``tracker.measure.person_check`` and the detection stage's
cross-view pass (``tracker.run.detect.check_person``).

Synthetic 4-view rig (``tracker.synthetic``), a second person 0.7 m beside the first (their keypoints projected):
the geometry (fundamental matrix, epipolar distance), the check with a planted inconsistent view, the start rule
(the most views' person; ``video.person_boxes`` chooses another), and the stage with a fake detector whose crop
finds the person the other views see. On the shared take the check finds no inconsistent view (skipped without it).
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from detector_fakes import FakeDetector
from tracker.errors import ConfigError
from tracker.geometry.camera import Camera, epipolar_distance_px, fundamental_matrix
from tracker.io import detections
from tracker.io.calibration import save_toml_calibration
from tracker.io.config import parse_config
from tracker.measure.person_check import MAX_EPIPOLAR_FRACTION, check_views, predicted_box
from tracker.measure.pose_detector import box_centre_size, nobody, person_box
from tracker.run import detect
from tracker.synthetic.motion import MotionSpec
from tracker.synthetic.rig import RigSpec
from tracker.synthetic.sequence import make_sequence

SHARED = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "pose2sim-balancing"
#: the other person, world metres from the first: beside (x), behind (y) and lower (z, seated); in views 0, 1
#: and 3 far enough for a crop around one person to hold the other's box centre only when clipped by the image. The rig's cameras are at one
#: height: a person beside at the same height lies along every pair's epipolar lines, and with views at three
#: places (0 and 1 are 12 cm apart) the triangulation of any two predicts the third wrong: undecidable
#: (``test_a_person_in_the_cameras_plane_is_undecided``)
OFFSET = np.array([1.0, 0.5, -0.3])
T = 12


@pytest.fixture(scope="module")
def seq():
    """Views 0 and 1 side by side in front, 2 and 3 at -45 and +45 degrees."""
    return make_sequence(RigSpec(n_views=4), MotionSpec(frames=T, fps=30.0), pixel_noise_px=2.0, seed=0)


def _other(seq, view: int, offset=OFFSET) -> np.ndarray:
    """(T, 25, 2) px: the other person in ``view``."""
    return seq.cameras[view].project(seq.points25 + offset)


# --------------------------------------------------------------------------- geometry

def test_fundamental_matrix_and_epipolar_distance():
    K = np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]])
    a = Camera.from_rodrigues("a", K, [0.1, -0.05, 0.001, 0.002, 0.01], [0.1, 0.2, 0.0], [0.1, 0, 3], (640, 480))
    b = Camera.from_rodrigues("b", K, [-0.1, 0.02, 0, 0, 0], [-0.1, -0.5, 0.1], [0.5, 0.1, 3.2], (640, 480))
    X = np.random.default_rng(0).normal(size=(20, 3)) * 0.3
    ua, ub = a.project(X), b.project(X)
    F = fundamental_matrix(a, b)
    xa = np.c_[a.undistort_px(ua), np.ones(20)]
    xb = np.c_[b.undistort_px(ub), np.ones(20)]
    assert np.abs(np.sum(xb * (xa @ F.T), axis=1)).max() < 1e-9
    assert epipolar_distance_px(a, b, ua, ub).max() < 1e-6
    # a point moved across its epipolar line by d px is d px from it in b (and about d in a)
    line = xa[0] @ F.T
    normal = line[:2] / np.hypot(*line[:2])
    moved = b.project(X[:1]) + 7.0 * normal   # no distortion in the move's size near the centre: b's is small
    assert 6.0 < float(epipolar_distance_px(a, b, ua[:1], moved)[0]) < 8.0
    assert np.isnan(epipolar_distance_px(a, b, np.full((1, 2), np.nan), ub[:1])).all()


# --------------------------------------------------------------------------- the check

def test_clean_views_are_one_person(seq):
    r = check_views(seq.cameras, seq.uv25_px, seq.conf25, min_confidence=0.3)
    assert r.decided.all() and r.person.all() and not r.inconsistent.any()
    assert np.nanmax(r.distance_px / r.limit_px) * MAX_EPIPOLAR_FRACTION < 0.1


def test_a_planted_other_person_is_inconsistent(seq):
    uv = seq.uv25_px.copy()
    planted = [2, 3, 4, 9]
    uv[0, planted] = _other(seq, 0)[planted]
    r = check_views(seq.cameras, uv, seq.conf25, min_confidence=0.3)
    assert np.flatnonzero(r.inconsistent[:, 0]).tolist() == planted
    assert not r.inconsistent[:, 1:].any()
    assert r.decided.all() and r.person[planted][:, 1:].all() and not r.person[planted, 0].any()
    # the box the other views predict in view 0 is the first person's, not the other's
    box = predicted_box(seq.cameras, uv[:, 2], seq.conf25[:, 2], [1, 2, 3], 0, min_confidence=0.3)
    c_true = box_centre_size(person_box(seq.uv25_px[0, 2], seq.conf25[0, 2]))[0]
    c_other = box_centre_size(person_box(uv[0, 2], seq.conf25[0, 2]))[0]
    c, size = box_centre_size(box)
    assert np.linalg.norm(c - c_true) < 0.05 * size < np.linalg.norm(c - c_other)


def test_two_views_that_disagree_are_undecided(seq):
    uv = seq.uv25_px[[0, 2]].copy()
    uv[0] = _other(seq, 0)
    r = check_views([seq.cameras[0], seq.cameras[2]], seq.uv25_px[[0, 2]], seq.conf25[[0, 2]], min_confidence=0.3)
    assert r.decided.all() and r.person.all()
    r = check_views([seq.cameras[0], seq.cameras[2]], uv, seq.conf25[[0, 2]], min_confidence=0.3)
    assert not r.decided.any() and not r.inconsistent.any()
    assert (r.distance_px[:, 0, 1] > r.limit_px[:, 0, 1]).all()


def test_a_person_in_the_cameras_plane_is_undecided(seq):
    uv = seq.uv25_px.copy()
    uv[2] = _other(seq, 2, np.array([0.7, 0.0, 0.0]))
    r = check_views(seq.cameras, uv, seq.conf25, min_confidence=0.3)
    assert not r.decided.any() and not r.inconsistent.any()


def test_start_rule_the_most_views_unless_anchored(seq):
    """View 0 sees the other person from the first frame: 3-1 is the three's; views 0 and 2 the other, 1 and 3 the
    first: a 2-2 split is undecided; anchors (``video.person_boxes``) choose the set that holds them."""
    uv = seq.uv25_px.copy()
    uv[0] = _other(seq, 0)
    three = check_views(seq.cameras, uv, seq.conf25, min_confidence=0.3)
    assert three.inconsistent[:, 0].all() and not three.inconsistent[:, 1:].any()
    anchored = check_views(seq.cameras, uv, seq.conf25, min_confidence=0.3, anchors=[True, False, False, False])
    assert not anchored.decided.any()    # view 0's person is seen by no other view: no set of two holds it
    uv[2] = _other(seq, 2)
    split = check_views(seq.cameras, uv, seq.conf25, min_confidence=0.3)
    assert not split.decided.any() and not split.inconsistent.any()
    chosen = check_views(seq.cameras, uv, seq.conf25, min_confidence=0.3, anchors=[True, False, False, False])
    assert chosen.decided.all() and chosen.person[:, [0, 2]].all()
    assert chosen.inconsistent[:, [1, 3]].all()


# --------------------------------------------------------------------------- the stage, with a fake detector

class TwoPeople(FakeDetector):
    """Frame ``t`` of view v (read from the image, ``image_id``) is the first person, except where ``wrong[v]``
    lists t: the other. ``detect_window`` (the cross-view check's crop) finds the person whose box
    centre is in the window and nearest its centre (the first person not where ``hidden`` lists t), else nobody."""

    seq = None
    wrong: dict[int, set[int]] = {}
    hidden: dict[int, set[int]] = {}
    windows: list[tuple[int, int, tuple]] = []

    def _people(self, v, t):
        s = type(self).seq
        return (s.uv25_px[v, t], s.conf25[v, t]), (_other(s, v)[t], s.conf25[v, t])

    def frame(self, t, image):
        v, t_image = image_id(image)
        assert t_image == t
        first, other = self._people(v, t)
        return other if t in type(self).wrong.get(v, ()) else first

    def detect_window(self, image, window):
        v, t = image_id(image)
        type(self).windows.append((v, t, window))
        x0, y0, x1, y1 = window
        mid = np.array([x0 + x1, y0 + y1]) / 2.0
        best, best_d = nobody(), np.inf
        for k, (uv, conf) in enumerate(self._people(v, t)):
            cx, cy = box_centre_size(person_box(uv, conf))[0]
            d = float(np.hypot(cx - mid[0], cy - mid[1]))
            if (k == 0 and t in type(self).hidden.get(v, ())) or not (x0 <= cx < x1 and y0 <= cy < y1):
                continue
            if d < best_d:
                best, best_d = (uv.copy(), conf.copy()), d
        return best


def image_id(image) -> tuple[int, int]:
    """The (view, frame) a stage video's frame encodes in its first pixels (see ``stage``)."""
    block = image[4:12, 4:12].reshape(-1, 3).mean(axis=0)
    return int(round(block[0] / 60.0)), int(round(block[1] / 20.0))


@pytest.fixture
def stage(tmp_path, monkeypatch, seq):
    save_toml_calibration(tmp_path / "calib.toml", seq.cameras)
    names = list(seq.view_names)
    for v, name in enumerate(names):
        w, h = seq.cameras[v].size_wh
        vw = cv2.VideoWriter(str(tmp_path / f"{name}.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (w, h))
        for t in range(T):
            img = np.full((h, w, 3), 128, np.uint8)
            img[:16, :16] = (60 * v, 20 * t, 0)
            vw.write(img)
        vw.release()
    TwoPeople.seq, TwoPeople.windows = seq, []
    monkeypatch.setattr(detect, "make_detector", TwoPeople)
    monkeypatch.setattr(detect, "usable_cores", lambda: 1)

    def cfg(views=None, boxes=None):
        views = views or names
        d = {"name": "pc", "fps": 30.0,
             "cameras": {"calibration": str(tmp_path / "calib.toml"), "primary": views[0], "stereo": views[-1],
                         "views": views},
             "keypoints": {"format": "detect", "min_confidence": 0.3},
             "video": {"paths": {v: str(tmp_path / f"{v}.avi") for v in names}, "person_boxes": boxes or {}}}
        return parse_config(d, root=tmp_path, check_files=False)

    return {"cfg": cfg, "names": names, "out": tmp_path / "out"}


def _centres(found, view: str) -> list:
    d = found[view]
    m = detections.read_manifest(d.folder)
    uv, conf = detections.read_frames(d.folder, m["stem"], d.frames)
    return [None if (b := person_box(uv[t], conf[t])) is None else box_centre_size(b)[0] for t in range(d.frames)]


def test_stage_moves_a_wrong_view_back_to_the_others_person(stage, seq):
    TwoPeople.wrong = {2: {1, 2, 3, 7}}
    TwoPeople.hidden = {2: {7}}     # frame 7: the first person is not in the crop; the other is: nobody
    found = detect.ensure_detected(stage["cfg"](), out_dir=stage["out"])
    d = found["cam2"]
    assert d.redetected == (1, 2, 3, 7) and d.dropped == (7,) and d.found == T - 1
    assert all(found[v].redetected == () for v in ("cam0", "cam1", "cam3"))
    assert "another person's in 4 (detected again, nobody in 1)" in d.line()
    centres = _centres(found, "cam2")
    for t in range(T):
        if t == 7:
            assert centres[t] is None
        else:
            truth = box_centre_size(person_box(seq.uv25_px[2, t], seq.conf25[2, t]))[0]
            np.testing.assert_allclose(centres[t], truth, atol=1e-3, err_msg=f"frame {t}")
    assert sorted({(v, t) for v, t, _ in TwoPeople.windows}) == [(2, 1), (2, 2), (2, 3), (2, 7)]
    m = detections.read_manifest(d.folder)
    assert m["person_redetected"] == [1, 2, 3, 7] and m["person_check"]["views"] == stage["names"]
    # a rerun: reused, not checked again
    TwoPeople.windows = []
    again = detect.ensure_detected(stage["cfg"](), out_dir=stage["out"])
    assert all(x.reused for x in again.values()) and not TwoPeople.windows and again["cam2"].redetected == d.redetected


def test_stage_start_rule_and_the_chosen_person(stage, seq):
    """cam0 starts on the other person: moved to the three others' person in every frame. With person_boxes on
    the other person in cam0 and cam2, the two views without a box are moved to them instead."""
    TwoPeople.wrong = {0: set(range(T))}
    TwoPeople.hidden = {}
    found = detect.ensure_detected(stage["cfg"](), out_dir=stage["out"])
    assert found["cam0"].redetected == tuple(range(T)) and found["cam0"].dropped == ()
    truth = box_centre_size(person_box(seq.uv25_px[0, 0], seq.conf25[0, 0]))[0]
    np.testing.assert_allclose(_centres(found, "cam0")[0], truth, atol=1e-3)

    TwoPeople.wrong = {0: set(range(T)), 2: set(range(T))}
    boxes = {}
    for v in (0, 2):
        b = person_box(_other(seq, v)[0], seq.conf25[v, 0])
        boxes[f"cam{v}"] = [float(x) for x in b]
    found = detect.ensure_detected(stage["cfg"](boxes=boxes), out_dir=stage["out"])
    assert found["cam0"].redetected == () and found["cam2"].redetected == ()
    assert found["cam1"].redetected == tuple(range(T)) and found["cam3"].redetected == tuple(range(T))
    other = box_centre_size(person_box(_other(seq, 3)[5], seq.conf25[3, 5]))[0]
    np.testing.assert_allclose(_centres(found, "cam3")[5], other, atol=1e-3)
    m = json.loads(detections.manifest_path(found["cam0"].folder).read_text())
    assert m["start_box"] == boxes["cam0"]


def test_stage_two_views_disagree_left_as_detected(stage, caplog):
    TwoPeople.wrong = {0: {4, 5}}
    TwoPeople.hidden = {}
    found = detect.ensure_detected(stage["cfg"](["cam0", "cam2"]), out_dir=stage["out"])
    assert found["cam0"].disagree == (4, 5) and found["cam2"].disagree == (4, 5)
    assert found["cam0"].redetected == () and not TwoPeople.windows
    assert "two views see different people in 2 of" in caplog.text


def test_person_boxes_config_errors(tmp_path):
    base = {"name": "x", "fps": 30.0, "cameras": {"calibration": "c.toml", "primary": "a", "stereo": "b"},
            "keypoints": {"paths": {"a": "a", "b": "b"}}}
    for boxes, says in (({"a": [1, 2, 3]}, "4 numbers"), ({"a": [5, 2, 3, 4]}, "x0 < x1"),
                        ({"a": [1, 2, 3, "4"]}, "4 numbers"), ([1, 2], "must be a table")):
        with pytest.raises(ConfigError) as exc:
            parse_config({**base, "video": {"person_boxes": boxes}}, root=tmp_path, check_files=False)
        assert says in str(exc.value) and "video.person_boxes" in str(exc.value) and "\n" not in str(exc.value)
    cfg = parse_config({**base, "video": {"person_boxes": {"a": [1, 2, 30, 40]}}}, root=tmp_path, check_files=False)
    assert cfg.video.person_boxes["a"] == (1.0, 2.0, 30.0, 40.0)


# --------------------------------------------------------------------------- the shared take

@pytest.mark.shared
def test_shared_openpose_keypoints_are_one_person():
    """The shipped OpenPose keypoints of the 4 views (the subject chosen per view): one person in every frame."""
    if not SHARED.is_dir():
        pytest.skip("../shared/data/pose2sim-balancing not found: the shared recording is needed for this test")
    from tracker.io.calibration import load_calibration
    from tracker.io.keypoints import MODELS, OpenPoseSequence

    cams = load_calibration(SHARED / "calibration.toml")
    views = ["cam_01", "cam_02", "cam_03", "cam_04"]
    rows = list(MODELS["BODY_25"][1])
    uv = np.full((4, 100, 25, 2), np.nan)
    conf = np.zeros((4, 100, 25))
    for i, v in enumerate(views):
        s = OpenPoseSequence(SHARED / "pose" / f"{v.replace('_', '')}_json", "BODY_25B", 0.3)
        for t in range(100):
            uv9, c9 = s.read(t)
            uv[i, t, rows], conf[i, t, rows] = uv9, np.nan_to_num(c9)
    r = check_views([cams[v] for v in views], uv, conf, min_confidence=0.3)
    assert r.decided.all() and not r.inconsistent.any()
