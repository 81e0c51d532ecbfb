"""Calibration loaders: TOML (Pose2Sim/anipose) hardening, OpenCV stereo YAML/XML, dispatch, size check."""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np
import pytest

from tracker.errors import CalibrationError
from tracker.geometry.camera import Camera
from tracker.io.calibration import (
    check_image_size,
    load_calibration,
    load_opencv_stereo,
    load_toml_calibration,
    save_opencv_stereo,
    save_toml_calibration,
)

SHARED = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "pose2sim-balancing"

GOOD = """[cam_01]
name = "a"
size = [ 640.0, 480.0]
matrix = [ [ 800.0, 0.0, 320.0], [ 0.0, 800.0, 240.0], [ 0.0, 0.0, 1.0]]
distortions = [ -0.01, 0.002, 0.0, 0.0]
rotation = [ 0.1, -0.2, 0.3]
translation = [ 0.5, 0.1, 3.0]
fisheye = false

[metadata]
adjusted = false
"""


@pytest.fixture
def shared() -> Path:
    if not SHARED.is_dir():
        pytest.skip("../shared/data/pose2sim-balancing not found: the shared recording is needed for this test")
    return SHARED


def _cam(name="a", R=np.eye(3), t=np.zeros(3), size=(640, 480)) -> Camera:
    K = np.array([[800.0, 0, 320.5], [0, 805.0, 240.25], [0, 0, 1]])
    return Camera(name, K, np.array([-0.05, 0.01, 0.001, -0.002, 0.0]), R, t, size)


