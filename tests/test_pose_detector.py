"""The detection stage (issue 27, item 1): mediapipe's landmarks as OpenPose BODY_25, the JSON written and read
back by the project's own reader, the manifest's reuse, the errors, the config's ``keypoints.format = "detect"``,
``tracker detect``, and the real detector on 10 frames of a shared video (skipped without ../shared or mediapipe).

Everything but the last test runs without mediapipe: a fake detector stands in (``tracker.run.detect.make_detector``).
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from tracker.errors import ConfigError, KeypointsError, MediaError, TrackerError
from tracker.io import detections
from tracker.io.config import parse_config
from tracker.io.keypoints import KEYPOINT_NAMES, MODELS, OpenPoseSequence, open_keypoints
from tracker.measure import pose_detector
from tracker.measure.pose_detector import BODY25_NAMES, MP_TO_BODY25, N_BODY25, landmarks_to_body25
from tracker.run import detect
from detector_fakes import FakeDetector, need_real_detector

SHARED = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "pose2sim-balancing"
W, H, N = 64, 48, 6

#: mediapipe's BlazePose landmark names, by index (its documentation's list)
MP_NAMES = ("nose", "left_eye_inner", "left_eye", "left_eye_outer", "right_eye_inner", "right_eye", "right_eye_outer",
            "left_ear", "right_ear", "mouth_left", "mouth_right", "left_shoulder", "right_shoulder", "left_elbow",
            "right_elbow", "left_wrist", "right_wrist", "left_pinky", "right_pinky", "left_index", "right_index",
            "left_thumb", "right_thumb", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle",
            "right_ankle", "left_heel", "right_heel", "left_foot_index", "right_foot_index")


# --------------------------------------------------------------------------- the mapping (pure)

def _snake(name: str) -> str:
    """OpenPose's ``RShoulder`` -> mediapipe's ``right_shoulder``."""
    side = {"R": "right_", "L": "left_"}[name[0]]
    return side + name[1:].lower()


def test_tracker_joints_map_to_the_same_named_landmarks():
    """Each of the tracker's 9 joints, through BODY_25's index map, is mediapipe's landmark of that name."""
    rows = MODELS["BODY_25"][1]
    for name, row in zip(KEYPOINT_NAMES, rows):
        assert BODY25_NAMES[row] == name
        src = MP_TO_BODY25[row]
        assert MP_NAMES[src] == ("nose" if name == "Nose" else _snake(name)), name


def test_landmarks_to_body25_pixels_confidence_and_midpoints():
    rng = np.random.default_rng(3)
    xy = rng.uniform(-0.1, 1.1, (33, 2))
    vis = rng.uniform(0, 1, 33)
    uv, conf = landmarks_to_body25(xy, vis, 1080, 1920)
    assert uv.shape == (N_BODY25, 2) and conf.shape == (N_BODY25,)
    px = xy * [1080, 1920]
    np.testing.assert_allclose(uv[BODY25_NAMES.index("RWrist")], px[16])
    np.testing.assert_allclose(uv[BODY25_NAMES.index("LEye")], px[2])
    assert conf[BODY25_NAMES.index("RElbow")] == pytest.approx(vis[14])
    neck = BODY25_NAMES.index("Neck")
    np.testing.assert_allclose(uv[neck], (px[11] + px[12]) / 2)
    assert conf[neck] == pytest.approx(min(vis[11], vis[12]))
    for k in (BODY25_NAMES.index("LSmallToe"), BODY25_NAMES.index("RSmallToe")):   # no counterpart
        assert np.isnan(uv[k]).all() and conf[k] == 0


def test_landmarks_to_body25_bad_input():
    xy = np.full((33, 2), 0.5)
    xy[16] = np.nan
    vis = np.ones(33)
    vis[0] = np.nan
    uv, conf = landmarks_to_body25(xy, vis, 100, 100)
    assert np.isnan(uv[BODY25_NAMES.index("RWrist")]).all() and conf[BODY25_NAMES.index("RWrist")] == 0
    assert conf[0] == 0   # a non-finite visibility is 0
    with pytest.raises(ValueError):
        landmarks_to_body25(np.zeros((17, 2)), np.zeros(17), 10, 10)


def test_missing_mediapipe_names_the_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "mediapipe", None)   # import fails
    with pytest.raises(TrackerError) as exc:
        pose_detector.PoseDetector()
    msg = str(exc.value)
    assert "\n" not in msg and pose_detector.INSTALL_COMMAND in msg and "--no-deps" in msg


