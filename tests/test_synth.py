"""Tests of tracker.synthetic (rig, motion, body, sequence, writer, render): ground truth, keypoints, files, images."""

from __future__ import annotations

import hashlib
import json
import time
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tracker.errors import InputError
from tracker.geometry.skeleton import JOINT_NAMES, Proportions
from tracker.io.calibration import load_toml_calibration
from tracker.io.keypoints import KEYPOINT_NAMES, OpenPoseSequence
from tracker.io.reference import load_reference_trc
from tracker.synthetic import sequence, writer
from tracker.synthetic.body import BODY25_NAMES
from tracker.synthetic.motion import MotionSpec, elbow_flexion, make_motion
from tracker.synthetic.render import iter_frames, render_frame
from tracker.synthetic.rig import RigSpec, make_rig
from tracker.synthetic.sequence import make_sequence
from tracker.synthetic.writer import write_keypoints_only, write_recording

SKIN_LO = np.array([0, 135, 80], np.uint8)   # YCrCb box of tracker.measure.detectors.HandParams
SKIN_HI = np.array([255, 180, 130], np.uint8)


def skin(img: np.ndarray) -> np.ndarray:
    return cv2.inRange(cv2.cvtColor(img, cv2.COLOR_BGR2YCrCb), SKIN_LO, SKIN_HI) > 0


def tree_digest(root: Path) -> dict[str, str]:
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def seq():
    return make_sequence(RigSpec(n_views=3), MotionSpec(frames=90, hidden_hand=(40, 60)), seed=4)


# ------------------------------------------------------------------------- specs and rig
@pytest.mark.parametrize("make, field", [
    (lambda: MotionSpec(frames=0), "frames"),
    (lambda: MotionSpec(height_cm=50.0), "height_cm"),
    (lambda: MotionSpec(fps=0.0), "fps"),
    (lambda: MotionSpec(hidden_hand=(5, 5)), "hidden_hand"),
    (lambda: MotionSpec(hidden_side="both"), "hidden_side"),
    (lambda: RigSpec(n_views=9), "n_views"),
    (lambda: RigSpec(image_wh=(640,)), "image_wh"),
    (lambda: RigSpec(distance_m=-1.0), "distance_m"),
])
def test_specs_reject_bad_values(make, field):
    with pytest.raises(InputError, match=field):
        make()


def test_bad_noise_and_seed_rejected():
    with pytest.raises(InputError, match="pixel_noise_px"):
        make_sequence(motion=MotionSpec(frames=2), pixel_noise_px=-1.0)
    with pytest.raises(InputError, match="seed"):
        make_sequence(motion=MotionSpec(frames=2), seed=-3)