def test_toml_good(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text(GOOD)
    cams = load_toml_calibration(p)
    assert list(cams) == ["a"]
    c = cams["a"]
    assert c.size_wh == (640, 480)
    np.testing.assert_allclose(c.t, [0.5, 0.1, 3.0])
    np.testing.assert_allclose(c.rvec, [0.1, -0.2, 0.3], atol=1e-12)


def test_toml_round_trip(tmp_path):
    R = cv2.Rodrigues(np.array([0.3, -0.1, 0.2]))[0]
    cams = [_cam("x"), _cam("y", R=R, t=np.array([0.2, -0.1, 1.5]))]
    p = tmp_path / "c.toml"
    save_toml_calibration(p, cams)
    back = load_calibration(p)
    assert list(back) == ["x", "y"]
    np.testing.assert_allclose(back["y"].R, R, atol=1e-12)
    np.testing.assert_allclose(back["y"].K, cams[1].K)
    np.testing.assert_allclose(back["y"].dist[:4], cams[1].dist[:4])


@pytest.mark.parametrize("edit, field", [
    (lambda s: s.replace("translation = [ 0.5, 0.1, 3.0]\n", ""), "cam_01: missing key 'translation'"),
    (lambda s: s.replace("[ 0.5, 0.1, 3.0]", "[ 0.5, nan, 3.0]"), "cam_01.translation"),
    (lambda s: s.replace("[ 0.5, 0.1, 3.0]", "[ 0.5, inf, 3.0]"), "cam_01.translation"),
    (lambda s: s.replace("[ 0.5, 0.1, 3.0]", '"far"'), "cam_01.translation"),
    (lambda s: s.replace("[ 0.1, -0.2, 0.3]", "[ 0.1, -0.2]"), "cam_01"),
    (lambda s: s.replace("[ 640.0, 480.0]", "[ 640.5, 480.0]"), "cam_01.size"),
    (lambda s: s.replace("[ 640.0, 480.0]", "[ -640, 480]"), "cam_01.size"),
    (lambda s: s.replace("[ 640.0, 480.0]", '"640x480"'), "cam_01.size"),
    (lambda s: s.replace("[ 640.0, 480.0]", "[ inf, 480.0]"), "cam_01.size"),
    (lambda s: s.replace("[ 0.0, 0.0, 1.0]]", "[ 0.0, 0.0]]"), "cam_01.matrix"),
    (lambda s: s.replace("[ 0.0, 0.0, 1.0]]", "[ 0.0, 0.0, true]]"), "cam_01.matrix"),
    (lambda s: s.replace("[ -0.01, 0.002, 0.0, 0.0]", "[ -0.01, 0.002, 0.0]"), "cam_01.distortions: camera"),
    (lambda s: s.replace('name = "a"', "name = 3"), "cam_01.name"),
    (lambda s: s.replace("fisheye = false", "fisheye = true"), "cam_01.fisheye"),
    (lambda s: s[: len(s) // 2], "cannot read TOML"),
    (lambda s: "[metadata]\nx = 1\n", "no camera tables"),
    (lambda s: s + s.replace("[cam_01]", "[cam_02]").replace("[metadata]\nadjusted = false\n", ""), "duplicate"),
])
def test_toml_bad(tmp_path, edit, field):
    p = tmp_path / "bad.toml"
    p.write_text(edit(GOOD))
    with pytest.raises(CalibrationError) as ei:
        load_toml_calibration(p)
    msg = str(ei.value)
    assert str(p) in msg and field in msg, msg
    assert "\n" not in msg


def test_toml_missing_file(tmp_path):
    with pytest.raises(CalibrationError, match="file not found"):
        load_calibration(tmp_path / "none.toml")


def test_toml_binary(tmp_path):
    p = tmp_path / "b.toml"
    p.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(CalibrationError, match="cannot read TOML"):
        load_toml_calibration(p)


@pytest.mark.parametrize("suffix", [".yml", ".yaml", ".xml"])
def test_opencv_stereo_round_trip(tmp_path, suffix):
    R = cv2.Rodrigues(np.array([0.02, -0.3, 0.01]))[0]
    t = np.array([-0.12, 0.001, 0.01])
    left, right = _cam("L"), _cam("R", R=R, t=t)
    p = tmp_path / f"stereo{suffix}"
    save_opencv_stereo(p, left, right)
    cams = load_calibration(p, names=("cam_L", "cam_R"))
    assert list(cams) == ["cam_L", "cam_R"]
    np.testing.assert_allclose(cams["cam_L"].R, np.eye(3))
    np.testing.assert_allclose(cams["cam_L"].t, 0.0)
    np.testing.assert_allclose(cams["cam_R"].R, R, atol=1e-12)
    np.testing.assert_allclose(cams["cam_R"].t, t)
    np.testing.assert_allclose(cams["cam_R"].K, right.K)
    assert cams["cam_R"].size_wh == (640, 480)
    # the same world point projects identically through the loaded and the original cameras
    X = np.array([[0.1, -0.2, 2.5], [-0.3, 0.1, 3.0]])
    np.testing.assert_allclose(cams["cam_R"].project(X), right.project(X), atol=1e-9)


def _write_fs(path: Path, **items) -> None:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for k, v in items.items():
        fs.write(k, v)
    fs.release()


def test_opencv_stereo_defaults_and_size_keys(tmp_path, caplog):
    K = np.array([[700.0, 0, 320.0], [0, 700.0, 240.0], [0, 0, 1]])
    base = dict(K1=K, D1=np.zeros((1, 5)), K2=K, D2=np.zeros((1, 5)), R=np.eye(3), T=np.array([[-0.1], [0], [0]]))
    p = tmp_path / "nosize.yml"
    _write_fs(p, **base)
    with caplog.at_level(logging.WARNING, logger="tracker.io.calibration"):
        cams = load_opencv_stereo(p)
    assert list(cams) == ["left", "right"]
    assert cams["left"].size_wh == (640, 480)
    assert "guessed 640x480" in caplog.text
    p2 = tmp_path / "wh.yml"
    _write_fs(p2, image_width=1280, image_height=720, **base)
    assert load_opencv_stereo(p2)["right"].size_wh == (1280, 720)
    # a Rodrigues vector for R is accepted
    p3 = tmp_path / "rvec.yml"
    _write_fs(p3, **{**base, "R": np.array([[0.0], [0.1], [0.0]])})
    np.testing.assert_allclose(load_opencv_stereo(p3)["right"].rvec, [0, 0.1, 0], atol=1e-12)


@pytest.mark.parametrize("drop, field", [("K2", "K2"), ("T", "T"), ("D1", "D1")])
def test_opencv_stereo_missing_key(tmp_path, drop, field):
    K = np.eye(3) * 500
    K[2, 2] = 1
    items = dict(K1=K, D1=np.zeros(5), K2=K, D2=np.zeros(5), R=np.eye(3), T=np.zeros(3), image_size=np.array([640.0, 480.0]))
    del items[drop]
    p = tmp_path / "s.yml"
    _write_fs(p, **items)
    with pytest.raises(CalibrationError, match=f"{field}: missing key") as ei:
        load_opencv_stereo(p)
    assert str(p) in str(ei.value)


def test_opencv_stereo_bad_values(tmp_path):
    K = np.eye(3) * 500
    K[2, 2] = 1
    p = tmp_path / "s.yml"
    _write_fs(p, K1=K, D1=np.zeros(5), K2=K, D2=np.zeros(5), R=np.eye(3) * 2, T=np.zeros(3), image_size=np.array([640.0, 480.0]))
    with pytest.raises(CalibrationError, match="not a rotation"):
        load_opencv_stereo(p)
    _write_fs(p, K1=K, D1=np.zeros(5), K2=K * np.nan, D2=np.zeros(5), R=np.eye(3), T=np.zeros(3),
              image_size=np.array([640.0, 480.0]))
    with pytest.raises(CalibrationError, match="K2: must be finite"):
        load_opencv_stereo(p)
    p.write_text("%YAML:1.0\n---\nK1: [1, 2\n")
    with pytest.raises(CalibrationError, match="cannot parse"):
        load_opencv_stereo(p)
    with pytest.raises(CalibrationError, match="two different camera names"):
        load_opencv_stereo(p, names=("a", "a"))


def test_unknown_extension(tmp_path):
    p = tmp_path / "c.json"
    p.write_text("{}")
    with pytest.raises(CalibrationError, match="unknown calibration format '.json'"):
        load_calibration(p)


def test_check_image_size(caplog):
    cam = _cam(size=(1088, 1920))
    assert check_image_size(cam, (1088, 1920), "v.mp4") is None
    with caplog.at_level(logging.WARNING, logger="tracker.io.calibration"):
        msg = check_image_size(cam, (1080, 1920), "v.mp4")
    assert msg is not None and "1080x1920" in msg and "1088x1920" in msg and "v.mp4" in msg
    assert msg in caplog.text


def test_shared_calibration(shared):
    cams = load_calibration(shared / "calibration.toml")
    assert sorted(cams) == ["cam_01", "cam_02", "cam_03", "cam_04"]
    for c in cams.values():
        assert c.size_wh == (1088, 1920)
        # cameras stand 2.7 to 4.4 m from the subject (near the world origin)
        assert 2.0 < np.linalg.norm(c.center) < 5.5


# Finite values whose products or squares overflow (the camera centre -R^T t, K [R | t], the
# triangulation's squared distances) used to end in a bare numpy LinAlgError in `tracker run`.
@pytest.mark.parametrize("old, new, field, what", [
    ("[ 0.5, 0.1, 3.0]", "[ 1e308, 0.0, 0.0]", "cam_01.translation", "translation"),
    ("[ 0.5, 0.1, 3.0]", "[ 1e200, 0.0, 0.0]", "cam_01.translation", "translation"),
    ("[ 0.5, 0.1, 3.0]", "[ 0.5, -2e8, 3.0]", "cam_01.translation", "translation"),
    ("[ 0.1, -0.2, 0.3]", "[ 1e200, 0.0, 0.0]", "cam_01.rotation", "rotation"),
    ("[ 0.1, -0.2, 0.3]", "[ 0.1, 5e3, 0.3]", "cam_01.rotation", "rotation"),
    ("[ 800.0, 0.0, 320.0]", "[ 1e200, 0.0, 320.0]", "cam_01.matrix", "matrix"),
    ("[ 800.0, 0.0, 320.0]", "[ 800.0, 0.0, 1e308]", "cam_01.matrix", "matrix"),
])
def test_toml_implausible_magnitudes(tmp_path, old, new, field, what):
    p = tmp_path / "huge.toml"
    p.write_text(GOOD.replace(old, new))
    with pytest.raises(CalibrationError) as ei:
        load_toml_calibration(p)
    msg = str(ei.value)
    assert msg.startswith(f"{p}: {field}: camera a {what} ") and "at most" in msg, msg
    assert "\n" not in msg


def test_toml_large_but_plausible_loads(tmp_path):
    """A georeferenced world (UTM-like, ~5000 km from the origin), an unwrapped angle and a long lens load."""
    p = tmp_path / "far.toml"
    p.write_text(GOOD.replace("[ 0.5, 0.1, 3.0]", "[ 4.5e5, 5.6e6, 3.0]").replace("[ 0.1, -0.2, 0.3]", "[ 0.1, -0.2, 12.0]")
                 .replace("[ 800.0, 0.0, 320.0], [ 0.0, 800.0, 240.0]", "[ 2e5, 0.0, 320.0], [ 0.0, 2e5, 240.0]"))
    cam = load_toml_calibration(p)["a"]
    np.testing.assert_allclose(np.linalg.norm(cam.center), np.linalg.norm([4.5e5, 5.6e6, 3.0]))


def test_opencv_stereo_implausible_translation(tmp_path):
    K = np.array([[700.0, 0, 320.0], [0, 700.0, 240.0], [0, 0, 1]])
    p = tmp_path / "s.yml"
    _write_fs(p, K1=K, D1=np.zeros(5), K2=K, D2=np.zeros(5), R=np.eye(3), T=np.array([1e308, 0.0, 0.0]),
              image_size=np.array([640.0, 480.0]))
    with pytest.raises(CalibrationError) as ei:
        load_opencv_stereo(p)
    assert str(ei.value).startswith(f"{p}: T: camera right translation "), str(ei.value)
    _write_fs(p, K1=K * 1e300, D1=np.zeros(5), K2=K, D2=np.zeros(5), R=np.eye(3), T=np.zeros(3),
              image_size=np.array([640.0, 480.0]))
    with pytest.raises(CalibrationError) as ei:
        load_opencv_stereo(p)
    assert str(ei.value).startswith(f"{p}: K1: camera left matrix "), str(ei.value)


def test_cli_run_implausible_translation(shared, tmp_path, capsys):
    """`tracker run` on the shared recording with cam_01's t = 1e308 m: exit 1 and the loader's one line
    (it was a numpy LinAlgError traceback from the triangulation)."""
    from tracker.cli import main

    calib = tmp_path / "calib.toml"
    text = (shared / "calibration.toml").read_text()
    old = "translation = [ 0.3211048899999996, 0.9563320600000009, 2.8907130499999996]"
    assert text.count(old) == 1
    calib.write_text(text.replace(old, "translation = [ 1e308, 0.0, 0.0]"))
    paths = "\n".join(f'cam_0{i} = "{(shared / "pose" / f"cam0{i}_json").as_posix()}"' for i in range(1, 5))
    cfg = tmp_path / "rec.toml"
    cfg.write_text(f'name = "rec"\nfps = 60.0\n\n[cameras]\ncalibration = "{calib.as_posix()}"\nprimary = "cam_01"\n'
                   f'stereo = "cam_04"\n\n[keypoints]\nformat = "openpose"\nmodel = "BODY_25B"\n\n'
                   f'[keypoints.paths]\n{paths}\n')
    assert main(["run", str(cfg), "--out", str(tmp_path / "r.rrd"), "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err and "LinAlgError" not in err, err
    lines = [ln for ln in err.splitlines() if ln.startswith("tracker: error: ")]
    assert len(lines) == 1 and f"{calib}: cam_01.translation: camera cam_01 translation" in lines[0], err


def test_translations_in_millimetres_are_refused(tmp_path):
    """A calibration written in millimetres puts a rig of metres kilometres apart: one line naming the
    file, the camera's translation and the likely unit, for the Pose2Sim TOML and the OpenCV pair."""
    second = GOOD.split("[metadata]")[0].replace("[cam_01]", "[cam_02]").replace('name = "a"', 'name = "b"')
    p = tmp_path / "mm.toml"
    p.write_text(second.replace("[ 0.5, 0.1, 3.0]", "[ -700.0, 100.0, 3100.0]") + GOOD.replace("[ 0.5, 0.1, 3.0]",
                                                                                             "[ 500.0, 100.0, 3000.0]"))
    with pytest.raises(CalibrationError) as ei:
        load_toml_calibration(p)
    msg = str(ei.value)
    assert msg.startswith(f"{p}: cam_02.translation: cameras a and b are ") and "in millimetres?" in msg, msg
    p.write_text(second + GOOD.replace("[ 0.5, 0.1, 3.0]", "[ -0.7, 0.1, 3.1]"))   # metres: loads
    assert set(load_toml_calibration(p)) == {"a", "b"}
    K = np.array([[700.0, 0, 320.0], [0, 700.0, 240.0], [0, 0, 1]])
    y = tmp_path / "s.yml"
    _write_fs(y, K1=K, D1=np.zeros(5), K2=K, D2=np.zeros(5), R=np.eye(3), T=np.array([-120.0, 0.0, 0.0]),
              image_size=np.array([640.0, 480.0]))
    with pytest.raises(CalibrationError) as ei:
        load_opencv_stereo(y)
    assert str(ei.value).startswith(f"{y}: T: cameras left and right are 120 m apart"), str(ei.value)