# --------------------------------------------------------------------------- JSON written and read back

def _poses(T: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    uv = rng.uniform(5, 600, (T, N_BODY25, 2))
    conf = rng.uniform(0.05, 1.0, (T, N_BODY25))
    uv[1, 4] = np.nan          # a joint unseen
    conf[1, 4] = 0
    uv[2] = np.nan             # nobody in frame 2
    conf[2] = 0
    return uv, conf


def test_written_json_reads_back_through_the_openpose_reader(tmp_path):
    uv, conf = _poses(4)
    files = detections.write_frames(tmp_path / "cam_a", "clip", uv, conf)
    assert [f.name for f in files][:2] == ["clip_000000000000_keypoints.json", "clip_000000000001_keypoints.json"]
    data = json.loads(files[0].read_text())
    assert len(data["people"]) == 1 and len(data["people"][0]["pose_keypoints_2d"]) == 75
    assert json.loads(files[2].read_text())["people"] == []
    seq = OpenPoseSequence(tmp_path / "cam_a", detections.DETECTED_MODEL, 0.0)
    assert list(seq.frame_numbers) == [0, 1, 2, 3]
    rows = list(MODELS["BODY_25"][1])
    for t in (0, 1, 3):
        got_uv, got_conf = seq.read(t)
        want_uv, want_conf = uv[t, rows], conf[t, rows]
        np.testing.assert_allclose(got_uv, want_uv, atol=1e-3)
        np.testing.assert_allclose(got_conf, want_conf, atol=1e-5)
    assert np.isnan(seq.read(1)[0][KEYPOINT_NAMES.index("RWrist")]).all()   # BODY_25 row 4 = RWrist
    got_uv, got_conf = seq.read(2)
    assert np.isnan(got_uv).all() and not got_conf.any() and seq.last_issue[0] == "no people"


def test_open_keypoints_detect_needs_the_stage_folders(tmp_path):
    uv, conf = _poses(3)
    detections.write_frames(tmp_path / "cam_a", "clip", uv, conf)
    cfg = parse_config(_data(tmp_path, {"cam_a": "a.mp4", "cam_b": "b.mp4"}), root=tmp_path,
                       check_files=False).keypoints
    seqs = open_keypoints(cfg, ["cam_a"], folders={"cam_a": tmp_path / "cam_a"})
    assert len(seqs["cam_a"]) == 3
    with pytest.raises(KeypointsError, match="tracker detect"):
        open_keypoints(cfg, ["cam_a"])


# --------------------------------------------------------------------------- config

def _data(tmp: Path, videos: dict[str, str] | None, views: list[str] | None = None) -> dict:
    d = {"name": "det", "fps": 30.0,
         "cameras": {"calibration": str(tmp / "calib.toml"), "primary": "cam_a", "stereo": "cam_b",
                     **({"views": views} if views is not None else {})},
         "keypoints": {"format": "detect"}}
    if videos is not None:
        d["video"] = {"paths": videos}
    return d


def test_config_accepts_detect_with_videos(tmp_path):
    cfg = parse_config(_data(tmp_path, {"cam_a": "a.mp4", "cam_b": "b.mp4"}), root=tmp_path, check_files=False)
    assert cfg.keypoints.format == "detect"
    assert cfg.views == ("cam_a", "cam_b")   # the views default to those with a video


def test_config_rejects_detect_without_videos(tmp_path):
    with pytest.raises(ConfigError, match=r"video\.paths.*detect.*needs \[video\.paths\]"):
        parse_config(_data(tmp_path, None), root=tmp_path, check_files=False)
    with pytest.raises(ConfigError, match=r"video\.paths\.cam_c: .*no video"):
        parse_config(_data(tmp_path, {"cam_a": "a.mp4", "cam_b": "b.mp4"}, views=["cam_a", "cam_b", "cam_c"]),
                     root=tmp_path, check_files=False)


@pytest.mark.shared
def test_config_file_with_detect_loads_with_its_files_checked(tmp_path):
    if not SHARED.is_dir():
        pytest.skip("../shared/data/pose2sim-balancing not found: the shared recording is needed for this test")
    path = tmp_path / "d.toml"
    path.write_text(f'name = "d"\nfps = 60.0\n[cameras]\ncalibration = "{SHARED / "calibration.toml"}"\n'
                    f'primary = "cam_01"\nstereo = "cam_04"\n[keypoints]\nformat = "detect"\n[video.paths]\n'
                    f'cam_01 = "{SHARED / "videos" / "cam01.mp4"}"\ncam_04 = "{SHARED / "videos" / "cam04.mp4"}"\n')
    from tracker.io.config import load_config

    cfg = load_config(path)
    assert cfg.views == ("cam_01", "cam_04") and cfg.keypoints.format == "detect"


# --------------------------------------------------------------------------- the stage, with a fake detector

def _video(path: Path, n: int = N) -> Path:
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (W, H))
    assert vw.isOpened()
    for i in range(n):
        vw.write(np.full((H, W, 3), 20 + 30 * i, np.uint8))
    vw.release()
    return path