def test_rig_geometry():
    spec = RigSpec(n_views=4, baseline_m=0.2, distance_m=3.0, camera_height_m=1.4)
    cams = make_rig(spec, np.random.default_rng(0))
    assert [c.name for c in cams] == ["cam0", "cam1", "cam2", "cam3"]
    np.testing.assert_allclose(cams[0].center, [-0.1, -3.0, 1.4], atol=1e-12)
    np.testing.assert_allclose(cams[1].center, [0.1, -3.0, 1.4], atol=1e-12)
    np.testing.assert_allclose(cams[0].forward, [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(cams[1].R, cams[0].R, atol=1e-12)  # rectified pair
    for c in cams:
        assert c.size_wh == (640, 480)
        # a point at the person's centre, camera height, projects to the image centre column
        uv = c.project(np.array([c.center[0] if c.name in ("cam0", "cam1") else 0.0, 0.0, 1.4]))
        np.testing.assert_allclose(uv, [319.5, 239.5], atol=1e-9)
    for c in cams[2:]:
        np.testing.assert_allclose(np.linalg.norm(c.center[:2]), 3.0, atol=1e-9)
    # jitter moves the cameras, and uses the rng deterministically
    j1 = make_rig(RigSpec(jitter_deg=1.0, jitter_m=0.01), np.random.default_rng(5))
    j2 = make_rig(RigSpec(jitter_deg=1.0, jitter_m=0.01), np.random.default_rng(5))
    assert not np.allclose(j1[0].R, cams[0].R)
    np.testing.assert_array_equal(j1[1].t, j2[1].t)


def test_shapes(seq):
    T, V = 90, 3
    assert seq.joints.shape == (T, 7, 3) and seq.eyes.shape == (T, 2, 3)
    assert seq.uv_px.shape == (V, T, 9, 2) and seq.conf.shape == (V, T, 9)
    assert seq.hand_visible.shape == (V, T, 2) and seq.hand_visible.dtype == bool
    assert seq.uv25_px.shape == (V, T, 25, 2) and seq.points25.shape == (T, 25, 3)
    assert seq.joints.dtype == np.float64 and np.all(np.isfinite(seq.joints))
    assert seq.L == pytest.approx(175.0 / 180.0) and seq.fps == 30.0
    # uv_px is the keypoints_io subset of the BODY_25 keypoints
    idx = [BODY25_NAMES.index(n) for n in KEYPOINT_NAMES]
    np.testing.assert_array_equal(seq.uv_px, seq.uv25_px[:, :, idx])
    # Neck is the shoulder midpoint
    np.testing.assert_allclose(seq.joints[:, 6], 0.5 * (seq.joints[:, 2] + seq.joints[:, 3]), atol=1e-12)
    # conf is 0 exactly where the keypoint is NaN
    nan = np.isnan(seq.uv_px[..., 0])
    assert np.all(seq.conf[nan] == 0) and np.all((seq.conf[~nan] >= 0.5) & (seq.conf[~nan] <= 1.0))


def test_make_motion_matches_sequence():
    m = MotionSpec(frames=30)
    joints, eyes = make_motion(m, np.random.default_rng(7))
    assert joints.shape == (30, 7, 3) and eyes.shape == (30, 2, 3)
    j2, _ = make_motion(m, np.random.default_rng(7))
    np.testing.assert_array_equal(joints, j2)
    j3, _ = make_motion(m, np.random.default_rng(8))
    assert np.abs(joints - j3).max() > 0.01


# ------------------------------------------------------------------------- motion properties
@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 10_000), height=st.floats(150.0, 200.0),
       fore=st.floats(24.0, 32.0), upper=st.floats(32.0, 40.0), shoulders=st.floats(40.0, 52.0))
def test_bone_lengths_exact_and_constant(seed, height, fore, upper, shoulders):
    prop = Proportions(fore, upper, shoulders)
    joints, _ = make_motion(MotionSpec(height_cm=height, frames=200, proportions=prop, hidden_hand=(50, 90)),
                            np.random.default_rng(seed))
    bones = np.linalg.norm(joints[:, [0, 1, 2, 3, 4]] - joints[:, [1, 2, 3, 4, 5]], axis=-1)
    np.testing.assert_allclose(bones, np.broadcast_to(height / 180.0 * prop.chain_m(), bones.shape), rtol=0, atol=1e-9)


def _torso_local(seq_, pts):
    """World points (T, K, 3) -> torso frame (right, forward, up) relative to the neck point."""
    return np.einsum("tdk,tpd->tpk", seq_.torso_R, pts - seq_.joints[:, 6:7])


