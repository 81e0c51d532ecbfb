"""Keypoint loaders: OpenPose JSON (models, subject following, errors), CSV labels, TRC reference."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from tracker.errors import KeypointsError
from tracker.io.keypoints import (
    KEYPOINT_NAMES,
    MODELS,
    ArraySequence,
    OpenPoseSequence,
    load_csv_labels,
    open_keypoints,
)
from tracker.io.reference import load_reference_trc

SHARED = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "pose2sim-balancing"


@pytest.fixture
def shared() -> Path:
    if not SHARED.is_dir():
        pytest.skip("../shared/data/pose2sim-balancing not found: the shared recording is needed for this test")
    return SHARED


def person(model: str, uv: np.ndarray, conf: np.ndarray) -> dict:
    """An OpenPose person whose KEYPOINT_NAMES joints are uv (9, 2), conf (9,); others unseen."""
    n, idx = MODELS[model]
    kp = np.zeros((n, 3))
    for j, i in enumerate(idx):
        kp[i] = (uv[j, 0], uv[j, 1], conf[j])
    return {"person_id": [-1], "pose_keypoints_2d": kp.ravel().tolist()}


def body(center_x: float, center_y: float = 300.0, scale: float = 1.0) -> np.ndarray:
    """(9, 2) a plausible upper body around a shoulder midpoint."""
    off = np.array([[-90, 150], [-80, 70], [-50, 0], [50, 0], [80, 70], [90, 150], [-15, -90], [15, -90], [0, -70]])
    return np.array([center_x, center_y]) + scale * off.astype(float)


def write_frames(folder: Path, frames: list[list[dict]], name="cam01.{:04d}.json", start=0) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for i, people in enumerate(frames):
        (folder / name.format(start + i)).write_text(json.dumps({"version": 1.3, "people": people}))


@pytest.mark.parametrize("model", list(MODELS))
def test_openpose_models_map_joints(tmp_path, model):
    uv = body(400.0) + np.arange(9)[:, None] * 0.5  # distinct values per joint
    conf = np.linspace(0.5, 0.9, 9)
    write_frames(tmp_path / "v", [[person(model, uv, conf)]])
    seq = OpenPoseSequence(tmp_path / "v", model, 0.3)
    got_uv, got_conf = seq.read(0)
    assert got_uv.shape == (9, 2) and got_conf.shape == (9,)
    np.testing.assert_allclose(got_uv, uv)
    np.testing.assert_allclose(got_conf, conf)


def test_body25b_map_matches_shared_readme():
    # README: 0 Nose, 1 LEye, 2 REye, 5 LShoulder, 6 RShoulder, 7 LElbow, 8 RElbow, 9 LWrist, 10 RWrist
    idx = dict(zip(KEYPOINT_NAMES, MODELS["BODY_25B"][1]))
    assert idx == {"RWrist": 10, "RElbow": 8, "RShoulder": 6, "LShoulder": 5, "LElbow": 7, "LWrist": 9,
                   "REye": 2, "LEye": 1, "Nose": 0}


def test_low_confidence_and_zero_are_nan(tmp_path):
    uv = body(400.0)
    conf = np.full(9, 0.8)
    conf[1] = 0.2  # below min_confidence
    uv[4] = (0.0, 0.0)  # OpenPose "unseen"
    conf[6] = 0.0
    write_frames(tmp_path / "v", [[person("BODY_25B", uv, conf)]])
    got_uv, got_conf = OpenPoseSequence(tmp_path / "v", "BODY_25B", 0.3).read(0)
    for j in (1, 4, 6):
        assert np.all(np.isnan(got_uv[j])) and got_conf[j] == 0.0
    assert np.all(np.isfinite(np.delete(got_uv, [1, 4, 6], axis=0)))


def test_frames_sorted_by_number_and_gaps(tmp_path, caplog):
    folder = tmp_path / "v"
    folder.mkdir()
    for n in (10, 9, 12, 100 - 89):  # 9, 10, 11, 12 written out of order, then remove 11
        (folder / f"run_{n:012d}_keypoints.json").write_text(
            json.dumps({"people": [person("BODY_25", body(100.0 + n), np.full(9, 0.9))]}))
    (folder / f"run_{11:012d}_keypoints.json").unlink()
    seq = OpenPoseSequence(folder, "BODY_25", 0.3)
    assert len(seq) == 4
    assert seq.frame_numbers.tolist() == [9, 10, 11, 12]
    xs, issues = [], []
    with caplog.at_level(logging.DEBUG, logger="tracker.io.keypoints"):
        for uv, conf in seq:
            xs.append(uv[2, 0])
            issues.append(seq.last_issue)
    assert xs[0] == pytest.approx(100 + 9 - 50) and xs[1] == pytest.approx(100 + 10 - 50)
    assert np.isnan(xs[2]) and xs[3] == pytest.approx(100 + 12 - 50)
    assert issues == [None, None, ("no keypoint file", "frame 11"), None]
    # the per-frame detail is DEBUG only: the run groups it into one warning per view
    assert [r.levelno for r in caplog.records if "no file" in r.getMessage()] == [logging.DEBUG]


def test_empty_people_is_nan_with_an_issue(tmp_path, caplog):
    write_frames(tmp_path / "v", [[]])
    seq = OpenPoseSequence(tmp_path / "v", "BODY_25B")
    with caplog.at_level(logging.DEBUG, logger="tracker.io.keypoints"):
        uv, conf = seq.read(0)
    assert np.all(np.isnan(uv)) and np.all(conf == 0)
    assert seq.last_issue is not None and seq.last_issue[0] == "no people"
    assert seq.last_issue[1] == seq.path_of(0).name
    assert [r.levelno for r in caplog.records if "no people" in r.getMessage()] == [logging.DEBUG]


@pytest.mark.parametrize("content, field", [
    ('{"people": [{"pose_keypoints_2d": [1, 2', "invalid JSON"),
    ('[1, 2, 3]', "top level"),
    ('{"people": 3}', "people"),
    ('{"people": [{"pose_keypoints_2d": [1, 2, 3]}]}', "people[0].pose_keypoints_2d: has 3 numbers"),
    ('{"people": [{"pose_keypoints_2d": ' + json.dumps(["a"] * 75) + '}]}', "people[0].pose_keypoints_2d"),
    ('{"people": [{"face": []}]}', "people[0].pose_keypoints_2d"),
])
def test_bad_json_raises_and_read_safe(tmp_path, content, field):
    folder = tmp_path / "v"
    folder.mkdir()
    (folder / "f_0000.json").write_text(content)
    seq = OpenPoseSequence(folder, "BODY_25B")
    with pytest.raises(KeypointsError) as ei:
        seq.read(0)
    assert "f_0000.json" in str(ei.value) and field in str(ei.value)
    uv, conf, err = seq.read_safe(0)
    assert np.all(np.isnan(uv)) and np.all(conf == 0) and err == str(ei.value)


def test_folder_errors(tmp_path):
    with pytest.raises(KeypointsError, match="folder not found"):
        OpenPoseSequence(tmp_path / "nope", "BODY_25B")
    (tmp_path / "empty").mkdir()
    with pytest.raises(KeypointsError, match="no numbered OpenPose"):
        OpenPoseSequence(tmp_path / "empty", "BODY_25B")
    with pytest.raises(KeypointsError, match="model: unknown model"):
        OpenPoseSequence(tmp_path / "empty", "BODY_99")
    d = tmp_path / "dup"
    d.mkdir()
    (d / "a_1.json").write_text('{"people": []}')
    (d / "b_001.json").write_text('{"people": []}')
    with pytest.raises(KeypointsError, match="frame 1 appears twice"):
        OpenPoseSequence(d, "BODY_25B")


def test_subject_acquired_then_followed(tmp_path):
    """A confident bystander appears later; the followed subject stays the subject."""
    frames = []
    rng = np.random.default_rng(0)
    for t in range(30):
        subj = body(300.0 + 3.0 * t) + rng.normal(0, 1.0, (9, 2))
        bystander = body(900.0, scale=0.6)
        c_s = np.full(9, 0.6)
        c_b = np.full(9, 0.95 if t >= 5 else 0.2)  # more confident than the subject after frame 5
        people = [person("BODY_25B", bystander, c_b), person("BODY_25B", subj, c_s)]
        if t % 2:
            people.reverse()  # order in the file changes
        frames.append(people)
    write_frames(tmp_path / "v", frames)
    seq = OpenPoseSequence(tmp_path / "v", "BODY_25B", 0.3)
    xs = np.array([uv[2:4, 0].mean() for uv, _ in seq])
    np.testing.assert_allclose(xs, 300.0 + 3.0 * np.arange(30), atol=5.0)
    assert seq.switches == 0


def test_subject_reacquired_when_lost(tmp_path):
    frames = [[person("BODY_25B", body(300.0), np.full(9, 0.9))],
              [person("BODY_25B", body(900.0), np.full(9, 0.9))]]  # the only person is far away
    write_frames(tmp_path / "v", frames)
    seq = OpenPoseSequence(tmp_path / "v", "BODY_25B")
    seq.read(0)
    uv, _ = seq.read(1)
    assert uv[2, 0] == pytest.approx(850.0)
    assert seq.switches == 1


def test_first_frame_prefers_complete_upper_body(tmp_path):
    partial = body(300.0)
    c_partial = np.full(9, 0.99)
    c_partial[0] = 0.0  # right wrist missing
    full = body(800.0)
    write_frames(tmp_path / "v", [[person("BODY_25B", partial, c_partial), person("BODY_25B", full, np.full(9, 0.5))]])
    uv, _ = OpenPoseSequence(tmp_path / "v", "BODY_25B").read(0)
    assert uv[2, 0] == pytest.approx(750.0)


# ------------------------------------------------------------------------- CSV

CSV = """frame,view,joint,x,y,confidence
0,cam_a,RWrist,10.5,20.25,0.9
0,cam_a,LWrist,30,40,
2,cam_b,RElbow,1,2,0.1
2,cam_a,Nose,,,1
"""


def test_csv_labels(tmp_path):
    p = tmp_path / "l.csv"
    p.write_text(CSV)
    uv, conf = load_csv_labels(p, ["cam_a", "cam_b"], min_confidence=0.05)
    assert uv["cam_a"].shape == (3, 9, 2) and conf["cam_b"].shape == (3, 9)
    np.testing.assert_allclose(uv["cam_a"][0, 0], [10.5, 20.25])
    assert conf["cam_a"][0, 0] == 0.9
    # empty confidence = 0 -> unseen
    assert np.all(np.isnan(uv["cam_a"][0, 5])) and conf["cam_a"][0, 5] == 0
    np.testing.assert_allclose(uv["cam_b"][2, 1], [1, 2])
    assert np.isnan(uv["cam_a"][2, 8]).all()
    assert np.isnan(uv["cam_a"][1]).all()
    uv2, _ = load_csv_labels(p, None, min_confidence=0.5)
    assert sorted(uv2) == ["cam_a", "cam_b"] and np.isnan(uv2["cam_b"][2, 1]).all()


def test_csv_without_confidence_column(tmp_path):
    p = tmp_path / "l.csv"
    p.write_text("view,frame,joint,x,y\ncam,1,LEye,5,6\n")
    uv, conf = load_csv_labels(p, ["cam"])
    assert conf["cam"][1, 7] == 1.0 and uv["cam"][1, 7].tolist() == [5.0, 6.0]


@pytest.mark.parametrize("body_text, match", [
    ("frame,view,joint,x\n", "header lacks column 'y'"),
    ("frame,view,joint,x,y,confidance\n", "header"),
    ("frame,view,joint,x,y\n-1,a,RWrist,1,2\n", "line 2: frame must be an integer"),
    ("frame,view,joint,x,y\n1.5,a,RWrist,1,2\n", "frame"),
    ("frame,view,joint,x,y\n1,a,RHand,1,2\n", "line 2: unknown joint 'RHand'"),
    ("frame,view,joint,x,y\n1,a,RWrist,abc,2\n", "x: line 2: not a number"),
    ("frame,view,joint,x,y\n1,a,RWrist,1,inf\n", "y: line 2: must be finite"),
    ("frame,view,joint,x,y,confidence\n1,a,RWrist,1,2,1.5\n", "confidence"),
    ("frame,view,joint,x,y\n1,a,RWrist,1\n", "line 2: 4 fields"),
    ("frame,view,joint,x,y\n1,,RWrist,1,2\n", "empty view"),
    ("frame,view,joint,x,y\n1,a,RWrist,1,2\n1,a,RWrist,3,4\n", "line 3: frame 1 view a joint RWrist already"),
    ("frame,view,joint,x,y\n99999999,a,RWrist,1,2\n", "exceeds"),
    ("", "empty file"),
    ("frame,view,joint,x,y\n1,a,RWrist,1,2\n", "no labels for view 'b'"),
])
def test_csv_bad(tmp_path, body_text, match):
    p = tmp_path / "l.csv"
    p.write_text(body_text)
    with pytest.raises(KeypointsError, match=match) as ei:
        load_csv_labels(p, ["a", "b"] if "view 'b'" in match else None)
    assert str(p) in str(ei.value)


def test_open_keypoints_both_formats(tmp_path):
    write_frames(tmp_path / "v1", [[person("COCO-18", body(200.0), np.full(9, 0.9))]] * 3)
    cfg = SimpleNamespace(format="openpose", model="COCO-18", min_confidence=0.3, paths={"v1": tmp_path / "v1"}, csv=None)
    seqs = open_keypoints(cfg, ["v1"])
    assert len(seqs["v1"]) == 3 and seqs["v1"].read(2)[0][2, 0] == pytest.approx(150.0)
    with pytest.raises(KeypointsError, match="keypoints.paths.v2"):
        open_keypoints(cfg, ["v2"])
    p = tmp_path / "l.csv"
    p.write_text(CSV)
    cfg = SimpleNamespace(format="csv", model="BODY_25B", min_confidence=0.3, paths={}, csv=p)
    seqs = open_keypoints(cfg, ["cam_a", "cam_b"])
    assert isinstance(seqs["cam_a"], ArraySequence) and len(seqs["cam_b"]) == 3
    uv, conf, err = seqs["cam_a"].read_safe(0)
    assert err is None and uv[0].tolist() == [10.5, 20.25]
    assert np.isnan(seqs["cam_b"].read(2)[0][1]).all()  # confidence 0.1 < 0.3


# ------------------------------------------------------------------------- TRC

def write_trc(path: Path, names: list[str], xyz: np.ndarray, units: str = "m") -> None:
    T, M, _ = xyz.shape
    lines = ["PathFileType\t4\t(X/Y/Z)\tx.trc",
             "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
             f"60\t60\t{T}\t{M}\t{units}\t60\t0\t{T}",
             "Frame#\tTime\t" + "\t\t\t".join(names) + "\t\t",
             "\t\t" + "\t".join(f"X{i + 1}\tY{i + 1}\tZ{i + 1}" for i in range(M))]
    for t in range(T):
        lines.append(f"{t + 1}\t{t / 60}\t" + "\t".join("" if np.isnan(v) else repr(float(v)) for v in xyz[t].ravel()))
    path.write_text("\n".join(lines) + "\n")


def test_trc_axes_and_units(tmp_path):
    xyz = np.arange(2 * 3 * 3, dtype=float).reshape(2, 3, 3)
    xyz[1, 2] = np.nan
    p = tmp_path / "r.trc"
    write_trc(p, ["A", "B", "C"], xyz, units="mm")
    frames, names, world = load_reference_trc(p)
    assert frames.tolist() == [1, 2] and names.tolist() == ["A", "B", "C"]
    assert world.shape == (2, 3, 3)
    np.testing.assert_allclose(world[0, 1], np.array([xyz[0, 1, 2], xyz[0, 1, 0], xyz[0, 1, 1]]) / 1000)
    assert np.isnan(world[1, 2]).all()
    _, _, raw = load_reference_trc(p, axes="world")
    np.testing.assert_allclose(raw[0], xyz[0] / 1000)


@pytest.mark.parametrize("edit, match", [
    (lambda ls: ls[:3], "5-line header"),
    (lambda ls: ls[:3] + ["Time\tFrame#"] + ls[4:], "line 4 must start with Frame#"),
    (lambda ls: ls[:5] + ["x\t0\t1\t2\t3"], "line 6: frame must be an integer"),
    (lambda ls: ls[:5] + ["1\t0\t1\tfoo\t3"], "A.Y"),
    (lambda ls: ls[:5], "no data rows"),
    (lambda ls: ls[:2] + [ls[2].replace("\tm\t", "\tinch\t")] + ls[3:], "unknown units"),
])
def test_trc_bad(tmp_path, edit, match):
    p = tmp_path / "r.trc"
    write_trc(p, ["A"], np.zeros((2, 1, 3)))
    p.write_text("\n".join(edit(p.read_text().splitlines())) + "\n")
    with pytest.raises(KeypointsError, match=match) as ei:
        load_reference_trc(p)
    assert str(p) in str(ei.value)


# ------------------------------------------------------------------------- shared data

@pytest.mark.shared
def test_shared_100_frames_per_view_and_stable_subject(shared):
    for c in ("01", "02", "03", "04"):
        seq = OpenPoseSequence(shared / "pose" / f"cam{c}_json", "BODY_25B", 0.3)
        assert len(seq) == 100 and seq.frame_numbers[0] == 0
        mids = []
        for uv, conf in seq:
            assert uv.shape == (9, 2) and conf.shape == (9,)
            mids.append(np.nanmean(uv[2:4], axis=0))
        mids = np.array(mids)
        assert np.isfinite(mids).all()
        jumps = np.linalg.norm(np.diff(mids, axis=0), axis=1)
        # at 60 fps the shoulders' midpoint of one person moves a few pixels per frame
        assert jumps.max() < 25.0, (c, jumps.max())  # measured 11 to 17 px
        assert seq.switches == 0


@pytest.mark.shared
def test_shared_trc_reprojects_near_detections(shared):
    from tracker.io.calibration import load_calibration

    frames, names, xyz = load_reference_trc(shared / "reference" / "triangulated-4cam.trc")
    assert xyz.shape == (100, 21, 3) and frames.tolist() == list(range(1, 101))
    for m in ("RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist", "Neck", "Head", "Nose"):
        assert m in names
    cams = load_calibration(shared / "calibration.toml")
    idx = [list(names).index(n) for n in KEYPOINT_NAMES[:6]]
    for view, c in (("cam_01", "01"), ("cam_04", "04")):
        seq = OpenPoseSequence(shared / "pose" / f"cam{c}_json", "BODY_25B", 0.3)
        err = []
        for t in range(0, 100, 5):
            uv, _ = seq.read(t)
            err.append(np.linalg.norm(cams[view].project(xyz[t, idx]) - uv[:6], axis=1))
        err = np.array(err)
        # the README: a few px to about 20 px; medians measured 6 to 10 px
        assert np.nanmedian(err) < 15.0, (view, np.nanmedian(err))


def test_a_view_folder_error_names_its_config_key(tmp_path):
    (tmp_path / "empty").mkdir()
    cfg = SimpleNamespace(format="openpose", paths={"cam_02": tmp_path / "empty"}, model="BODY_25B",
                          min_confidence=0.3)
    with pytest.raises(KeypointsError) as ei:
        open_keypoints(cfg, ["cam_02"])
    assert str(ei.value) == f"{tmp_path / 'empty'}: keypoints.paths.cam_02: no numbered OpenPose *.json files"


def test_garbage_pixels_are_unseen_and_said(tmp_path):
    uv, conf = body(400.0), np.full(9, 0.8)
    bad = uv.copy()
    bad[1] = (1e12, -1e12)                        # RElbow at 1e12 px, confident
    write_frames(tmp_path / "v", [[person("BODY_25B", uv, conf)], [person("BODY_25B", bad, conf)]])
    seq = OpenPoseSequence(tmp_path / "v", "BODY_25B", 0.3)
    seq.read(0)
    assert seq.last_issue is None
    got_uv, got_conf = seq.read(1)
    assert np.isnan(got_uv[1]).all() and got_conf[1] == 0.0 and np.isfinite(got_uv[[0, 2]]).all()
    assert seq.last_issue == ("keypoints beyond 1e+06 px or not finite", "cam01.0001.json")


def test_views_whose_files_start_at_different_frame_numbers_are_aligned_by_number(tmp_path, caplog):
    # cam_04's files start at frame 10: its frame t is frame number t there too, the first ten unseen
    uv, conf = body(400.0), np.full(9, 0.8)
    write_frames(tmp_path / "a", [[person("BODY_25B", uv + t, conf)] for t in range(20)])
    write_frames(tmp_path / "b", [[person("BODY_25B", uv + t, conf)] for t in range(10, 20)], start=10)
    cfg = SimpleNamespace(format="openpose", paths={"cam_01": tmp_path / "a", "cam_04": tmp_path / "b"},
                          model="BODY_25B", min_confidence=0.3)
    with caplog.at_level(logging.WARNING):
        seqs = open_keypoints(cfg, ["cam_01", "cam_04"])
    assert len(seqs["cam_01"]) == len(seqs["cam_04"]) == 20
    assert np.isnan(seqs["cam_04"].read(3)[0]).all() and seqs["cam_04"].last_issue[0] == "no keypoint file"
    assert np.array_equal(seqs["cam_04"].read(12)[0], seqs["cam_01"].read(12)[0])   # the same frame
    assert any("cam_04 at 10; the others at 0" in r.getMessage() for r in caplog.records)


def test_body25_files_read_as_body25b_are_named(tmp_path, shared):
    """BODY_25 files (OpenPose's default) under the default keypoints.model = BODY_25B: their hips and
    knees were read as the arms, the views agreed, and the run said 'a person of 248-300 cm ... widen
    the height range' (a new user's sweep). Their keypoint 1, the neck, sits at the shoulders' midpoint:
    one line says so. The shared BODY_25B files, and BODY_25 files read as BODY_25, say nothing."""
    rng = np.random.default_rng(0)
    frames = []
    for t in range(12):
        uv = body(400.0 + 3 * t) + rng.normal(0.0, 2.0, (9, 2))
        p = person("BODY_25", uv, np.full(9, 0.8))
        k = np.asarray(p["pose_keypoints_2d"]).reshape(25, 3)
        k[1] = (*(0.5 * (k[2, :2] + k[5, :2]) + rng.normal(0.0, 3.0, 2)), 0.8)   # the neck, as OpenPose puts it
        frames.append([{**p, "pose_keypoints_2d": k.ravel().tolist()}])
    write_frames(tmp_path / "v", frames)
    said = OpenPoseSequence(tmp_path / "v", "BODY_25B", 0.3).model_doubt()
    assert said.startswith("the files look like BODY_25, not keypoints.model = BODY_25B: their keypoint 1 sits 0.0")
    assert said.endswith('(median of 12 frames; BODY_25\'s neck sits there, BODY_25B\'s left eye does not); '
                         'set keypoints.model = "BODY_25"'), said
    assert OpenPoseSequence(tmp_path / "v", "BODY_25", 0.3).model_doubt() == ""
    for c in "1234":
        assert OpenPoseSequence(shared / "pose" / f"cam0{c}_json", "BODY_25B", 0.3).model_doubt() == ""