class CountingDetector(FakeDetector):
    """Counts what it is asked; a person at a fixed place, except in frame 1 (nobody)."""

    made = 0
    frames = 0

    def __init__(self) -> None:
        type(self).made += 1

    def frame(self, t: int, image):
        type(self).frames += 1
        uv = np.tile(np.array([[10.0 + t, 20.0]]), (N_BODY25, 1)) + np.arange(N_BODY25)[:, None]
        conf = np.full(N_BODY25, 0.9 if image is not None and t != 1 else 0.0)
        return np.where(conf[:, None] > 0, uv, np.nan), conf


@pytest.fixture
def fake(monkeypatch):
    CountingDetector.made = CountingDetector.frames = 0
    monkeypatch.setattr(detect, "make_detector", CountingDetector)
    monkeypatch.setattr(detect, "usable_cores", lambda: 1)   # the fake lives in this process only
    return CountingDetector


def _cfg(tmp_path: Path, videos: dict[str, str]):
    return parse_config(_data(tmp_path, videos), root=tmp_path, check_files=False)


def test_stage_writes_once_and_reuses(tmp_path, fake):
    _video(tmp_path / "a.mp4")
    _video(tmp_path / "b.mp4")
    cfg = _cfg(tmp_path, {"cam_a": "a.mp4", "cam_b": "b.mp4"})
    first = detect.ensure_detected(cfg)
    assert fake.made == 2 and fake.frames == 2 * N
    a = first["cam_a"]
    assert a.folder == tmp_path / "recordings" / "keypoints-detected" / "det" / "cam_a"
    assert (a.frames, a.found, a.reused) == (N, N - 1, False)
    manifest = json.loads(detections.manifest_path(a.folder).read_text())
    assert manifest["video"]["size"] == (tmp_path / "a.mp4").stat().st_size and manifest["frames"] == N
    assert len(list(a.folder.glob("*.json"))) == N   # the manifest is not among the frames

    again = detect.ensure_detected(cfg)
    assert fake.made == 2 and all(d.reused for d in again.values())
    assert again["cam_a"].found == N - 1

    # the video changed (its modification time): detected again, that view only
    st = (tmp_path / "b.mp4").stat()
    os.utime(tmp_path / "b.mp4", ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    third = detect.ensure_detected(cfg)
    assert fake.made == 3 and third["cam_a"].reused and not third["cam_b"].reused
    # a frame file gone: not complete, detected again; force: detected again
    next(a.folder.glob("*_000000000003_keypoints.json")).unlink()
    detect.ensure_detected(cfg, ["cam_a"])
    assert fake.made == 4
    detect.ensure_detected(cfg, ["cam_a"], force=True)
    assert fake.made == 5


def test_recording_reads_the_detections_and_flags_nobody(tmp_path, fake):
    from tracker.run.recording import Recording
    from tracker.synthetic.motion import MotionSpec
    from tracker.synthetic.rig import RigSpec
    from tracker.synthetic.sequence import make_sequence
    from tracker.synthetic.writer import write_recording

    seq = make_sequence(RigSpec(), MotionSpec(frames=N, fps=30.0), pixel_noise_px=0.5, seed=1)
    toml = write_recording(seq, tmp_path / "rec", images=True)
    from tracker.io.config import load_config

    cfg = load_config(toml, ["keypoints.format=detect"])
    rec = Recording(cfg, need_images=False, out_dir=tmp_path / "out")
    assert set(rec.detections) == set(cfg.views) and fake.made == len(cfg.views)
    v = cfg.views[0]
    uv, conf = rec.keypoints[v].read(0)
    rows = list(MODELS["BODY_25"][1])
    np.testing.assert_allclose(uv, 10.0 + np.array(rows)[:, None] + np.array([0.0, 10.0]), atol=1e-3)
    _, _, flags = rec.read(1)
    assert f"no-keypoints:{v}" in flags
    rec.close()


def test_missing_video_is_one_line_naming_file_and_field(tmp_path, fake):
    cfg = _cfg(tmp_path, {"cam_a": "gone.mp4", "cam_b": "gone.mp4"})
    with pytest.raises(MediaError) as exc:
        detect.ensure_detected(cfg)
    msg = str(exc.value)
    assert "\n" not in msg and str(tmp_path / "gone.mp4") in msg and "video.paths.cam_a" in msg and "not found" in msg
    assert fake.made == 0


def test_undecodable_video_is_one_line_naming_file_and_field(tmp_path, fake):
    (tmp_path / "bad.mp4").write_bytes(b"not a video at all" * 10)
    cfg = _cfg(tmp_path, {"cam_a": "bad.mp4", "cam_b": "bad.mp4"})
    with pytest.raises(MediaError) as exc:
        detect.ensure_detected(cfg)
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith(f"{tmp_path / 'bad.mp4'}: video.paths.cam_a: ")
    assert fake.made == 0


def test_detect_command(tmp_path, fake, capsys):
    from tracker.cli import main

    _video(tmp_path / "a.mp4")
    _video(tmp_path / "b.mp4")
    (tmp_path / "pyproject.toml").write_text("")   # the root: recordings/ goes here
    cfg = tmp_path / "d.toml"
    cfg.write_text('name = "det"\nfps = 30.0\n[cameras]\ncalibration = "calib.toml"\nprimary = "cam_a"\n'
                   'stereo = "cam_b"\n[keypoints]\nformat = "detect"\n[video.paths]\n'
                   'cam_a = "a.mp4"\ncam_b = "b.mp4"\n')
    from tracker.io import config as config_mod

    real = config_mod.load_config
    # no calibration file here: the stage does not need one
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(config_mod, "load_config", lambda p, o=(), **kw: real(p, o, check_files=False))
        assert main(["detect", str(cfg), "--no-progress"]) == 0
        out = capsys.readouterr().out
        assert "cam_a: person in 5 of 6 frames (detected in" in out
        assert main(["detect", str(cfg), "--no-progress"]) == 0
        assert "(reused)" in capsys.readouterr().out
        assert main(["detect", str(cfg), "--no-progress", "--set", "video.paths.cam_a=missing.mp4"]) == 1
        err = capsys.readouterr().err
        assert err.startswith("tracker: error: ") and "video.paths.cam_a" in err and "missing.mp4" in err
    assert fake.made == 2


# --------------------------------------------------------------------------- the real detector

REAL_FRAMES = 10
#: the bound on the arm joints' median distance to OpenPose's keypoints in those frames. Measured: 13.7 px on
#: cam_04's first 10 frames (17-19 px over cam_01's, 9.8 px over cam_04's 100 frames; the two detectors place
#: joints differently by 10-20 px on this take). 40 px is about 3 times that, room for another decoder or
#: platform, while a left/right flip or another person (100-400 px off on cam_02's flipped frames) fails it.
MAX_MEDIAN_PX = 40.0


@pytest.mark.shared
def test_real_detector_on_shared_frames():
    need_real_detector(SHARED)
    from tracker.io.frames import FrameSource

    with FrameSource(SHARED / "videos" / "cam04.mp4") as src, pose_detector.PoseDetector() as det:
        w, h = src.size_wh
        uv, conf = det.detect_frames(src.read(t) for t in range(REAL_FRAMES))
    assert uv.shape == (REAL_FRAMES, N_BODY25, 2) and conf.shape == (REAL_FRAMES, N_BODY25)
    found = (conf > 0).any(axis=1)
    assert found.sum() >= 0.8 * REAL_FRAMES
    assert np.all((conf >= 0) & (conf <= 1))
    seen = np.isfinite(uv).all(axis=-1)
    assert np.all((uv[seen] > -0.5 * w) & (uv[seen] < 1.5 * max(w, h)))
    ref = OpenPoseSequence(SHARED / "pose" / "cam04_json", "BODY_25B", 0.3)
    rows = list(MODELS["BODY_25"][1][:6])   # the six arm joints
    dist = []
    for t in np.flatnonzero(found):
        op_uv, _ = ref.read(int(t))
        dist.append(np.linalg.norm(uv[t, rows] - op_uv[:6], axis=1))
    median = float(np.nanmedian(dist))
    assert median < MAX_MEDIAN_PX, f"arm joints {median:.1f} px from OpenPose's (bound {MAX_MEDIAN_PX})"