@settings(max_examples=6, deadline=None)
@given(seed=st.integers(0, 10_000), side=st.sampled_from(["left", "right"]))
def test_poses_plausible(seed, side):
    m = MotionSpec(frames=900, hidden_hand=(300, 420), hidden_side=side)
    s = make_sequence(RigSpec(), m, seed=seed)
    J = s.joints
    flex = np.degrees(elbow_flexion(J))
    assert flex.min() >= 0.0 and flex.max() <= 150.0
    # shoulders face the camera within 30 degrees (the shoulder line's normal vs the ray to camera 0)
    sh = J[:, 3] - J[:, 2]
    normal = np.stack([sh[:, 1], -sh[:, 0]], axis=1)  # horizontal, pointing toward -Y (the rig)
    to_cam = s.cameras[0].center[:2] - J[:, 6, :2]
    cosang = np.sum(normal * to_cam, axis=1) / (np.linalg.norm(normal, axis=1) * np.linalg.norm(to_cam, axis=1))
    assert np.degrees(np.arccos(cosang)).max() < 30.0
    # realistic speeds: wrists peak between 0.5 and 4.5 m/s (a quick swing of the hand behind the
    # back, HIDE_RAMP_S = 1.5 s, reaches ~4 m/s), elbows slower
    v = np.linalg.norm(np.diff(J, axis=0), axis=-1) * s.fps
    assert 0.5 < v[:, [0, 5]].max() < 4.5 and v[:, [1, 4]].max() < 2.5
    assert v[:, [2, 3, 6]].max() < 0.5  # the torso only sways
    # the wrists never enter the torso (box: half width 0.16-0.22 m, half depth 0.1 m, 0.52 m long)
    loc = _torso_local(s, J[:, [0, 5]]) / s.L
    inside = (np.abs(loc[..., 0]) < 0.15) & (np.abs(loc[..., 1]) < 0.09) & (loc[..., 2] < 0.0) & (loc[..., 2] > -0.5)
    assert not inside.any()
    # head above the shoulders, eyes in front of the head centre
    assert np.all(s.eyes[..., 2] > J[:, None, 6, 2] + 0.15)
    # the arms come toward the camera (mirror branches near): a wrist 30 cm nearer than its shoulder
    depth = s.cameras[0].depth(J)
    assert (depth[:, 2] - depth[:, 0]).max() > 0.3 or (depth[:, 3] - depth[:, 5]).max() > 0.3
    # the hidden hand is behind the back while hidden
    k = 0 if side == "right" else 5
    assert np.all(_torso_local(s, J[:, [k]])[300:420, :, 1] < -0.05)


# ------------------------------------------------------------------------- keypoints
def test_keypoints_within_noise(seq):
    for v, cam in enumerate(seq.cameras):
        truth = cam.project(seq.points25)
        err = seq.uv25_px[v] - truth
        ok = np.isfinite(err)
        assert ok.mean() > 0.5
        assert np.abs(err[ok]).max() < 5 * 0.5
        assert np.std(err[ok]) == pytest.approx(0.5, rel=0.15)
    s0 = make_sequence(RigSpec(), MotionSpec(frames=10), pixel_noise_px=0.0, seed=1)
    np.testing.assert_allclose(s0.uv_px[0, :, :6], s0.cameras[0].project(s0.joints[:, :6]), atol=1e-9)
    # with lens distortion the keypoints are raw (distorted) pixels
    sd = make_sequence(RigSpec(k1=-0.1), MotionSpec(frames=10), pixel_noise_px=0.0, seed=1)
    assert sd.cameras[0].has_distortion
    np.testing.assert_allclose(sd.uv_px[1, :, :6], sd.cameras[1].project(sd.joints[:, :6]), atol=1e-9)
    assert np.abs(sd.uv_px[0, :, :6] - s0.uv_px[0, :, :6]).max() > 1.0


def test_hidden_hand_is_nan_everywhere(seq):
    wrist_l = KEYPOINT_NAMES.index("LWrist")
    assert np.all(np.isnan(seq.uv_px[:, 40:60, wrist_l]))
    assert np.all(seq.conf[:, 40:60, wrist_l] == 0.0)
    assert not seq.hand_visible[:, 40:60, 1].any()
    assert np.all(seq.hidden[40:60, 1]) and not seq.hidden[:40, 1].any() and not seq.hidden[:, 0].any()
    # the right hand and the other keypoints of the primary view stay visible
    assert seq.hand_visible[0, 40:60, 0].all()
    assert np.isfinite(seq.uv_px[0, 40:60, KEYPOINT_NAMES.index("LShoulder")]).all()


# ------------------------------------------------------------------------- files
def _small(frames=12, **kw):
    return make_sequence(RigSpec(), MotionSpec(frames=frames, hidden_hand=(4, 8)), seed=11, **kw)


def test_write_is_deterministic(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    s = _small()
    write_recording(s, a, name="x", spurious_rate=0.3)
    write_recording(_small(), b, name="x", spurious_rate=0.3)
    da, db = tree_digest(a), tree_digest(b)
    assert "videos/cam0.mp4" in da and "pose/cam1_json/cam1.0011.json" in da and "reference.npz" in da
    assert da.pop("recording.toml") != db.pop("recording.toml")  # it names its own folder
    assert (a / "recording.toml").read_text().replace(a.as_posix(), "D") == \
        (b / "recording.toml").read_text().replace(b.as_posix(), "D")
    assert da == db
    c = tmp_path / "c"
    write_recording(make_sequence(RigSpec(), MotionSpec(frames=12, hidden_hand=(4, 8)), seed=12), c, name="x")
    assert tree_digest(c)["pose/cam0_json/cam0.0000.json"] != da["pose/cam0_json/cam0.0000.json"]
    # the video reads back: right size, frame count, and the first frame is close to the render
    cap = cv2.VideoCapture(str(a / "videos" / "cam0.mp4"))
    frames = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        frames.append(img)
    cap.release()
    assert len(frames) == 12 and frames[0].shape == (480, 640, 3)
    assert np.abs(frames[0].astype(int) - render_frame(s, 0, 0).astype(int)).mean() < 3.0


def test_streaming_writer_equals_in_memory(tmp_path, monkeypatch):
    monkeypatch.setattr(sequence, "CHUNK_FRAMES", 7)  # several chunks with a short recording
    rig, mot = RigSpec(n_views=3), MotionSpec(frames=20, hidden_hand=(3, 9))
    write_recording(make_sequence(rig, mot, seed=3), tmp_path / "mem", images=False, name="r",
                    spurious_rate=0.5)
    write_keypoints_only(rig, mot, tmp_path / "stream", seed=3, name="r", spurious_rate=0.5)
    dm = tree_digest(tmp_path / "mem")
    dm.pop("recording.toml")  # holds its own folder's paths
    ds = tree_digest(tmp_path / "stream")
    ds.pop("recording.toml")
    assert dm == ds and len(dm) == 3 * 20 + 3
    # the chunk size changes nothing but the noise draw layout: shapes and truth are the same
    s7 = make_sequence(rig, mot, seed=3)
    monkeypatch.setattr(sequence, "CHUNK_FRAMES", 1000)
    np.testing.assert_array_equal(make_sequence(rig, mot, seed=3).joints, s7.joints)


def test_openpose_json_layout(tmp_path):
    s = _small()
    write_recording(s, tmp_path, images=False, spurious_rate=1.0)
    files = sorted((tmp_path / "pose" / "cam0_json").glob("*.json"))
    assert [f.name for f in files[:2]] == ["cam0.0000.json", "cam0.0001.json"] and len(files) == 12
    n_first = 0
    for t, f in enumerate(files):
        data = json.loads(f.read_text())
        assert len(data["people"]) == 2
        confs = [np.mean(np.array(p["pose_keypoints_2d"]).reshape(25, 3)[:, 2]) for p in data["people"]]
        subject = int(np.argmax(confs))
        n_first += subject == 0
        kp = np.array(data["people"][subject]["pose_keypoints_2d"]).reshape(25, 3)
        other = np.array(data["people"][1 - subject]["pose_keypoints_2d"]).reshape(25, 3)
        assert other[:, 2].max() < 0.4
        for name, j in (("RWrist", 4), ("RElbow", 3), ("RShoulder", 2), ("LShoulder", 5), ("LElbow", 6),
                        ("REye", 15), ("LEye", 16), ("Nose", 0)):
            want = s.uv_px[0, t, KEYPOINT_NAMES.index(name)]
            if np.isfinite(want).all():
                np.testing.assert_allclose(kp[j, :2], want, atol=1e-3)
            else:
                assert kp[j].tolist() == [0.0, 0.0, 0.0]
        np.testing.assert_allclose(kp[1, :2], s.cameras[0].project(s.joints[t, 6]), atol=3.0)  # Neck
        assert kp[8, 1] > kp[1, 1]  # MidHip below the neck in the image
        if 4 <= t < 8 or not s.hand_visible[0, t, 1]:
            assert kp[7].tolist() == [0.0, 0.0, 0.0]  # hidden left wrist, as OpenPose writes it
        else:
            assert kp[7, 2] > 0.5
    assert 0 < n_first < 12  # the subject is not always listed first


def test_keypoints_loader_reads_the_subject(tmp_path):
    s = _small()
    write_recording(s, tmp_path, images=False, spurious_rate=0.5)
    ops = OpenPoseSequence(tmp_path / "pose" / "cam1_json", "BODY_25", 0.3)
    assert len(ops) == 12
    for t in range(12):
        uv, conf = ops.read(t)
        np.testing.assert_allclose(uv, s.uv_px[1, t], atol=1e-3)


def test_calibration_and_reference_reload(tmp_path):
    s = _small()
    write_recording(s, tmp_path, images=False, name="demo")
    cams = load_toml_calibration(tmp_path / "calibration.toml")
    assert list(cams) == ["cam0", "cam1"]
    for c in s.cameras:
        np.testing.assert_allclose(cams[c.name].K, c.K)
        np.testing.assert_allclose(cams[c.name].R, c.R, atol=1e-12)
        np.testing.assert_allclose(cams[c.name].t, c.t, atol=1e-12)
    ref = np.load(tmp_path / "reference.npz")
    np.testing.assert_array_equal(ref["joints"], s.joints)
    np.testing.assert_array_equal(ref["eyes"], s.eyes)
    assert float(ref["L"]) == s.L and float(ref["fps"]) == 30.0
    np.testing.assert_array_equal(ref["proportions"], [28.26, 36.9, 47.52])
    assert tuple(ref["joint_names"]) == JOINT_NAMES
    frames, names, xyz = load_reference_trc(tmp_path / "reference.trc", axes="pose2sim-yup")
    assert list(names) == list(JOINT_NAMES) + ["REye", "LEye"]
    np.testing.assert_array_equal(frames, np.arange(1, 13))
    np.testing.assert_allclose(xyz[:, :7], s.joints, atol=1e-6)
    line6 = (tmp_path / "reference.trc").read_text().splitlines()[5].split("\t")
    assert float(line6[2]) == pytest.approx(s.joints[0, 0, 1], abs=1e-6)  # TRC X = world Y


def test_recording_toml(tmp_path, monkeypatch):
    s = _small(frames=3)
    cfg = write_recording(s, tmp_path / "rec", image_format="folder", name="synthetic")
    data = tomllib.loads(cfg.read_text())
    assert set(data) == {"name", "fps", "cameras", "keypoints", "video", "skeleton", "measurements", "reference"}
    assert data["name"] == "synthetic" and data["fps"] == 30.0
    assert data["cameras"] == {"calibration": (tmp_path / "rec" / "calibration.toml").resolve().as_posix(),
                               "primary": "cam0", "stereo": "cam1"}
    assert data["keypoints"]["format"] == "openpose" and data["keypoints"]["model"] == "BODY_25"
    assert data["keypoints"]["min_confidence"] == 0.3
    assert set(data["keypoints"]["paths"]) == {"cam0", "cam1"}
    assert Path(data["video"]["paths"]["cam1"]).is_dir()
    assert (Path(data["video"]["paths"]["cam1"]) / "0002.png").is_file()
    assert data["skeleton"] == {"height_min_cm": 150.0, "height_max_cm": 200.0}
    assert data["measurements"] == {"joints": "primary", "wrists": "hands", "neck": "eyes", "pixel_noise_px": 0.5}
    assert data["reference"]["axes"] == "world" and Path(data["reference"]["path"]).is_file()
    # inside the repository: paths relative to its root; keypoints only: wrists from keypoints, no [video]
    monkeypatch.setattr(writer, "_REPO_ROOT", tmp_path.resolve())
    data = tomllib.loads(write_recording(s, tmp_path / "inrepo", images=False).read_text())
    assert data["cameras"]["calibration"] == "inrepo/calibration.toml"
    assert data["keypoints"]["paths"]["cam0"] == "inrepo/pose/cam0_json"
    assert "video" not in data and data["measurements"]["wrists"] == "keypoints"
    assert data["name"] == "inrepo"


# ------------------------------------------------------------------------- rendering
def test_render_skin_at_visible_hands_only(seq):
    cam = seq.cameras[0]
    checked_visible = checked_hidden = 0
    for t in (10, 30, 50):
        img = render_frame(seq, 0, t)
        assert img.shape == (480, 640, 3) and img.dtype == np.uint8
        sk = skin(img)
        assert not sk[:40].any() and not sk[:, :40].any()  # plain background
        for s in (0, 1):
            u, v = np.round(cam.project(seq.hands[t, s])).astype(int)
            if seq.hidden[t, s]:
                assert not sk[v - 6:v + 7, u - 6:u + 7].any()
                checked_hidden += 1
            elif seq.hand_visible[0, t, s]:
                assert sk[v - 1:v + 2, u - 1:u + 2].all()
                checked_visible += 1
        # the face is skin, with dark pupils at the eyes
        u, v = np.round(cam.project(seq.head_center[t])).astype(int)
        assert sk[v - 2:v + 3, u - 2:u + 3].mean() > 0.5
        gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        for e in range(2):
            eu, ev = np.round(cam.project(seq.eyes[t, e])).astype(int)
            assert gray[ev, eu] < 60
        # the torso is clothed (not skin)
        tu, tv = np.round(cam.project(seq.joints[t, 6] - 0.25 * seq.torso_R[t, :, 2])).astype(int)
        assert not sk[tv, tu]
    assert checked_visible >= 4 and checked_hidden == 1


def test_hand_visible_agrees_with_render(seq):
    """hand_visible (geometry: hidden, torso and leg occlusion) matches skin in the rendered images."""
    mismatch = total = 0
    for v, cam in enumerate(seq.cameras):
        for t, img in zip(range(0, 90, 6), iter_frames(seq, v, range(0, 90, 6))):
            sk = skin(img)
            for s in (0, 1):
                u, w = np.round(cam.project(seq.hands[t, s])).astype(int)
                if not (2 <= u < 638 and 2 <= w < 478):
                    continue
                total += 1
                mismatch += bool(sk[w - 2:w + 3, u - 2:u + 3].mean() > 0.5) != bool(seq.hand_visible[v, t, s])
    assert total > 60 and mismatch <= 2


def test_render_haar_face():
    s = make_sequence(RigSpec(), MotionSpec(frames=1), seed=2)
    img = render_frame(s, 0, 0)
    u, v = np.round(s.cameras[0].project(s.head_center[0])).astype(int)
    roi = cv2.cvtColor(img[v - 80:v + 80, u - 80:u + 80], cv2.COLOR_BGR2GRAY)
    cc = cv2.CascadeClassifier(cv2.data.haarcascades + "haarcascade_frontalface_default.xml")
    faces = cc.detectMultiScale(roi, 1.1, 4, minSize=(20, 20))
    assert len(faces) == 1
    x, y, w, h = faces[0]
    assert abs(x + w / 2 - 80) < 10 and abs(y + h / 2 - 80) < 12


def test_render_speed(seq):
    frames = list(range(30))
    list(iter_frames(seq, 0, frames[:2]))  # warm up
    t0 = time.process_time()   # CPU time: the wall clock also measures the shared machine's other jobs
    imgs = list(iter_frames(seq, 0, frames))
    per_frame = (time.process_time() - t0) / len(frames)
    assert len(imgs) == 30 and per_frame < 0.02  # target 5 ms; generous on a shared machine
    assert not np.array_equal(imgs[0], imgs[29])


def test_render_rejects_bad_view_and_frame(seq):
    with pytest.raises(InputError, match="view"):
        render_frame(seq, 5, 0)
    with pytest.raises(InputError, match="frame"):
        render_frame(seq, 0, 1000)
